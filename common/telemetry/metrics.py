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

from common.telemetry import tensorboard as tensorboard_events


def _clean(value: Any) -> Any:
    """JSON has no NaN/inf: write them as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


FLUSH_EVERY_S = 2.0


class MetricsWriter:
    """Appends records to `path`; flushes on every non-step record, every FLUSH_EVERY_S
    seconds and on close, so a killed process loses at most a few seconds of step records."""

    def __init__(self, path: Path, resume_at: int | None = None, tensorboard: bool = True):
        """A new file, or (`resume_at`) the existing one cut back to that many bytes: the records
        written after a checkpoint go, so a resumed run repeats none. `tensorboard`: the same
        records as event files under tb/ beside it, rebuilt from the file on a resume."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume_at is None:
            self.file = self.path.open("w", encoding="utf-8")
        else:
            with self.path.open("r+b") as f:
                f.truncate(resume_at)
            self.file = self.path.open("a", encoding="utf-8")
        self.start = self.flushed = time.monotonic()
        self.events = None
        if tensorboard:
            kept = list(read_metrics(self.path)) if resume_at else []
            self.events = tensorboard_events.write_all(self.path.parent / tensorboard_events.DIRNAME,
                                                       kept, time.time())

    def write(self, kind: str, env_step: int, **values: Any) -> None:
        record = {"kind": kind, "env_step": int(env_step),
                  "wall": round(time.monotonic() - self.start, 3)}
        record.update({k: _clean(v) for k, v in values.items()})
        self.file.write(json.dumps(record) + "\n")
        if self.events is not None:
            self.events.write(record)
        now = time.monotonic()
        if kind != "step" or now - self.flushed > FLUSH_EVERY_S:
            self.file.flush()
            if self.events is not None:
                self.events.flush()
            self.flushed = now

    def tell(self) -> int:
        """Bytes written so far, all flushed to the file (a checkpoint's resume point)."""
        self.file.flush()
        return self.file.tell()

    def close(self) -> None:
        if not self.file.closed:
            self.file.close()
        if self.events is not None:
            self.events.close()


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
