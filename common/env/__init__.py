"""The environment: the occluded, noisy POMDP over highway-env, its fast simulator, and
what the env fixes about a run (action size, features, value limits)."""
