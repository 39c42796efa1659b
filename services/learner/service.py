"""The learner service: replay fed from `transitions/*`, the GSAC updates of the core, lambda_t
from the ensemble (adaptive / threshold) or from its own schedule, weights every P updates.

Rate control (`common/algo/rate.py`): it performs updates_per_step x (inserted - learning_starts + 1)
updates, waits for data when it is ahead, and publishes its progress so actors can pause when
they are ahead.
It waits, too, rather than update with a lambda_t older than `cluster.max_lambda_lag` env steps.

Evaluation: at every multiple k of `train.eval_every` it stops inserting at exactly k
transitions, catches up to the updates due at k, and publishes those weights tagged k on
`eval_weights`: the eval actor scores exactly the policy the serial trainer would score at k,
however slow it is.

It writes the run's `metrics.jsonl` (same format as the serial trainer), collecting episode and
eval records from the actors, and ends the run with a `control` stop once the last
evaluation is in.
"""

from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from common.algo.ensemble import disagreement
from common.algo.gsac import to_tensors
from common.algo.rate import UpdateRatio
from common.bus import codec, wire
from common.bus.intake import Intake, actor_names, check_versions, rows_in_flight
from common.bus.session import AliveSet
from common.config import ConfigError, RunConfig
from common.run import builder, checkpoint, policy_file
from common.run.acting import ActingPolicy
from common.run.faults import RunFailed, Watchdog, check_finite_losses, check_finite_weights
from common.run.summary import UNSET, RunSummary
from common.run.throughput import Throughput
from common.telemetry.recorder import update_entities
from services.context import WAIT_NOTICE_S, ServiceContext

UPDATES_PER_POLL = 4
IDLE_SLEEP_S = 0.002
WAIT_REASONS = ("data", "lambda", "boundary")
FINAL_EVAL_TIMEOUT_S = 900.0
EVAL_ACTOR = "actor-eval"  # the eval actor's name on the bus (service actor, instance eval)
LATEST_MODELS = 2  # ring size of the ensemble models' inbox (per-row guidance): the newest counts


Batch = dict[str, np.ndarray]


def take_rows(pending: deque[tuple[str, Batch]], room: int) -> list[tuple[str, Batch]]:
    """Pop up to `room` rows off the front of `pending`, oldest first; a batch that does not fit
    is split, and its rest stays at the front."""
    taken = []
    while pending and room > 0:
        sender, batch = pending[0]
        n = len(batch["reward"])
        if n > room:
            pending[0] = (sender, {k: v[room:] for k, v in batch.items()})
            batch, n = {k: v[:room] for k, v in batch.items()}, room
        else:
            pending.popleft()
        taken.append((sender, batch))
        room -= n
    return taken


def stream_of(sender: str, env_index: np.ndarray, cfg: RunConfig) -> np.ndarray:
    """The sequence replay's stream of each row: train actor i's env e is stream i x E + e
    (E = cluster.envs_per_actor; the wire has checked e < E and the name)."""
    return int(sender.removeprefix("actor-")) * cfg.cluster.envs_per_actor + env_index.astype(np.int64)


def insert_room(env_steps: int, total_steps: int, boundaries: tuple[int, ...]) -> int:
    """Rows that may enter the replay: up to the run's total, and no further than the next
    boundary (an evaluation or checkpoint step; 0 for none)."""
    room = total_steps - env_steps
    for boundary in boundaries:
        if boundary:
            room = min(room, boundary - env_steps)
    return room


def policy_lag(updates: int, versions: np.ndarray) -> np.ndarray:
    """How many updates older than the learner's the policy that acted each row is (>= 0)."""
    return updates - versions


def lambda_ahead(lambda_step: int, inserted: int, pending: int, cfg: RunConfig) -> str:
    """Why a lambda_t claiming to have scored `lambda_step` rows cannot be real ("" when it can):
    the ensemble scores only rows that actors sent, and the rows not yet inserted here are the
    `pending` ones plus at most `rows_in_flight` per actor on their way."""
    limit = inserted + pending + cfg.cluster.actors * rows_in_flight(cfg)
    if lambda_step <= limit:
        return ""
    return (f"lambda_t for env step {lambda_step}, beyond the {limit} rows that can exist "
            f"({inserted} inserted, {pending} pending, the rest in flight)")


def lambda_too_old(env_steps: int, lambda_step: int, max_lag: int, warmup_steps: int) -> bool:
    """Whether a lambda_t scored at `lambda_step` is more than `max_lag` env steps old. Never
    in the first `warmup_steps` env steps: every ensemble-driven schedule holds lambda_max
    through its warmup, which starts at or after env step 0, so any lambda_t is exact there."""
    return env_steps >= warmup_steps and env_steps - lambda_step > max_lag


def wait_reason(updates: int, target: int, pending_rows: int, insert_room_now: int) -> str:
    """Why a learner with no update to do waits: `lambda` (updates are due, but lambda_t is too
    old), `boundary` (received rows wait for an evaluation or checkpoint step to be served),
    or `data` (every row received is in the replay, and its updates are done)."""
    if updates < target:
        return "lambda"
    if pending_rows and insert_room_now == 0:
        return "boundary"
    return "data"


def placement_waits(waits: Mapping[str, float]) -> dict[str, float]:
    """What the launcher's placement reads of the learner's `waits`: the seconds it waited for
    want of data or lambda_t (`starved_s`), and those it was held at an evaluation or
    checkpoint step (`held_s`), which hold it in any placement."""
    return {"starved_s": waits.get("data", 0.0) + waits.get("lambda", 0.0),
            "held_s": waits.get("boundary", 0.0)}


def run_over(finished_at: float | None, now: float, last_eval_step: int, final_eval_step: int,
             timeout_s: float = FINAL_EVAL_TIMEOUT_S) -> bool:
    """Whether the run may end: training is done, and the last evaluation is in or has been
    waited for longer than `timeout_s`."""
    return finished_at is not None and (last_eval_step >= final_eval_step
                                        or now - finished_at > timeout_s)


class LagStats:
    """Mean and max of a lag measured once per update."""

    def __init__(self) -> None:
        self.total, self.count, self.max = 0, 0, 0

    def add(self, lag: int) -> None:
        self.total += lag
        self.count += 1
        self.max = max(self.max, lag)

    def report(self) -> dict[str, float] | None:
        if not self.count:
            return None
        return {"mean": self.total / self.count, "max": self.max}


# What a learner checkpoint holds, besides what _checkpoint derives
CHECKPOINTED = checkpoint.Declared(
    components=("learner", "replay"),
    values=("surplus", "lam", "u", "calibration", "lambda_messages", "lambda_step", "next_snapshot",
            "last_snapshot", "last_eval_step", "last_eval_return", "eval_seconds"),
    counters=("inserted", "waits"))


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
        self.lambda_step = 0  # env steps the ensemble had scored for its newest lambda
        self.lambda_lag = LagStats()
        self.pending: deque[tuple[str, dict[str, Any]]] = deque()  # received, not yet inserted
        self.ctx = ServiceContext("learner", argv, __doc__ or "", self.counters, send_blueprint=True,
                                  writes_run_files=True)
        ctx, cfg = self.ctx, self.ctx.cfg
        builder.seed_process(cfg.train.seed, cfg.train.torch_threads)
        try:
            self.learner = builder.make_training_learner(cfg)
        except ConfigError:  # sac.update=compiled without a working compiler
            ctx.close()
            raise
        self.initial_weights = builder.learner_fingerprint(self.learner)
        self.policy = ActingPolicy(self.learner.policy_modules())
        self.replay = builder.make_replay(cfg, streams=cfg.cluster.actors * cfg.cluster.envs_per_actor)
        self.schedule = builder.make_schedule(cfg)
        self.rate = UpdateRatio.of(cfg)
        self.watchdog = Watchdog(cfg.cluster.stall_timeout_s, cfg.cluster.lambda_timeout_s,
                                 expects_lambda=cfg.ensemble.enabled)
        self.lambda_from_ensemble = self.schedule.needs_disagreement
        self.lam = cfg.guidance.lambda_max if self.lambda_from_ensemble else self.schedule(0)
        # per-row guidance: the ensemble's newest forward models score each minibatch's rows
        self.scorer = builder.ensemble_modules(cfg)["ensemble"] if self.schedule.per_row else None
        self.scorer_step: int | None = None  # env step of the models in `scorer`
        self.row_lambda_mean: float | None = None  # of the newest minibatch
        self.models_lag = LagStats()  # env steps the scoring models are behind, per update
        keys, schemas, capacity = ctx.keys, ctx.schemas, cfg.cluster.inbox_capacity
        self.intake = Intake(cfg)
        self.transitions = ctx.node.inbox(keys.all_transitions, schemas.transitions, capacity,
                                          senders=actor_names(cfg))
        self.lambdas = ctx.node.inbox(keys.lam, schemas.lam, capacity)
        self.ensemble_weights = (ctx.node.inbox(keys.ensemble_weights, schemas.ensemble_weights,
                                                LATEST_MODELS, latest_only=True)
                                 if self.scorer is not None else None)
        self.episodes = ctx.node.inbox(keys.all_episodes, schemas.episode, capacity,
                                       senders=actor_names(cfg))
        self.evals = ctx.node.inbox(keys.eval, schemas.eval, capacity)
        self.weights_tx = ctx.node.publisher(keys.weights)
        self.snapshot_tx = ctx.node.publisher(keys.eval_snapshots, lossless=True)
        self.progress_tx = ctx.node.publisher(keys.progress)
        self.alive = AliveSet(ctx.session, keys)
        saved = ctx.saved_state()
        self.metrics = ctx.metrics("metrics.jsonl", saved["metrics_bytes"] if saved else None)
        self.next_snapshot = self._final_eval_step() and cfg.train.eval_every  # 0: no evaluations
        self.last_snapshot = 0  # the label of the newest snapshot sent
        every = cfg.train.checkpoint_every
        self.next_checkpoint = every if 0 < every < cfg.train.total_steps else 0
        self.checkpoint_seconds: list[float] = []
        self.last_checkpoint: int | None = None  # env step of the newest checkpoint
        self.last_eval_step = 0
        self.last_eval_return: float | None = None
        self.eval_seconds = 0.0  # the eval actor's time spent evaluating, concurrent with training
        self.throughput = Throughput(time.monotonic())
        self.rates = (0.0, 0.0)
        self.first_insert: float | None = None  # throughput counts from the first data ...
        self.finished_at: float | None = None  # ... to the last update
        # seconds spent waiting while training, by WAIT_REASONS: data > 0 means the actors
        # were the bottleneck at times, lambda the ensemble
        self.waits: Counter[str] = Counter()
        # this process's learner thread CPU in training (seconds): the updates and the replay
        # samples, counted from its first update; `cpu_training` is the whole loop's, set when
        # training ends
        self.cpu: Counter[str] = Counter()
        self.cpu_updates = 0
        self.cpu_start: float | None = None
        self.cpu_training: float | None = None
        if saved:
            self._restore(saved)
        ctx.ready()

    @property
    def env_steps(self) -> int:
        return sum(self.inserted.values())

    def counters(self) -> dict[str, Any]:
        return {"env_steps": self.env_steps, "updates": self.learner.updates,
                "inserted": dict(self.inserted), "surplus_dropped": self.surplus,
                "over_share": dict(self.intake.over_share),
                "lambda": self.lam, "lambda_messages": self.lambda_messages,
                "ensemble_models_step": self.scorer_step,
                "lambda_lag": self.lambda_lag.report(), "initial_weights": self.initial_weights,
                "policy_lag": self.lag_sum / max(self.lag_count, 1),
                "waits_s": {k: round(v, 1) for k, v in self.waits.items()}}

    def target_updates(self) -> int:
        return self.rate.target_updates(self.env_steps)

    def _insert_limit(self) -> int:
        """Rows that may enter the replay now: up to the run's total, and no further than the
        next evaluation or checkpoint step until its snapshot or checkpoint is out."""
        return insert_room(self.env_steps, self.ctx.cfg.train.total_steps,
                           (self.next_snapshot, self.next_checkpoint))

    def _insert(self) -> None:
        """Move received rows into the replay, as far as `_insert_limit` allows."""
        for sender, batch in take_rows(self.pending, self._insert_limit()):
            if self.ctx.cfg.recurrent.enabled:  # each env of each actor is a stream of its own
                self.replay.add_batch(batch, stream_of(sender, batch["env_index"], self.ctx.cfg))
            else:
                self.replay.add_batch(batch)
            if self.first_insert is None:
                self.first_insert = time.monotonic()
            n = len(batch["reward"])
            self.inserted[sender] += n
            self.lag_sum += float(policy_lag(self.learner.updates, batch["policy_version"]).sum())
            self.lag_count += n
        if self.env_steps >= self.ctx.cfg.train.total_steps:  # the rest is surplus
            self.surplus += sum(len(b["reward"]) for _, b in self.pending)
            self.pending.clear()

    def _ingest(self) -> None:
        keys = self.ctx.keys
        for msg in self.transitions.drain():
            try:
                arrays = self.intake.take(msg, self.learner.updates, self.inserted[msg.origin])
            except wire.WireError as exc:
                self.ctx.node.drops.drop(keys.transitions(msg.origin), str(exc))
                continue
            if arrays is not None:
                self.pending.append((msg.origin, arrays))
        self._insert()
        pending = sum(len(b["reward"]) for _, b in self.pending)
        for msg in self.lambdas.drain():
            ahead = lambda_ahead(msg.scalars["env_step"], self.env_steps, pending, self.ctx.cfg)
            if ahead:
                self.ctx.node.drops.drop(keys.lam, ahead)
                continue
            self.lambda_messages += 1
            self.lambda_step = max(self.lambda_step, msg.scalars["env_step"])
            self.watchdog.lambda_arrived()
            self.u = msg.scalars["u"]
            if self.lambda_from_ensemble:
                self.lam = msg.scalars["lambda"]
                self.calibration = {k: msg.scalars[k] for k in ("u_lo", "u_hi")
                                    if msg.scalars[k] is not None}
        if self.ensemble_weights is not None:
            for msg in self.ensemble_weights.drain()[-1:]:
                codec.load_module_arrays({"ensemble": self.scorer}, msg.arrays)
                self.scorer_step = msg.scalars["env_step"]
        for msg in self.episodes.drain():
            try:
                check_versions(msg.scalars["policy_version"], self.learner.updates)
            except wire.WireError as exc:
                self.ctx.node.drops.drop(keys.episodes(msg.origin), str(exc))
                continue
            fields = {k: v for k, v in msg.scalars.items() if k not in ("env_step",)}
            self.metrics.write("episode", msg.scalars["env_step"], **fields)
        for msg in self.evals.drain():
            self.last_eval_step = max(self.last_eval_step, msg.scalars["env_step"])
            self.last_eval_return = msg.scalars["mean_return"]
            self.eval_seconds += msg.scalars["seconds"]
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
            if self.learner.updates >= self.target_updates() or self._waits_for_ensemble():
                break
            if self.lambda_from_ensemble and self.env_steps >= cfg.guidance.warmup_steps:
                self.lambda_lag.add(self.env_steps - self.lambda_step)  # in warmup it is exact
            start = time.thread_time()
            if self.cpu_start is None:
                self.cpu_start = start
            sample = self.replay.sample(cfg.sac.batch_size)
            sampled = time.thread_time()
            lam = self._row_lambdas(sample) if self.scorer is not None else self.lam
            weighed = time.thread_time()
            metrics = self.learner.update(to_tensors(sample), lam)
            self.cpu["replay_sample"] += sampled - start
            if self.scorer is not None:
                self.cpu["row_lambdas"] += weighed - sampled
            self.cpu["update"] += time.thread_time() - weighed
            self.cpu_updates += 1
            check_finite_losses(metrics, self.learner.updates)
            done_any = True
            if self.learner.updates % cfg.cluster.weights_every == 0:
                self._publish_weights()
            if self.learner.updates % cfg.train.log_every == 0:
                self._log_update(metrics)
        return done_any

    def _row_lambdas(self, sample: Batch) -> torch.Tensor:
        """Per-row guidance: each sampled row's lambda_i, Eq. 5 of its disagreement under the
        ensemble's newest models (lambda_max for every row until calibrated)."""
        rows = self.schedule.row_lambdas(disagreement(self.scorer, sample), self.calibration)
        self.row_lambda_mean = float(rows.mean())
        if self.calibration:
            self.models_lag.add(self.env_steps - self.scorer_step)
        return torch.from_numpy(rows)

    def _waits_for_ensemble(self) -> bool:
        """Whether the update must wait for the ensemble: its newest lambda_t, or its models."""
        return self._lambda_stale() or self._models_stale()

    def _lambda_stale(self) -> bool:
        """Whether the newest lambda_t is more than `cluster.max_lambda_lag` env steps old."""
        cfg = self.ctx.cfg
        return self.lambda_from_ensemble and lambda_too_old(
            self.env_steps, self.lambda_step, cfg.cluster.max_lambda_lag, cfg.guidance.warmup_steps)

    def _models_stale(self) -> bool:
        """Per-row guidance, calibrated: whether the ensemble's newest models are older than
        `cluster.max_lambda_lag` plus the `cluster.ensemble_weights_every` steps between two
        of them, or none came yet (in the warmup every row gets lambda_max: none are needed)."""
        cl = self.ctx.cfg.cluster
        return self.scorer is not None and bool(self.calibration) and (
            self.scorer_step is None
            or self.env_steps - self.scorer_step > cl.max_lambda_lag + cl.ensemble_weights_every)

    def _log_update(self, metrics: Mapping[str, float]) -> None:
        step = self.env_steps
        values = {"lambda": self.lam, "u": self.u, "updates": self.learner.updates,
                  "policy_lag": self.lag_sum / max(self.lag_count, 1), **self.calibration, **metrics}
        entities = {"guidance/lambda_used": self.lam, "throughput/policy_lag": values["policy_lag"],
                    **update_entities(metrics)}
        if self.row_lambda_mean is not None:
            values["lambda_rows_mean"] = entities["guidance/lambda_rows_mean"] = self.row_lambda_mean
        if self.lambda_from_ensemble:
            values["lambda_lag"] = entities["throughput/lambda_lag"] = self.env_steps - self.lambda_step
        self.metrics.write("step", step, **values)
        self.ctx.telemetry.scalar_rows([(step, entities)])

    def _publish_snapshot(self) -> bool:
        """At an evaluation step with its updates done, send those weights to the eval actor."""
        cfg = self.ctx.cfg
        if not (self.next_snapshot and self.env_steps == self.next_snapshot
                and self.learner.updates >= self.target_updates()):
            return False
        if EVAL_ACTOR not in self.alive.names:
            return False  # the status line says that the run waits for the eval actor
        self.ctx.publish(self.snapshot_tx, self.ctx.schemas.weights,
                         {"policy_version": self.learner.updates, "env_step": self.env_steps},
                         codec.module_arrays(self.policy.modules()))
        self.last_snapshot = self.next_snapshot
        following = self.next_snapshot + cfg.train.eval_every
        self.next_snapshot = following if following <= self._final_eval_step() else 0
        self._insert()
        return True

    def _checkpoint(self) -> bool:
        """At a checkpoint step with its updates done, its snapshot sent and every sent snapshot
        scored (an eval result after the checkpoint would be cut from the metrics on resume),
        write the learner's state."""
        cfg = self.ctx.cfg
        if not (self.next_checkpoint and self.env_steps == self.next_checkpoint
                and self.learner.updates >= self.target_updates()
                and self.next_snapshot != self.env_steps
                and self.last_eval_step >= self.last_snapshot):
            return False
        now = time.monotonic()
        state = checkpoint.capture(
            self, CHECKPOINTED, lag=[self.lag_sum, self.lag_count], lambda_lag=vars(self.lambda_lag),
            models_lag=vars(self.models_lag),
            train_seconds=now - (self.first_insert or now), metrics_bytes=self.metrics.tell())
        self.checkpoint_seconds.append(checkpoint.save(self.ctx.checkpoint_path(), state))
        self.last_checkpoint = self.env_steps
        following = self.next_checkpoint + cfg.train.checkpoint_every
        self.next_checkpoint = following if following < cfg.train.total_steps else 0
        self._insert()
        return True

    def _restore(self, state: dict[str, Any]) -> None:
        self.lag_sum, self.lag_count = state["lag"]
        vars(self.lambda_lag).update(state["lambda_lag"])
        vars(self.models_lag).update(state.get("models_lag", {}))  # none before per-row guidance
        self.first_insert = time.monotonic() - state["train_seconds"]
        checkpoint.restore(self, CHECKPOINTED, state)
        self.intake.known(state["inserted"])
        self.last_checkpoint = self.env_steps
        every, total = self.ctx.cfg.train.checkpoint_every, self.ctx.cfg.train.total_steps
        following = self.env_steps + every
        self.next_checkpoint = following if following < total else 0
        self.ctx.say(f"resumed at env step {self.env_steps}, update {self.learner.updates}")

    def _publish_weights(self) -> None:
        check_finite_weights(codec.module_tensors(self.policy.modules()).items(), self.learner.updates)
        self.ctx.publish(self.weights_tx, self.ctx.schemas.weights,
                         {"policy_version": self.learner.updates, "env_step": self.env_steps},
                         codec.module_arrays(self.policy.modules()))

    def _publish_progress(self, done: bool = False) -> None:
        if self.throughput.update(time.monotonic(), self.env_steps, self.learner.updates):
            self.rates = self.throughput.rates
            self.ctx.telemetry.scalars(self.env_steps, {"throughput/env_steps_per_s": self.rates[0],
                                                        "throughput/updates_per_s": self.rates[1]})
        self.ctx.publish(self.progress_tx, self.ctx.schemas.progress, {
            "env_step": self.env_steps, "updates": self.learner.updates,
            "policy_version": self.learner.updates, "lambda": float(self.lam),
            "env_steps_per_s": float(self.rates[0]), "updates_per_s": float(self.rates[1]),
            "done": done, "inserted": dict(self.inserted),
            **placement_waits(self.waits)})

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

    def run(self) -> int:
        """Serve the run to its end; the exit status: 0 done, 1 failed."""
        ctx = self.ctx
        start = time.monotonic()
        try:
            if not self._serve(start):  # a stop from outside (make down, a signal): resumable
                self._finish(time.monotonic() - start, stopped=ctx.node.stop_reason or "stopped")
            return 0
        except RunFailed as exc:
            self._finish(time.monotonic() - start, failure=str(exc))
            return 1
        finally:
            self.metrics.close()
            ctx.close()

    def _serve(self, start: float) -> bool:
        """Train, evaluate and checkpoint until the run is over (True) or stopped (False)."""
        ctx, cfg = self.ctx, self.ctx.cfg
        last_progress = last_notice = 0.0
        while not ctx.node.stop.is_set():
            self._ingest()
            busy = self._update() | self._publish_snapshot() | self._checkpoint()
            now = time.monotonic()
            self.watchdog.moved(self.env_steps, self.learner.updates)
            if now - last_progress >= cfg.cluster.progress_every_s:
                self.watchdog.check(self.finished_at is None, self._waiting_for())
                self._publish_progress(done=self.finished_at is not None)
                last_progress = now
                if now - last_notice >= WAIT_NOTICE_S:
                    self._status_line()
                    last_notice = now
            if self.finished_at is None and self._finished_training():
                self.finished_at = now
                if self.cpu_start is not None:
                    self.cpu_training = time.thread_time() - self.cpu_start
                self._publish_weights()
                self._publish_progress(done=True)
                ctx.say(f"training done: {self.env_steps} env steps, {self.learner.updates} "
                        f"updates; waiting for the eval at env step {self._final_eval_step()}")
            if run_over(self.finished_at, now, self.last_eval_step, self._final_eval_step()):
                self._finish(now - start)
                return True
            if not busy:
                time.sleep(IDLE_SLEEP_S)
                if self.finished_at is None:  # the seconds slept, however long the sleep was
                    self.waits[wait_reason(self.learner.updates, self.target_updates(),
                                           len(self.pending), self._insert_limit())] += \
                        time.monotonic() - now
        return False

    def _waiting_for(self) -> str:
        """What the learner is waiting for, as a ' | ...' suffix of its status line."""
        cfg = self.ctx.cfg
        waiting = ""
        if not self.inserted:
            waiting = f" | waiting for transitions on {self.ctx.keys.all_transitions}"
        elif self.lambda_from_ensemble and self.lambda_messages == 0:
            waiting = f" | no lambda yet on {self.ctx.keys.lam}"
        elif self._lambda_stale():
            waiting = (f" | waiting for a lambda newer than {self.env_steps - cfg.cluster.max_lambda_lag}"
                       f" env steps (newest: {self.lambda_step})")
        elif self._models_stale():
            waiting = (f" | waiting for the ensemble's models on {self.ctx.keys.ensemble_weights} "
                       f"(newest: env step {self.scorer_step})")
        elif self.next_snapshot and self.env_steps == self.next_snapshot \
                and EVAL_ACTOR not in self.alive.names:
            waiting = f" | waiting for {EVAL_ACTOR} to evaluate env step {self.next_snapshot}"
        elif self.next_checkpoint == self.env_steps and self.last_eval_step < self.last_snapshot:
            waiting = f" | checkpoint waits for the eval of env step {self.last_snapshot}"
        return waiting

    def _cpu_per_update(self) -> dict[str, float] | None:
        """Learner-thread CPU ms per update in training (this process): the update itself, the
        replay sample, and the `rest` of the loop (intake, rate control, weights, logs)."""
        if not self.cpu_updates or self.cpu_start is None:
            return None
        loop = self.cpu_training if self.cpu_training is not None else time.thread_time() - self.cpu_start
        parts = ("update", "replay_sample") + (("row_lambdas",) if self.scorer is not None else ())
        ms = {k: 1e3 * self.cpu[k] / self.cpu_updates for k in parts}
        ms["rest"] = 1e3 * loop / self.cpu_updates - sum(ms.values())
        return ms

    def _status_line(self) -> None:
        cfg = self.ctx.cfg
        self.ctx.say(f"env {self.env_steps}/{cfg.train.total_steps} | upd {self.learner.updates} | "
                     f"{self.rates[0]:.0f} env/s {self.rates[1]:.0f} upd/s | lambda {self.lam:.3f}"
                     f"{self._waiting_for()}")

    def _finish(self, elapsed: float, failure: str | None = None, stopped: str | None = None) -> None:
        """Write the summary (status done; failed with the reason; or stopped, with why) and,
        unless stopped from outside, stop the run."""
        ctx = self.ctx
        training = max((self.finished_at or time.monotonic()) - (self.first_insert or 0.0), 1e-9)
        summary = RunSummary(
            run_id=ctx.cfg.run_id, method=ctx.cfg.method,
            status="failed" if failure else "stopped" if stopped else "done",
            reason=failure or stopped,
            env_steps=self.env_steps, updates=self.learner.updates, wall_seconds=elapsed,
            train_seconds=training, env_steps_per_s=self.env_steps / training,
            updates_per_s=self.learner.updates / training,
            updates_per_env_step=self.rate.ratio(self.env_steps, self.learner.updates),
            last_eval_return=self.last_eval_return, eval_seconds=self.eval_seconds,
            policy_lag=self.lag_sum / max(self.lag_count, 1),
            lambda_lag=self.lambda_lag.report(), max_lambda_lag=ctx.cfg.cluster.max_lambda_lag,
            ensemble_models_lag=self.models_lag.report(),
            initial_weights=self.initial_weights,
            checkpoint_seconds=max(self.checkpoint_seconds, default=None),
            last_checkpoint=self.last_checkpoint,
            learner_idle_fraction=sum(self.waits.values()) / training,
            learner_waits_s={k: round(self.waits[k], 2) for k in WAIT_REASONS},
            learner_cpu_ms_per_update=self._cpu_per_update(),
            dropped_payloads=dict(ctx.node.drops.counts), over_share=dict(self.intake.over_share),
            surplus_transitions=self.surplus, run_dir=str(ctx.run_dir),
            replay_streams=([ring.size for ring in self.replay.streams]
                            if ctx.cfg.recurrent.enabled else UNSET))
        self.metrics.write("summary", self.env_steps, **summary.to_dict())
        if not (failure or stopped):
            policy_file.save(ctx.run_dir, self.learner, ctx.cfg, self.env_steps)
        summary.write(ctx.run_dir)
        if stopped:
            ctx.say(f"stopped at env step {self.env_steps}, update {self.learner.updates}; "
                    + (f"resumable from the checkpoint at env step {self.last_checkpoint}"
                       if self.last_checkpoint else "no checkpoint yet"))
            return
        reason = f"run failed: {failure}" if failure else "run complete"
        ctx.publish(ctx.node.publisher(ctx.keys.control, lossless=True), wire.CONTROL,
                    {"command": "stop", "reason": reason})
        ctx.node.stop_reason = reason
        if failure:
            ctx.say(f"RUN FAILED: {failure}")
