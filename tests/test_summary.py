"""summary.json has one schema, RunSummary: its writer keeps the file order and leaves out what
does not apply, an old file reads back, and docs/outputs.md shows exactly its fields."""

import json
from pathlib import Path

from common.run import summary
from common.run.summary import RunSummary

ROOT = Path(__file__).resolve().parents[1]


def test_only_the_fields_that_apply_are_written_in_schema_order(tmp_path):
    written = RunSummary(status="done", run_id="r", method="sac", reason=None, env_steps=10,
                         checkpoint_seconds=None).write(tmp_path)
    assert list(written) == ["run_id", "method", "status", "reason", "env_steps", "checkpoint_seconds"]
    assert json.loads((tmp_path / "summary.json").read_text()) == written


def test_a_summary_with_fields_this_version_does_not_know_reads_back(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps(
        {"run_id": "r", "method": "sac", "status": "done", "reason": None, "pin_learner": True}))
    assert summary.read(tmp_path).to_dict() == {"run_id": "r", "method": "sac", "status": "done",
                                                "reason": None}


def test_the_outputs_document_shows_every_field_of_the_schema():
    assert summary.markdown_table() in (ROOT / "docs" / "outputs.md").read_text()
