"""`make view`: open a run in the rerun viewer as designed, every process's data under the
run's blueprint, on the first open.

    python -m common.telemetry.view runs/<run id> [--no-open] [-- <rerun viewer options>]

Each process of a run writes its own `runs/<id>/<process>.rrd` (common.telemetry.recorder) and
only the learner's (or the serial trainer's) carries the blueprint. Rerun 0.41 opening all the
files at once (`rerun runs/<id>/*.rrd`) shows its default grid of views, not the run's tabs;
one file holding everything opens as designed. So this module writes one:
`runs/<id>/view/<id>.rrd` (a temporary folder when the run's folder is read-only) holds

1. the run's blueprint, first, so that the viewer has it before the data; built here from the
   run's config.json (`blueprint(cfg, live=False, rolling=True)`), not copied from the
   learner's file: it has the rolling series below, and a run whose learner has not written
   (or died) still gets it. It is the file's only blueprint (the processes' own are left out),
   so nothing depends on which of two the viewer would pick;
2. every chunk of every process's recording (all `*.rrd` of the run folder, restarted
   processes' `<process>.<n>.rrd` too), read with `rerun.chunk.RrdReader`. A file that a running
   (or killed) process is writing may end in a half-written message, which RrdReader refuses:
   `rerun rrd merge --continue-on-error` recovers what comes before it;
3. the rolling statistics of the ROLLED series (lambda_t, the learner's lambda_t, log10 u_t, the
   normalised disagreement; common.telemetry.blueprint): for each, its median, P10 and P90
   over a window of ROLLING_WINDOW = 500 env steps centred on each point of a grid every
   ROLLING_STRIDE = 50 env steps (window [g - 250, g + 250); at the ends of a series it holds
   what there is), as `/rolling/<raw path>/{median,p10,p90}`, and the raw series restyled as
   faint dots (a run recorded before they were dots has its line style dropped).
   500 env steps: lambda_t is logged every step, so a window holds 500 values (the learner's,
   logged every 10 updates, about 50), narrow enough against 50K steps to show how lambda_t
   moves through the run (1% of it), wide enough that the median does not follow single steps.

The statistics are computed here, from the recorded scalars, not logged live by the recorder:
a centred window needs the steps after each point, which only a finished (or paused) recording
has; it works for every run already recorded; changing the window needs no new run; and the
processes that log lambda_t every step (the ensemble) spend nothing on it. A live stream shows
the raw dots only.

The file is rebuilt when a source .rrd (or config.json) changed, appeared or went away since it
was written (their names, sizes and mtimes are kept beside it in `<id>.json`, with a hash of
this module and of the blueprint's, and rerun's version), else reused.
What is missing is told in one line: a process of the run with no .rrd yet (a run in progress,
or a process that died before it wrote), an empty or truncated file. A run folder with no .rrd
at all is a one-line error.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
from rerun.chunk import RrdReader

from common.config import RunConfig, from_dict
from common.telemetry import blueprint as layout
from common.telemetry.recorder import APPLICATION_ID, TIMELINE

ROLLING_WINDOW = layout.ROLLING_WINDOW  # env steps, centred
ROLLING_STRIDE = layout.ROLLING_STRIDE  # env steps between the statistics' points
STYLE_COLUMNS = ("SeriesLines:", "SeriesPoints:")


class ViewError(Exception):
    """Nothing to show (no run folder, no .rrd files): the message is the one line to print."""


@dataclass
class Built:
    path: Path
    notices: list[str] = field(default_factory=list)
    rebuilt: bool = True


def sources(run_dir: Path) -> list[Path]:
    """The run's process recordings: every `*.rrd` directly in the run folder."""
    return sorted(p for p in Path(run_dir).glob("*.rrd") if p.is_file())


def process_of(path: Path) -> str:
    """`actor-1.rrd` and a restarted `actor-1.2.rrd` are both actor-1's."""
    return path.name.split(".", 1)[0]


def expected_processes(cfg: RunConfig, present: set[str]) -> list[str]:
    """The processes that write a .rrd in this run: `serial` for the one-process trainer, else
    the cluster's learner, ensemble (when the method has one), training actors, eval actor."""
    if "serial" in present:
        return ["serial"]
    names = ["learner-0"]
    if cfg.ensemble.enabled:
        names.append("ensemble-0")
    names += [f"actor-{i}" for i in range(cfg.cluster.actors)]
    if cfg.cluster.eval_actor:
        names.append("actor-eval")
    return names


def load_config(run_dir: Path) -> tuple[RunConfig | None, str | None]:
    """The run's config.json as a RunConfig, or None and why not."""
    path = Path(run_dir) / "config.json"
    try:
        return from_dict(json.loads(path.read_text())), None
    except FileNotFoundError:
        return None, "no config.json"
    except Exception as exc:  # noqa: BLE001 - any bad config: show the data anyway
        why = (str(exc) or type(exc).__name__).splitlines()[0][:80]
        return None, f"config.json unreadable ({why})"


def rolling_percentiles(steps: np.ndarray, values: np.ndarray, window: int = ROLLING_WINDOW,
                        stride: int = ROLLING_STRIDE) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Grid steps g (multiples of `stride` from the first step to the last) and, for each
    statistic of layout.ROLLING_STATS, the percentile of the values whose step lies in
    [g - window/2, g + window/2); grid points with no value in their window are left out."""
    order = np.argsort(steps, kind="stable")
    steps, values = np.asarray(steps)[order], np.asarray(values, dtype=np.float64)[order]
    finite = np.isfinite(values)
    steps, values = steps[finite], values[finite]
    if len(steps) == 0:
        return np.zeros(0, dtype=np.int64), {s: np.zeros(0) for s in layout.ROLLING_STATS}
    first = -(-int(steps[0]) // stride) * stride
    grid = np.arange(first, int(steps[-1]) + 1, stride, dtype=np.int64)
    half = window / 2
    lo = np.searchsorted(steps, grid - half, side="left")
    hi = np.searchsorted(steps, grid + half, side="left")
    keep = hi > lo
    grid, lo, hi = grid[keep], lo[keep], hi[keep]
    qs = list(layout.ROLLING_STATS.values())
    out = np.array([np.percentile(values[a:b], qs) for a, b in zip(lo, hi)]).reshape(-1, len(qs))
    return grid, {stat: out[:, i] for i, stat in enumerate(layout.ROLLING_STATS)}


def _scalars_of(chunk) -> tuple[list[int], list[float]]:
    """A temporal chunk's env steps and first scalar per row (NaN where a row has none)."""
    table = chunk.to_record_batch()
    names = table.schema.names
    if "Scalars:scalars" not in names or TIMELINE not in names:
        return [], []
    steps = table.column(TIMELINE).to_pylist()
    values = [v[0] if v else math.nan for v in table.column("Scalars:scalars").to_pylist()]
    return steps, values


def _is_style_chunk(chunk) -> bool:
    """A static chunk holding only a series' legend name, colour and kind (its SeriesLines or
    SeriesPoints)."""
    columns = [c for c in chunk.to_record_batch().schema.names if ":" in c]
    return bool(columns) and all(c.startswith(STYLE_COLUMNS) for c in columns)


def _salvage(path: Path, scratch: Path) -> Path:
    """What `rerun rrd merge --continue-on-error` recovers of a truncated file."""
    out = scratch / f"salvaged-{path.name}"
    subprocess.run([str(rerun_cli()), "rrd", "merge", "--continue-on-error", str(path),
                    "-o", str(out)], check=True, capture_output=True, timeout=300)
    return out


def read_recording(path: Path, scratch: Path) -> tuple[list, set[str], str | None]:
    """The chunks of a .rrd's recording stores, their recording ids, and what went wrong (None:
    nothing). An empty file gives no chunks; a truncated one what comes before the cut."""
    problem = None
    with warnings.catch_warnings():  # a file being written has no footer yet: that is fine
        warnings.filterwarnings("ignore", message=".*no footer.*")
        try:
            reader = RrdReader(str(path))
            stores = reader.recordings()
        except Exception as exc:  # noqa: BLE001 - rerun raises RuntimeError for any bad frame
            if "too small" in str(exc):
                return [], set(), f"{path.name} is empty"
            try:
                reader = RrdReader(str(_salvage(path, scratch)))
                stores = reader.recordings()
            except Exception:  # noqa: BLE001
                return [], set(), f"{path.name} is unreadable"
            problem = f"{path.name} is cut short (shown up to its last whole message)"
        chunks = [c for store in stores for c in reader.stream(store=store).to_chunks()]
    return chunks, {s.recording_id for s in stores}, problem


def _fingerprint(run_dir: Path, srcs: list[Path]) -> dict:
    def stamp(p: Path) -> list:
        st = p.stat()
        return [p.name, st.st_size, st.st_mtime_ns]
    config = Path(run_dir) / "config.json"
    code = hashlib.sha1(Path(__file__).read_bytes() + Path(layout.__file__).read_bytes())
    return {"code": code.hexdigest(), "rerun": rr.__version__,
            "sources": [stamp(p) for p in srcs],
            "config": stamp(config) if config.exists() else None}


def view_path(run_dir: Path) -> Path:
    """`runs/<id>/view/<id>.rrd`, or the same under a temporary folder when the run's folder
    cannot be written."""
    run_dir = Path(run_dir)
    out = run_dir / "view" / f"{run_dir.resolve().name}.rrd"
    try:
        out.parent.mkdir(exist_ok=True)
        if os.access(out.parent, os.W_OK):
            return out
    except OSError:
        pass
    return Path(tempfile.gettempdir()) / "bagsac-view" / run_dir.resolve().name / out.name


def build(run_dir: Path, out: Path | None = None, force: bool = False) -> Built:
    """Write (or reuse) the run's one-file view; ViewError when there is nothing to show."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ViewError(f"no run folder {run_dir}")
    srcs = sources(run_dir)
    if not srcs:
        raise ViewError(f"no .rrd files in {run_dir}: the run has not recorded anything yet "
                        "(make up / make train write them)")
    out = Path(out) if out is not None else view_path(run_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    meta_path = out.with_suffix(".json")
    fingerprint = _fingerprint(run_dir, srcs)
    cfg, config_problem = load_config(run_dir)
    notices = [] if config_problem is None else [
        f"{config_problem}: default layout, x axes to the last recorded step"]
    present = {process_of(p) for p in srcs}
    if cfg is not None:
        missing = [p for p in expected_processes(cfg, present) if p not in present]
        notices += [f"no {p}.rrd" for p in missing]
    try:
        saved = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        saved = None
    if not force and out.exists() and saved is not None and saved.get("fingerprint") == fingerprint:
        return Built(out, notices + saved.get("read_notices", []), rebuilt=False)

    with tempfile.TemporaryDirectory(prefix="bagsac-view-") as scratch:
        chunks, ids, read_notices = [], set(), []
        for path in srcs:
            got, rec_ids, problem = read_recording(path, Path(scratch))
            chunks += got
            ids |= rec_ids
            if problem:
                read_notices.append(problem)
        recording_id = cfg.run_id if cfg is not None else (sorted(ids)[0] if ids else run_dir.name)
        if ids - {recording_id}:
            read_notices.append(f"recording ids other than {recording_id!r} merged in: "
                                f"{', '.join(sorted(ids - {recording_id}))}")
        _write(out, recording_id, cfg, chunks)
    meta_path.write_text(json.dumps({"fingerprint": fingerprint, "read_notices": read_notices}))
    return Built(out, notices + read_notices)


def _write(out: Path, recording_id: str, cfg: RunConfig | None, chunks: list) -> None:
    """The blueprint, the chunks (the ROLLED series' old styles left out) and the rolling
    statistics, into `out` (atomically: a viewer never opens half a file)."""
    series: dict[str, tuple[list[int], list[float]]] = {}
    kept, last_step, has_about = [], 0, False
    for chunk in chunks:
        entity = str(chunk.entity_path)
        has_about |= entity == "/about"
        if chunk.is_static:
            if entity in layout.ROLLED and _is_style_chunk(chunk):
                continue
        else:
            steps, values = _scalars_of(chunk)
            if steps:
                last_step = max(last_step, max(steps))
            if entity in layout.ROLLED and steps:
                s, v = series.setdefault(entity, ([], []))
                s += steps
                v += values
        kept.append(chunk)
    if cfg is None:
        cfg = RunConfig()
        cfg.run_id = recording_id
        cfg.train.total_steps = max(last_step, 1)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    rec.set_log_time_enabled(False)
    rec.set_sinks(rr.FileSink(str(tmp)))
    try:
        rec.send_blueprint(layout.blueprint(cfg, live=False, rolling=True))
        if not has_about:
            rec.log("about", rr.TextDocument(layout.about_text(cfg), media_type="text/markdown"),
                    static=True)
        rec.send_chunks(kept)
        for raw in layout.ROLLED:
            rec.log(raw, layout.series_style(raw), static=True)
            if raw not in series:
                continue
            grid, stats = rolling_percentiles(np.asarray(series[raw][0]),
                                              np.asarray(series[raw][1]))
            if len(grid) == 0:
                continue
            for stat, values in stats.items():
                entity = layout.rolling_entity(raw, stat)
                rec.log(entity, layout.series_style(entity), static=True)
                rec.send_columns(entity, [rr.TimeColumn(TIMELINE, sequence=grid)],
                                 rr.Scalars.columns(scalars=values))
        rec.flush(timeout_sec=120.0)
    finally:
        rec.disconnect()
    os.replace(tmp, out)


def rerun_cli() -> Path:
    """The `rerun` command beside this Python (the virtualenv's), else the one on PATH."""
    beside = Path(sys.executable).with_name("rerun")
    if beside.exists():
        return beside
    found = shutil.which("rerun")
    if found is None:
        raise ViewError("no `rerun` command (pip install rerun-sdk)")
    return Path(found)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    viewer_args = []
    if "--" in argv:
        at = argv.index("--")
        argv, viewer_args = argv[:at], argv[at + 1:]
    parser = argparse.ArgumentParser(prog="python -m common.telemetry.view",
                                     description="Open a run in the rerun viewer: every "
                                     "process's data under the run's blueprint. Options "
                                     "after -- go to the viewer.")
    parser.add_argument("run_dir", type=Path, help="the run's folder, e.g. runs/<run id>")
    parser.add_argument("--out", type=Path, help="where the merged .rrd goes "
                        "(default RUN_DIR/view/<run id>.rrd)")
    parser.add_argument("--no-open", action="store_true",
                        help="write the merged .rrd and print its path; no viewer")
    parser.add_argument("--force", action="store_true", help="rebuild even if up to date")
    args = parser.parse_args(argv)
    try:
        built = build(args.run_dir, args.out, force=args.force)
        if built.notices:
            print(f"view: {args.run_dir}: {'; '.join(built.notices)}; showing the rest",
                  file=sys.stderr, flush=True)
        if args.no_open:
            print(built.path)
            return 0
        cli = rerun_cli()
    except ViewError as exc:
        print(f"view: {exc}", file=sys.stderr)
        return 1
    os.execv(cli, [str(cli), str(built.path), *viewer_args])
    return 0  # not reached


if __name__ == "__main__":
    raise SystemExit(main())
