"""Across machines: `make certs`' CA and certificates, and its router config (mutual TLS, access
control by certificate common name) on a real TLS router on loopback."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from common.bus.keys import Keys
from common.bus.session import client_config
from common.security import logins
from common.security.pki import main as make_certs
from tests.conftest import ON_THE_BUS, settled

pytestmark = ON_THE_BUS

PORT = 18770 + os.getpid() % 25
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tls(tmp_path_factory):
    base = tmp_path_factory.mktemp("tls")
    for name in ("certs", "other-ca"):
        assert make_certs(["--out", str(base / name), "--actors", "1"]) == 0
    log = (base / "router.log").open("w")
    router = subprocess.Popen([sys.executable, "-m", "services.router", "--config",
                               str(base / "certs" / "zenoh-router-tls.json5"),
                               "--listen", f"tls/127.0.0.1:{PORT}"], stdout=log, stderr=subprocess.STDOUT)
    opened = []

    def session(name, ca="certs", settings=None):
        settings = settings or logins.load(base / ca / f"{name}.json")
        deadline = time.monotonic() + 20
        while True:
            try:
                opened.append(zenoh.open(client_config([f"tls/localhost:{PORT}"], settings)))
                return opened[-1]
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)
    try:
        session("cluster")  # the router is up
        yield {"base": base, "session": session}
    finally:
        for s in opened:
            s.close()
        router.terminate()
        router.wait(timeout=10)


def test_keys_are_private(tls):
    keys = list((tls["base"] / "certs").glob("*.key"))
    assert len(keys) == 7 and all(k.stat().st_mode & 0o777 == 0o600 for k in keys)  # CA, router, 5


def test_mutual_tls_admits_the_runs_certificates_and_access_control_follows_common_names(tls):
    keys, session = Keys("any-run"), tls["session"]
    actor = session("actor-0")
    got = []
    actor.declare_subscriber(keys.weights, lambda s: got.append(s.payload.to_bytes()))
    time.sleep(0.5)
    session("ensemble-0").put(keys.weights, b"forged")  # admitted, but not the learner
    session("learner-0").put(keys.weights, b"real")
    settled(lambda: got, lambda g: b"real" in g, 10)
    time.sleep(0.2)  # and a moment for the forged one, sent first, had it been let through
    assert got == [b"real"]


def test_a_certificate_of_another_ca_or_none_is_refused(tls):
    base = tls["base"]
    for settings in (logins.load(base / "other-ca" / "learner-0.json"),
                     {"transport/link/tls/root_ca_certificate": str(base / "certs" / "ca.pem")}):
        with pytest.raises(zenoh.ZError):
            zenoh.open(client_config([f"tls/localhost:{PORT}"], settings))


def test_the_deploy_config_is_what_make_certs_writes_for_two_actors(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert make_certs(["--out", "certs"]) == 0
    written = (tmp_path / "certs" / "zenoh-router-tls.json5").read_text()
    assert written == (REPO / "deploy" / "zenoh-router-tls.json5").read_text()
