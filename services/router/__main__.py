"""`python -m services.router [--config deploy/zenoh-router.json5] [--listen ENDPOINT]`.

Runs zenoh's own router (mode "router") inside this process until SIGTERM / SIGINT. Across
machines, run the same config with `zenohd -c deploy/zenoh-router.json5` or this module.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
from pathlib import Path

import zenoh

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "deploy" / "zenoh-router.json5"


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m services.router", description=__doc__)
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--listen", action="append", help="override listen/endpoints")
    args = parser.parse_args()
    conf = zenoh.Config.from_file(str(args.config))
    if args.listen:
        conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    session = zenoh.open(conf)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    print(f"[router] zenoh router {session.zid()} listening on "
          f"{args.listen or json.loads(conf.get_json('listen/endpoints'))}", flush=True)
    stop.wait()
    session.close()


if __name__ == "__main__":
    main()
