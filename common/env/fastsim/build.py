"""`python -m common.env.fastsim.build`: compile core.cpp into the `_core` extension beside it.

`make install` runs it. Where the core cannot be built (no C++ compiler, no pybind11), it says
why in one line and exits 0: the numpy path (`--set env.compiled=false`) then runs, bit-identical
and slower. The module records a hash of its source, so a stale build is never used
(compiled.py compares it).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

from common.env.fastsim.corefile import SOURCE, module_path, source_hash

# IEEE double arithmetic in source order: no contraction into FMAs, no fast-math.
FLAGS = ["-O2", "-std=c++17", "-shared", "-fPIC", "-ffp-contract=off", "-fno-fast-math",
         "-fvisibility=hidden"]


def command(out: Path) -> list[str]:
    """The compiler command line, or RuntimeError naming what is missing."""
    compiler = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")
    if not compiler:
        raise RuntimeError("no C++ compiler (g++ or c++, or $CXX)")
    try:
        import pybind11
    except ImportError as e:
        raise RuntimeError("pybind11 is not installed") from e
    includes = [pybind11.get_include(), sysconfig.get_paths()["include"]]
    return [compiler, *FLAGS, *(f"-I{d}" for d in includes),
            f'-DSOURCE_HASH="{source_hash()}"', str(SOURCE), "-o", str(out)]


def build() -> Path:
    """Compile the extension (atomically: a failed build leaves no file); RuntimeError says why."""
    out = module_path()
    tmp = out.with_suffix(".tmp")
    result = subprocess.run(command(tmp), capture_output=True, text=True)
    if result.returncode != 0:
        tmp.unlink(missing_ok=True)
        first = next((line for line in result.stderr.splitlines() if "error" in line),
                     result.stderr.strip().splitlines()[-1] if result.stderr.strip() else "")
        raise RuntimeError(f"the compiler failed: {first.strip()}")
    tmp.replace(out)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m common.env.fastsim.build", description=__doc__)
    parser.add_argument("--stamp", type=Path, help="a file to touch once the build succeeded")
    args = parser.parse_args()
    try:
        out = build()
    except (RuntimeError, OSError) as e:
        print(f"compiled simulator not built ({e}); the numpy simulator runs instead, "
              f"bit-identical and slower", file=sys.stderr)
        return 0
    if args.stamp:
        args.stamp.touch()
    print(f"built the compiled simulator: {out.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
