"""The actor service: steps occluded highway-env instances with the alternating-actor protocol
and publishes column batches of transitions; role `eval` scores the deterministic control
actor on each of the learner's evaluation snapshots, in order, labelled with the snapshot's
env step and policy version.

A train actor starts from the learner's initial weights (the same seed builds the same
networks), adopts the newest weights it has received, tags each transition with that policy
version, and pauses while it is more than `cluster.actor_lead` steps ahead of the learner.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import asdict
from typing import Any

import numpy as np

from common.algo.rate import UpdateRatio
from common.bus.bounds import actor_share
from common.bus.session import AliveSet
from common.bus.wire import Message
from common.run import builder
from common.run.acting import EnvLoop, EvalResult, evaluate
from common.run.priority import lower_priority
from common.telemetry.recorder import eval_entities
from common.telemetry.scene import scene_logger
from services.context import WAIT_NOTICE_S, ServiceContext, load_policy_weights


def ahead_of_learner(rate: UpdateRatio, progress: dict[str, Any], sent: int, name: str,
                     lead: int) -> bool:
    """Rate control: this actor's steps not yet acknowledged in the learner's `progress`, or
    the learner's unconsumed backlog, exceed the lead."""
    in_flight = sent - progress["inserted"].get(name, 0)
    backlog = rate.backlog(progress["env_step"], progress["updates"])
    return in_flight > lead or backlog > lead


def newest_weights(messages: list[Message], version: int) -> Message | None:
    """The weights message of the highest policy version above `version`; None if none is."""
    newer = [m for m in messages if m.scalars["policy_version"] > version]
    return max(newer, key=lambda m: m.scalars["policy_version"], default=None)


def eval_message(snapshot: dict[str, Any], result: EvalResult, seconds: float
                 ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The scalars and arrays of an eval message: `result`, labelled with the env step and
    policy version of the snapshot it scored."""
    fields = asdict(result)
    returns = np.asarray(fields.pop("returns"), dtype=np.float64)
    return ({"env_step": snapshot["env_step"], "policy_version": snapshot["policy_version"],
             "seconds": seconds, **fields}, {"returns": returns})


LATEST = 2  # ring size of the latest-only inboxes (weights, progress)


class ActorService:
    def __init__(self, argv: list[str] | None = None):
        self.sent = 0
        self.published = False  # whether this process has sent a batch yet
        self.sending = False
        self.episodes = 0
        self.evals_done = 0
        self.paused_s = 0.0
        self.progress: dict[str, Any] | None = None
        self.ctx = ServiceContext("actor", argv, __doc__ or "", self.counters,
                                  extra_args=lambda p: p.add_argument(
                                      "--role", choices=["train", "eval"], default="train"))
        ctx, cfg = self.ctx, self.ctx.cfg
        self.role = ctx.args.role
        self.rate = UpdateRatio.of(cfg)
        builder.seed_process(cfg.train.seed, cfg.train.torch_threads)
        self.policy = builder.make_initial_policy(cfg)
        if self.role == "train":
            index = int(ctx.instance) if ctx.instance.isdigit() else zlib.crc32(ctx.instance.encode()) % 997
            builder.seed_actor_noise(cfg, index)
            self.weights = ctx.node.inbox(ctx.keys.weights, ctx.schemas.weights, LATEST,
                                          latest_only=True)
            self.progress_in = ctx.node.inbox(ctx.keys.progress, ctx.schemas.progress, LATEST,
                                              latest_only=True)
            self.share = actor_share(cfg)
            self.alive = AliveSet(ctx.session, ctx.keys)
            self.loops = [EnvLoop(builder.make_actor_env(cfg, index, e), self.policy, cfg)
                          for e in range(cfg.cluster.envs_per_actor)]
            self.tx = ctx.node.publisher(ctx.keys.transitions(ctx.name), lossless=True)
            self.episode_tx = ctx.node.publisher(ctx.keys.episodes(ctx.name), lossless=True)
        else:
            # every snapshot of the run fits: the learner's lossless puts never wait on this one
            evals = cfg.train.total_steps // cfg.train.eval_every + 1
            self.snapshots = ctx.node.inbox(ctx.keys.eval_snapshots, ctx.schemas.weights,
                                            max(cfg.cluster.inbox_capacity, evals))
            self.eval_envs = builder.make_eval_envs(cfg)
            self.scene = scene_logger(cfg, ctx.telemetry)
            self.eval_tx = ctx.node.publisher(ctx.keys.eval, lossless=True)
        ctx.ready()

    def counters(self) -> dict[str, Any]:
        return {"role": self.role, "sent": self.sent, "episodes": self.episodes,
                "evals": self.evals_done, "policy_version": self.policy.version,
                "paused_s": round(self.paused_s, 1)}

    def _poll(self) -> None:
        newest = newest_weights(self.weights.drain(), self.policy.version)
        if newest is not None:
            load_policy_weights(self.policy, newest.arrays, newest.scalars["policy_version"])
        for msg in self.progress_in.drain():
            if self.progress is None and self.sent == 0:
                # a restarted actor: what the learner took from this name before counts as sent
                self.sent = msg.scalars["inserted"].get(self.ctx.name, 0)
            self.progress = msg.scalars

    def _learner_done(self) -> bool:
        return bool(self.progress and self.progress["done"])

    def _acked(self) -> int:
        return self.progress["inserted"].get(self.ctx.name, 0) if self.progress else 0

    def _global_step(self, pending: int) -> int:
        """This actor's estimate of the global env-step count of its newest transition."""
        learner_steps = self.progress["env_step"] if self.progress else 0
        return learner_steps + self.sent - self._acked() + pending

    def _missing(self) -> str | None:
        """What the run still lacks before this actor may send (nothing sent is then lost)."""
        if self.progress is None:
            return f"the learner's progress on {self.ctx.keys.progress}"
        if self.ctx.cfg.ensemble.enabled and not self.alive.has_service("ensemble"):
            return f"an ensemble service on {self.ctx.keys.all_alive}"
        return None

    def _too_far_ahead(self) -> bool:
        """Rate control: in-flight steps or the learner's unconsumed backlog exceed the lead."""
        return ahead_of_learner(self.rate, self.progress, self.sent, self.ctx.name,
                                self.ctx.cfg.cluster.actor_lead)

    def run(self) -> None:
        lower_priority(self.ctx.cfg.cluster.actor_niceness)
        try:
            self._run_train() if self.role == "train" else self._run_eval()
        finally:
            self.ctx.close()

    def _wait(self, what: str, last_notice: float) -> float:
        time.sleep(0.005)
        self.paused_s += 0.005
        if time.monotonic() - last_notice > WAIT_NOTICE_S:
            self.ctx.say(f"waiting for {what}")
            return time.monotonic()
        return last_notice

    def _run_train(self) -> None:
        ctx, cfg = self.ctx, self.ctx.cfg
        pending: list[dict[str, Any]] = []
        notice = time.monotonic()
        while not ctx.node.stop.is_set() and not self._learner_done():
            self._poll()
            if self.progress and self.progress["env_step"] >= cfg.train.total_steps:
                break
            missing = self._missing() if not self.sending else None
            if missing:
                notice = self._wait(missing, notice)
                continue
            self.sending = True  # the run has what it needs; a restarted actor checks again
            if self.sent >= self.share:
                notice = self._wait(f"the run's end (this actor sent its share, {self.share} "
                                    "steps)", notice)
                continue
            if self._too_far_ahead():
                notice = self._wait(f"the learner to catch up ({ctx.keys.progress})", notice)
                continue
            for env_index, loop in enumerate(self.loops):
                guided = loop.guiding_turn()
                transition, finished = loop.step()
                transition["policy_version"] = self.policy.version
                transition["guided_step"] = guided
                transition["env_index"] = env_index  # carried by recurrent methods only
                pending.append(transition)
                if finished is not None:
                    self.episodes += 1
                    step = self._global_step(len(pending))
                    ctx.publish(self.episode_tx, ctx.schemas.episode,
                                {"env_step": step, "policy_version": self.policy.version,
                                 **asdict(finished)})
                    ctx.telemetry.scalars(step, {
                        f"returns/episode/{ctx.name}": finished.episode_return,
                        f"episodes/crashed/{ctx.name}": float(finished.crashed)})
            if len(pending) >= cfg.cluster.publish_every:
                self._publish(pending)
                pending = []
        for loop in self.loops:
            loop.env.close()

    def _publish(self, rows: list[dict[str, Any]]) -> None:
        ctx = self.ctx
        schema = ctx.schemas.transitions
        columns = {name: np.stack([np.asarray(r[name]) for r in rows]).astype(spec.dtype)
                   for name, spec in schema.arrays.items()}
        ctx.publish(self.tx, schema, {"seq": self.sent, "first_batch": not self.published}, columns)
        self.sent += len(rows)
        self.published = True

    def _run_eval(self) -> None:
        """Score each evaluation snapshot in the order the learner sent them."""
        ctx, cfg = self.ctx, self.ctx.cfg
        every, total = cfg.train.eval_every, cfg.train.total_steps
        last_label, notice = (total // every) * every, time.monotonic()
        label = 0
        while not ctx.node.stop.is_set() and label < last_label:
            snapshot = self.snapshots.drain(limit=1)
            if not snapshot:
                notice = self._wait(f"the snapshot of env step {label + every} on "
                                    f"{ctx.keys.eval_snapshots}", notice)
                continue
            label, version = snapshot[0].scalars["env_step"], snapshot[0].scalars["policy_version"]
            load_policy_weights(self.policy, snapshot[0].arrays, version)
            started = time.monotonic()
            result = evaluate(self.policy, self.eval_envs, cfg, builder.eval_base_seed(cfg),
                              self.scene, label=label)
            ctx.publish(self.eval_tx, ctx.schemas.eval,
                        *eval_message(snapshot[0].scalars, result, time.monotonic() - started))
            ctx.telemetry.scalars(label, eval_entities(result))
            ctx.say(f"eval at env step {label}: return {result.mean_return:.1f}, "
                    f"collisions {result.collision_rate:.0%} (policy v{version})")
            self.evals_done += 1
        for env in self.eval_envs:
            env.close()
