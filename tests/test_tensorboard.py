"""TensorBoard event files written live beside metrics.jsonl, and converted from a finished
run or an export, read back with TensorBoard's own reader."""

import struct

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from common.telemetry import tensorboard as tb
from common.telemetry.metrics import MetricsWriter, read_metrics
from experiments.export import export_run
from services.serial.trainer import SerialTrainer
from tests.conftest import small_config


def scalars(directory):
    acc = EventAccumulator(str(directory), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_crc32c_and_the_record_frame_match_the_standard():
    assert tb.crc32c(b"123456789") == 0xE3069283  # the CRC-32C check value
    frame = tb.event(1.5, 7, {"a/b": 2.0})
    assert frame.startswith(b"\x09" + struct.pack("<d", 1.5) + b"\x10\x07")


def test_a_run_writes_its_records_as_scalars_live_and_converts_again(tmp_path):
    cfg = small_config("bagsac", tmp_path, steps=300)
    run_dir = tmp_path / cfg.run_id
    SerialTrainer(cfg, quiet=True).run()
    live = scalars(run_dir / tb.DIRNAME)
    records = list(read_metrics(run_dir / "metrics.jsonl"))
    lambdas = [(r["env_step"], r["lambda"]) for r in records
               if r["kind"] == "step" and r["env_step"] % tb.STEP_EVERY == 0]  # serial: every step
    assert [(s, pytest.approx(v)) for s, v in live["step/lambda"]] == lambdas
    evals = [(r["env_step"], r["mean_return"]) for r in records if r["kind"] == "eval"]
    assert [(s, pytest.approx(v)) for s, v in live["eval/mean_return"]] == evals
    assert "step/critic_loss" in live and "summary/env_steps_per_s" in live
    assert scalars(tb.convert(run_dir)) == live  # from metrics.jsonl afterwards: the same
    exported = export_run(run_dir, tmp_path / "results")
    compact = scalars(tb.convert(exported))
    assert compact["eval/mean_return"] == live["eval/mean_return"]
    assert compact["step/lambda"] == live["step/lambda"]  # under 2,000 steps: every row exported


def test_a_resumed_writer_keeps_only_the_records_before_its_resume_point(tmp_path):
    writer = MetricsWriter(tmp_path / "metrics.jsonl")
    writer.write("step", 0, **{"lambda": 0.5})
    writer.write("step", 1, **{"lambda": 0.45})  # within STEP_EVERY of the last: not an event
    cut = writer.tell()
    writer.write("step", 10, **{"lambda": 0.4})
    writer.close()
    resumed = MetricsWriter(tmp_path / "metrics.jsonl", resume_at=cut)
    resumed.write("step", 10, **{"lambda": 0.3})
    resumed.close()
    assert scalars(tmp_path / tb.DIRNAME)["step/lambda"] == [(0, 0.5), (10, pytest.approx(0.3))]
