"""Zenoh plumbing shared by the services: client sessions with credentials, bounded validated
inboxes, liveliness, status and control. Inboxes are zenoh channels; each service decodes on its
own thread, and takes a sender's identity from the key, never from the payload.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections import Counter, deque
from typing import Any, Callable

import zenoh

from common.bus import wire
from common.bus.keys import Keys

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
REFUSED = "authentication/TLS refused or router down"  # zenoh says the same for both
MAX_DROP_BUCKETS = 32  # distinct keys counted apart; the rest share one bucket
OTHER_KEYS = "other"
UNKNOWN_SENDER = "unknown-sender"
LOG_BURST, LOG_WINDOW_S = 10, 60.0  # at most LOG_BURST drop notices per window


def client_config(endpoints: list[str], settings: dict[str, Any] | None = None) -> zenoh.Config:
    """A client session connecting only to the given routers, scouting off, with
    `settings` (zenoh config path -> value: a credentials file's content) applied."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps(endpoints))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    for path, value in (settings or {}).items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def open_session(endpoints: list[str], settings: dict[str, Any] | None = None,
                 timeout_s: float = 30.0, router_log: str = "the router's log") -> zenoh.Session:
    """Open a client session, retrying until a router lets it in; says what it waits for and,
    at the timeout, exits with one line naming the router log to look at."""
    deadline = time.monotonic() + timeout_s
    warned = False
    while True:
        try:
            return zenoh.open(client_config(endpoints, settings))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise SystemExit(f"cannot join the zenoh router at {', '.join(endpoints)} after "
                                 f"{timeout_s:.0f}s: {REFUSED} (see {router_log})") from None
            if not warned:
                print(f"waiting for a zenoh router at {', '.join(endpoints)} ...", file=sys.stderr,
                      flush=True)
                warned = True
            time.sleep(0.5)


class DropLog:
    """Counts rejected payloads per key (at most MAX_DROP_BUCKETS keys, then one bucket) and
    prints the first reason for each, at most LOG_BURST lines per LOG_WINDOW_S."""

    def __init__(self, service: str, prefix: str = ""):
        self.service, self.prefix = service, prefix
        self.counts: Counter[str] = Counter()
        self._printed: deque[float] = deque()

    def drop(self, key: str, reason: str, bucket: str | None = None) -> None:
        label = bucket or key.removeprefix(self.prefix)
        if label not in self.counts and len(self.counts) >= MAX_DROP_BUCKETS:
            label = OTHER_KEYS
        self.counts[label] += 1
        if self.counts[label] == 1 and self._may_print():
            print(f"[{self.service}] dropped a payload on {key}: {reason} (further drops in "
                  f"{label!r} are counted, not printed)", file=sys.stderr, flush=True)

    def _may_print(self) -> bool:
        now = time.monotonic()
        while self._printed and now - self._printed[0] > LOG_WINDOW_S:
            self._printed.popleft()
        if len(self._printed) >= LOG_BURST:
            return False
        self._printed.append(now)
        return True

    @property
    def total(self) -> int:
        return sum(self.counts.values())


class AliveSet:
    """Names (`service-instance`) whose liveliness tokens are currently declared in a run."""

    def __init__(self, session: zenoh.Session, keys: Keys):
        self.names: set[str] = set()
        self._sub = session.liveliness().declare_subscriber(keys.all_alive, self._on_sample,
                                                            history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        name = "-".join(str(sample.key_expr).split("/")[-2:])
        if sample.kind == zenoh.SampleKind.PUT:
            self.names.add(name)
        else:
            self.names.discard(name)

    def has_service(self, service: str) -> bool:
        return any(n.startswith(f"{service}-") for n in self.names)

    def close(self) -> None:
        self._sub.undeclare()


class Node:
    """One service instance on the bus: liveliness token, status queryable, control, inboxes."""

    def __init__(self, session: zenoh.Session, keys: Keys, service: str, instance: str,
                 status: Callable[[], dict[str, Any]]):
        self.session, self.keys = session, keys
        self.service, self.instance = service, instance
        self.name = f"{service}-{instance}"
        self.drops = DropLog(self.name, f"{keys.prefix}/")
        self.stop = threading.Event()
        self.stop_reason = ""
        self._status = status
        self._declared: list[Any] = []
        self._declared.append(session.declare_queryable(keys.status(service, instance),
                                                        self._on_status))
        self._declared.append(session.declare_subscriber(keys.control, self._on_control))
        self.token: Any = None

    def announce(self) -> None:
        """Declare the liveliness token: call once every subscription is in place."""
        self.token = self.session.liveliness().declare_token(
            self.keys.alive(self.service, self.instance))

    def _on_status(self, query: zenoh.Query) -> None:
        try:
            body: dict[str, Any] = {"service": self.service, "instance": self.instance,
                                    "ready": self.token is not None}
            if self.token is not None:  # counters exist once the service is set up
                body.update(dropped=dict(self.drops.counts), **self._status())
            query.reply(self.keys.status(self.service, self.instance), json.dumps(body))
        except Exception as exc:  # a status reply must never take the service down
            print(f"[{self.name}] status reply failed: {exc}", file=sys.stderr, flush=True)

    def _on_control(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        try:
            msg = wire.decode(payload, wire.CONTROL)
        except wire.WireError as exc:
            self.drops.drop(str(sample.key_expr), str(exc))
            return
        if msg.scalars["command"] == "stop":
            self.stop_reason = f"stop from {msg.sender}: {msg.scalars['reason']}"
            self.stop.set()

    def inbox(self, key: str, schema: wire.Schema, capacity: int, latest_only: bool = False,
              senders: set[str] | None = None) -> "Inbox":
        """Subscribe `key` into a bounded queue; decoded, validated messages are read with
        `Inbox.drain()`. `senders`: the only last key segments accepted (e.g. actor names)."""
        box = Inbox(self, key, schema, capacity, latest_only, senders)
        self._declared.append(box.subscriber)
        return box

    def publisher(self, key: str, lossless: bool = False) -> zenoh.Publisher:
        """A publisher on `key`; `lossless` ones block on a full queue instead of dropping."""
        if lossless:
            pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                 reliability=zenoh.Reliability.RELIABLE)
        else:
            pub = self.session.declare_publisher(key)
        self._declared.append(pub)
        return pub

    def close(self) -> None:
        if self.token is not None:
            self.token.undeclare()
        for entity in self._declared:
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass


class Inbox:
    """A subscription into zenoh's bounded queue: a FifoChannel (full: zenoh holds back further
    samples, the publisher's back-pressure) or, `latest_only`, a RingChannel (full: the oldest
    goes). The service's thread decodes and validates; the sender is the key's last segment."""

    def __init__(self, node: Node, key: str, schema: wire.Schema, capacity: int,
                 latest_only: bool, senders: set[str] | None):
        self.node, self.schema, self.latest_only, self.senders = node, schema, latest_only, senders
        handler = (zenoh.handlers.RingChannel(capacity) if latest_only
                   else zenoh.handlers.FifoChannel(capacity))
        self.subscriber = node.session.declare_subscriber(key, handler)

    def close(self) -> None:
        """Stop receiving (the service needs no more of this key)."""
        try:
            self.subscriber.undeclare()
        except zenoh.ZError:
            pass

    def drain(self, limit: int | None = None) -> list[wire.Message]:
        """Valid messages received since the last call (only the newest if `latest_only`)."""
        out: list[wire.Message] = []
        while limit is None or len(out) < limit:
            sample = self.subscriber.try_recv()
            if sample is None:
                break
            key = str(sample.key_expr)
            origin = key.rsplit("/", 1)[-1]
            if self.senders is not None and origin not in self.senders:
                self.node.drops.drop(key, "not a sender of this run", UNKNOWN_SENDER)
                continue
            try:
                message = wire.decode(sample.payload.to_bytes(), self.schema)
            except wire.WireError as exc:
                self.node.drops.drop(key, str(exc))
                continue
            message.origin = origin
            out.append(message)
        return out[-1:] if self.latest_only else out
