"""`python -m experiments.export RUN_DIR... [--out results]`: compact copies of finished runs,
small enough to commit, from which `experiments.report --results` gives the same tables.

`<out>/<run_id>/` holds
- `config.json`, `summary.json`, `provenance.json` (the code commit, library versions, machine
  and mode that made it, common.run.provenance; absent from runs made before it existed) and,
  with blind spells and an ensemble, `onsets.json` (lambda_t and log10 u_t around blind-spell
  onsets, common.run.onsets), `policy.pt` (the trained actors and D, common.run.policy_file;
  absent from runs made before it existed) and `transfer.json` (experiments.transfer): the
  run's own files, unchanged;
- `evals.jsonl`: every eval record of its metrics.jsonl, by env step;
- `trace.csv`: header `env_step,lambda,u,u_lo,u_hi`, at most 2,000 step records evenly spaced
  over the run (first and last kept), values to 4 significant digits. An empty cell repeats
  the value above it, so constants (a fixed lambda, u_lo and u_hi after calibration) are
  written once; `nan`, or an empty cell with no value above, is no value (u without an
  ensemble, u_lo/u_hi before calibration). With pandas: `read_csv(path).ffill()`;
- `meta.json`: `made` (the source config.json's mtime, which orders repeats of a run),
  `step_records` (how many step records the trace was sampled from) and `lambda_activity`
  (count, share, active_records, records, scaled; null without step records): the steps
  with lambda_t > lambda_min + 0.01, from every step record before downsampling; exact for
  serial runs, scaled to the run length for cluster runs (experiments.runs.lambda_activity);
  and `collapse` (experiments.collapse, from every step record; null without a calibrated
  schedule).

Episode records are not exported (over a thousand in a 50K-step run; the report reads none).
A run without summary.json (unfinished) or whose summary says `"status": "failed"` is refused
with a one-line message; the exit status is 1 if any run was refused.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from common.run import policy_file, provenance
from experiments.runs import EVALS, META, ONSETS, TRACE, TRACE_COLUMNS, TRANSFER, UnreadableRun, load_run

MAX_POINTS = 2000


class Refused(Exception):
    """A run that is not exported; the message says why, in one line."""


def downsample(trace: np.ndarray, max_points: int = MAX_POINTS) -> np.ndarray:
    """At most `max_points` rows, evenly spaced, the first and last included."""
    if len(trace) <= max_points:
        return trace
    return trace[np.unique(np.linspace(0, len(trace) - 1, max_points).round().astype(int))]


def trace_csv(trace: np.ndarray) -> str:
    """The trace as CSV text, a cell left empty where it equals the one above."""
    lines, above = [",".join(TRACE_COLUMNS)], ["nan"] * (len(TRACE_COLUMNS) - 1)
    for row in trace:
        cells = [f"{x:.4g}" if np.isfinite(x) else "nan" for x in row[1:]]
        lines.append(",".join([str(int(row[0]))] + ["" if c == a else c
                                                    for c, a in zip(cells, above)]))
        above = cells
    return "\n".join(lines) + "\n"


def export_run(run_dir: Path, out: Path) -> Path:
    """Write the compact copy of the finished run in `run_dir` to `out/<run_id>/`."""
    try:
        run = load_run(run_dir)
    except UnreadableRun as exc:
        raise Refused(f"{run_dir}: not a run directory ({exc})") from None
    if (run_dir / META).exists():
        raise Refused(f"{run_dir}: already a compact export")
    if not run.finished:
        raise Refused(f"{run_dir}: unfinished (no summary.json), not exported")
    if run.failed:
        raise Refused(f"{run_dir}: failed (summary status \"failed\"), not exported")
    tmp = out / f".{run.run_id}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name in ("config.json", "summary.json", ONSETS, provenance.FILENAME, policy_file.FILENAME,
                 TRANSFER):
        if (run_dir / name).exists():
            shutil.copyfile(run_dir / name, tmp / name)
    (tmp / EVALS).write_text("".join(json.dumps(e) + "\n" for e in run.evals))
    (tmp / TRACE).write_text(trace_csv(downsample(run.trace)))
    meta = {"made": run.made, "step_records": len(run.trace),
            "lambda_activity": asdict(run.activity) if run.activity else None,
            "collapse": asdict(run.collapse) if run.collapse else None}
    (tmp / META).write_text(json.dumps(meta, indent=2) + "\n")
    dest = out / run.run_id
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    return dest


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.export", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--out", type=Path, default=Path("results"))
    args = parser.parse_args(argv)
    refused = 0
    for run_dir in args.run_dirs:
        try:
            dest = export_run(run_dir, args.out)
        except Refused as exc:
            print(f"refused: {exc}")
            refused += 1
            continue
        size = sum(f.stat().st_size for f in dest.iterdir())
        print(f"{run_dir} -> {dest} ({size / 1000:.0f} KB)")
    return 1 if refused else 0


if __name__ == "__main__":
    sys.exit(main())
