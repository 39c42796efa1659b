"""Everything the BA-GSAC programs share: config, POMDP env, networks, losses, schedules,
replay, acting, metrics and telemetry."""
