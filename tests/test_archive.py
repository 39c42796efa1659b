"""The results archive outlives the code that wrote it: every committed result loads, a config
field removed since is ignored and named, an unreadable run is named with its reason, and the
report never writes over one made from more runs unless asked."""

import json
import shutil
from pathlib import Path

import pytest

from experiments import report as report_module
from experiments.runs import scan

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"


def committed_runs() -> list[Path]:
    return sorted(d for d in RESULTS.iterdir() if (d / "config.json").exists())


def test_every_committed_result_loads(capsys):
    runs = scan(RESULTS)
    assert sorted(r.run_id for r in runs) == [d.name for d in committed_runs()]
    assert "not read" not in capsys.readouterr().err
    for run in runs:
        assert run.finished and not run.failed and run.evals, run.run_id


def test_a_removed_field_is_ignored_and_named_and_a_broken_run_is_named(tmp_path, capsys):
    shutil.copytree(committed_runs()[0], tmp_path / "old")
    config = json.loads((tmp_path / "old" / "config.json").read_text())
    config["cluster"]["a_field_from_long_ago"] = 1
    (tmp_path / "old" / "config.json").write_text(json.dumps(config))
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "config.json").write_text('{"sac": {"tau": 7}}')
    runs = scan(tmp_path)
    assert [r.run_id for r in runs] == ["old"] and "cluster.a_field_from_long_ago" in runs[0].ignored
    err = capsys.readouterr().err
    assert f"not read: {tmp_path / 'broken'}: config.json: sac.tau: must be in (0, 1]" in err
    assert "ignored: cluster.a_field_from_long_ago, no longer a config field, in 1 run(s)" in err


def test_the_report_does_not_write_over_one_made_from_more_runs(tmp_path, capsys):
    for d in committed_runs()[:2]:
        shutil.copytree(d, tmp_path / d.name)
    out = tmp_path / "report"
    report_module.main(["--results", str(tmp_path), "--no-plots"])
    assert (out / "report.md").read_text().startswith("# Report: 2 runs")
    shutil.rmtree(tmp_path / committed_runs()[0].name)
    with pytest.raises(SystemExit) as exit_info:
        report_module.main(["--results", str(tmp_path), "--no-plots"])
    assert exit_info.value.code == 1
    assert "was made from 2 runs" in capsys.readouterr().err
    assert (out / "report.md").read_text().startswith("# Report: 2 runs")
    report_module.main(["--results", str(tmp_path), "--no-plots", "--force"])
    assert (out / "report.md").read_text().startswith("# Report: 1 runs")
