"""The machine-readable metrics file of a run: one JSON object per line.

Every record has `kind` (step, episode, eval, ...), `env_step` (the global env-step count) and
`wall` (seconds since the writer opened); the rest are that kind's values. The serial trainer
and the services write the same format, so one reader serves both.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Iterator


def _clean(value: Any) -> Any:
    """JSON has no NaN/inf: write them as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


class MetricsWriter:
    """Appends records to `path`; flushes on every non-step record and on close."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.file = self.path.open("a", encoding="utf-8")
        self.start = time.monotonic()

    def write(self, kind: str, env_step: int, **values: Any) -> None:
        record = {"kind": kind, "env_step": int(env_step),
                  "wall": round(time.monotonic() - self.start, 3)}
        record.update({k: _clean(v) for k, v in values.items()})
        self.file.write(json.dumps(record) + "\n")
        if kind != "step":
            self.file.flush()

    def close(self) -> None:
        if not self.file.closed:
            self.file.close()


def read_metrics(path: Path, kind: str | None = None) -> Iterator[dict[str, Any]]:
    """Records of a metrics file, optionally only one kind; a torn last line is skipped."""
    with Path(path).open(encoding="utf-8") as f:
        for line in f:
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue
            if kind is None or record.get("kind") == kind:
                yield record
