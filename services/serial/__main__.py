"""`python -m services.serial --method bagsac --level mild --steps 3000`: one serial run."""

from __future__ import annotations

import argparse
import json
import sys

from common.config import ConfigError
from common.run.cli import add_config_arguments, parse_config
from common.run.errors import CheckpointError
from services.serial.trainer import SerialTrainer


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.serial", description=__doc__)
    add_config_arguments(parser)
    parser.add_argument("--live", metavar="URL", help="also stream to a rerun viewer, "
                        "e.g. rerun+http://127.0.0.1:9876/proxy")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run (--config runs/<id>/config.json) from its checkpoint")
    args, cfg = parse_config(parser, argv)
    try:
        trainer = SerialTrainer(cfg, live_url=args.live, quiet=args.quiet, resume=args.resume)
    except ConfigError as exc:
        print(f"config error: {exc}", file=sys.stderr)
        return 2
    except CheckpointError as exc:
        print(f"resume error: {exc}", file=sys.stderr)
        return 2
    summary = trainer.run()
    print(json.dumps(summary, indent=2))
    return 0 if summary["status"] == "done" else 1


if __name__ == "__main__":
    raise SystemExit(main())
