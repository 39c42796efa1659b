"""What every distributed service does the same way: flags, joining the run (refusing a config
that disagrees with the running services'), telemetry and metrics files, clean shutdown."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path
from typing import Any, Callable

import torch

from common.algo.guidance import schedule_class
from common.bus import codec, wire
from common.bus.keys import Keys
from common.bus.session import DEFAULT_ENDPOINT, Node, open_session
from common.config import ConfigError, RunConfig, config_differences, lookup
from common.run import builder, checkpoint, rundir
from common.run.acting import ActingPolicy
from common.run.cli import add_config_arguments, parse_config
from common.security import logins
from common.telemetry.metrics import MetricsWriter
from common.telemetry.recorder import Telemetry
from services.schemas import value_bounds

WAIT_NOTICE_S = 10.0  # how often a waiting service says what it waits for


def service_parser(prog: str, description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=description)
    add_config_arguments(parser)
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help=f"zenoh router endpoint(s) (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--credentials", type=Path, metavar="FILE",
                        help="this service's zenoh credentials (JSON of zenoh config settings: "
                             "usrpwd user and password, or TLS certificates); none: an open router")
    parser.add_argument("--instance", default="0", help="instance id within the service")
    parser.add_argument("--live", metavar="URL", help="also stream telemetry to a rerun viewer")
    parser.add_argument("--resume", action="store_true",
                        help="continue from this service's checkpoint in the run directory")
    return parser


def run_schemas(cfg: RunConfig) -> wire.Schemas:
    """Every schema of a run, with the array shapes of the policy's weights and, under per-row
    guidance (the one schedule whose learner reads them), of the ensemble's."""
    shapes = codec.array_shapes(ActingPolicy.fresh(cfg).modules())
    ensemble_shapes = (codec.array_shapes(builder.ensemble_modules(cfg))
                       if schedule_class(cfg.guidance).per_row else {})
    return wire.Schemas(cfg, shapes, value_bounds(cfg), ensemble_shapes)


def load_policy_weights(policy: ActingPolicy, arrays: dict[str, Any], version: int) -> None:
    """Copy published weights (validated by the weights schema) into `policy`, at `version`."""
    codec.load_module_arrays(policy.modules(), arrays)
    policy.version = version


def refuse_if_config_differs(session: Any, keys: Keys, cfg: RunConfig, me: str) -> None:
    """Ask every running service of the run for its config; exit 2 naming the fields that differ."""
    mine = cfg.to_dict()
    for reply in session.get(keys.all_status, timeout=1.5):
        if reply.ok is None:
            continue
        try:
            status = json.loads(reply.ok.payload.to_bytes())
            theirs, who = status["config"], f"{status['service']}-{status['instance']}"
        except (ValueError, KeyError, TypeError):
            continue
        diffs = config_differences(mine, theirs)
        if diffs:
            detail = "; ".join(f"{d}: {lookup(mine, d, None)!r} here, {lookup(theirs, d, None)!r} in {who}"
                               for d in diffs[:4])
            print(f"config error: {me} refuses to join run {cfg.run_id}: {detail}",
                  file=sys.stderr, flush=True)
            raise SystemExit(2)


class ServiceContext:
    """Session, bus node, schemas, telemetry and metrics of one service process."""

    def __init__(self, service: str, argv: list[str] | None, description: str,
                 status: Callable[[], dict[str, Any]], send_blueprint: bool = False,
                 extra_args: Callable[[argparse.ArgumentParser], None] | None = None,
                 writes_run_files: bool = False):
        parser = service_parser(f"python -m services.{service}", description)
        if extra_args is not None:
            extra_args(parser)
        self.args, self.cfg = parse_config(parser, argv)
        cfg = self.cfg
        torch.set_num_threads(cfg.train.torch_threads)
        self.service, self.instance = service, self.args.instance
        self.name = f"{service}-{self.instance}"
        self.keys = Keys(cfg.run_id)
        self.run_dir = rundir.run_dir_of(cfg)
        settings = logins.load(self.args.credentials) if self.args.credentials else None
        self.session = open_session(self.args.connect or [DEFAULT_ENDPOINT], settings,
                                    router_log=f"{self.run_dir / 'logs' / 'router.log'} under "
                                               "make up, else the router's own log")
        refuse_if_config_differs(self.session, self.keys, cfg, self.name)
        # the run's own files (metrics, summary) have one writer: a second is refused here,
        # before it opens anything in the run directory
        self.writer_lock = None
        if writes_run_files:
            try:
                self.writer_lock = rundir.hold_writer_lock(self.run_dir, service)
            except ConfigError as exc:
                print(f"config error: {self.name}: {exc}", file=sys.stderr, flush=True)
                raise SystemExit(2) from None
        self.schemas = run_schemas(cfg)
        self._status = status
        self.started = time.monotonic()
        self.node = Node(self.session, self.keys, service, self.instance, self.status)
        self.telemetry = Telemetry(self.run_dir, self.name, cfg.run_id,
                                   cfg if send_blueprint else None, live_url=self.args.live)
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._on_signal)

    def ready(self) -> None:
        """Subscriptions are declared: become visible to the run (liveliness)."""
        self.node.announce()
        self.say(f"ready on run {self.cfg.run_id}")

    def status(self) -> dict[str, Any]:
        return {"config": self.cfg.to_dict(), "uptime_s": round(time.monotonic() - self.started, 1),
                **self._status()}

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.node.stop_reason = f"signal {signal.Signals(signum).name}"
        self.node.stop.set()

    def metrics(self, filename: str, resume_at: int | None = None) -> MetricsWriter:
        return MetricsWriter(self.run_dir / filename, resume_at)

    def checkpoint_path(self) -> Path:
        """Where this service's checkpoint goes (`checkpoints/<service>-<instance>.pt`)."""
        return rundir.checkpoint_path(self.run_dir, self.name)

    def saved_state(self) -> dict[str, Any] | None:
        """The checkpoint to resume from (with --resume, when there is one)."""
        path = self.checkpoint_path()
        if not (self.args.resume and path.exists()):
            return None
        self.say(f"resuming from {path}")
        return checkpoint.load(path)

    def say(self, text: str) -> None:
        print(f"[{self.name}] {text}", flush=True)

    def publish(self, publisher: Any, schema: wire.Schema, scalars: dict[str, Any],
                arrays: dict[str, Any] | None = None) -> None:
        publisher.put(wire.encode(schema, {"sender": self.name, **scalars}, arrays or {}))

    def close(self) -> None:
        reason = self.node.stop_reason or "finished"
        try:
            self.telemetry.close()
        finally:
            self.node.close()
            self.session.close()
        self.say(f"stopped ({reason}); dropped payloads: {dict(self.node.drops.counts) or 0}")
