"""Command-line construction of a RunConfig, shared by the serial trainer and the services.

A run starts from a method preset (or a saved config.json), then takes `--level`, `--env`,
`--seed`, `--steps` and any number of `--set section.field=value` overrides, and is validated;
a bad value exits with one line naming the field.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from common.config import (
    POMDP_LEVELS,
    PRESETS,
    STRAIGHT_ENV_IDS,
    ConfigError,
    RunConfig,
    apply_level,
    env_short,
    field_table,
    preset,
    set_field,
    update_from_dict,
)
from common.run.checks import check_run

# A run of a few minutes, the default of every program and of `make up` / `make train`; the
# paper's protocol is --env highway-v0 --steps 50000 (and the level and seed of the table)
DEFAULT_RUN = {"method": "bagsac", "level": "moderate", "env_id": "highway-fast-v0", "seed": 42,
               "steps": 6_000}


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags every program uses to pick its RunConfig."""
    d = DEFAULT_RUN
    parser.add_argument("--method", choices=list(PRESETS), help=f"method preset (default {d['method']})")
    parser.add_argument("--level", choices=list(POMDP_LEVELS), help=f"POMDP level (default {d['level']})")
    parser.add_argument("--env", dest="env_id", help=f"highway-env scenario (default {d['env_id']})")
    parser.add_argument("--seed", type=int, help=f"default {d['seed']}")
    parser.add_argument("--steps", type=int, help=f"total env steps (default {d['steps']})")
    parser.add_argument("--config", type=Path, help="a saved config.json to start from")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="FIELD=VALUE", help="override any field, e.g. guidance.lambda_max=0.3")
    parser.add_argument("--run-id", help="directory name under runs/ (default: derived, timestamped)")
    parser.add_argument("--runs-dir", help="where run directories go (default runs)")
    parser.add_argument("--print-config", action="store_true",
                        help="print the resolved config as JSON and exit")
    parser.add_argument("--list-fields", action="store_true",
                        help="list every config field (name, type, resolved value) and exit")


def config_from_args(args: argparse.Namespace) -> RunConfig:
    """Build and validate the RunConfig the flags describe; raises ConfigError."""
    if args.config is not None:
        try:
            saved = json.loads(args.config.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"--config: cannot read {args.config}: {exc}") from exc
        cfg = update_from_dict(RunConfig(), saved)
        if args.method and args.method != cfg.method:
            raise ConfigError(f"method: --method {args.method} disagrees with {args.config} "
                              f"({cfg.method})")
    else:
        d = DEFAULT_RUN
        cfg = preset(args.method or d["method"], d["level"], d["env_id"], d["seed"], d["steps"])
    if args.level is not None:
        apply_level(cfg, args.level)
    for flag, dotted in (("env_id", "env.env_id"),
                         ("seed", "train.seed"), ("steps", "train.total_steps"),
                         ("run_id", "run_id"), ("runs_dir", "runs_dir")):
        value = getattr(args, flag)
        if value is not None:
            set_field(cfg, dotted, value)
    if args.env_id is not None:  # another scenario runs on stock highway-env
        cfg.env.accelerated = cfg.env.accelerated and cfg.env.env_id in STRAIGHT_ENV_IDS
    for item in args.overrides:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--set: expected FIELD=VALUE, got {item!r}")
        set_field(cfg, key.strip(), value.strip())
    if not cfg.run_id:
        cfg.run_id = (f"{cfg.method}-{cfg.pomdp.level}-{env_short(cfg.env.env_id)}-s{cfg.train.seed}-"
                      f"{time.strftime('%Y%m%d-%H%M%S')}")
    return check_run(cfg)


def parse_config(parser: argparse.ArgumentParser, argv: list[str] | None = None
                 ) -> tuple[argparse.Namespace, RunConfig]:
    """Parse flags into (namespace, validated config); a ConfigError exits 2 with one line."""
    args = parser.parse_args(argv)
    try:
        cfg = config_from_args(args)
    except ConfigError as exc:
        print(f"config error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    if args.print_config:
        print(json.dumps(cfg.to_dict(), indent=2))
        raise SystemExit(0)
    if args.list_fields:
        rows = field_table(cfg)
        width = max(len(name) for name, _, _ in rows)
        for name, kind, value in rows:
            print(f"{name:<{width}}  {kind:<6}  {json.dumps(value)}")
        raise SystemExit(0)
    return args, cfg
