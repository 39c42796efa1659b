"""Serial BA-GSAC: Algorithm 1 in one process, built from the same components as the services.

Each env step: act (guiding / control alternating), store, score u_t with the ensemble, pick
lambda_t, update the GSAC networks `updates_per_step` times, update the ensemble, and every
`eval_every` steps evaluate the deterministic control actor.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import asdict
from typing import Any

import numpy as np
import torch

from common.algo.gsac import to_tensors
from common.algo.rate import UpdateRatio
from common.config import RunConfig
from common.run import builder, checkpoint, policy_file, provenance, rundir
from common.run.acting import ActingPolicy, EnvLoop, EpisodeStats, EvalResult, evaluate
from common.run.faults import RunFailed, check_finite_losses
from common.run.summary import RunSummary
from common.run.throughput import Throughput
from common.telemetry.metrics import MetricsWriter
from common.telemetry.recorder import Telemetry, eval_entities, guidance_entities, update_entities
from common.telemetry.scene import scene_logger

# What a serial checkpoint holds, besides what _checkpoint derives
CHECKPOINTED = checkpoint.Declared(components=("learner", "replay", "ensemble", "schedule", "loop",
                                               "onsets"),
                                   values=("t", "episodes", "eval_seconds"))


class SerialTrainer:
    """Holds every component of a run; `run()` executes it to the end. With `resume`, it
    continues an interrupted run from its last checkpoint, and the run's records come out
    exactly as if it had never stopped."""

    def __init__(self, cfg: RunConfig, live_url: str | None = None, quiet: bool = False,
                 resume: bool = False):
        self.cfg = cfg.validate()
        tr = cfg.train
        builder.seed_process(tr.seed, tr.torch_threads)
        self.run_dir = rundir.run_dir_of(cfg)
        self.ownership = rundir.own(self.run_dir, "serial")  # held until close()
        self.checkpoint_path = rundir.checkpoint_path(self.run_dir, "serial")
        try:  # a refused start releases the run and changes none of its files
            saved = rundir.prepare(self.run_dir, cfg, resume, "serial")
        except BaseException:
            self.ownership.close()
            raise
        rundir.write_config(self.run_dir, cfg)
        provenance.record(self.run_dir, "serial", resume)
        self.quiet = quiet
        self.learner = builder.make_training_learner(cfg)
        self.initial_weights = builder.learner_fingerprint(self.learner)
        self.policy = ActingPolicy(self.learner.policy_modules())
        self.loop = EnvLoop(builder.make_actor_env(cfg), self.policy, cfg)
        self.eval_envs = builder.make_eval_envs(cfg)
        self.replay = builder.make_replay(cfg)
        self.ensemble = builder.make_ensemble(cfg)
        self.schedule = builder.make_schedule(cfg)
        self.onsets = builder.make_onset_profile(cfg)
        self.rate = UpdateRatio.of(cfg)
        self.t = self.episodes = 0
        self.last_episode: EpisodeStats | None = None
        self.last_eval: EvalResult | None = None
        self.eval_seconds = self.started = self.resumed_seconds = 0.0
        self.checkpoint_seconds: list[float] = []
        self.metrics = MetricsWriter(self.run_dir / "metrics.jsonl",
                                     resume_at=saved["metrics_bytes"] if saved else None)
        if saved:
            self._restore(saved)
        self.telemetry = Telemetry(self.run_dir, "serial", cfg.run_id, cfg, live_url=live_url)
        self.scene = scene_logger(cfg, self.telemetry)

    def _disagreement(self, transition: dict[str, Any]) -> float | None:
        if self.ensemble is None:
            return None
        batch = {k: np.asarray(v, dtype=np.float32)[None] for k, v in transition.items()}
        return float(self.ensemble.observe(batch)[0])

    def run(self) -> dict[str, Any]:
        """Train to `train.total_steps` (or until a fault); returns the summary (status done or
        failed, with the reason)."""
        tr = self.cfg.train
        self.started = time.monotonic() - self.resumed_seconds
        self.throughput = Throughput(self._train_seconds(), self.t, self.learner.updates)
        failure = None
        try:
            while self.t < tr.total_steps:
                self._step()
        except RunFailed as exc:
            failure = str(exc)
            print(f"[serial {self.cfg.method}] RUN FAILED: {failure}", flush=True)
        return self._finish(failure)

    def _step(self) -> None:
        """One env step of Algorithm 1, with its updates, logging and (when due) evaluation."""
        cfg, tr, t = self.cfg, self.cfg.train, self.t
        transition, finished = self.loop.step()
        self.replay.add(transition)
        u = self._disagreement(transition)
        lam = self.schedule(t, u)
        if self.onsets is not None and u is not None:
            self.onsets.add("env-0", bool(transition["blind"]), u, lam,
                            counted=t >= cfg.guidance.warmup_steps)

        step_losses: Mapping[str, float] = {}
        row_lambdas = None
        while self.learner.updates < self.rate.target_updates(t + 1):
            sample = self.replay.sample(cfg.sac.batch_size)
            used: float | torch.Tensor = lam
            if self.schedule.per_row:  # each row's lambda_i from the ensemble as it is now
                row_lambdas = self.schedule.row_lambdas(self.ensemble.disagreement(sample),
                                                        self.schedule.calibration())
                used = torch.from_numpy(row_lambdas)
            step_losses = self.learner.update(to_tensors(sample), used)
            check_finite_losses(step_losses, self.learner.updates)
        ensemble_loss = self.ensemble.train_step() if self.ensemble is not None else None

        step_values: dict[str, Any] = {"lambda": lam, "u": u, "updates": self.learner.updates,
                                       **self.schedule.calibration(), **step_losses}
        if row_lambdas is not None:
            step_values["lambda_rows_mean"] = float(row_lambdas.mean())
        if ensemble_loss is not None:
            step_values["ensemble_loss"] = ensemble_loss
        self.metrics.write("step", t, **step_values)
        self._log_step(t, step_values, step_losses)

        if finished is not None:
            self.episodes += 1
            self.last_episode = finished
            self.metrics.write("episode", t, **asdict(finished))
            self.telemetry.scalars(t, {"returns/episode": finished.episode_return,
                                       "episodes/length": finished.length,
                                       "episodes/crashed": float(finished.crashed)})
        if tr.eval_episodes and (t + 1) % tr.eval_every == 0:
            eval_start = time.monotonic()
            self.last_eval = evaluate(self.policy, self.eval_envs, cfg, builder.eval_base_seed(cfg),
                                      self.scene, label=t + 1)
            self.eval_seconds += time.monotonic() - eval_start
            self.metrics.write("eval", t + 1, policy_version=self.learner.updates,
                               **asdict(self.last_eval))
            self.telemetry.scalars(t + 1, eval_entities(self.last_eval))
        self.t += 1
        if self.t % tr.progress_every == 0 or self.t == tr.total_steps:
            self._progress(self.t, self._train_seconds(), lam, u)
        if tr.checkpoint_every and (self.t % tr.checkpoint_every == 0 or self.t == tr.total_steps):
            self._checkpoint()  # the last one at the end: a finished run can be extended

    def _checkpoint(self) -> None:
        """Everything the rest of the run depends on, written atomically."""
        state = checkpoint.capture(
            self, CHECKPOINTED, seconds=time.monotonic() - self.started,
            last_episode=asdict(self.last_episode) if self.last_episode else None,
            last_eval=asdict(self.last_eval) if self.last_eval else None,
            metrics_bytes=self.metrics.tell())
        self.checkpoint_seconds.append(checkpoint.save(self.checkpoint_path, state))

    def _restore(self, state: dict[str, Any]) -> None:
        self.resumed_seconds = state["seconds"]
        self.last_episode = EpisodeStats(**state["last_episode"]) if state["last_episode"] else None
        self.last_eval = EvalResult(**state["last_eval"]) if state["last_eval"] else None
        checkpoint.restore(self, CHECKPOINTED, state)  # the generators last: re-simulating the episode draws none
        if not self.quiet:
            print(f"[serial {self.cfg.method}] resumed {self.cfg.run_id} at env step {self.t}",
                  flush=True)

    def _train_seconds(self) -> float:
        return max(time.monotonic() - self.started - self.eval_seconds, 1e-9)

    def _finish(self, failure: str | None) -> dict[str, Any]:
        cfg, steps = self.cfg, self.t
        train_seconds = self._train_seconds()
        summary = RunSummary(
            run_id=cfg.run_id, method=cfg.method,
            status="failed" if failure else "done", reason=failure,
            env_steps=steps, updates=self.learner.updates, episodes=self.episodes,
            env_steps_per_s=steps / train_seconds,
            updates_per_s=self.learner.updates / train_seconds,
            updates_per_env_step=self.rate.ratio(steps, self.learner.updates),
            wall_seconds=time.monotonic() - self.started,
            train_seconds=train_seconds, eval_seconds=self.eval_seconds,
            last_eval_return=self.last_eval.mean_return if self.last_eval else None,
            calibration=self.schedule.calibration(),
            initial_weights=self.initial_weights,
            checkpoint_seconds=max(self.checkpoint_seconds, default=None),
            run_dir=str(self.run_dir))
        self.metrics.write("summary", steps, **summary.to_dict())
        if not failure:
            policy_file.save(self.run_dir, self.learner, cfg, steps)
        if self.onsets is not None:
            self.onsets.write(self.run_dir)
        try:
            self.close()
        finally:
            summary.write(self.run_dir)
        return summary.to_dict()

    def _log_step(self, t: int, values: dict[str, Any], losses: Mapping[str, float]) -> None:
        scalars = guidance_entities(values["lambda"], values["u"], self.schedule.calibration(),
                                    values.get("lambda_rows_mean"))
        if t % self.cfg.train.log_every == 0:
            scalars.update(update_entities(losses))
            if "ensemble_loss" in values:
                scalars["loss/ensemble_loss"] = values["ensemble_loss"]
        self.telemetry.scalar_rows([(t, scalars)])

    def _progress(self, step: int, seconds: float, lam: float, u: float | None) -> None:
        episode, last_eval = self.last_episode, self.last_eval
        if self.throughput.update(seconds, step, self.learner.updates):
            self.telemetry.scalars(step, {"throughput/env_steps_per_s": self.throughput.rates[0],
                                          "throughput/updates_per_s": self.throughput.rates[1]})
        rate, upd = self.throughput.rates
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
        try:
            self.metrics.close()
            self.telemetry.close()
            self.loop.env.close()
            for env in self.eval_envs:
                env.close()
        finally:
            self.ownership.close()
