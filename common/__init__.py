"""The layers the BA-GSAC programs share, each a package whose imports point one way
(the contracts in pyproject.toml, checked by `make test-fast`):

    run        builder, acting and evaluation loops, checkpoints, the run directory and summary
    telemetry | bus | security   rerun recordings | the wire and zenoh sessions | router access
    algo       networks, losses, the GSAC update, ensemble, lambda schedules, replay
    env        the POMDP wrapper over highway-env and its bit-identical fast simulator
    config     the typed run configuration, presets and validation

Only `services/` combine layers that sit side by side.
"""
