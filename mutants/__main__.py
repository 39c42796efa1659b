"""`make mutants`: inject each bug of mutants/catalogue.py into a scratch copy of the project and
run the fast tests named for it; a mutant is caught when they fail.

    python -m mutants                 # every mutant, 2 at a time
    python -m mutants NAME [NAME...]  # only these
    python -m mutants --list

Every patch's search text must occur exactly once in its file (checked before anything runs),
so the list fails loudly rather than going stale. The working tree is never modified: each
worker has its own copy, and the unmutated tests must pass there first.
"""

from __future__ import annotations

import argparse
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from mutants.catalogue import MUTANTS, Mutant

ROOT = Path(__file__).resolve().parent.parent
SKIP = shutil.ignore_patterns(".git", ".venv", "runs", "bench-results", "__pycache__",
                              ".pytest_cache", "*.egg-info", "results", "mutants")
TIMEOUT_S = 300


def check(mutants: list[Mutant]) -> None:
    """Every search text occurs exactly once in its file; exit 2 naming the first that does not."""
    for m in mutants:
        for path, old, _ in m.patches:
            found = (ROOT / path).read_text().count(old)
            if found != 1:
                sys.exit(f"mutant {m.name}: search text found {found} times in {path}: {old!r}")
        for test in m.tests:
            if not (ROOT / test).exists():
                sys.exit(f"mutant {m.name}: no test file {test}")


def pytest(copy: Path, tests: tuple[str, ...] | list[str]) -> tuple[int, str]:
    """Run the fast tests of `tests` in `copy`, stopping at the first failure."""
    argv = [sys.executable, "-m", "pytest", "-x", "-q", "-m", "not slow", "-p", "no:cacheprovider",
            "--basetemp", str(copy.parent / f"{copy.name}-tmp"), *tests]
    env = {**os.environ, "PYTHONPATH": str(copy), "PYTHONDONTWRITEBYTECODE": "1"}
    try:
        done = subprocess.run(argv, cwd=copy, env=env, capture_output=True, text=True,
                              timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return -1, "timeout"
    return done.returncode, done.stdout + done.stderr


def first_failure(output: str) -> str:
    lines = [ln for ln in output.splitlines() if ln.startswith(("FAILED", "ERROR"))]
    return lines[0].split(" - ")[0] if lines else output.strip().splitlines()[-1][:120]


def run_one(copies: queue.Queue, m: Mutant) -> tuple[Mutant, bool, str, float]:
    copy = copies.get()
    started = time.monotonic()
    originals = {path: (copy / path).read_text() for path, _, _ in m.patches}
    try:
        for path, old, new in m.patches:
            target = copy / path
            target.write_text(target.read_text().replace(old, new))
        rc, output = pytest(copy, m.tests)
    finally:
        for path, text in originals.items():
            (copy / path).write_text(text)
        copies.put(copy)
    if rc == 5:
        sys.exit(f"mutant {m.name}: no fast test selected in {m.tests}")
    caught = rc != 0
    return m, caught, first_failure(output) if caught else "all passed", time.monotonic() - started


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mutants", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("names", nargs="*", help="mutants to run (default: all)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    args = parser.parse_args(argv)
    by_name = {m.name: m for m in MUTANTS}
    unknown = [n for n in args.names if n not in by_name]
    if unknown:
        sys.exit(f"unknown mutants: {unknown}")
    mutants = [by_name[n] for n in args.names] if args.names else MUTANTS
    if args.list:
        for m in mutants:
            print(f"{m.name:32} {m.what}")
        return 0
    check(mutants)
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="mutants-") as scratch:
        copies: queue.Queue = queue.Queue()
        for i in range(args.jobs):
            copy = Path(scratch) / f"w{i}"
            shutil.copytree(ROOT, copy, ignore=SKIP)
            copies.put(copy)
        probe = subprocess.run([sys.executable, "-c", "import common; print(common.__file__)"],
                               cwd=copy, env={**os.environ, "PYTHONPATH": str(copy)},
                               capture_output=True, text=True)
        if not probe.stdout.startswith(str(copy)):
            sys.exit(f"the scratch copy imports the project from elsewhere: {probe.stdout!r}")
        tests = sorted({t for m in mutants for t in m.tests})
        rc, output = pytest(copy, tests)
        if rc != 0:
            sys.exit(f"the unmutated tests fail, so no mutant can be judged:\n{output[-3000:]}")
        print(f"baseline: {len(tests)} test files pass unmutated "
              f"({time.monotonic() - started:.0f} s)", flush=True)
        missed = []
        with ThreadPoolExecutor(args.jobs) as pool:
            for m, caught, detail, seconds in pool.map(lambda m: run_one(copies, m), mutants):
                print(f"{'caught' if caught else 'MISSED'}  {m.name:32} {seconds:5.1f} s  {detail}",
                      flush=True)
                if not caught:
                    missed.append(m.name)
    total = len(mutants)
    print(f"mutation score: {total - len(missed)}/{total} caught "
          f"in {time.monotonic() - started:.0f} s" + (f"; missed: {', '.join(missed)}" if missed else ""))
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
