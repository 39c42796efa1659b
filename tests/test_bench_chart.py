"""The bench's bar chart: one PNG where it was asked for, with a panel per section."""

import os

from matplotlib.image import imread

from bench.chart import draw


def update_row():
    paths = {name: {"updates_per_s": rate} for name, rate in
             (("reference", 110.0), ("autograd", 150.0), ("manual", 180.0), ("compiled", 230.0))}
    return {"paths": paths, "compute_bound_ms": 2.1}


def mode(rate):
    return {"env_steps_per_s": rate}


RESULT = {
    "machine": "test machine",
    "sim": {"highway-v0": {"stock_steps_per_s": 20.0, "accelerated_steps_per_s": 300.0}},
    "update": {"bagsac": update_row(), "sac": update_row()},
    "throughput": {"highway-v0": {"serial": mode(80.0), "cluster-1": mode(150.0),
                                  "cluster-2": mode(140.0), "limit_env_steps_per_s": 200.0}},
}


def test_the_chart_is_written_where_asked_and_nowhere_else(tmp_path, monkeypatch):
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    out = tmp_path / "out" / "bench.png"
    out.parent.mkdir()
    draw(RESULT, out)
    height, width = imread(out).shape[:2]
    assert width > 2 * height  # three panels side by side
    assert os.listdir(work) == [] and os.listdir(out.parent) == ["bench.png"]
