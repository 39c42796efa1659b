"""Every zenoh key expression of a run, all under `bagsac/<run_id>/`."""

from __future__ import annotations

from dataclasses import dataclass

ROOT = "bagsac"


@dataclass(frozen=True)
class Keys:
    """Key expressions for one run id."""

    run_id: str

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.run_id}"

    def transitions(self, actor_id: str) -> str:
        return f"{self.prefix}/transitions/{actor_id}"

    @property
    def all_transitions(self) -> str:
        return f"{self.prefix}/transitions/*"

    def episodes(self, actor_id: str) -> str:
        return f"{self.prefix}/episodes/{actor_id}"

    @property
    def all_episodes(self) -> str:
        return f"{self.prefix}/episodes/*"

    @property
    def weights(self) -> str:
        return f"{self.prefix}/weights"

    @property
    def eval_snapshots(self) -> str:
        """The learner's weights at each evaluation step, for the eval actor to score."""
        return f"{self.prefix}/eval_weights"

    @property
    def ensemble_weights(self) -> str:
        """The ensemble's forward models, for per-row guidance."""
        return f"{self.prefix}/ensemble_weights"

    @property
    def lam(self) -> str:
        return f"{self.prefix}/lambda"

    @property
    def progress(self) -> str:
        return f"{self.prefix}/progress"

    @property
    def eval(self) -> str:
        return f"{self.prefix}/eval"

    @property
    def control(self) -> str:
        return f"{self.prefix}/control"

    def alive(self, service: str, instance: str) -> str:
        return f"{self.prefix}/alive/{service}/{instance}"

    @property
    def all_alive(self) -> str:
        return f"{self.prefix}/alive/**"

    def status(self, service: str, instance: str) -> str:
        return f"{self.prefix}/status/{service}/{instance}"

    @property
    def all_status(self) -> str:
        return f"{self.prefix}/status/**"
