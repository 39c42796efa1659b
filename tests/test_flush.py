"""A process killed with -9 loses at most a few seconds of records: metrics.jsonl is flushed
periodically (and on every eval and episode record), not only at close."""

import json

from common import metrics
from common.metrics import MetricsWriter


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
