"""Serial BA-GSAC: Algorithm 1 in one process, built from the same components as the services.

Each env step: act (guiding / control alternating), store, score u_t with the ensemble, pick
lambda_t, update the GSAC networks `updates_per_step` times, update the ensemble, and every
`eval_every` steps evaluate the deterministic control actor.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.acting import EVAL_SEED_OFFSET, ActingPolicy, EnvLoop, EvalResult, evaluate
from common.config import RunConfig
from common.ensemble import ENSEMBLE_SEED_OFFSET, DisagreementEnsemble
from common.gsac import GSACLearner, to_tensors, transition_columns
from common.guidance import make_schedule
from common.metrics import MetricsWriter
from common.pomdp import PomdpEnv
from common.replay import ReplayBuffer
from common.telemetry import Telemetry, eval_entities, log10_or_nan, update_entities


def seed_everything(seed: int, threads: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    torch.set_num_threads(threads)


def write_config(run_dir: Path, cfg: RunConfig) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")


class SerialTrainer:
    """Holds every component of a run; `run()` executes it to the end."""

    def __init__(self, cfg: RunConfig, live_url: str | None = None, quiet: bool = False):
        self.cfg = cfg.validate()
        tr = cfg.train
        seed_everything(tr.seed, tr.torch_threads)
        self.run_dir = Path(cfg.runs_dir) / cfg.run_id
        write_config(self.run_dir, cfg)
        self.quiet = quiet
        self.learner = GSACLearner(cfg)
        self.policy = ActingPolicy(self.learner.policy_modules())
        self.loop = EnvLoop(PomdpEnv(cfg.env, cfg.pomdp, tr.seed), self.policy, cfg)
        self.eval_env = PomdpEnv(cfg.env, cfg.pomdp, tr.seed + EVAL_SEED_OFFSET)
        self.replay = ReplayBuffer(cfg.sac.buffer_size, transition_columns(cfg), tr.seed)
        self.ensemble = (DisagreementEnsemble(cfg, tr.seed + ENSEMBLE_SEED_OFFSET)
                         if cfg.ensemble.enabled else None)
        self.schedule = make_schedule(cfg.guidance, tr.total_steps)
        self.metrics = MetricsWriter(self.run_dir / "metrics.jsonl")
        self.telemetry = Telemetry(self.run_dir, "serial", cfg.run_id, send_blueprint=True,
                                   live_url=live_url)

    def _disagreement(self, transition: dict[str, Any]) -> float | None:
        if self.ensemble is None:
            return None
        batch = {k: np.asarray(v, dtype=np.float32)[None] for k, v in transition.items()}
        return float(self.ensemble.observe(batch)[0])

    def run(self) -> dict[str, Any]:
        cfg, tr = self.cfg, self.cfg.train
        update_debt, last_episode, last_eval = 0.0, None, None
        episodes = 0
        eval_seconds, start = 0.0, time.monotonic()
        for t in range(tr.total_steps):
            transition, finished = self.loop.step()
            self.replay.add(transition)
            u = self._disagreement(transition)
            lam = self.schedule(t, u)

            step_losses: Mapping[str, float] = {}
            if self.replay.size >= cfg.sac.learning_starts:
                update_debt += tr.updates_per_step
                while update_debt >= 1.0:
                    batch = to_tensors(self.replay.sample(cfg.sac.batch_size))
                    step_losses = self.learner.update(batch, lam)
                    update_debt -= 1.0
            ensemble_loss = self.ensemble.train_step() if self.ensemble is not None else None

            step_values: dict[str, Any] = {"lambda": lam, "u": u, "updates": self.learner.updates,
                                           **self.schedule.calibration(), **step_losses}
            if ensemble_loss is not None:
                step_values["ensemble_loss"] = ensemble_loss
            self.metrics.write("step", t, **step_values)
            self._log_step(t, step_values, step_losses)

            if finished is not None:
                episodes += 1
                last_episode = finished
                self.metrics.write("episode", t, **asdict(finished))
                self.telemetry.scalars(t, {"returns/episode": finished.episode_return,
                                           "returns/episode_length": finished.length,
                                           "returns/crashed": float(finished.crashed)})
            if tr.eval_episodes and (t + 1) % tr.eval_every == 0:
                eval_start = time.monotonic()
                last_eval = evaluate(self.policy, self.eval_env, cfg, tr.seed + EVAL_SEED_OFFSET)
                eval_seconds += time.monotonic() - eval_start
                self.metrics.write("eval", t + 1, **asdict(last_eval))
                self.telemetry.scalars(t + 1, eval_entities(last_eval))
            if (t + 1) % tr.progress_every == 0 or t + 1 == tr.total_steps:
                train_seconds = max(time.monotonic() - start - eval_seconds, 1e-9)
                self._progress(t + 1, train_seconds, lam, u, last_episode, last_eval)

        train_seconds = max(time.monotonic() - start - eval_seconds, 1e-9)
        summary = {
            "run_id": cfg.run_id, "method": cfg.method, "env_steps": tr.total_steps,
            "updates": self.learner.updates, "episodes": episodes,
            "env_steps_per_s": tr.total_steps / train_seconds,
            "updates_per_s": self.learner.updates / train_seconds,
            "train_seconds": train_seconds, "eval_seconds": eval_seconds,
            "last_eval_return": last_eval.mean_return if last_eval else None,
            "calibration": self.schedule.calibration(),
            "run_dir": str(self.run_dir),
        }
        self.metrics.write("summary", tr.total_steps, **summary)
        self.close()
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        return summary

    def _log_step(self, t: int, values: dict[str, Any], losses: Mapping[str, float]) -> None:
        scalars = {"guidance/lambda": values["lambda"]}
        if values["u"] is not None:
            scalars["disagreement/log10_u"] = log10_or_nan(values["u"])
            for key in ("u_lo", "u_hi"):
                if key in values:
                    scalars[f"disagreement/log10_{key}"] = log10_or_nan(values[key])
        if t % self.cfg.train.log_every == 0:
            scalars.update(update_entities(losses))
            if "ensemble_loss" in values:
                scalars["loss/ensemble_loss"] = values["ensemble_loss"]
        self.telemetry.scalars(t, scalars)

    def _progress(self, step: int, seconds: float, lam: float, u: float | None,
                  episode: Any, last_eval: EvalResult | None) -> None:
        rate, upd = step / seconds, self.learner.updates / seconds
        self.telemetry.scalars(step, {"throughput/env_steps_per_s": rate,
                                      "throughput/updates_per_s": upd})
        if self.quiet:
            return
        parts = [f"[serial {self.cfg.method}] step {step}/{self.cfg.train.total_steps}",
                 f"{rate:.0f} env/s", f"{upd:.0f} upd/s", f"lambda {lam:.3f}"]
        if u is not None:
            parts.append(f"u {u:.2e}")
        if episode is not None:
            parts.append(f"last ep {episode.episode_return:.1f}")
        if last_eval is not None:
            parts.append(f"eval {last_eval.mean_return:.1f}")
        print(" | ".join(parts), flush=True)

    def close(self) -> None:
        self.metrics.close()
        self.telemetry.close()
        self.loop.env.close()
        self.eval_env.close()
