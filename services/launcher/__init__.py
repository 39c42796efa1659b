"""The launcher of a local cluster: `python -m services.launcher up|down|status` (`make up`)."""
