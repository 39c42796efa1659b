"""Zenoh plumbing shared by the services: sessions, validated inboxes, liveliness, status and
control. Subscriber callbacks only queue raw bytes; each service decodes on its own thread.
"""

from __future__ import annotations

import json
import queue
import sys
import threading
import time
from collections import Counter
from typing import Any, Callable

import msgpack
import zenoh

from common import wire
from common.keys import Keys

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def client_config(endpoints: list[str]) -> zenoh.Config:
    """A client session connecting only to the given routers, multicast scouting off."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps(endpoints))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def open_session(endpoints: list[str], timeout_s: float = 30.0) -> zenoh.Session:
    """Open a client session, retrying until a router answers; says what it waits for."""
    deadline = time.monotonic() + timeout_s
    warned = False
    while True:
        try:
            return zenoh.open(client_config(endpoints))
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                raise SystemExit(f"no zenoh router at {', '.join(endpoints)} after {timeout_s:.0f}s: "
                                 f"{exc}") from None
            if not warned:
                print(f"waiting for a zenoh router at {', '.join(endpoints)} ...", file=sys.stderr,
                      flush=True)
                warned = True
            time.sleep(0.5)


class DropLog:
    """Counts rejected payloads per sender and prints the first reason for each sender once."""

    def __init__(self, service: str):
        self.service = service
        self.counts: Counter[str] = Counter()

    def drop(self, sender: str, key: str, reason: str) -> None:
        self.counts[sender] += 1
        if self.counts[sender] == 1:
            print(f"[{self.service}] dropped a payload from {sender} on {key}: {reason} "
                  "(further drops from this sender are counted, not printed)",
                  file=sys.stderr, flush=True)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def sender_of(payload: bytes, key: str) -> str:
    """Best-effort sender label of a payload (its `sender` field, else the key)."""
    try:
        raw = msgpack.unpackb(payload, raw=False)
        if isinstance(raw, dict) and isinstance(raw.get("sender"), str):
            return raw["sender"]
    except Exception:
        pass
    return f"?@{key}"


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
        self.drops = DropLog(self.name)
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
            self.drops.drop(sender_of(payload, str(sample.key_expr)), str(sample.key_expr), str(exc))
            return
        if msg.scalars["command"] == "stop":
            self.stop_reason = f"stop from {msg.sender}: {msg.scalars['reason']}"
            self.stop.set()

    def inbox(self, key: str, schema: wire.Schema, latest_only: bool = False) -> "Inbox":
        """Subscribe `key`; decoded, validated messages are read with `Inbox.drain()`."""
        box = Inbox(self, schema, latest_only)
        box.subscriber = self.session.declare_subscriber(key, box.on_sample)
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
    """Raw payloads queued by zenoh's thread, decoded and validated by the service's thread."""

    def __init__(self, node: Node, schema: wire.Schema, latest_only: bool):
        self.node, self.schema, self.latest_only = node, schema, latest_only
        self.queue: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        self.subscriber: Any = None

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.queue.put((str(sample.key_expr), sample.payload.to_bytes()))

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
            try:
                key, payload = self.queue.get_nowait()
            except queue.Empty:
                break
            try:
                out.append(wire.decode(payload, self.schema))
            except wire.WireError as exc:
                self.node.drops.drop(sender_of(payload, key), key, str(exc))
        return out[-1:] if self.latest_only else out
