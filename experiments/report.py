"""`python -m experiments.report [--runs-dir runs | --results results] [--out DIR]`: the paper's
tables and plots, ours beside the paper's published numbers (experiments.paper).

The runs are read by experiments.runs, which takes full run directories (runs/, serial or
cluster) and their compact exports (results/, experiments.export) alike; `--results DIR` is
the same as `--runs-dir DIR` and writes to DIR/report by default. Runs are grouped by setting
(env, total steps, evaluation protocol) and, within it, by method, level and variant (the
config fields that differ from the method's preset). Failed runs (summary `status: failed`)
and unfinished ones (no summary.json; `--partial` keeps those) are left out and listed.

Tables are printed as Markdown, written to report.md and one CSV each, and list the runs they
came from. Where the paper has the table, each row comes three times: `ours`, `paper`, and `Δ`
(ours minus paper, in the cell's units; percentage points for rates) where both have a
number. A cell with no number says `n/a`. Plots are PNGs; panels without data are left out.

Definitions: a run's score is the mean of its last 5 evaluations' mean returns ("last-5");
its within-run std is the (population) std of those 5 values; across seeds, mean and
population std of the per-seed scores (the paper's Table tab:multiseed matches population std),
CV = std / mean. Collision rate, speed and jerk are means over the same last 5 evaluations.
Steps with lambda > lambda_min + 0.01: see experiments.runs (exact for serial runs, scaled for
cluster runs).
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path
from typing import Callable

from experiments.ablations import ablation_builders, claims_intervals, claims_per_seed
from experiments.grids import PAPER_ENV, PAPER_STEPS, UNGUIDED
from experiments.plots import plot_all
from experiments.runs import Run, scan
from experiments.tables import (
    Index,
    Table,
    activity_table,
    cohorts_table,
    collapse_table,
    collision_table,
    disagreement_table,
    driving_cell,
    intervals_table,
    main_table,
    memory_table,
    multiseed_table,
    onsets_table,
    pairwise_table,
    per_level_table,
    seeds_needed_table,
    spells_table,
    transfer_table,
)


def tables_for(ix: Index) -> list[Table]:
    """Every table of one setting, each naming the runs it came from."""
    levels, methods = ix.levels, ix.methods
    builders: list[Callable[[], Table]] = [
        lambda: main_table(ix, methods, levels),
        *[lambda lv=lv: multiseed_table(ix, methods, lv) for lv in levels],
        *[lambda lv=lv: intervals_table(ix, methods, lv) for lv in levels],
        *[lambda lv=lv: pairwise_table(ix, [m for m in methods if m not in UNGUIDED], lv)
          for lv in levels],
        *[lambda lv=lv: seeds_needed_table(ix, methods, lv) for lv in levels],
        lambda: collision_table(ix, methods, levels),
        lambda: disagreement_table(ix, levels),
        lambda: activity_table(ix, [m for m in methods if m not in UNGUIDED], levels),
        lambda: collapse_table(ix, [m for m in methods if m not in UNGUIDED], levels),
        lambda: transfer_table(ix, methods, levels),
        lambda: per_level_table("Driving: mean speed, collision rate, mean |jerk| (last-5 evals)",
                                ix, methods, levels, driving_cell,
                                "The paper gives no speed or jerk (its collision rates are "
                                "above)."),
        *ablation_builders(ix),
        *([lambda: spells_table(ix, methods), lambda: onsets_table(ix, methods),
           lambda: claims_per_seed(ix)] if "blackout" in levels else []),
        *([lambda: memory_table(ix, [lv for lv in ("blackout", "severe") if lv in levels])]
          + [lambda lv=lv: claims_intervals(ix, lv) for lv in ("blackout", "severe") if lv in levels]
          if "gru-sac" in methods else []),
    ]
    tables = []
    ix.take_used()
    for build in builders:
        table = build()
        table.runs = ix.take_used()
        table.codes = ix.codes(table.runs)
        tables.append(table)
    return tables


def cohort_order(cohort: tuple[str, str]) -> tuple[bool, bool, str]:
    """The cluster's first runs (the committed tables), then serial ones, then repeats."""
    mode, repeat = cohort
    return bool(repeat), mode != "cluster", repeat


def cohort_heading(cohort: tuple[str, str]) -> str:
    mode, repeat = cohort
    text = "" if mode == "cluster" else ", serial (Algorithm 1, policy lag 0)"
    return text + (f", repeat {repeat}" if repeat else "")


def cohort_suffix(cohort: tuple[str, str]) -> str:
    mode, repeat = cohort
    return ("" if mode == "cluster" else "-serial") + (f"-rep{repeat}" if repeat else "")


def write_tables(parts: list[str], tables: list[Table], folder: Path) -> None:
    """Each table's Markdown onto `parts` and its CSV into `folder`, numbered in order."""
    folder.mkdir(parents=True, exist_ok=True)
    for stale in folder.glob("*.csv"):  # tables are numbered: none may outlive a renumbering
        stale.unlink()
    for i, table in enumerate(tables):
        parts.append(table.markdown())
        slug = "".join(c if c.isalnum() else "_" for c in table.title.lower()).strip("_")[:60]
        table.write_csv(folder / f"{i:02d}_{slug}.csv")


def report(runs_dir: Path, out: Path, plots: bool = True, partial: bool = False,
           found: list[Run] | None = None) -> str:
    """The report of the runs under `runs_dir` (or of `found`, already scanned), written to `out`."""
    found = scan(runs_dir) if found is None else found
    runs = [r for r in found if r.usable(partial)]
    failed = sorted(r.run_id for r in found if r.failed)
    unfinished = sorted(r.run_id for r in found if not r.finished and not partial)
    out.mkdir(parents=True, exist_ok=True)
    parts = [f"# Report: {len(runs)} runs under {runs_dir}\n"]
    if failed:
        parts.append(f"Failed runs left out: {', '.join(failed)}\n")
    if unfinished:
        parts.append(f"Unfinished runs left out (--partial keeps them): {', '.join(unfinished)}\n")
    if not runs:
        parts.append(f"No runs with evaluations under {runs_dir}.\n")
    by_setting: dict[tuple[str, int, int, int], list[Run]] = defaultdict(list)
    for r in runs:
        by_setting[r.setting].append(r)
    # the paper's protocol first, then the other settings in order
    paper_first = sorted(by_setting.items(), key=lambda kv: (kv[0][:2] != (PAPER_ENV, PAPER_STEPS), kv[0]))
    for (env_id, steps, every, episodes), setting_runs in paper_first:
        setting = f"{env_id}, {steps} steps, eval every {every} steps on {episodes} episodes"
        cohorts = sorted({r.cohort for r in setting_runs}, key=cohort_order)
        for cohort in cohorts:
            name = setting + cohort_heading(cohort)
            ix = Index([r for r in setting_runs if r.cohort == cohort])
            parts.append(f"## {name}\n")
            if ix.repeats:
                parts.append(f"Older runs of a cell and seed left out: "
                             f"{', '.join(sorted(ix.repeats))}\n")
            setting_dir = out / f"{env_id}-{steps}-ev{every}x{episodes}{cohort_suffix(cohort)}"
            write_tables(parts, tables_for(ix), setting_dir)
            if plots:
                for path, drawn in plot_all(ix, ix.levels, name, episodes, setting_dir):
                    parts.append(f"![{path.stem}]({path.relative_to(out)})\n\n"
                                 f"Runs ({len(drawn)}): {', '.join(drawn)}\n")
        if len(cohorts) > 1:
            parts.append(f"## {setting}: each cell under each protocol\n")
            write_tables(parts, [cohorts_table(setting_runs)],
                         out / f"{env_id}-{steps}-ev{every}x{episodes}-protocols")
    text = "\n".join(parts)
    (out / "report.md").write_text(text)
    return text


def runs_in_report(path: Path) -> int | None:
    """How many runs an existing report.md was made from (None: no report there)."""
    try:
        first = path.read_text().splitlines()[0]
    except (OSError, IndexError):
        return None
    words = first.removeprefix("# Report: ").split()
    return int(words[0]) if words and words[0].isdigit() else None


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m experiments.report", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--runs-dir", type=Path, default=Path("runs"), help="full run directories")
    source.add_argument("--results", type=Path, dest="runs_dir",
                        help="compact results (experiments.export) instead of runs/")
    parser.add_argument("--out", type=Path, default=None, help="default: <runs-dir>/report")
    parser.add_argument("--no-plots", action="store_true")
    parser.add_argument("--partial", action="store_true", help="include unfinished runs")
    parser.add_argument("--force", action="store_true",
                        help="write over a report made from more runs than this one")
    args = parser.parse_args(argv)
    out = args.out or args.runs_dir / "report"
    found = scan(args.runs_dir)
    had, usable = runs_in_report(out / "report.md"), sum(r.usable(args.partial) for r in found)
    if had is not None and usable < had and not args.force:
        print(f"report: {out / 'report.md'} was made from {had} runs and {args.runs_dir} has "
              f"{usable} to report; not written over (--force writes it)", file=sys.stderr)
        raise SystemExit(1)
    print(report(args.runs_dir, out, plots=not args.no_plots, partial=args.partial, found=found))
    print(f"(written to {out}/report.md, CSVs and PNGs beside it)")


if __name__ == "__main__":
    main()
