"""Transition batches as every receiver accepts them, the learner and the ensemble alike: from
the run's own actors' keys only (the inbox), within the schema's bounds (common.bus.wire), with
no policy version newer than the learner's, row offsets that only move forward per sender, and
no more from one actor than its share of the run's step budget. A batch that fails is dropped,
and the caller counts it with its reason."""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np

from common.bus.bounds import actor_share
from common.bus.wire import Message, WireError
from common.config import RunConfig


def actor_names(cfg: RunConfig) -> set[str]:
    """The train actors' names, the last segment of their transitions and episodes keys."""
    return {f"actor-{i}" for i in range(cfg.cluster.actors)}


def rows_in_flight(cfg: RunConfig) -> int:
    """The most rows of one actor that can be on their way to a receiver, not yet counted by
    the learner: an actor runs at most `actor_lead` env steps ahead of what the learner has
    consumed, plus the batch it is filling."""
    return cfg.cluster.actor_lead + cfg.cluster.publish_every


def version_slack(cfg: RunConfig) -> int:
    """The updates the learner can make past what its latest progress said, on the rows in
    flight: how far ahead of that a row's policy version may be, for a receiver (the
    ensemble) that knows the learner's count only from its progress messages."""
    return math.ceil(cfg.train.updates_per_step * cfg.cluster.actors * rows_in_flight(cfg))


def check_versions(versions: Any, newest: int | None) -> None:
    """WireError when a row claims a policy version the learner has not published: only the
    learner's weights (its own key) carry versions, so no actor acted with it."""
    if newest is not None and int(np.max(versions)) > newest:
        raise WireError(f"policy_version {int(np.max(versions))} is ahead of the learner's {newest}")


class Intake:
    """Counts each actor's rows, refuses replays, and cuts what goes beyond its share
    (counted in `over_share`).

    A sender's rows are numbered (`seq`, the batch's first row) and must come in order: a batch
    that starts before the end of the sender's previous one repeats rows already taken and is
    refused. The one exception is said explicitly: the first batch of an actor process
    (`first_batch`) may start lower, because a restarted actor numbers from the learner's count of
    its rows; it may not start below that count less the rows that can have been in flight
    when its predecessor died. Nor may a batch start further ahead of the sender's rows known
    here (its last batch, or the learner's count of its rows) than twice the rows in flight:
    once for the rows that can be lost on the way (a router restart), once for a learner's
    count a moment old. A forged jump would make the sender's real rows look like replays."""

    def __init__(self, cfg: RunConfig, received: dict[str, int] | None = None):
        self.share = actor_share(cfg)
        self.in_flight = rows_in_flight(cfg)
        self.received: Counter[str] = Counter()
        self.next_row: Counter[str] = Counter()  # per sender: where its next batch starts
        self.over_share: Counter[str] = Counter()
        self.known(received or {})

    def known(self, rows: dict[str, int]) -> None:
        """Take the learner's counts of each sender's rows (a resume, or a receiver joining a
        run under way): what it had counts against the sender's share. Row order is learned
        from the batches themselves: some sent before the count may still be on their way."""
        for sender, count in rows.items():
            self.received[sender] = max(self.received[sender], count)

    def take(self, msg: Message, newest: int | None = None,
             learner_rows: int | None = None) -> dict[str, np.ndarray] | None:
        """The rows of `msg` within its sender's share (None: none are). WireError when they
        claim a policy version newer than `newest` (the learner's, as far as known), or repeat
        rows already taken other than as a restart from `learner_rows` (the learner's count
        of this sender's rows, as far as known)."""
        arrays: dict[str, Any] = msg.arrays
        check_versions(arrays["policy_version"], newest)
        seq, n = msg.scalars["seq"], len(arrays["reward"])
        expected = self.next_row[msg.origin]
        if seq < expected:
            if not msg.scalars["first_batch"]:
                raise WireError(f"rows {seq}..{seq + n - 1} repeat rows already taken (the next "
                                f"is row {expected}): a replay")
            floor = (learner_rows or 0) - self.in_flight
            if seq < floor:
                raise WireError(f"a restart at row {seq}, below the learner's count of this "
                                f"actor's rows less those that can be in flight ({floor})")
        elif seq > max(expected, learner_rows or 0) + 2 * self.in_flight:
            known = max(expected, learner_rows or 0)
            raise WireError(f"rows from {seq} jump ahead of row {known} by more than twice the "
                            f"{self.in_flight} rows that can be in flight")
        self.next_row[msg.origin] = seq + n
        room = self.share - self.received[msg.origin]
        if n > room:
            self.over_share[msg.origin] += n - max(room, 0)
            if room <= 0:
                return None
            arrays, n = {k: v[:room] for k, v in arrays.items()}, room
        self.received[msg.origin] += n
        return arrays
