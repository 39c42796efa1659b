"""`python -m experiments.transfer RUN_DIR... [--episodes N] [--force]`: score each run's
policy.pt under every POMDP level (full, mild, moderate, severe, blackout), on the same seeded
scenarios for every run, and write `transfer.json` beside it; `make report` sets the scores in
its transfer table (trained at one level, scored at each). A run without a policy is skipped
with a line saying so; one scored before keeps its file unless --force.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

from common.config import POMDP_LEVELS, apply_level
from common.run import policy_file
from experiments.evaluate import score

FILENAME = "transfer.json"
BASE_SEED = 10_000  # every run's policy meets the same scenarios: episode i is seeded this + i


def transfer(run_dir: Path, episodes: int) -> dict:
    """The policy's score at each level; written to run_dir/transfer.json."""
    cfg, policy, _ = policy_file.load(Path(run_dir) / policy_file.FILENAME)
    trained = cfg.pomdp.level
    cfg.train.eval_episodes = episodes
    scores = {}
    for level in POMDP_LEVELS:
        apply_level(cfg, level)
        cfg.pomdp.occlusion_mode = "blackout" if level == "blackout" else "iid"
        scores[level] = asdict(score(cfg.validate(), policy, trained, BASE_SEED))
    result = {"trained_level": trained, "episodes": episodes, "base_seed": BASE_SEED,
              "scores": scores}
    (Path(run_dir) / FILENAME).write_text(json.dumps(result, indent=2) + "\n")
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.transfer", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--force", action="store_true", help="score runs scored before again")
    args = parser.parse_args(argv)
    failed = 0
    for run_dir in args.run_dirs:
        if not (run_dir / policy_file.FILENAME).exists():
            print(f"skipped: {run_dir}: no {policy_file.FILENAME}")
            continue
        if (run_dir / FILENAME).exists() and not args.force:
            print(f"kept: {run_dir / FILENAME}")
            continue
        try:
            result = transfer(run_dir, args.episodes)
        except policy_file.PolicyFileError as exc:
            print(f"failed: {exc}")
            failed = 1
            continue
        means = ", ".join(f"{lv} {s['mean_return']:.1f}" for lv, s in result["scores"].items())
        print(f"{run_dir}: trained at {result['trained_level']}; {means}")
    return failed


if __name__ == "__main__":
    raise SystemExit(main())
