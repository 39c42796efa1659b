"""The ensemble service: scores every incoming transition with the disagreement u_t of the N
forward models (paper Eq. 4), trains them on its own replay (one step per transition, as in
Algorithm 1), calibrates over the warmup and publishes lambda_t with u_t, u_lo, u_hi.

Its count of transitions is the run's env-step count (the learner bounds the lag between the
two): rows scored plus rows that never reached it, which each batch's `seq` (its sender's row
offset) reveals. An ensemble (re)started mid-run thus joins at the count its first batches
imply; with no calibration of its own it then calibrates over a fresh warmup of W steps from there.
In a silence on the transitions key it sends its newest lambda_t again, so that one lost on the
way (a router restart) cannot leave the learner waiting for it.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Iterator
from typing import Any

import numpy as np

from common.algo.guidance import Schedule
from common.bus import codec
from common.bus.intake import Intake, actor_names, version_slack
from common.bus.wire import Message, WireError
from common.run import builder, checkpoint
from common.telemetry.recorder import guidance_entities
from services.context import WAIT_NOTICE_S, ServiceContext


def score_rows(u_batch: np.ndarray, env_step: int, total_steps: int, warmup_origin: int,
               schedule: Schedule) -> Iterator[tuple[int, float, float]]:
    """(env step, u_t, lambda_t) of each row of a batch to score, in order, from `env_step`;
    rows past the run's `total_steps` are not scored. The schedule's warmup counts from
    `warmup_origin`. Lazy: the schedule sees row t only once row t - 1 has been handled."""
    for u in u_batch[:max(total_steps - env_step, 0)]:
        u = float(u)
        yield env_step, u, schedule(env_step - warmup_origin, u)
        env_step += 1


def missed_rows(seen: Counter[str], sender: str, seq: int, rows: int) -> int:
    """Rows of `sender` before this batch (row offset `seq`, `rows` long) that never reached
    this process, given the `seen` count per sender, which it then advances past the batch.
    A restarted actor may number from below `seen`: nothing is missed then."""
    missed = max(seq - seen[sender], 0)
    seen[sender] = seq + rows
    return missed


def rewind(env_step: int, learner_step: int, inserted: dict[str, int]
           ) -> tuple[int, Counter[str]] | None:
    """The env-step count and per-actor rows seen to go on from when this process is ahead of
    the learner it joins (the learner resumed from an older checkpoint than this process's,
    and its actors send the rows from its count again); None when it is not ahead. The
    models keep what they learned from the rows sent again: they train on them twice."""
    if env_step <= learner_step:
        return None
    return learner_step, Counter(inserted)


LOST_AFTER_S = 2.0  # silence on the transitions key after which missing rows count as lost
RESEND_EVERY_S = 2.0  # in a silence this long, the newest lambda_t (and models) go out again


def lost_rows(learner_steps: int, env_step: int, max_lambda_lag: int, quiet_s: float) -> int:
    """How many rows the learner took that never reached this process: the learner's lead once
    it is beyond the lambda lag it accepts and no transition has come for LOST_AFTER_S; else 0
    (rows still on their way)."""
    lead = learner_steps - env_step
    return lead if lead > max_lambda_lag and quiet_s >= LOST_AFTER_S else 0


def resend_due(last_sent: float | None, last_transitions: float, now: float) -> bool:
    """Whether the newest lambda_t goes out again: one went out before, and neither a
    transition came nor anything was sent for RESEND_EVERY_S."""
    return last_sent is not None and now - max(last_transitions, last_sent) >= RESEND_EVERY_S


# What an ensemble checkpoint holds
CHECKPOINTED = checkpoint.Declared(components=("ensemble", "schedule", "onsets"),
                                   values=("env_step", "warmup_origin", "last"), counters=("seen",))


class EnsembleService:
    def __init__(self, argv: list[str] | None = None):
        self.env_step = 0
        self.seen: Counter[str] = Counter()  # per actor: rows scored or known to be missed
        self.learner: dict[str, Any] | None = None  # the learner's newest progress
        self.scored = 0  # rows this process scored since it started
        self.warmup_origin = 0  # where this process's warmup started (0, or where it joined)
        self.joined = False
        self.last: dict[str, Any] = {}
        self.ctx = ServiceContext("ensemble", argv, __doc__ or "", self.counters)
        ctx, cfg = self.ctx, self.ctx.cfg
        self.version_slack = version_slack(cfg)
        builder.seed_process(cfg.train.seed, cfg.train.torch_threads)
        self.ensemble = builder.make_ensemble(cfg)
        self.schedule = builder.make_schedule(cfg)
        self.onsets = builder.make_onset_profile(cfg)  # blind spells: u_t, lambda_t at onsets
        saved = ctx.saved_state()
        if saved:
            self._restore(saved)
        capacity = cfg.cluster.inbox_capacity
        self.intake = Intake(cfg)
        self.transitions = ctx.node.inbox(ctx.keys.all_transitions, ctx.schemas.transitions,
                                          capacity, senders=actor_names(cfg))
        self.progress = ctx.node.inbox(ctx.keys.progress, ctx.schemas.progress, capacity)
        self.latest_progress = ctx.node.inbox(ctx.keys.progress, ctx.schemas.progress, capacity,
                                              latest_only=True)
        self.last_transitions = time.monotonic()
        self.lambda_tx = ctx.node.publisher(ctx.keys.lam)
        # per-row guidance: the learner scores its minibatch rows with these models
        self.weights_tx = ctx.node.publisher(ctx.keys.ensemble_weights) \
            if self.schedule.per_row else None
        self.weights_step: int | None = None  # env step of the newest models sent
        self.last_sent: float | None = None  # when lambda_t last went out (None: never)
        ctx.ready()

    def counters(self) -> dict[str, Any]:
        return {"env_steps": self.env_step, "updates": self.ensemble.updates,
                "over_share": dict(self.intake.over_share), **self.last}

    def _score(self, arrays: dict[str, Any], sender: str) -> None:
        ctx, cfg = self.ctx, self.ctx.cfg
        u_batch = self.ensemble.observe(arrays)
        logged: list[tuple[int, dict[str, float]]] = []
        # the surplus of the run is not scored; the last lambda still goes out
        for row, (t, u, lam) in enumerate(score_rows(u_batch, self.env_step, cfg.train.total_steps,
                                                     self.warmup_origin, self.schedule)):
            if self.onsets is not None:
                self.onsets.add(f"{sender}/{arrays['env_index'][row]}", bool(arrays["blind"][row]),
                                u, lam, counted=t - self.warmup_origin >= cfg.guidance.warmup_steps)
            calib = self.schedule.calibration()
            self.ensemble.train_step()
            logged.append((self.env_step, guidance_entities(lam, u, calib)))
            self.last = {"lambda": lam, "u": u, "u_lo": calib.get("u_lo"), "u_hi": calib.get("u_hi")}
            self.env_step += 1
            self.scored += 1
            every = cfg.train.checkpoint_every
            if every and self.env_step % every == 0 and self.env_step < cfg.train.total_steps:
                self._checkpoint()
        ctx.telemetry.scalar_rows(logged)
        self._publish_weights()
        self._publish_lambda()

    def _publish_weights(self, again: bool = False) -> None:
        """Under per-row guidance, send the forward models when none went out from this
        process yet, `cluster.ensemble_weights_every` env steps have been scored since, or
        `again` (the newest are sent once more)."""
        every = self.ctx.cfg.cluster.ensemble_weights_every
        if self.weights_tx is None or (not again and self.weights_step is not None
                                       and self.env_step - self.weights_step < every):
            return
        self.ctx.publish(self.weights_tx, self.ctx.schemas.ensemble_weights,
                         {"env_step": self.env_step, "updates": self.ensemble.updates},
                         codec.module_arrays({"ensemble": self.ensemble.model}))
        self.weights_step = self.env_step

    def _checkpoint(self) -> None:
        """Models, replay, calibration and counts, written atomically."""
        checkpoint.save(self.ctx.checkpoint_path(), checkpoint.capture(self, CHECKPOINTED))

    def _restore(self, state: dict[str, Any]) -> None:
        checkpoint.restore(self, CHECKPOINTED, state)
        self.ctx.say(f"resumed at env step {self.env_step}")

    def _publish_lambda(self) -> None:
        calibrated = bool(self.schedule.calibration()) or not self.schedule.needs_disagreement
        self.ctx.publish(self.lambda_tx, self.ctx.schemas.lam, {
            "env_step": self.env_step, "calibrated": calibrated, **self.last})
        self.last_sent = time.monotonic()

    def _resend_in_silence(self) -> None:
        """Send the newest lambda_t (and, under per-row guidance, the models) again after
        RESEND_EVERY_S with no transition and nothing sent. What a router restart drops is
        gone: a learner waiting for this lambda_t holds its actors back, so no transition
        would come to make this process send another."""
        if not resend_due(self.last_sent, self.last_transitions, time.monotonic()):
            return
        self._publish_weights(again=True)
        self._publish_lambda()

    def _join(self) -> bool:
        """Wait for the learner's first progress message before scoring anything, and count each
        actor's share from what the learner has taken from it (a restart too); False until
        one has come."""
        progress = self.progress.drain(limit=1)
        if not progress:
            return False
        self.progress.close()
        self.learner = progress[0].scalars  # until the latest-progress inbox has a newer one
        inserted = {k: v for k, v in progress[0].scalars["inserted"].items()
                    if k in actor_names(self.ctx.cfg)}
        self.intake.known(inserted)
        rewound = rewind(self.env_step, progress[0].scalars["env_step"], inserted)
        if rewound is not None:
            self.ctx.say(f"the learner resumed from env step {rewound[0]}, before this process's "
                         f"{self.env_step}: counting from there (the actors number their rows from the "
                         "learner's counts)")
            self.env_step, self.seen = rewound
        self.joined = True
        return True

    def _read_progress(self) -> None:
        """Keep the learner's newest progress: its counts bound what a batch may claim."""
        latest = self.latest_progress.drain()
        if latest:
            self.learner = latest[-1].scalars

    def _learner_view(self, sender: str) -> tuple[int | None, int | None]:
        """The newest policy version a row may carry and the learner's count of `sender`'s
        rows, as far as this process knows (the learner's progress is a moment old: the version
        gets the slack of the rows in flight)."""
        if self.learner is None:
            return None, None
        return (self.learner["policy_version"] + self.version_slack,
                self.learner["inserted"].get(sender, 0))

    def _account(self, msg: Message) -> None:
        """Count the rows before `msg` that never came here: all of a sender's earlier rows when
        this process joined a run under way, or those lost on the way."""
        missed = missed_rows(self.seen, msg.origin, msg.scalars["seq"], len(msg.arrays["reward"]))
        if missed:
            self._go_on_at(self.env_step + missed, f"{missed} rows of {msg.origin} before row "
                                                   f"{msg.scalars['seq']} never came here")

    def _skip_lost_transitions(self) -> None:
        """Go on from the learner's env-step count when it is ahead by more than the lambda lag
        the learner accepts and no transition has come for LOST_AFTER_S: those rows were lost
        (a router restart drops what is in flight) or sent before this process started, and
        the learner, with the actors waiting for it, would wait for a lambda this recent
        forever."""
        if self.learner is None:
            return
        learner_steps = self.learner["env_step"]
        lost = lost_rows(learner_steps, self.env_step, self.ctx.cfg.cluster.max_lambda_lag,
                         time.monotonic() - self.last_transitions)
        if lost:
            for actor, count in self.learner["inserted"].items():
                if actor in actor_names(self.ctx.cfg):
                    self.intake.known({actor: count})
                    self.seen[actor] = max(self.seen[actor], count)
            self._go_on_at(learner_steps, f"{lost} transitions the learner took never came "
                                          f"here in {LOST_AFTER_S:.0f} s of quiet")

    def _go_on_at(self, env_step: int, why: str) -> None:
        """Jump the env-step count over rows that will never be scored here. The first jump of
        a process that has scored nothing is its join: with no calibration of its own, its
        warmup starts there."""
        self.env_step = env_step
        if self.scored == 0:
            if not self.schedule.calibration():
                self.warmup_origin = env_step
                self.last = {"lambda": self.ctx.cfg.guidance.lambda_max, "u": None,
                             "u_lo": None, "u_hi": None}
            self.ctx.say(f"joining the run at env step {env_step} ({why})")
        else:
            self.ctx.say(f"{why}: going on at env step {env_step}")
        self._publish_lambda()  # the learner waits for a lambda this recent before it goes on

    def run(self) -> None:
        ctx = self.ctx
        notice = time.monotonic()
        try:
            while not ctx.node.stop.is_set():
                if not self.joined and not self._join():
                    notice = self._idle(notice, f"the learner's progress on {ctx.keys.progress}")
                    continue
                messages = self.transitions.drain(limit=4)
                if messages:
                    self.last_transitions = time.monotonic()
                self._read_progress()
                for msg in messages:
                    try:  # the learner's checks, against what the learner last said
                        arrays = self.intake.take(msg, *self._learner_view(msg.origin))
                    except WireError as exc:
                        ctx.node.drops.drop(ctx.keys.transitions(msg.origin), str(exc))
                        continue
                    self._account(msg)
                    if arrays is not None:
                        self._score(arrays, msg.origin)
                if not messages:
                    self._read_progress()
                    self._skip_lost_transitions()
                    self._resend_in_silence()
                    if self.env_step == 0:
                        notice = self._idle(notice, f"transitions on {ctx.keys.all_transitions}")
                    else:
                        time.sleep(0.002)
        finally:
            if self.onsets is not None:
                self.onsets.write(ctx.run_dir)
            ctx.close()

    def _idle(self, notice: float, what: str) -> float:
        time.sleep(0.002)
        if time.monotonic() - notice > WAIT_NOTICE_S:
            self.ctx.say(f"waiting for {what}")
            return time.monotonic()
        return notice
