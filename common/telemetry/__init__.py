"""Telemetry: the rerun recorder, the viewer blueprint, the driving scene and metrics.jsonl."""
