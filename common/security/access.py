"""Who may do what on a run's bus: zenoh `access_control` rules, default deny, one role per
service instance, written out from the keys each service uses (common/bus/keys.py).

zenoh 1.10 cannot put the client's name into a rule, so every actor instance gets its own rules.
A client filters on its router's side: `ingress` is what it sends, `egress` what it is sent.
A declared publisher also needs the router's subscriber declarations (`declare_subscriber`
egress), or it sends nothing (measured on zenoh 1.10.2); those may be wildcards (the learner's
`transitions/*`), so every client may learn of any subscription within the run's prefix.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

from common.bus.keys import Keys
from common.config import RunConfig

LAUNCHER = "cluster"  # the launcher's own session: progress line, status, the final stop


def principals(cfg: RunConfig) -> list[str]:
    """Every bus identity of a run: the launcher and each service instance (`service-instance`)."""
    names = [LAUNCHER, "learner-0"]
    if cfg.ensemble.enabled:
        names.append("ensemble-0")
    names += [f"actor-{i}" for i in range(cfg.cluster.actors)]
    if cfg.cluster.eval_actor and cfg.train.eval_episodes:
        names.append("actor-eval")
    return names


class Grants:
    """(flow, message) -> key expressions, for one principal."""

    def __init__(self) -> None:
        self.rules: dict[tuple[str, str], list[str]] = defaultdict(list)

    def add(self, flow: str, messages: tuple[str, ...], keys: tuple[str, ...]) -> None:
        for message in messages:
            self.rules[(flow, message)].extend(k for k in keys if k not in self.rules[(flow, message)])

    def publish(self, *keys: str) -> "Grants":
        self.add("ingress", ("put",), keys)
        return self

    def subscribe(self, *keys: str) -> "Grants":
        self.add("ingress", ("declare_subscriber",), keys)
        self.add("egress", ("put",), keys)
        return self

    def serve(self, key: str, asked_as: str) -> "Grants":
        """A queryable on `key` (status); queries reach it under the querier's key expression
        (`asked_as`, e.g. `status/**`)."""
        self.add("ingress", ("declare_queryable", "reply"), (key,))
        self.add("egress", ("query",), (asked_as,))
        return self

    def ask(self, key: str) -> "Grants":
        """Queries on `key` and their replies."""
        self.add("ingress", ("query",), (key,))
        self.add("egress", ("reply", "declare_queryable"), (key,))
        return self

    def token(self, key: str) -> "Grants":
        self.add("ingress", ("liveliness_token",), (key,))
        return self

    def watch(self, key: str) -> "Grants":
        """A liveliness subscriber (with history) on `key`."""
        self.add("ingress", ("declare_liveliness_subscriber", "liveliness_query"), (key,))
        self.add("egress", ("liveliness_token", "reply"), (key,))
        return self


def grants(keys: Keys, name: str) -> Grants:
    """What `name` (a principal of `principals`) may do on the bus of `keys`' run."""
    g = Grants()
    g.add("egress", ("declare_subscriber",), (f"{keys.prefix}/**",))  # for its publishers
    if name == LAUNCHER:
        return (g.subscribe(keys.progress, keys.lam, keys.eval).publish(keys.control)
                .watch(keys.all_alive).ask(keys.all_status))
    service, _, instance = name.partition("-")
    g.subscribe(keys.control).ask(keys.all_status)
    g.serve(keys.status(service, instance), asked_as=keys.all_status)
    g.token(keys.alive(service, instance))
    if service == "learner":
        g.subscribe(keys.all_transitions, keys.lam, keys.ensemble_weights, keys.all_episodes,
                    keys.eval)
        g.publish(keys.weights, keys.eval_snapshots, keys.progress, keys.control)
        g.watch(keys.all_alive)
    elif service == "ensemble":
        g.subscribe(keys.all_transitions, keys.progress).publish(keys.lam, keys.ensemble_weights)
    elif name == "actor-eval":
        g.subscribe(keys.eval_snapshots).publish(keys.eval)
    elif service == "actor":
        g.subscribe(keys.weights, keys.progress).watch(keys.all_alive)
        g.publish(keys.transitions(name), keys.episodes(name))
    else:
        raise ValueError(f"no bus role for {name!r}")
    return g


def access_control(keys: Keys, names: list[str], subject: str = "usernames") -> dict[str, Any]:
    """The router's `access_control` section: default deny, each name allowed only its grants.
    `subject` is how the router knows a client: "usernames" (usrpwd) or "cert_common_names"."""
    rules, subjects, policies = [], [], []
    for name in names:
        ids = []
        for i, ((flow, message), key_exprs) in enumerate(sorted(grants(keys, name).rules.items())):
            ids.append(f"{name}.{i}")
            rules.append({"id": ids[-1], "permission": "allow", "flows": [flow],
                          "messages": [message], "key_exprs": key_exprs})
        subjects.append({"id": name, subject: [name]})
        policies.append({"id": name, "rules": ids, "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
