"""`make view`'s merge step (common.telemetry.view) on real .rrd files: one file with every
process's data and the run's one blueprint, the rolling median and P10/P90 of lambda_t and of
the normalised disagreement with hand-checked values, a run in progress or with missing files
opening with a one-line notice, a run with no files a one-line error, rebuilt only on change."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from common.telemetry import blueprint as layout
from common.telemetry import view
from common.telemetry.recorder import APPLICATION_ID, Telemetry
from tests.conftest import read_rrd_blueprint, read_rrd_scalars, small_config

pytestmark = pytest.mark.filterwarnings("ignore:RRD file has no footer")  # a cut file

STEPS = 3000
WARMUP = 800
LAMBDA_VIEW = "lambda_t, 500-step rolling median"  # the start of the view's name
U_VIEW = "normalised disagreement clip((u-u_lo)/(u_hi-u_lo), 0, 1), 500-step rolling median"


def lam_at(step):
    """The ensemble's hand-made lambda_t: a ramp, step/1000."""
    return step / 1000


def u_at(step):
    """The hand-made normalised disagreement: 0 before step 2000, 1 from it."""
    return 0.0 if step < 2000 else 1.0


def write_process(run_dir: Path, cfg, process: str) -> Path:
    """One process's .rrd through the project's recorder, with what that process logs."""
    sends_blueprint = process in ("learner-0", "serial")
    tel = Telemetry(run_dir, process, cfg.run_id, cfg if sends_blueprint else None)
    if process in ("ensemble-0", "serial"):
        tel.scalar_rows([(s, {"guidance/lambda": lam_at(s),
                              **({"guidance/normalised_u": u_at(s)} if s >= WARMUP else {})})
                         for s in range(STEPS)])
    if process in ("learner-0", "serial"):
        for s in range(100, STEPS, 10):
            tel.scalars(s, {"guidance/lambda_used": 0.25, "loss/critic_loss": 1.0 / s})
    if process.startswith("actor-") and process != "actor-eval":
        for s in (300, 1300, 2300):
            tel.scalars(s, {f"returns/episode/{process}": s / 100})
    if process == "actor-eval":
        tel.scalars(1500, {"returns/eval": 42.0})
    tel.close()
    return tel.path


def make_run(tmp_path: Path, processes=("learner-0", "ensemble-0", "actor-0", "actor-1",
                                        "actor-eval")):
    cfg = small_config("bagsac", tmp_path, steps=STEPS, guidance__warmup_steps=WARMUP)
    run_dir = tmp_path / cfg.run_id
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(cfg.to_dict()))
    for process in processes:
        write_process(run_dir, cfg, process)
    return cfg, run_dir


def entities(path: Path) -> set[str]:
    return {str(c.entity_path) for c in RrdReader(str(path)).stream().to_chunks()}


def static_columns(path: Path, entity: str) -> set[str]:
    out = set()
    for chunk in RrdReader(str(path)).stream().to_chunks():
        if str(chunk.entity_path) == entity and chunk.is_static:
            out |= {c for c in chunk.to_record_batch().schema.names if ":" in c}
    return out


def view_named(views: dict, start: str) -> dict:
    found = [v for name, v in views.items() if name.startswith(start)]
    assert len(found) == 1, f"views starting {start!r}: {sorted(views)}"
    return found[0]


def test_one_file_holds_every_process_and_the_runs_one_blueprint(tmp_path):
    cfg, run_dir = make_run(tmp_path)
    built = view.build(run_dir)
    assert built.path == run_dir / "view" / f"{cfg.run_id}.rrd" and built.notices == []
    reader = RrdReader(str(built.path))
    assert [(s.application_id, s.recording_id) for s in reader.recordings()] == [
        (APPLICATION_ID, cfg.run_id)]
    assert len(reader.blueprints()) == 1  # ours alone: not also the learner's
    got = entities(built.path)
    for process, entity in [("learner-0", "/loss/critic_loss"), ("learner-0", "/about"),
                            ("ensemble-0", "/guidance/normalised_u"),
                            ("actor-0", "/returns/episode/actor-0"),
                            ("actor-1", "/returns/episode/actor-1"),
                            ("actor-eval", "/returns/eval")]:
        assert entity in got, f"{process}'s {entity} is not in the view"
    views, time_panel = read_rrd_blueprint(built.path)
    lam = view_named(views, LAMBDA_VIEW)
    assert lam["contents"] == ["/guidance/**", "- /guidance/normalised_u",
                               "/rolling/guidance/lambda/**", "/rolling/guidance/lambda_used/median"]
    assert view_named(views, U_VIEW)["contents"] == [
        "/guidance/normalised_u", "/guidance/warmup_end", "/rolling/guidance/normalised_u/**"]
    assert lam["view_range"] == {"start": 0, "end": STEPS}
    for name in ("what lambda_t and u_t are; this run", "critic loss and mean Q",
                 "throughput [per second]"):
        assert name in views  # the whole layout, every tab
    assert time_panel["timeline"] == ["env_step"] and time_panel["play_state"] == [1]  # paused


def test_rolling_median_p10_p90_of_hand_made_series(tmp_path):
    """lambda_t = step/1000 every step: a window [g-250, g+250) inside the run holds g-250 ..
    g+249, median g-0.5, P10 g-250+0.1*499, P90 g-250+0.9*499 (numpy's linear percentile);
    the normalised u steps from 0 to 1 at 2000: its median is 0.5 at g = 2000."""
    _, run_dir = make_run(tmp_path, processes=("learner-0", "ensemble-0"))
    series = read_rrd_scalars(view.build(run_dir).path)
    assert len(series["/guidance/lambda"][0]) == STEPS  # the raw points are all there too
    grid = np.arange(0, STEPS, 50)
    stats = {stat: series[layout.rolling_entity("/guidance/lambda", stat)]
             for stat in ("median", "p10", "p90")}
    for steps, _ in stats.values():
        assert steps.tolist() == grid.tolist()
    inside = (grid >= 250) & (grid <= STEPS - 250)
    g = grid[inside]
    np.testing.assert_allclose(stats["median"][1][inside], (g - 0.5) / 1000)
    np.testing.assert_allclose(stats["p10"][1][inside], (g - 250 + 49.9) / 1000)
    np.testing.assert_allclose(stats["p90"][1][inside], (g - 250 + 449.1) / 1000)
    assert stats["median"][1][0] == pytest.approx(124.5 / 1000)  # at 0 the window holds 0..249
    steps, median = series["/rolling/guidance/normalised_u/median"]
    assert steps[0] == WARMUP and steps[-1] == 2950  # from the first value on
    at = dict(zip(steps.tolist(), median.tolist()))
    assert at[1500] == 0.0 and at[2000] == 0.5 and at[2500] == 1.0
    assert at[1800] == 0.0 and at[2200] == 1.0  # 450 zeros and 50 ones; 50 and 450
    steps, used = series["/rolling/guidance/lambda_used/median"]
    assert steps[0] == 100 and set(used.tolist()) == {0.25}


def test_rolling_windows_skip_gaps_and_take_what_the_ends_hold():
    steps, values = np.array([1000, 0, 10, 20]), np.array([3.0, 1.0, 2.0, np.nan])
    grid, stats = view.rolling_percentiles(steps, values, window=500, stride=50)
    # 0 and 250: [1, 2] (NaN left out); 300..750: empty, left out; 800..1000: [3]
    assert grid.tolist() == [0, 50, 100, 150, 200, 250, 800, 850, 900, 950, 1000]
    assert stats["median"].tolist() == [1.5] * 6 + [3.0] * 5
    assert stats["p10"][0] == pytest.approx(1.1) and stats["p90"][0] == pytest.approx(1.9)


def test_the_rolled_raw_series_become_faint_dots_even_in_an_older_recording(tmp_path):
    """A recording made when lambda_t was styled as a line keeps no line style in the view."""
    cfg, run_dir = make_run(tmp_path, processes=("learner-0",))
    old = rr.RecordingStream(APPLICATION_ID, recording_id=cfg.run_id)
    old.set_sinks(rr.FileSink(str(run_dir / "ensemble-0.rrd")))
    old.log("guidance/lambda", rr.SeriesLines(names="lambda_t (schedule)", widths=1.5), static=True)
    old.send_columns("guidance/lambda", [rr.TimeColumn("env_step", sequence=[0, 1, 2])],
                     rr.Scalars.columns(scalars=[0.5, 0.4, 0.3]))
    old.flush()
    old.disconnect()
    assert any(c.startswith("SeriesLines:") for c in static_columns(run_dir / "ensemble-0.rrd",
                                                                     "/guidance/lambda"))
    out = view.build(run_dir).path
    columns = static_columns(out, "/guidance/lambda")
    assert "SeriesPoints:marker_sizes" in columns
    assert not any(c.startswith("SeriesLines:") for c in columns)
    assert read_rrd_scalars(out)["/guidance/lambda"][1].tolist() == [0.5, 0.4, 0.3]
    style = layout.series_style("/guidance/lambda")
    assert isinstance(style, rr.SeriesPoints)
    assert style.colors.as_arrow_array().to_pylist()[0] & 0xFF == layout.FAINT_ALPHA  # RGBA


def cut_mid_message(path: Path) -> None:
    """Truncate a .rrd inside a message, as a killed process or a reader racing a writer
    leaves it (RrdReader then refuses the file)."""
    data = path.read_bytes()
    for cut in range(len(data) * 2 // 3, len(data), 7):
        path.write_bytes(data[:cut])
        try:
            RrdReader(str(path)).stream().to_chunks()
        except RuntimeError:
            return
    raise AssertionError("no cut made the file unreadable")


def test_a_run_in_progress_opens_with_a_one_line_notice(tmp_path, capsys, monkeypatch):
    """The learner's file cut short, actor-eval's empty, ensemble-0 and actor-1 not started."""
    cfg, run_dir = make_run(tmp_path, processes=("learner-0", "actor-0"))
    full_learner = read_rrd_scalars(run_dir / "learner-0.rrd")["/loss/critic_loss"][0]
    cut_mid_message(run_dir / "learner-0.rrd")
    (run_dir / "actor-eval.rrd").write_bytes(b"")
    opened = []
    monkeypatch.setattr(view.os, "execv", lambda *args: opened.append(args))
    assert view.main([str(run_dir), "--", "--renderer", "vulkan"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"view: {run_dir}: ")
    for needle in ("no ensemble-0.rrd", "no actor-1.rrd", "actor-eval.rrd is empty",
                   "learner-0.rrd is cut short"):
        assert needle in err[0]
    out = run_dir / "view" / f"{cfg.run_id}.rrd"
    (cli, argv), = opened
    assert Path(cli).name == "rerun" and argv[1:] == [str(out), "--renderer", "vulkan"]
    got = entities(out)
    assert {"/returns/episode/actor-0", "/loss/critic_loss"} <= got
    salvaged = read_rrd_scalars(out)["/loss/critic_loss"][0]
    assert 0 < len(salvaged) <= len(full_learner)
    assert len(RrdReader(str(out)).blueprints()) == 1
    # reused, it says the same
    view.main([str(run_dir)])
    assert capsys.readouterr().err.strip() == err[0]


@pytest.mark.parametrize("make_dir", [True, False])
def test_no_rrd_files_is_a_one_line_error(tmp_path, capsys, make_dir):
    run_dir = tmp_path / "empty-run"
    if make_dir:
        run_dir.mkdir()
        (run_dir / "config.json").write_text("{}")
    assert view.main([str(run_dir), "--no-open"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    expected = f"view: no .rrd files in {run_dir}" if make_dir else f"view: no run folder {run_dir}"
    assert len(err) == 1 and err[0].startswith(expected)


def test_rebuilt_only_when_a_source_changes(tmp_path, capsys):
    cfg, run_dir = make_run(tmp_path, processes=("learner-0", "actor-0"))
    first = view.build(run_dir)
    assert first.rebuilt
    assert not view.build(run_dir).rebuilt
    restarted = write_process(run_dir, cfg, "actor-1")  # a process that starts late
    again = view.build(run_dir)
    assert again.rebuilt and "/returns/episode/actor-1" in entities(again.path)
    restarted.unlink()
    assert view.build(run_dir).rebuilt and "/returns/episode/actor-1" not in entities(first.path)
    assert view.main([str(run_dir), "--no-open"]) == 0
    assert capsys.readouterr().out.strip() == str(first.path)


def test_a_serial_run_expects_only_its_own_file(tmp_path):
    _, run_dir = make_run(tmp_path, processes=("serial",))
    built = view.build(run_dir)
    assert built.notices == []
    assert "/rolling/guidance/normalised_u/median" in read_rrd_scalars(built.path)


def test_make_view_runs_the_merge_step():
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(["make", "-n", "view", "RUN=some-run", "ARGS=--renderer vulkan"],
                         cwd=root, capture_output=True, text=True, check=True).stdout
    assert "-m common.telemetry.view runs/some-run -- --renderer vulkan" in out
