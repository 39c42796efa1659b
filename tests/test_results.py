"""Compact results (experiments.export), lambda activity, and the report beside the paper's
numbers, on synthetic run files."""

import json
import os
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from experiments import paper
from experiments.export import MAX_POINTS, Refused, export_run
from experiments.export import main as export_main
from experiments.report import report
from experiments.runs import TRACE_COLUMNS, load_run
from tests.test_experiments import write_run

EXPORT_FILES = {"config.json", "summary.json", "evals.jsonl", "trace.csv", "meta.json"}
MAX_EXPORT_BYTES = 70_000  # "tens of KB" for a paper-length run


def paper_length_run(root: Path) -> Path:
    """A serial 50K-step run with a step record every step and 33 evaluations; lambda_t decays
    to lambda_min, u_t is noisy, u_lo and u_hi are fixed by calibration."""
    rng = np.random.default_rng(0)
    lam = np.clip(0.5 * np.exp(-np.arange(50_000) / 800) + 0.01 + rng.normal(0, 0.003, 50_000),
                  0.01, 0.5)
    return write_run(root, "bagsac", "severe", 42, list(rng.normal(100, 20, 33)),
                     lambdas=list(lam), steps=50_000, us=list(rng.lognormal(-7, 1, 50_000)),
                     calibration=(0.000987654321, 0.0123456789))


def test_export_is_small_and_downsampled(tmp_path):
    run_dir = paper_length_run(tmp_path / "runs")
    dest = export_run(run_dir, tmp_path / "results")
    assert {f.name for f in dest.iterdir()} == EXPORT_FILES
    assert sum(f.stat().st_size for f in dest.iterdir()) < MAX_EXPORT_BYTES
    full, compact = load_run(run_dir), load_run(dest)
    assert len(full.trace) == 50_000 and 1000 < len(compact.trace) <= MAX_POINTS
    assert compact.trace[0, 0] == 0 and compact.trace[-1, 0] == 49_999  # spans the run
    assert np.all(np.diff(compact.trace[:, 0]) > 0)
    # every sampled row is a real record, to 4 significant digits, constants carried down
    rows = full.trace[compact.trace[:, 0].astype(int)]
    np.testing.assert_allclose(compact.trace, rows, rtol=5e-4)
    assert compact.evals == full.evals and len(compact.evals) == 33
    meta = json.loads((dest / "meta.json").read_text())
    assert meta["step_records"] == 50_000 and meta["made"] == full.made


def test_lambda_activity_is_exact_for_serial_runs_from_every_record(tmp_path):
    # 7 isolated active steps that a 2,000-point trace of 50K steps cannot see
    lambdas = [0.01] * 50_000
    for step in range(1, 8):
        lambdas[step] = 0.3
    run_dir = write_run(tmp_path / "runs", "bagsac", "severe", 42, [1.0] * 5, lambdas=lambdas,
                        steps=50_000)
    dest = export_run(run_dir, tmp_path / "results")
    assert np.sum(load_run(dest).trace[:, 1] > 0.02) < 7
    activity = json.loads((dest / "meta.json").read_text())["lambda_activity"]
    assert activity == {"count": 7.0, "share": 7 / 50_000, "active_records": 7,
                        "records": 50_000, "scaled": False}
    for source in (tmp_path / "runs", tmp_path / "results"):
        text = report(source, tmp_path / "o", plots=False)
        assert "| bagsac | severe | preset | s42 | 7 (0.0%) | exact |" in text


def test_lambda_activity_of_a_cluster_run_is_scaled_by_its_logging_interval(tmp_path):
    # one step record every 10 updates over 1,000 env steps: 100 records, 30 of them active
    # (0.02 = lambda_min + 0.01 is not above it)
    run_dir = write_run(tmp_path / "runs", "bagsac", "severe", 42, [1.0] * 5,
                        lambdas=[0.5] * 30 + [0.02] * 70, steps=1000, log_every=10)
    full = load_run(run_dir)
    assert full.activity.scaled
    assert (full.activity.count, full.activity.share) == (300.0, 0.3)
    text = report(tmp_path / "runs", tmp_path / "o", plots=False)
    row = ("| bagsac | severe | preset | s42 | ~300 (30.0%) | scaled (30 of 100 records) "
           "| ~2800 (5.6%) | +24.4 |")
    assert row in text
    export_run(run_dir, tmp_path / "results")
    assert row in report(tmp_path / "results", tmp_path / "o2", plots=False)


def test_cv_is_std_over_mean_beside_the_paper(tmp_path):
    # last-5 scores 200, 240, 160: mean 200, population std 32.66, CV 16.3 %, min 160
    for seed, score in ((42, 200.0), (123, 240.0), (7, 160.0)):
        write_run(tmp_path, "fixed", "severe", seed, [score] * 5)
    text = report(tmp_path, tmp_path / "o", plots=False)
    assert "| fixed | ours | n/a | n/a | 200.0 ± 32.7 (3 seeds) |" in text
    assert ("| fixed | paper | 138.2 ± 8.5 (3 seeds) | 121.7 ± 13.9 (3 seeds) "
            "| 96.2 ± 28.7 (3 seeds) |") in text
    assert "| fixed | Δ | n/a | n/a | +103.8 |" in text
    assert "| fixed | ours | 200.0 | 240.0 | 160.0 | 200.0 | 16.3 | 160.0 |" in text
    assert "| fixed | paper | 55.6 | 115.8 | 117.3 | 96.2 | 29.8 | 55.6 |" in text
    assert "| fixed | Δ | +144.4 | +124.2 | +42.7 | +103.8 | -13.5 | +104.4 |" in text


def test_every_published_number_is_beside_ours(tmp_path):
    write_run(tmp_path, "bagsac", "severe", 42, [100.0] * 5, collisions=[0.5] * 5,
              lambdas=[0.5] * 100 + [0.01] * 900)
    text = report(tmp_path, tmp_path / "o", plots=False)
    lines = text.splitlines()

    def paper_row(label: str, title: str) -> str:
        section = lines[next(i for i, line in enumerate(lines) if line.startswith(f"### {title}")):]
        return next(line for line in section if line.startswith(f"| {label} | paper |"))

    for (method, level), s in paper.MAIN.items():
        row = paper_row(method, "Main results")
        assert f"{s.mean:.1f} ± {s.std:.1f} ({s.seeds} seed" in row
    for method, m in paper.MULTISEED.items():
        cells = [*(f"{m.per_seed[s]:.1f}" for s in (42, 123, 7)), f"{m.mean:.1f}", f"{m.cv:.1f}",
                 f"{m.min:.1f}"]
        assert paper_row(method, "Multi-seed, severe") == f"| {method} | paper | " + \
            " | ".join(cells) + " |"
    assert paper_row("fixed", "Collision rate") == "| fixed | paper | 17.8% | 20.9% | 26.7% |"
    assert "| bagsac | ours | n/a | n/a | 50.0% |" in text
    assert "| bagsac | severe | preset | s42 | 100 (10.0%) | exact | ~2800 (5.6%) | +4.4 |" in text
    for n, (avg, kparams, time) in paper.ABLATION_ENSEMBLE.items():
        assert f"| {avg:.1f} | n/a | n/a | +{kparams}K | {time:.2f}x N=1 |" in \
            paper_row(f"{n}" + (" (default)" if n == 5 else ""), "Ablation: ensemble size")
    for k, (avg, dim) in paper.ABLATION_HISTORY.items():
        assert f"| {avg:.1f} | n/a | n/a | {dim} |" in \
            paper_row(f"{k}" + (" (default)" if k == 3 else ""), "Ablation: history length")
    for w, (avg, std, best) in paper.ABLATION_WARMUP.items():
        assert f"| {avg:.1f} | {std:.1f} | n/a | {best:.1f} |" in \
            paper_row(f"{w}" + (" (default)" if w == 800 else ""), "Ablation: warmup")
    assert "| 800 (default) | Δ | -34.0 | -10.3 | n/a | -45.4 |" in text
    assert paper_row("threshold", "Ablation: guidance mode") == \
        "| threshold | paper | 122.4 | 15.8 | n/a |"


def test_the_papers_tables_agree_with_themselves():
    """Guards the transcription: severe means of both tables agree, and the multi-seed rows
    recompute (population std, rounded per-seed values) to their mean, CV and min."""
    for method, m in paper.MULTISEED.items():
        scores = np.array([m.per_seed[s] for s in (42, 123, 7)])
        assert abs(scores.mean() - m.mean) < 0.05 and scores.min() == m.min
        assert abs(100 * scores.std() / scores.mean() - m.cv) < 0.1
        if method in ("sac", "fixed", "gsac", "bagsac"):
            main = paper.MAIN[(method, "severe")]
            assert (main.mean, main.seeds) == (m.mean, 3) and abs(scores.std() - main.std) < 0.1


def test_per_row_lambdas_survive_the_export_and_an_older_trace_reads_without_them(tmp_path):
    # after the warmup (800 steps), 100 steps: lambda_t 0.2, the minibatches' mean lambda_i 0.1
    runs, results = tmp_path / "runs", tmp_path / "results"
    run_dir = write_run(runs, "bagsac-row", "blackout", 42, [100.0] * 5,
                        lambdas=[0.5] * 801 + [0.2] * 100, row_lambdas=[0.5] * 801 + [0.1] * 100)
    compact = export_run(run_dir, results)
    text = report(results, tmp_path / "o", plots=False)
    assert "| mean lambda_t | mean lambda_i | median u_t |" in text
    assert "| bagsac-row (blackout) | s42 | 100.0 | 0.0 | 0.0% | 100.0 | 100.0% | 0.0% | 0.200 | 0.100 |" in text
    header, *lines = (compact / "trace.csv").read_text().splitlines()  # as exported before
    assert header.split(",")[-1] == "lambda_rows_mean"  # the column, then drop it
    (compact / "trace.csv").write_text("\n".join(",".join(line.split(",")[:5])
                                                 for line in [header, *lines]) + "\n")
    older = load_run(compact)
    assert older.trace.shape == (901, len(TRACE_COLUMNS))
    assert older.column("lambda_rows_mean").size == 0  # every cell NaN, so no row kept
    assert np.allclose(older.column("lambda")[:, 1], load_run(run_dir).column("lambda")[:, 1])


def test_report_from_results_equals_report_from_runs(tmp_path):
    runs, results = tmp_path / "runs", tmp_path / "results"
    for seed, scores in ((42, [90, 100, 110, 95, 105, 99]), (123, [60, 70, 65, 75, 80]),
                         (7, [120, 118, 121, 119, 122])):
        write_run(runs, "bagsac", "severe", seed, scores, collisions=[0.2, 0.4, 0.0, 0.2, 0.2, 0.0],
                  lambdas=list(np.linspace(0.5, 0.01, 3000)), train_seconds=100.0 + seed)
        write_run(runs, "sac", "severe", seed, [s / 2 for s in scores])
    write_run(runs, "bagsac", "moderate", 42, [50.0, 60.0, 70.0, 80.0, 90.0],
              lambdas=[0.5] * 40 + [0.01] * 60, log_every=10)  # cluster-style
    write_run(runs, "bagsac", "moderate", 42, [10.0] * 5, overrides=(("ensemble.num_members", 1),),
              train_seconds=80.0)
    write_run(runs, "gsac", "mild", 42, [30.0] * 5)
    write_run(tmp_path / "older", "gsac", "mild", 42, [10.0] * 5)  # a repeat, made earlier
    (tmp_path / "older" / "gsac-mild-s42").rename(runs / "z-repeat-gsac-mild-s42")
    os.utime(runs / "z-repeat-gsac-mild-s42" / "config.json", (1e9, 1e9))
    for run_dir in sorted(runs.iterdir()):
        export_run(run_dir, results)
    ours, theirs = report(runs, tmp_path / "a"), report(results, tmp_path / "b")
    assert "left out: z-repeat-gsac-mild-s42" in ours and "| gsac | ours | 30.0 ± 0.0" in ours
    assert "| bagsac | moderate | num_members=1 | s42 | n/a |" in ours
    assert ours.replace(str(runs), "DIR") == theirs.replace(str(results), "DIR")
    csvs = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*.csv"))
    assert len(csvs) == 36  # among them the intervals, pairwise tests and seeds needed at each
    # level, the intervals of each ablation, the per-seed rows of each ablation but the guidance
    # modes, lambda_t's collapse and the transfer table
    for path in csvs:
        assert (tmp_path / "a" / path).read_text() == (tmp_path / "b" / path).read_text()
    pngs = {p.name for p in (tmp_path / "b").rglob("*.png")}
    assert pngs == {p.name for p in (tmp_path / "a").rglob("*.png")} and "lambda.png" in pngs


def test_failed_and_unfinished_runs_are_listed_left_out_and_not_exported(tmp_path, capsys):
    runs = tmp_path / "runs"
    write_run(runs, "linear", "mild", 42, [40.0] * 5)
    failed = write_run(runs, "gsac", "mild", 42, [77.0] * 5, status="failed")
    unfinished = write_run(runs, "sac", "mild", 42, [66.0] * 5, finished=False)
    text = report(runs, tmp_path / "o", plots=False)
    assert "Failed runs left out: gsac-mild-s42" in text
    assert "Unfinished runs left out (--partial keeps them): sac-mild-s42" in text
    assert "77.0" not in text and "66.0" not in text and "| linear | ours | 40.0 ± 0.0" in text
    listed = [line for line in text.splitlines() if line.startswith("Runs")]
    assert "Runs (1): linear-mild-s42" in listed and all("gsac" not in line for line in listed)
    assert "77.0" not in report(runs, tmp_path / "p", plots=False, partial=True)
    for run_dir, why in ((failed, "failed"), (unfinished, "unfinished")):
        with pytest.raises(Refused, match=why):
            export_run(run_dir, tmp_path / "results")
    assert export_main([str(failed), str(unfinished), str(runs / "linear-mild-s42"),
                        "--out", str(tmp_path / "results")]) == 1
    printed = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in printed[:2]] == ["refused", "refused"]
    assert [p.name for p in (tmp_path / "results").iterdir()] == ["linear-mild-s42"]


def test_plots_leave_out_panels_without_data(tmp_path):
    write_run(tmp_path, "sac", "severe", 42, [10.0, 20.0, 30.0, 40.0, 50.0])  # no lambda trace
    report(tmp_path, tmp_path / "o")
    pngs = {p.name: p for p in (tmp_path / "o").rglob("*.png")}
    # the lambda and u plots have no data at all; the evaluations give returns and collisions
    assert set(pngs) == {"learning_curves.png", "collision_rate.png", "final_scores.png"}
    height, width = imread(pngs["learning_curves.png"]).shape[:2]
    assert width < 1.8 * height  # one panel (severe), not three (two are 2.2x as wide as high)


def test_every_plot_has_titles_units_and_a_legend_off_the_data(tmp_path):
    from experiments.plots import figure, learning_curves, trace_series
    from experiments.runs import scan
    from experiments.tables import Index
    write_run(tmp_path, "bagsac", "mild", 42, [10.0, 20.0, 30.0], lambdas=[0.5, 0.3, 0.1])
    write_run(tmp_path, "sac", "mild", 42, [5.0, 15.0, 25.0])
    ix = Index(scan(tmp_path))
    for panels, ylabel in (({"mild": learning_curves(ix, "mild"), "severe": []}, "return (reward)"),
                           ({"mild": trace_series(ix, "mild", ("bagsac",), "lambda")},
                            "lambda_t (weight, unitless)")):
        fig = figure("a title", panels, ylabel)
        fig.canvas.draw()
        assert fig._suptitle.get_text() == "a title" and len(fig.axes) == 1  # severe: no data
        for ax in fig.axes:
            assert ax.get_title() == "POMDP level: mild"
            assert ax.get_xlabel() == "env step (steps)" and "(" in ax.get_ylabel()
            legend, plot = ax.get_legend(), ax.get_window_extent()
            assert legend.get_texts() and legend.get_window_extent().y1 <= plot.y0  # below


def test_the_report_names_the_runs_of_each_plot(tmp_path):
    write_run(tmp_path, "bagsac", "mild", 42, [10.0, 20.0, 30.0], lambdas=[0.5, 0.3, 0.1])
    write_run(tmp_path, "bagsac", "mild", 123, [12.0, 22.0, 32.0], lambdas=[0.5, 0.2, 0.1])
    text = report(tmp_path, tmp_path / "o")
    after = {Path(line.split("(")[1].rstrip(")")).name: text.split(line, 1)[1].split("\n")[2]
             for line in text.splitlines() if line.startswith("![")}
    assert after["learning_curves.png"] == "Runs (2): bagsac-mild-s123, bagsac-mild-s42"
    assert after["lambda.png"] == "Runs (2): bagsac-mild-s123, bagsac-mild-s42"  # every seed pooled


def test_one_colour_per_method_in_every_figure_and_the_forest_plot_of_final_scores(tmp_path):
    from matplotlib.colors import to_hex

    from experiments.plots import METHOD_COLOURS, collision_bars, figure, forest_figure, learning_curves
    from experiments.runs import scan
    from experiments.tables import Index
    for seed, score in ((42, 100.0), (123, 120.0), (7, 110.0)):
        write_run(tmp_path, "bagsac", "severe", seed, [score] * 5, collisions=[0.2] * 5)
    write_run(tmp_path, "gsac", "severe", 42, [90.0] * 5)
    write_run(tmp_path, "gsac", "mild", 42, [80.0] * 5)
    ix = Index(scan(tmp_path))
    curves = figure("t", {lv: learning_curves(ix, lv) for lv in ("mild", "severe")}, "return (r)")
    lines = {line.get_label().split()[0]: to_hex(line.get_color())
             for ax in curves.axes for line in ax.get_lines()}
    assert lines == {"gsac": METHOD_COLOURS["gsac"], "bagsac": METHOD_COLOURS["bagsac"]}
    forest = forest_figure(ix, ("mild", "severe"), "final")
    severe = forest.axes[1]
    assert severe.get_title() == "POMDP level: severe"
    # bottom to top: the report's method order reads from the top down
    assert [t.get_text() for t in severe.get_yticklabels()] == ["bagsac", "gsac"]
    interval = next(line for line in severe.get_lines() if len(line.get_xdata()) == 2)
    assert list(interval.get_xdata()) == [100.0, 120.0]  # three seeds: their range
    assert to_hex(interval.get_color()) == METHOD_COLOURS["bagsac"]
    notes = sorted(t.get_text() for t in severe.texts)
    assert notes == ["n=1", "n=3, range"]
    bars = collision_bars(ix, ("mild", "severe"), "collisions", 5)
    bars.canvas.draw()
    (ax,), legend = bars.axes, bars.legends[0]
    xlabel = ax.xaxis.label.get_window_extent()
    assert legend.get_window_extent().y1 <= xlabel.y0  # the legend below the x-label, clear of it


def test_the_papers_protocol_comes_first_in_the_report(tmp_path):
    write_run(tmp_path, "bagsac", "severe", 42, [10.0] * 5, steps=10_000)
    write_run(tmp_path / "b", "bagsac", "severe", 42, [20.0] * 5, steps=50_000)
    (tmp_path / "b" / "bagsac-severe-s42").rename(tmp_path / "bagsac-severe-s42-50k")
    sections = [line for line in report(tmp_path, tmp_path / "o", plots=False).splitlines()
                if line.startswith("## highway-v0")]
    assert [s.split(",")[1].strip() for s in sections] == ["50000 steps", "10000 steps"]


def test_learning_curves_draw_the_mean_with_the_seeds_range(tmp_path):
    from experiments.plots import learning_curves
    from experiments.runs import scan
    from experiments.tables import Index
    write_run(tmp_path, "fixed", "severe", 42, [10.0, 50.0, 30.0])
    write_run(tmp_path, "fixed", "severe", 123, [30.0, 10.0, 60.0])
    write_run(tmp_path, "fixed", "severe", 7, [20.0, 30.0, 30.0])
    (method, label, x, y, (low, high)), = learning_curves(Index(scan(tmp_path)), "severe")
    assert (method, label, list(x)) == ("fixed", "fixed (3 seeds)", [1500.0, 3000.0, 4500.0])
    assert list(y) == [20.0, 30.0, 40.0] and list(low) == [10.0, 10.0, 30.0]
    assert list(high) == [30.0, 50.0, 60.0]
