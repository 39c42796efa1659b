"""The learner service: replay fed from `transitions/*`, the GSAC updates of the core, lambda_t
from the ensemble (adaptive / threshold) or from its own schedule, weights every P updates.

Rate control: it performs updates_per_step x (inserted - learning_starts + 1) updates, waits for
data when it is ahead, and publishes its progress so actors can pause when they are ahead.
It writes the run's `metrics.jsonl` (same format as the serial trainer), collecting episode and
eval records from the actors, and ends the run with a `control` stop once the last
evaluation is in.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Mapping
from typing import Any

import numpy as np

from common.acting import ActingPolicy
from common.gsac import GSACLearner, to_tensors, transition_columns
from common.guidance import make_schedule
from common.replay import ReplayBuffer
from common.service import WAIT_NOTICE_S, ServiceContext, policy_state
from common.telemetry import update_entities
from common import wire

UPDATES_PER_POLL = 4
FINAL_EVAL_TIMEOUT_S = 900.0


class LearnerService:
    def __init__(self, argv: list[str] | None = None):
        self.inserted: Counter[str] = Counter()
        self.surplus = 0
        self.lag_sum = 0.0
        self.lag_count = 0
        self.lam = 0.0
        self.u: float | None = None
        self.calibration: dict[str, float] = {}
        self.lambda_messages = 0
        self.ctx = ServiceContext("learner", argv, __doc__ or "", self.counters, send_blueprint=True)
        ctx, cfg = self.ctx, self.ctx.cfg
        self.learner = GSACLearner(cfg)
        self.policy = ActingPolicy(self.learner.policy_modules())
        self.replay = ReplayBuffer(cfg.sac.buffer_size, transition_columns(cfg), cfg.train.seed)
        self.schedule = make_schedule(cfg.guidance, cfg.train.total_steps)
        self.lambda_from_ensemble = self.schedule.needs_disagreement
        self.lam = cfg.guidance.lambda_max if self.lambda_from_ensemble else self.schedule(0)
        keys, schemas = ctx.keys, ctx.schemas
        self.transitions = ctx.node.inbox(keys.all_transitions, schemas.transitions)
        self.lambdas = ctx.node.inbox(keys.lam, schemas.lam)
        self.episodes = ctx.node.inbox(keys.all_episodes, schemas.episode)
        self.evals = ctx.node.inbox(keys.eval, schemas.eval)
        self.weights_tx = ctx.node.publisher(keys.weights)
        self.progress_tx = ctx.node.publisher(keys.progress)
        self.metrics = ctx.metrics("metrics.jsonl")
        self.last_eval_step = 0
        self.last_eval_return: float | None = None
        self.window = (time.monotonic(), 0, 0)  # (time, env steps, updates) for the rates
        self.rates = (0.0, 0.0)
        self.first_insert: float | None = None  # throughput counts from the first data ...
        self.finished_at: float | None = None  # ... to the last update
        self.idle_s = 0.0  # time spent waiting for data: > 0 means the actors are the bottleneck
        ctx.ready()

    @property
    def env_steps(self) -> int:
        return sum(self.inserted.values())

    def counters(self) -> dict[str, Any]:
        return {"env_steps": self.env_steps, "updates": self.learner.updates,
                "inserted": dict(self.inserted), "surplus_dropped": self.surplus,
                "lambda": self.lam, "lambda_messages": self.lambda_messages,
                "policy_lag": self.lag_sum / max(self.lag_count, 1),
                "idle_s": round(self.idle_s, 1)}

    def target_updates(self) -> int:
        cfg = self.ctx.cfg
        ready = self.env_steps - cfg.sac.learning_starts + 1
        return int(cfg.train.updates_per_step * ready) if ready > 0 else 0

    def _ingest(self) -> None:
        total = self.ctx.cfg.train.total_steps
        for msg in self.transitions.drain():
            room = total - self.env_steps
            batch = msg.arrays
            n = len(batch["reward"])
            if room <= 0:
                self.surplus += n
                continue
            if n > room:
                batch = {k: v[:room] for k, v in batch.items()}
                self.surplus += n - room
                n = room
            self.replay.add_batch(batch)
            if self.first_insert is None:
                self.first_insert = time.monotonic()
            self.inserted[msg.sender] += n
            lag = self.learner.updates - batch["policy_version"]
            self.lag_sum += float(lag.sum())
            self.lag_count += n
        for msg in self.lambdas.drain():
            self.lambda_messages += 1
            self.u = msg.scalars["u"]
            if self.lambda_from_ensemble:
                self.lam = msg.scalars["lambda"]
                self.calibration = {k: msg.scalars[k] for k in ("u_lo", "u_hi")
                                    if msg.scalars[k] is not None}
        for msg in self.episodes.drain():
            fields = {k: v for k, v in msg.scalars.items() if k not in ("env_step",)}
            self.metrics.write("episode", msg.scalars["env_step"], **fields)
        for msg in self.evals.drain():
            self.last_eval_step = max(self.last_eval_step, msg.scalars["env_step"])
            self.last_eval_return = msg.scalars["mean_return"]
            fields = {k: v for k, v in msg.scalars.items() if k != "env_step"}
            self.metrics.write("eval", msg.scalars["env_step"], returns=msg.arrays["returns"].tolist(),
                               **fields)

    def _update(self) -> bool:
        """Up to UPDATES_PER_POLL updates while behind the target; False when none was due."""
        cfg = self.ctx.cfg
        if not self.lambda_from_ensemble:
            self.lam = self.schedule(self.env_steps)
        done_any = False
        for _ in range(UPDATES_PER_POLL):
            if self.learner.updates >= self.target_updates():
                break
            metrics = self.learner.update(to_tensors(self.replay.sample(cfg.sac.batch_size)), self.lam)
            done_any = True
            if self.learner.updates % cfg.cluster.weights_every == 0:
                self._publish_weights()
            if self.learner.updates % cfg.train.log_every == 0:
                self._log_update(metrics)
        return done_any

    def _log_update(self, metrics: Mapping[str, float]) -> None:
        step = self.env_steps
        values = {"lambda": self.lam, "u": self.u, "updates": self.learner.updates,
                  "policy_lag": self.lag_sum / max(self.lag_count, 1), **self.calibration, **metrics}
        self.metrics.write("step", step, **values)
        self.ctx.telemetry.scalars(step, {"guidance/lambda_used": self.lam,
                                          "throughput/policy_lag": values["policy_lag"],
                                          **update_entities(metrics)})

    def _publish_weights(self) -> None:
        arrays = {k: v.detach().numpy() for k, v in policy_state(self.policy).items()}
        self.ctx.publish(self.weights_tx, self.ctx.schemas.weights,
                         {"policy_version": self.learner.updates, "env_step": self.env_steps}, arrays)

    def _publish_progress(self, done: bool = False) -> None:
        now = time.monotonic()
        t0, steps0, updates0 = self.window
        if now - t0 >= 2.0:
            dt = now - t0
            self.rates = ((self.env_steps - steps0) / dt, (self.learner.updates - updates0) / dt)
            self.window = (now, self.env_steps, self.learner.updates)
            self.ctx.telemetry.scalars(self.env_steps, {"throughput/env_steps_per_s": self.rates[0],
                                                        "throughput/updates_per_s": self.rates[1]})
        self.ctx.publish(self.progress_tx, self.ctx.schemas.progress, {
            "env_step": self.env_steps, "updates": self.learner.updates,
            "policy_version": self.learner.updates, "lambda": float(self.lam),
            "env_steps_per_s": float(self.rates[0]), "updates_per_s": float(self.rates[1]),
            "done": done, "inserted": dict(self.inserted)})

    def _finished_training(self) -> bool:
        cfg = self.ctx.cfg
        return (self.env_steps >= cfg.train.total_steps
                and self.learner.updates >= self.target_updates())

    def _final_eval_step(self) -> int:
        cfg = self.ctx.cfg
        tr = cfg.train
        if not (tr.eval_episodes and cfg.cluster.eval_actor):
            return 0  # no eval actor in this run: nothing to wait for
        return (tr.total_steps // tr.eval_every) * tr.eval_every

    def run(self) -> None:
        ctx, cfg = self.ctx, self.ctx.cfg
        start = time.monotonic()
        last_progress = last_notice = 0.0
        try:
            while not ctx.node.stop.is_set():
                self._ingest()
                busy = self._update()
                now = time.monotonic()
                if now - last_progress >= cfg.cluster.progress_every_s:
                    self._publish_progress(done=self.finished_at is not None)
                    last_progress = now
                    if now - last_notice >= WAIT_NOTICE_S:
                        self._status_line()
                        last_notice = now
                if self.finished_at is None and self._finished_training():
                    self.finished_at = now
                    self._publish_weights()
                    self._publish_progress(done=True)
                    ctx.say(f"training done: {self.env_steps} env steps, {self.learner.updates} "
                            f"updates; waiting for the eval at env step {self._final_eval_step()}")
                if self.finished_at is not None and (
                        self.last_eval_step >= self._final_eval_step()
                        or now - self.finished_at > FINAL_EVAL_TIMEOUT_S):
                    self._finish(now - start)
                    break
                if not busy:
                    time.sleep(0.002)
                    self.idle_s += 0.002
        finally:
            self.metrics.close()
            ctx.close()

    def _status_line(self) -> None:
        cfg = self.ctx.cfg
        waiting = ""
        if not self.inserted:
            waiting = f" | waiting for transitions on {self.ctx.keys.all_transitions}"
        elif self.lambda_from_ensemble and self.lambda_messages == 0:
            waiting = f" | no lambda yet on {self.ctx.keys.lam}: using lambda_max"
        self.ctx.say(f"env {self.env_steps}/{cfg.train.total_steps} | upd {self.learner.updates} | "
                     f"{self.rates[0]:.0f} env/s {self.rates[1]:.0f} upd/s | lambda {self.lam:.3f}"
                     f"{waiting}")

    def _finish(self, elapsed: float) -> None:
        ctx = self.ctx
        training = max((self.finished_at or time.monotonic()) - (self.first_insert or 0.0), 1e-9)
        summary = {"run_id": ctx.cfg.run_id, "method": ctx.cfg.method, "env_steps": self.env_steps,
                   "updates": self.learner.updates, "wall_seconds": elapsed,
                   "train_seconds": training,
                   "env_steps_per_s": self.env_steps / training,
                   "updates_per_s": self.learner.updates / training,
                   "last_eval_return": self.last_eval_return,
                   "policy_lag": self.lag_sum / max(self.lag_count, 1),
                   "learner_idle_fraction": self.idle_s / training,
                   "dropped_payloads": dict(ctx.node.drops.counts),
                   "surplus_transitions": self.surplus, "run_dir": str(ctx.run_dir)}
        self.metrics.write("summary", self.env_steps, **summary)
        (ctx.run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        ctx.publish(ctx.node.publisher(ctx.keys.control), wire.CONTROL,
                    {"command": "stop", "reason": "run complete"})
        ctx.node.stop_reason = "run complete"
