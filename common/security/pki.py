"""`python -m common.security.pki [--out certs] [--actors N] [--host NAME]...` (`make certs`).

With openssl: a CA, the router's certificate (for localhost, 127.0.0.1 and each --host) and
one client certificate per bus principal (common/security/access.py), its common name the principal's
name; keys mode 600. Beside them: each principal's credentials file (`<name>.json`, for a
service's --credentials) and `zenoh-router-tls.json5`, the router config with mutual TLS and
access control by certificate common name, for every run id.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from common.bus.keys import Keys
from common.config import preset
from common.security.access import access_control, principals
from common.security.logins import write_private

TLS = "transport/link/tls"
DAYS = "365"
ROUTER = "router"
HEADER = ("// The router across machines: mutual TLS (certificates of `make certs`, paths relative to\n"
          "// the repository root) and default-deny access control by certificate common name.\n"
          "// Written by `make certs`; this copy is for 2 actors (deploy/zenoh-router-tls.json5).\n")


def openssl(*args: str) -> None:
    done = subprocess.run(["openssl", *args], capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"openssl {args[0]} failed: {done.stderr.strip().splitlines()[-1:]}")


def issue(out: Path, name: str, usage: str, sans: list[str]) -> None:
    """A key and a CA-signed certificate with common name `name`."""
    key, csr, ext = out / f"{name}.key", out / f"{name}.csr", out / f"{name}.ext"
    openssl("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", str(key))
    key.chmod(0o600)
    openssl("req", "-new", "-key", str(key), "-subj", f"/CN={name}", "-out", str(csr))
    ext.write_text("basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
                   f"extendedKeyUsage={usage}\n" + (f"subjectAltName={','.join(sans)}\n" if sans else ""))
    openssl("x509", "-req", "-in", str(csr), "-CA", str(out / "ca.pem"), "-CAkey", str(out / "ca.key"),
            "-CAcreateserial", "-days", DAYS, "-extfile", str(ext), "-out", str(out / f"{name}.pem"))
    csr.unlink()
    ext.unlink()


def router_config(out: Path, names: list[str], listen: str) -> dict:
    """mTLS listener and access control by common name, for every run id (`bagsac/*/...`)."""
    return {
        "mode": "router", "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": {
            "root_ca_certificate": str(out / "ca.pem"), "listen_certificate": str(out / "router.pem"),
            "listen_private_key": str(out / "router.key"), "enable_mtls": True}}},
        "access_control": access_control(Keys("*"), names, subject="cert_common_names"),
    }


def json5_text(config: dict) -> str:
    """The config as JSON5 a person can read: one line per rule, subject and policy."""
    lines = ["{"]
    for key, value in config.items():
        if key == "access_control":
            lines.append(f"  {json.dumps(key)}: {{")
            for name, entry in value.items():
                if isinstance(entry, list):
                    lines += [f"    {json.dumps(name)}: ["]
                    lines += [f"      {json.dumps(item)}," for item in entry] + ["    ],"]
                else:
                    lines.append(f"    {json.dumps(name)}: {json.dumps(entry)},")
            lines.append("  },")
        else:
            lines.append(f"  {json.dumps(key)}: {json.dumps(value)},")
    return "\n".join(lines + ["}"]) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m common.security.pki", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("certs"))
    parser.add_argument("--actors", type=int, default=2, help="train actors (cluster.actors)")
    parser.add_argument("--host", action="append", default=[], help="the router's host name or IP")
    parser.add_argument("--listen", default="tls/0.0.0.0:7447", help="the router's endpoint")
    args = parser.parse_args(argv)
    cfg = preset("bagsac")
    cfg.cluster.actors = args.actors
    names = principals(cfg.validate())
    out = args.out
    out.mkdir(parents=True, exist_ok=True, mode=0o700)
    openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
            "-keyout", str(out / "ca.key"), "-out", str(out / "ca.pem"), "-days", DAYS,
            "-subj", "/CN=bagsac-ca", "-addext", "basicConstraints=critical,CA:TRUE",
            "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    (out / "ca.key").chmod(0o600)
    sans = ["DNS:localhost", "IP:127.0.0.1"] + [
        f"{'IP' if h.replace('.', '').isdigit() else 'DNS'}:{h}" for h in args.host]
    issue(out, ROUTER, "serverAuth", sans)
    for name in names:
        issue(out, name, "clientAuth", [])
        write_private(out / f"{name}.json", json.dumps({
            f"{TLS}/root_ca_certificate": str(out / "ca.pem"),
            f"{TLS}/connect_certificate": str(out / f"{name}.pem"),
            f"{TLS}/connect_private_key": str(out / f"{name}.key"), f"{TLS}/enable_mtls": True},
            indent=1) + "\n")
    (out / "zenoh-router-tls.json5").write_text(HEADER + json5_text(
        router_config(out, names, args.listen)))
    print(f"certificates for the router and {', '.join(names)} in {out}/ (keys mode 600); "
          f"router: python -m services.router --config {out}/zenoh-router-tls.json5")
    return 0


if __name__ == "__main__":
    sys.exit(main())
