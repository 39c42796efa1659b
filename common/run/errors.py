"""Errors of a run's files that programs report in one line, importable without torch (the
launcher imports no torch)."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be read back; the message names the file and why."""
