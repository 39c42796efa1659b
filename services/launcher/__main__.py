"""The local cluster: `python -m services.launcher up|down|status`.

`up` writes the run's config, starts a zenoh router and the learner, ensemble, actors and eval
actor as separate processes (each talking only through zenoh), shows one combined progress
line, and returns at the end of the run with a summary and the recording's path. `down` stops
every process of the current run (a clean `control` stop first, so .rrd files are complete);
`status` asks every service for its counters.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

from common.bus import wire
from common.bus.keys import Keys
from common.bus.session import REFUSED, AliveSet, client_config, open_session
from common.config import ConfigError, RunConfig, from_dict
from common.run import procstat, provenance, rundir
from common.run import summary as run_summary
from common.run.cli import add_config_arguments, parse_config
from common.run.errors import CheckpointError
from common.run.procstat import CpuWindow
from common.run.summary import RunSummary
from common.security.access import LAUNCHER
from services.launcher import security
from services.launcher.placement import AdaptivePlacement, Placer
from services.launcher.security import BusSecurity
from services.launcher.supervisor import Supervisor, wait_all
from services.schemas import schemas_without_weights

CURRENT = ".current"  # runs/.current holds the id of the newest cluster run
STOP_GRACE_S = 20.0


def service_commands(cfg: RunConfig, config_path: Path, endpoint: str, live: str | None,
                     resume: bool = False, bus: BusSecurity | None = None) -> dict[str, list[str]]:
    """name -> argv of every service process of the run, each with only its own credentials.
    The ensemble always resumes from its checkpoint when there is one (a fresh run has none),
    so a restarted ensemble keeps its models and calibration; the learner resumes when the
    run does."""
    bus = bus or BusSecurity()
    py = [sys.executable, "-m"]
    common = ["--config", str(config_path), "--connect", endpoint] + (["--live", live] if live else [])
    commands = {"learner-0": py + ["services.learner"] + common + (["--resume"] if resume else [])}
    if cfg.ensemble.enabled:
        commands["ensemble-0"] = py + ["services.ensemble"] + common + ["--resume"]
    for i in range(cfg.cluster.actors):
        commands[f"actor-{i}"] = py + ["services.actor", "--instance", str(i)] + common
    if cfg.cluster.eval_actor and cfg.train.eval_episodes:
        commands["actor-eval"] = py + ["services.actor", "--instance", "eval", "--role", "eval"] + common
    return {name: argv + bus.flags(name) for name, argv in commands.items()}


def router_command(endpoint: str, bus: BusSecurity) -> list[str]:
    return [sys.executable, "-m", "services.router", "--listen", endpoint] + bus.router_flags


class Monitor:
    """A zenoh client that watches progress, lambda, eval and liveliness for the progress line.

    It also times the run's CPU window: from the first progress with inserted transitions to
    the first that has them all (train actors stop there, so their CPU time is still readable).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, schemas: wire.Schemas, cpu: CpuWindow,
                 total_steps: int):
        self.cpu, self.total_steps = cpu, total_steps
        self.progress: dict[str, Any] = {}
        self.lam: dict[str, Any] = {}
        self.eval: dict[str, Any] = {}
        self.alive = AliveSet(session, keys)
        self._subs = [
            session.declare_subscriber(keys.progress, self._sink(schemas.progress, "progress")),
            session.declare_subscriber(keys.lam, self._sink(schemas.lam, "lam")),
            session.declare_subscriber(keys.eval, self._sink(schemas.eval, "eval")),
        ]

    def _sink(self, schema: wire.Schema, attr: str):
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                scalars = wire.decode(sample.payload.to_bytes(), schema).scalars
            except wire.WireError:
                return  # the services count and report bad payloads; the view just skips them
            setattr(self, attr, scalars)
            if attr == "progress":
                if scalars["env_step"] > 0:
                    self.cpu.start()
                if scalars["done"] or scalars["env_step"] >= self.total_steps:
                    self.cpu.stop()
        return on_sample

    def line(self, cfg: RunConfig, names: list[str], elapsed: float) -> str:
        p = self.progress
        parts = [f"[{elapsed:5.0f}s] env {p.get('env_step', 0)}/{cfg.train.total_steps}",
                 f"{p.get('env_steps_per_s', 0.0):.0f} env/s", f"{p.get('updates_per_s', 0.0):.0f} upd/s",
                 f"lambda {p.get('lambda', float('nan')):.3f}"]
        if self.lam.get("u") is not None:
            parts.append(f"u {self.lam['u']:.2e}")
        if self.eval:
            parts.append(f"eval {self.eval['mean_return']:.1f} @{self.eval['env_step']}")
        parts.append(" ".join(f"{n}{'+' if n in self.alive.names else '-'}" for n in names))
        return " | ".join(parts)


RESTARTABLE = ("router", "ensemble-", "actor-")  # the learner owns the run: it is resumed instead


class Interrupted(Exception):
    """SIGINT, SIGTERM or SIGHUP reached the launcher."""


def _raise_interrupted(signum: int, _frame: Any) -> None:
    raise Interrupted(signal.Signals(signum).name)


def up(args: argparse.Namespace, cfg: RunConfig) -> int:
    if args.actors is not None:
        cfg.cluster.actors = args.actors
        cfg.validate()
    run_dir = rundir.run_dir_of(cfg)
    try:
        ownership = rundir.own(run_dir, "launcher")  # held until this launcher exits
        rundir.prepare(run_dir, cfg, args.resume, "learner-0")
    except (ConfigError, CheckpointError) as exc:
        print(f"{'config' if isinstance(exc, ConfigError) else 'resume'} error: {exc}",
              file=sys.stderr)
        return 2
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    config_path = rundir.write_config(run_dir, cfg)
    provenance.record(run_dir, "cluster", args.resume)
    (Path(cfg.runs_dir) / CURRENT).write_text(cfg.run_id + "\n")
    endpoint = f"tcp/127.0.0.1:{args.port}"
    bus = security.prepare(run_dir, cfg)
    children = Supervisor(run_dir / "logs", lambda name: name.startswith(RESTARTABLE))
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _raise_interrupted)
    session, interrupted, lost = None, None, []
    cpu = CpuWindow(children.procs)
    placer = None
    try:
        children.start("router", router_command(endpoint, bus))
        _write_pids(run_dir, children)
        session = open_session([endpoint], bus.settings(LAUNCHER), timeout_s=30.0,
                               router_log=str(run_dir / "logs" / "router.log"))
        commands = service_commands(cfg, config_path, endpoint, args.live, args.resume, bus)
        for name, argv in commands.items():
            children.start(name, argv, append=args.resume)
        _write_pids(run_dir, children)
        print(f"run {cfg.run_id}: {cfg.method} / {cfg.pomdp.level} / {cfg.env.env_id}, "
              f"{cfg.cluster.actors} actors, {cfg.train.total_steps} steps; logs in {run_dir / 'logs'}",
              flush=True)
        cpu.processes = children.procs
        monitor = Monitor(session, Keys(cfg.run_id), schemas_without_weights(cfg), cpu,
                          cfg.train.total_steps)
        placer = Placer(cfg.cluster.placement, lambda: children.procs, lambda: monitor.progress,
                        lambda text: print(text, flush=True),
                        policy=AdaptivePlacement(cfg.train.updates_per_step))
        placer.start()
        names = list(commands)
        start_t = time.monotonic()
        reported: set[str] = set()
        while children.children["learner-0"].proc.poll() is None:
            time.sleep(args.refresh)
            print(monitor.line(cfg, names, time.monotonic() - start_t), flush=True)
            restarted = len(children.history)
            lost = [n for n in children.revive(lambda text: print(text, flush=True))
                    if n != "learner-0"]
            if len(children.history) > restarted:
                _write_pids(run_dir, children)
                cpu.processes = children.procs
            for name in set(lost) - reported:
                reported.add(name)
                print(f"{name} is down for good (exit code {children.children[name].proc.returncode}); "
                      f"see {run_dir / 'logs' / name}.log", flush=True)
    except Interrupted as exc:
        interrupted = str(exc)
        print(f"{interrupted}: stopping the run", flush=True)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_IGN)  # let the children go down in order
        if placer is not None:
            placer.stop()
        stop_processes(session, cfg, children.procs, interrupted or "make up finished")
        if session is not None:
            session.close()
    try:
        return _report(run_dir, cfg, children, cpu, placer, interrupted)
    finally:
        ownership.close()


def _write_pids(run_dir: Path, children: Supervisor) -> None:
    """pids.json, replaced atomically: `make down` and the tests may read it at any moment."""
    tmp = run_dir / "pids.json.tmp"
    tmp.write_text(json.dumps({n: p.pid for n, p in children.procs.items()}))
    os.replace(tmp, run_dir / "pids.json")


def _report(run_dir: Path, cfg: RunConfig, children: Supervisor, cpu: CpuWindow,
            placer: Placer | None, interrupted: str | None) -> int:
    """Complete summary.json (CPU shares, restarts; a failure when the learner left none) and
    print the outcome; the launcher's exit status: 0 for a run done or stopped cleanly."""
    learner = children.children.get("learner-0")
    try:
        summary = run_summary.read(run_dir)  # the learner's: done, failed or stopped
    except (OSError, ValueError):
        why = (f"interrupted by {interrupted}" if interrupted
               else f"the learner exited with code {learner.proc.returncode if learner else '?'} "
                    f"and no summary (see {run_dir / 'logs' / 'learner-0.log'})")
        summary = RunSummary(run_id=cfg.run_id, method=cfg.method, status="failed", reason=why)
    summary.cpu, summary.placement = cpu.report(), placer.report() if placer else None
    summary.restarts = children.history
    summary = summary.write(run_dir)
    if summary["status"] == "stopped":
        where = (f"resume from env step {summary['last_checkpoint']} with make up RESUME={cfg.run_id}"
                 if summary.get("last_checkpoint") else "no checkpoint yet: start it again")
        print(f"run {cfg.run_id} stopped ({summary['reason']}) at env step {summary['env_steps']}, "
              f"{summary['updates']} updates; {where}", flush=True)
    elif summary["status"] != "done":
        print(f"run {cfg.run_id} FAILED: {summary['reason']}", flush=True)
    else:
        print(f"done: {summary['env_steps']} env steps, {summary['updates']} updates in "
              f"{summary['wall_seconds']:.0f}s ({summary['env_steps_per_s']:.1f} env/s, "
              f"{summary['updates_per_s']:.1f} upd/s, eval {summary['eval_seconds']:.0f}s), "
              f"last eval return {_one_decimal(summary['last_eval_return'])}, policy lag "
              f"{summary['policy_lag']:.1f} updates, {len(children.history)} restarts")
        if summary["cpu"]:
            shares = ", ".join(f"{n} {p['share']:.2f}" for n, p in summary["cpu"]["processes"].items())
            print(f"CPU (cores busy while training, of {summary['cpu']['cpus']}): "
                  f"{summary['cpu']['total_share']:.2f} total; {shares}")
    print(f"recording: make view RUN={cfg.run_id}   (or: python -m common.telemetry.view {run_dir})")
    return 0 if summary["status"] in ("done", "stopped") else 1


def _one_decimal(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f}"


def send_stop(session: zenoh.Session, run_id: str, reason: str) -> None:
    session.put(Keys(run_id).control, wire.encode(
        wire.CONTROL, {"sender": LAUNCHER, "command": "stop", "reason": reason}, {}))


def stop_processes(session: zenoh.Session | None, cfg: RunConfig,
                   procs: dict[str, subprocess.Popen], reason: str) -> None:
    """Clean stop over zenoh, then SIGTERM, then SIGKILL; the router goes last."""
    services = {n: p for n, p in procs.items() if n != "router"}
    if session is not None:
        send_stop(session, cfg.run_id, reason)
    for proc in services.values():  # a stopped process would sit out the grace: let it stop
        if proc.poll() is None and procstat.stopped(proc.pid):
            proc.send_signal(signal.SIGCONT)
    wait_all(services.values(), STOP_GRACE_S)
    for proc in list(services.values()) + [p for n, p in procs.items() if n == "router"]:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    wait_all(procs.values(), 10.0)
    for proc in procs.values():
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def current_run(runs_dir: Path) -> tuple[RunConfig, dict[str, int], dict | None] | None:
    """The config, process ids and launcher credentials of the newest cluster run, or None
    (and say so)."""
    marker = runs_dir / CURRENT
    if not marker.exists():
        print("no cluster run found")
        return None
    run_dir = runs_dir / marker.read_text().strip()
    cfg = from_dict(json.loads((run_dir / "config.json").read_text()))
    pids = json.loads((run_dir / "pids.json").read_text()) if (run_dir / "pids.json").exists() else {}
    return cfg, pids, security.saved(run_dir, LAUNCHER)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    try:  # a zombie child of an exited `up` counts as gone
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def down(args: argparse.Namespace) -> int:
    found = current_run(Path(args.runs_dir))
    if found is None:
        return 0
    cfg, pids, settings = found
    live = {n: pid for n, pid in pids.items() if pid_alive(pid)}
    if not live:
        print(f"run {cfg.run_id}: nothing running")
        return 0
    if "router" in live:
        try:
            session = zenoh.open(_client(args.port, settings))
            send_stop(session, cfg.run_id, "make down")
            session.close()
        except zenoh.ZError:
            pass
    deadline = time.monotonic() + STOP_GRACE_S
    while time.monotonic() < deadline and any(pid_alive(p) for n, p in live.items() if n != "router"):
        time.sleep(0.2)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in live.values():
            if pid_alive(pid):
                os.kill(pid, sig)
        time.sleep(1.0)
    left = [n for n, p in live.items() if pid_alive(p)]
    print(f"run {cfg.run_id}: stopped {', '.join(live)}" + (f"; still running: {left}" if left else ""))
    return 1 if left else 0


def _client(port: int, settings: dict | None) -> zenoh.Config:
    return client_config([f"tcp/127.0.0.1:{port}"], settings)


def status(args: argparse.Namespace) -> int:
    found = current_run(Path(args.runs_dir))
    if found is None:
        return 0
    cfg, _, settings = found
    try:
        session = zenoh.open(_client(args.port, settings))
    except zenoh.ZError:
        print(f"run {cfg.run_id}: no router on port {args.port} ({REFUSED})")
        return 1
    replies = [json.loads(r.ok.payload.to_bytes()) for r in
               session.get(Keys(cfg.run_id).all_status, timeout=2.0) if r.ok is not None]
    session.close()
    print(f"run {cfg.run_id}: {len(replies)} services answering")
    for body in sorted(replies, key=lambda b: (b["service"], b["instance"])):
        body.pop("config", None)
        print(f"  {body.pop('service')}-{body.pop('instance')}: {json.dumps(body)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.launcher", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    up_parser = sub.add_parser("up", help="start a local cluster and follow it to the end")
    add_config_arguments(up_parser)
    up_parser.add_argument("--actors", type=int, help="actor processes (cluster.actors)")
    up_parser.add_argument("--port", type=int, default=7447, help="router port on 127.0.0.1")
    up_parser.add_argument("--live", metavar="URL", help="also stream to a rerun viewer")
    up_parser.add_argument("--refresh", type=float, default=2.0, help="seconds between lines")
    up_parser.add_argument("--resume", action="store_true",
                           help="continue the run of --config runs/<id>/config.json from its checkpoints")
    for name in ("down", "status"):
        p = sub.add_parser(name)
        p.add_argument("--runs-dir", default="runs")
        p.add_argument("--port", type=int, default=7447)
    args = parser.parse_args(argv)
    if args.command == "up":
        _, cfg = parse_config(up_parser, argv[1:] if argv else sys.argv[2:])
        return up(args, cfg)
    return down(args) if args.command == "down" else status(args)


if __name__ == "__main__":
    raise SystemExit(main())
