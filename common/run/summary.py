"""summary.json: how a run ended and what it reached, one type and its only writer.

The serial trainer and the learner fill the run's figures; `make up`'s launcher adds the CPU
shares, the placement and the restarts. A field that does not apply to a run (the cluster's
lags in a serial run) stays UNSET and is left out of the file; null means "applies, but none"
(no evaluation yet, no checkpoint written).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

FILENAME = "summary.json"


class _Unset:
    def __repr__(self) -> str:
        return "UNSET"


UNSET: Any = _Unset()  # a field that does not apply to this run: not written


def _doc(text: str) -> Any:
    return field(default=UNSET, metadata={"doc": text})


@dataclass
class RunSummary:
    """Every field of summary.json, in file order, each with what it means."""

    run_id: str = _doc("the run's id (its directory name under runs/)")
    method: str = _doc("the method preset")
    status: str = _doc("done; stopped (a clean stop, `make down`: resumable from `last_checkpoint`); "
                       "or failed (then `reason` says why)")
    reason: str | None = _doc("why the run failed or stopped; null when done")
    env_steps: int | None = _doc("env steps taken into training")
    updates: int | None = _doc("gradient updates of the GSAC networks")
    episodes: int | None = _doc("training episodes finished (serial)")
    env_steps_per_s: float | None = _doc("env steps over train_seconds")
    updates_per_s: float | None = _doc("updates over train_seconds")
    updates_per_env_step: float | None = _doc("the update-to-data ratio reached: 1.0 at the paper's ratio")
    wall_seconds: float | None = _doc("seconds from start to the end of the run")
    train_seconds: float | None = _doc("seconds spent training (serial: wall less evaluation; "
                                       "cluster: from the first transition in to the last update)")
    eval_seconds: float | None = _doc("seconds spent evaluating (the eval actor's, concurrent with "
                                      "training in a cluster)")
    last_eval_return: float | None = _doc("mean return of the last evaluation")
    calibration: dict | None = _doc("the schedule's learned references (u_lo, u_hi or tau; serial)")
    policy_lag: float | None = _doc("mean updates between the policy that acted and the learner's (cluster)")
    lambda_lag: dict | None = _doc("env steps between the lambda_t used and the learner's count: mean, max "
                                  "(negative when the ensemble is ahead of a learner held at an evaluation "
                                  "or checkpoint step; cluster)")
    max_lambda_lag: int | None = _doc("cluster.max_lambda_lag of the run (cluster)")
    ensemble_models_lag: dict | None = _doc("per-row guidance, calibrated: env steps between the "
                                            "ensemble models that scored a minibatch and the "
                                            "learner's count: mean, max (cluster)")
    initial_weights: str | None = _doc("fingerprint of the initial actors and critic (equal in serial and "
                                        "cluster for a seed)")
    checkpoint_seconds: float | None = _doc("the longest checkpoint write, in seconds")
    last_checkpoint: int | None = _doc("env step of the newest checkpoint, where a resume "
                                       "continues (cluster; null: none yet)")
    learner_idle_fraction: float | None = _doc("share of training the learner waited (cluster)")
    learner_waits_s: dict | None = _doc("seconds waited while training, by reason: data, lambda (a fresh "
                                     "enough lambda_t), boundary (rows held at an evaluation or checkpoint "
                                     "step; cluster)")
    learner_cpu_ms_per_update: dict | None = _doc("learner CPU per update: update, replay_sample, row_lambdas "
                                                  "(per-row guidance), rest (cluster)")
    dropped_payloads: dict | None = _doc("payloads the learner dropped, by reason (cluster)")
    over_share: dict | None = _doc("rows refused per actor beyond its share (cluster)")
    surplus_transitions: int | None = _doc("transitions that arrived after the run's last step (cluster)")
    replay_streams: list | None = _doc("rows of each env's stream in the sequence replay: actor i's env e "
                                       "at i x envs_per_actor + e (recurrent methods, cluster)")
    run_dir: str | None = _doc("the run directory")
    cpu: dict | None = _doc("CPU seconds and share of each process while training (make up)")
    placement: dict | None = _doc("the CPU placement chosen and its probes (make up)")
    restarts: list | None = _doc("services the launcher restarted, with when and why (make up)")

    def to_dict(self) -> dict[str, Any]:
        """The fields that apply, in file order."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) is not UNSET}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "RunSummary":
        """A summary read back; fields this version does not know are ignored."""
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in values.items() if k in known})

    def write(self, run_dir: Path) -> dict[str, Any]:
        """Write `run_dir/summary.json`; returns what was written."""
        values = self.to_dict()
        (Path(run_dir) / FILENAME).write_text(json.dumps(values, indent=2) + "\n")
        return values


def read(run_dir: Path) -> RunSummary:
    """A run's summary.json; OSError or ValueError when it has none or it is not JSON."""
    return RunSummary.from_dict(json.loads((Path(run_dir) / FILENAME).read_text()))


def fields_doc() -> list[tuple[str, str]]:
    """(field, meaning) for every field, in file order: the schema of summary.json."""
    return [(f.name, f.metadata["doc"]) for f in dataclasses.fields(RunSummary)]


def markdown_table() -> str:
    """The fields of summary.json as the Markdown table docs/outputs.md shows."""
    lines = ["| field | meaning |", "|---|---|"]
    lines += [f"| `{name}` | {doc} |" for name, doc in fields_doc()]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(markdown_table(), end="")
