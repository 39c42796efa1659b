"""`make mutants`: inject each bug of mutants/catalogue.py into a scratch copy of the project and
run the fast tests named for it; a mutant is caught when they fail.

    python -m mutants                 # every mutant, 2 at a time
    python -m mutants NAME [NAME...]  # only these
    python -m mutants --list

Every patch's search text must occur exactly once in its file (checked before anything runs),
so the list fails loudly rather than going stale. The working tree is never modified: each
worker has its own copy, and the unmutated tests must pass there first. Each test run is a
fork of this process, which has imported the heavy third-party packages once.
"""

from __future__ import annotations

import argparse
import importlib
import os
import shutil
import sys
import tempfile
import time
import traceback
from pathlib import Path

from mutants.catalogue import MUTANTS, Mutant

ROOT = Path(__file__).resolve().parent.parent
SKIP = shutil.ignore_patterns(".git", ".venv", ".venv-peer", "runs", "bench-results", "__pycache__",
                              ".pytest_cache", "*.egg-info", "mutants")
PRELOAD = ("numpy", "torch", "gymnasium", "highway_env", "msgpack", "zenoh", "rerun",
           "matplotlib.pyplot", "pytest")
TIMEOUT_S = 300


def check(mutants: list[Mutant]) -> None:
    """Every search text occurs exactly once in its file; exit naming the first that does not."""
    for m in mutants:
        for path, old, _ in m.patches:
            found = (ROOT / path).read_text().count(old)
            if found != 1:
                sys.exit(f"mutant {m.name}: search text found {found} times in {path}: {old!r}")
        for test in m.tests:
            if not (ROOT / test.split("::")[0]).exists():
                sys.exit(f"mutant {m.name}: no test file {test}")


def start_pytest(copy: Path, tests: tuple[str, ...] | list[str], log: Path) -> int:
    """Fork a process that runs the fast tests of `tests` in `copy`, stopping at the first
    failure, its output in `log`; returns its pid."""
    pid = os.fork()
    if pid:
        return pid
    code = 3
    try:
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.chdir(copy)
        sys.path.insert(0, str(copy))
        sys.dont_write_bytecode = True  # a mutated module's .pyc must never outlive it
        import common
        if not common.__file__.startswith(str(copy)):
            print(f"the copy imports the project from {common.__file__}")
        else:
            import pytest
            code = int(pytest.main(["-x", "-q", "-m", "not slow", "-p", "no:cacheprovider",
                                    "--basetemp", f"{copy}-tmp", *tests]))
    except BaseException:  # e.g. a mutant the project cannot even import: caught, and shown
        traceback.print_exc()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def wait_any(running: dict[int, float]) -> tuple[int, int]:
    """(pid, exit code) of the first of `running` (pid -> start time) to end; -1: timed out."""
    while True:
        for pid, started in running.items():
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                return pid, os.waitstatus_to_exitcode(status)
            if time.monotonic() - started > TIMEOUT_S:
                os.kill(pid, 9)
                os.waitpid(pid, 0)
                return pid, -1
        time.sleep(0.05)


def summary_line(log: Path) -> str:
    lines = log.read_text().splitlines() if log.exists() else []
    failed = [ln for ln in lines if ln.startswith(("FAILED", "ERROR"))]
    return failed[0].split(" - ")[0] if failed else (lines[-1][:120] if lines else "no output")


def apply(copy: Path, m: Mutant, undo: dict[str, str] | None = None) -> dict[str, str]:
    """Apply `m`'s patches in `copy` (or, given `undo`, restore the files); returns the originals."""
    if undo is not None:
        for path, text in undo.items():
            (copy / path).write_text(text)
        return undo
    originals = {path: (copy / path).read_text() for path, _, _ in m.patches}
    for path, old, new in m.patches:
        target = copy / path
        target.write_text(target.read_text().replace(old, new))
    return originals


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
    for name in PRELOAD:
        importlib.import_module(name)
    with tempfile.TemporaryDirectory(prefix="mutants-") as scratch:
        copies = [Path(scratch) / f"w{i}" for i in range(args.jobs)]
        for copy in copies:
            shutil.copytree(ROOT, copy, ignore=SKIP)
        tests = sorted({t for m in mutants for t in m.tests})
        shares = [(copy, tests[i::len(copies)], Path(scratch) / f"baseline-{i}.log")
                  for i, copy in enumerate(copies) if tests[i::len(copies)]]
        logs = {start_pytest(*share): share[2] for share in shares}
        pending = dict.fromkeys(logs, time.monotonic())
        while pending:
            pid, code = wait_any(pending)
            del pending[pid]
            if code != 0:
                sys.exit(f"the unmutated tests fail, so no mutant can be judged:\n"
                         f"{logs[pid].read_text()[-3000:]}")
        print(f"baseline: {len(tests)} test file(s) or node(s) pass unmutated "
              f"({time.monotonic() - started:.0f} s)", flush=True)
        todo, missed = list(mutants), []
        running: dict[int, float] = {}
        jobs: dict[int, tuple[Mutant, Path, dict[str, str], Path]] = {}
        while todo or running:
            while todo and copies:
                m, copy = todo.pop(0), copies.pop()
                log = Path(scratch) / f"{m.name}.log"
                originals = apply(copy, m)
                pid = start_pytest(copy, m.tests, log)
                running[pid], jobs[pid] = time.monotonic(), (m, copy, originals, log)
            pid, code = wait_any(running)
            seconds = time.monotonic() - running.pop(pid)
            m, copy, originals, log = jobs.pop(pid)
            apply(copy, m, undo=originals)
            copies.append(copy)
            if code == 5:
                sys.exit(f"mutant {m.name}: no fast test selected in {m.tests}")
            caught = code != 0
            detail = "timed out" if code == -1 else summary_line(log)
            print(f"{'caught' if caught else 'MISSED'}  {m.name:32} {seconds:5.1f} s  {detail}",
                  flush=True)
            if not caught:
                missed.append(m.name)
    total = len(mutants)
    print(f"mutation score: {total - len(missed)}/{total} caught in "
          f"{time.monotonic() - started:.0f} s" + (f"; missed: {', '.join(missed)}" if missed else ""))
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
