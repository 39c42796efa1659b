"""The rerun recording as a user opens it: the blueprint's views, their entity paths and time
ranges, the text panel and static series, series names; `--live` with no viewer listening."""

import socket
import time
from pathlib import Path

import pytest
import rerun as rr

from common.config import preset
from common.telemetry import blueprint as layout
from common.telemetry import recorder as telemetry
from common.telemetry.recorder import Telemetry, guidance_entities
from tests.conftest import read_rrd_blueprint, read_rrd_scalars, small_config

STEPS = 3000


@pytest.fixture
def cfg(tmp_path):
    return small_config("bagsac", tmp_path, steps=STEPS)


def free_port() -> int:
    """A loopback port nobody listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_blueprint_tells_the_story_over_the_whole_run(cfg, tmp_path):
    tel = Telemetry(tmp_path / "run", "learner-0", "bp-test", cfg)
    tel.close()
    views, time_panel = read_rrd_blueprint(tel.path)
    expected = {  # view name -> entity paths it shows
        "returns per episode (training actors) and eval mean, min, max":
            ["/returns/episode/**", "/returns/eval", "/returns/eval_min", "/returns/eval_max"],
        "lambda_t (blue; learner's: orange) between lambda_min and lambda_max (grey); end of "
        "warmup (red)": ["/guidance/**", "- /guidance/normalised_u"],
        "normalised disagreement clip((u-u_lo)/(u_hi-u_lo), 0, 1) (purple); end of warmup (red)":
            ["/guidance/normalised_u", "/guidance/warmup_end"],
        "log10 disagreement u_t (Eq. 4) with u_lo and u_hi": ["/disagreement/**"],
        "eval collision rate (fraction of episodes, red); training episodes that crashed (1) "
        "or not (0), grey dots": ["/eval/collision_rate", "/episodes/crashed/**"],
        "eval mean speed [m/s]": ["/eval/mean_speed"],
        "eval mean |jerk| [m/s^3]": ["/eval/mean_abs_jerk"],
        "critic loss and mean Q": ["/loss/critic_loss", "/loss/q_mean"],
        "actor losses": ["/loss/guiding_loss", "/loss/control_loss"],
        "distillation: D loss and ||pi_c - D||^2": ["/loss/distill_loss", "/loss/distill_gap"],
        "throughput [per second]": ["/throughput/env_steps_per_s", "/throughput/updates_per_s"],
        "lag: policy [updates], lambda [env steps]": ["/throughput/policy_lag",
                                                      "/throughput/lambda_lag"],
    }
    for name, contents in expected.items():
        assert name in views, f"no view {name!r}; views: {sorted(views)}"
        view = views[name]
        assert view["class"] == "TimeSeries" and view["contents"] == contents, name
        assert view["view_range"] == {"start": 0, "end": STEPS}, name
        assert view["time_ranges"] == [{"timeline": "env_step",
                                        "range": {"start": 0, "end": STEPS}}], name
    every_series = [v for v in views.values() if v["class"] == "TimeSeries"
                    and v["origin"] == "/"]
    assert all(v["view_range"] == {"start": 0, "end": STEPS} for v in every_series)
    assert views["eval mean speed [m/s]"]["range"] is None  # its own scale
    assert all(v["range"] == [-0.02, 1.05] for name, v in views.items()
               if name.startswith("normalised disagreement"))
    assert not views["eval mean speed [m/s]"]["legend_visible"]  # one series: no legend
    scene = next(v for name, v in views.items() if name.startswith("driving scene"))
    assert scene["class"] == "2D" and scene["origin"] == "/scene/road"
    assert views["what lambda_t and u_t are; this run"]["origin"] == "/about"
    assert time_panel["timeline"] == ["env_step"] and time_panel["play_state"] == [1]  # paused


def test_the_text_panel_and_the_static_series(cfg, tmp_path):
    tel = Telemetry(tmp_path / "run", "serial", "bp-test", cfg)
    tel.close()
    g = cfg.guidance
    text = layout.about_text(cfg)
    for needle in ("**method** bagsac", "**POMDP level** mild", "**K** = 3", "**N**: N = 5",
                   f"**W** = {g.warmup_steps}", "Eq. 4", "Eq. 5", "clip((u_t - u_lo)/(u_hi - u_lo), 0, 1)"):
        assert needle in text
    assert "GRU" not in text
    assert "separate GRUs of 128 in the actor and the critic" in layout.about_text(preset("gru-sac"))
    series = read_rrd_scalars(tel.path)
    assert series["/guidance/lambda_min"][0].tolist() == [0, STEPS]
    assert series["/guidance/lambda_max"][1].tolist() == [g.lambda_max, g.lambda_max]
    steps, values = series["/guidance/warmup_end"]
    assert steps.tolist() == [g.warmup_steps] * 2 and values.tolist() == [0.0, 1.0]


def test_scalar_rows_records_what_per_row_scalars_would(tmp_path):
    """The batched form (the ensemble's: one send per entity per batch of rows) against `scalars`
    row by row: the same steps and values read back, non-finite values skipped alike."""
    rows = [(10, {"guidance/lambda": 0.5, "disagreement/log10_u": -1.0}),
            (11, {"guidance/lambda": 0.4, "disagreement/log10_u": float("nan")}),
            (12, {"guidance/lambda": 0.3, "disagreement/log10_u": -2.0, "guidance/normalised_u": 1.0})]
    one_by_one, batched = (Telemetry(tmp_path / name, "ensemble-0", "rows")
                           for name in ("one", "batched"))
    for step, values in rows:
        one_by_one.scalars(step, values)
    batched.scalar_rows(rows)
    for tel in (one_by_one, batched):
        tel.close()
    a, b = read_rrd_scalars(one_by_one.path), read_rrd_scalars(batched.path)
    assert a.keys() == b.keys() == {"/guidance/lambda", "/disagreement/log10_u",
                                    "/guidance/normalised_u"}
    for entity in a:
        assert a[entity][0].tolist() == b[entity][0].tolist()
        assert a[entity][1].tolist() == b[entity][1].tolist()
    assert b["/disagreement/log10_u"][0].tolist() == [10, 12]


def test_scalar_rows_are_held_back_a_bounded_while(tmp_path, monkeypatch):
    """Rows wait for ROWS_PER_SEND rows or, at the next call, ROWS_MAX_AGE_S; close sends the rest."""
    clock = [100.0]
    monkeypatch.setattr(telemetry, "monotonic", lambda: clock[0])
    tel = Telemetry(tmp_path, "ensemble-0", "held")
    rows = [(i, {"guidance/lambda": 0.5}) for i in range(8)]
    tel.scalar_rows(rows)
    assert len(tel.queued_rows) == 8
    for _ in range(telemetry.ROWS_PER_SEND // 8 - 1):
        tel.scalar_rows(rows)
    assert tel.queued_rows == []  # full: sent
    tel.scalar_rows(rows)
    clock[0] += telemetry.ROWS_MAX_AGE_S
    tel.scalar_rows(rows)
    assert tel.queued_rows == []  # the oldest was too old: sent
    tel.scalar_rows([(99, {"guidance/lambda": 0.25})])
    tel.close()
    steps, values = read_rrd_scalars(tel.path)["/guidance/lambda"]
    assert len(steps) == telemetry.ROWS_PER_SEND + 17 and steps[-1] == 99 and values[-1] == 0.25


def test_a_live_stream_follows(cfg, tmp_path):
    path = tmp_path / "live.rbl"
    layout.blueprint(cfg, live=True).save(telemetry.APPLICATION_ID, str(path))
    assert read_rrd_blueprint(path)[1]["play_state"] == [3]  # following


def test_series_have_readable_names():
    assert layout.series_style("returns/episode/actor-1").names.as_arrow_array().to_pylist() == [
        "episode return, actor-1"]
    assert isinstance(layout.series_style("/returns/eval"), rr.SeriesLines)
    assert layout.series_style("/no/such/series") is None


def test_normalised_disagreement_is_eq5s_clipped_ratio():
    calib = {"u_lo": 1.0, "u_hi": 3.0}
    assert guidance_entities(0.5, 2.0, calib)["guidance/normalised_u"] == pytest.approx(0.5)
    assert guidance_entities(0.5, 9.0, calib)["guidance/normalised_u"] == 1.0
    assert guidance_entities(0.5, 0.1, calib)["guidance/normalised_u"] == 0.0
    assert "guidance/normalised_u" not in guidance_entities(0.5, 2.0, {})  # in the warmup
    assert guidance_entities(0.1, None, {}) == {"guidance/lambda": 0.1}


def test_live_without_a_viewer_warns_once_and_records(tmp_path, capsys):
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    started = time.monotonic()
    tel = Telemetry(tmp_path / "run", "actor-0", "live-test", live_url=url)
    for t in range(50):
        tel.scalars(t, {"returns/episode/actor-0": float(t)})
    tel.close()
    assert time.monotonic() - started < 3.0  # no 5 s gRPC connect at start, none at close
    assert capsys.readouterr().err.count("telemetry warning") == 1
    assert len(read_rrd_scalars(tel.path)["/returns/episode/actor-0"][0]) == 50


def test_close_never_raises(tmp_path, capsys):
    tel = Telemetry(tmp_path / "run", "actor-0", "close-test")

    def broken_flush(**_):
        raise RuntimeError("gRPC has been unable to connect")
    tel.rec.flush = broken_flush
    tel.close()
    assert "flush failed" in capsys.readouterr().err


@pytest.mark.slow
def test_a_serial_run_with_live_and_no_viewer_completes(tmp_path, capsys):
    from services.serial.trainer import SerialTrainer
    cfg = small_config("bagsac", tmp_path, steps=200)
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    summary = SerialTrainer(cfg, live_url=url, quiet=True).run()
    assert summary["status"] == "done"
    assert (Path(summary["run_dir"]) / "summary.json").exists()
    assert "no rerun viewer at" in capsys.readouterr().err
