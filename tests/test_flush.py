"""A process killed with -9 loses at most a few seconds of records: metrics.jsonl is flushed
periodically (and on every eval and episode record), and rerun's own batcher writes the .rrd
as it goes (the file then lacks only the footer that `rerun rrd verify` looks for)."""

import json

from common.telemetry import metrics
from common.telemetry.metrics import MetricsWriter


def test_step_records_reach_the_file_without_a_close(tmp_path, monkeypatch):
    monkeypatch.setattr(metrics, "FLUSH_EVERY_S", 0.0)
    writer = MetricsWriter(tmp_path / "metrics.jsonl")
    for t in range(5):
        writer.write("step", t, loss=1.0)
    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()  # the writer is still open
    assert [json.loads(line)["env_step"] for line in lines] == [0, 1, 2, 3, 4]
    writer.close()


def test_step_records_wait_for_the_flush_interval(tmp_path, monkeypatch):
    monkeypatch.setattr(metrics, "FLUSH_EVERY_S", 3600.0)
    writer = MetricsWriter(tmp_path / "metrics.jsonl")
    writer.write("step", 0, loss=1.0)
    assert (tmp_path / "metrics.jsonl").read_text() == ""  # buffered: the test above is real
    writer.write("eval", 1, mean_return=2.0)  # evals and episodes are flushed at once
    assert len((tmp_path / "metrics.jsonl").read_text().splitlines()) == 2
    writer.close()


KILLED_LOGGER = """
import os, sys, time
from pathlib import Path
from common.telemetry import recorder as telemetry
tel = telemetry.Telemetry(Path(sys.argv[1]), "actor-0", "flush-test")
for t in range(1000):
    tel.scalars(t, {"returns/episode": float(t)})
    time.sleep(0.001)
time.sleep(0.5)
os._exit(0)  # no close, no flush at exit: what kill -9 leaves behind
"""


def logged_before_a_kill(run_dir) -> int:
    import subprocess
    import sys

    from tests.conftest import read_rrd_scalars
    run_dir.mkdir()
    subprocess.run([sys.executable, "-c", KILLED_LOGGER, str(run_dir)],
                   check=True, timeout=60)
    series = read_rrd_scalars(run_dir / "actor-0.rrd").get("/returns/episode")
    return 0 if series is None else len(series[0])


def test_a_killed_process_leaves_its_telemetry_on_disk(tmp_path):
    assert logged_before_a_kill(tmp_path / "killed") == 1000  # all of it, 0.5 s before the kill
