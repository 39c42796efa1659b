"""TensorBoard event files of a run, `runs/<id>/tb/`, from the same records as metrics.jsonl:
every numeric value of a step (one every STEP_EVERY env steps), episode, eval or summary record
becomes the scalar `<kind>/<name>` at its env step (eval returns, lambda_t, u_t, losses, ...).

The format is written here (TFRecord framing with masked CRC-32C around `Event` protobufs with
one `Summary` of simple values), so runs need no TensorBoard install; `tensorboard --logdir
runs` reads them. `python -m common.telemetry.tensorboard RUN_DIR...` writes tb/ for a finished
run from its metrics.jsonl, or for a compact result from its evals.jsonl and trace.csv.
"""

from __future__ import annotations

import json
import math
import shutil
import socket
import struct
import sys
import time
from pathlib import Path
from typing import Any, Iterable

DIRNAME = "tb"
KINDS = ("step", "episode", "eval", "summary")
# A step record at least this many env steps after the last one written: a serial run logs
# every step, and an event per record costs ~0.1 ms in Python, ~1% of a step; every 10th keeps
# the curves at 0.2% (make bench ARGS="--only tensorboard").
STEP_EVERY = 10


def _crc32c_table() -> list[int]:
    table = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _crc32c_table()


def crc32c(data: bytes) -> int:
    c = 0xFFFFFFFF
    for byte in data:
        c = _TABLE[(c ^ byte) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def _masked(data: bytes) -> int:
    c = crc32c(data)
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _varint(n: int) -> bytes:
    out = bytearray()
    n &= (1 << 64) - 1
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _field(number: int, payload: bytes) -> bytes:  # a length-delimited protobuf field
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def event(wall_time: float, step: int, scalars: dict[str, float] | None = None,
          file_version: str | None = None) -> bytes:
    """One serialised `Event`: wall_time (1), step (2), file_version (3) or summary (5)."""
    out = b"\x09" + struct.pack("<d", wall_time) + b"\x10" + _varint(step)
    if file_version is not None:
        out += _field(3, file_version.encode())
    if scalars:
        values = b"".join(_field(1, _field(1, tag.encode()) + b"\x15" + struct.pack("<f", value))
                          for tag, value in scalars.items())
        out += _field(5, values)
    return out


def scalars_of(record: dict[str, Any]) -> dict[str, float]:
    """The finite numbers of a metrics record, as `<kind>/<name>` tags."""
    kind = record.get("kind")
    return {f"{kind}/{name}": float(value) for name, value in record.items()
            if name not in ("kind", "env_step", "wall") and isinstance(value, (int, float))
            and not isinstance(value, bool) and math.isfinite(value)}


class EventWriter:
    """Appends scalar events to a new event file under `directory`."""

    def __init__(self, directory: Path):
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        name = f"events.out.tfevents.{int(time.time())}.{socket.gethostname()}.bagsac"
        self.file = (directory / name).open("ab")
        self._record(event(time.time(), 0, file_version="brain.Event:2"))
        self.next_step = 0  # env step from which the next step record is written

    def _record(self, data: bytes) -> None:
        header = struct.pack("<Q", len(data))
        self.file.write(header + struct.pack("<I", _masked(header)) + data
                        + struct.pack("<I", _masked(data)))

    def write(self, record: dict[str, Any], wall_time: float | None = None) -> None:
        """One metrics record's scalars (nothing when it has none)."""
        kind, step = record.get("kind"), int(record["env_step"])
        if kind not in KINDS or (kind == "step" and step < self.next_step):
            return
        values = scalars_of(record)
        if values:
            self._record(event(time.time() if wall_time is None else wall_time, step, values))
            if kind == "step":
                self.next_step = step + STEP_EVERY

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        if not self.file.closed:
            self.file.close()


def write_all(directory: Path, records: Iterable[dict[str, Any]], started: float) -> EventWriter:
    """A fresh tb/ holding `records` (wall times `started` + their `wall`); returns the open
    writer, for the records still to come."""
    shutil.rmtree(directory, ignore_errors=True)
    writer = EventWriter(directory)
    for r in records:
        writer.write(r, started + float(r.get("wall") or 0.0))
    writer.flush()
    return writer


def _compact_records(run_dir: Path) -> list[dict[str, Any]]:
    """An export's evals and step trace as metrics records (experiments.export's layout)."""
    records = [dict(json.loads(line), kind="eval")
               for line in (run_dir / "evals.jsonl").read_text().splitlines() if line]
    header, *lines = (run_dir / "trace.csv").read_text().splitlines()
    names, above = header.split(","), {}
    for line in lines:
        above.update({n: float(x) for n, x in zip(names, line.split(",")) if x})
        records.append({"kind": "step", **above, "env_step": int(above["env_step"])})
    return sorted(records, key=lambda r: r["env_step"])


def convert(run_dir: Path) -> Path:
    """Write run_dir/tb/ from the run's metrics.jsonl, or from an export's files."""
    from common.telemetry.metrics import read_metrics  # a sibling, imported where used

    run_dir = Path(run_dir)
    started = (run_dir / "config.json").stat().st_mtime
    if (run_dir / "metrics.jsonl").exists():
        records = list(read_metrics(run_dir / "metrics.jsonl"))
    else:
        records = _compact_records(run_dir)
    write_all(run_dir / DIRNAME, records, started).close()
    return run_dir / DIRNAME


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args:
        print("usage: python -m common.telemetry.tensorboard RUN_DIR...", file=sys.stderr)
        return 2
    failed = 0
    for arg in args:
        try:
            print(f"{arg}: {convert(Path(arg))}")
        except (OSError, ValueError, KeyError) as exc:
            print(f"{arg}: not converted ({type(exc).__name__}: {exc})", file=sys.stderr)
            failed = 1
    return failed


if __name__ == "__main__":
    raise SystemExit(main())
