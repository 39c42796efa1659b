"""`python -m services.router [--config deploy/zenoh-router.json5] [--listen ENDPOINT]
[--users DICTIONARY --access-control RULES.json]`.

Runs zenoh's own router (mode "router") inside this process until SIGTERM / SIGINT; `--users`
(a usrpwd dictionary file) and `--access-control` (an `access_control` section) are how `make up`
admits only the run's services. Across machines, run deploy/zenoh-router-tls.json5 (mutual TLS
and access control) with this module or `zenohd -c`.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path

import zenoh

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "deploy" / "zenoh-router.json5"
# A router restarted on its port can find it held for a moment (the old listener's sockets
# closing): it waits this long for the port before it gives up.
BIND_WAIT_S = 20.0
IN_USE = "Address already in use"


def config_of(args: argparse.Namespace) -> zenoh.Config:
    conf = zenoh.Config.from_file(str(args.config))
    if args.listen:
        conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    if args.users:
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(args.users)))
    if args.access_control:
        conf.insert_json5("access_control", args.access_control.read_text())
    return conf


def open_router(args: argparse.Namespace) -> zenoh.Session:
    """The router's session, retried while its port is still in use for up to BIND_WAIT_S."""
    deadline = time.monotonic() + BIND_WAIT_S
    while True:
        try:
            return zenoh.open(config_of(args))
        except zenoh.ZError as exc:
            if IN_USE not in str(exc):
                raise
            if time.monotonic() > deadline:
                print(f"[router] cannot listen: its port is still in use after {BIND_WAIT_S:.0f} s "
                      "(another process holds it)", file=sys.stderr, flush=True)
                raise SystemExit(1) from None
            print("[router] port in use; waiting for it to free", flush=True)
            time.sleep(1.0)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m services.router", description=__doc__)
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--listen", action="append", help="override listen/endpoints")
    parser.add_argument("--users", type=Path, help="usrpwd dictionary file (user:password lines)")
    parser.add_argument("--access-control", type=Path, help="JSON of the access_control section")
    args = parser.parse_args()
    conf = config_of(args)
    session = open_router(args)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    print(f"[router] zenoh router {session.zid()} listening on "
          f"{args.listen or json.loads(conf.get_json('listen/endpoints'))}", flush=True)
    stop.wait()
    session.close()


if __name__ == "__main__":
    main()
