"""`python -m experiments.evaluate RUN [--level L] [--episodes N] [--seed S] [--set F=V]`:
score a trained policy (a run's or an export's policy.pt) with its deterministic control actor
on o_t only, under the POMDP it was trained at or any other (a policy trained at severe scored
at mild, at blackout, or with Markov occlusion via --set pomdp.occlusion_mode=markov).

Prints the mean return with its interval over episodes (experiments.stats: the range below 5
episodes, a 95% percentile bootstrap from 5), the collision rate with its 95% Wilson interval,
and the mean speed; `--json` writes them to a file as well. Episode i is seeded `SEED + i`
(default: the run's own evaluation seeds, so the scores repeat its last evaluation's).
`--video out.mp4` also films the first of them (experiments.video).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from common.config import POMDP_LEVELS, ConfigError, RunConfig, apply_level, set_field
from common.env.pomdp import PomdpEnv
from common.run import builder, policy_file
from common.run.acting import ActingPolicy, evaluate
from experiments.stats import cell_stats, interval_text

WILSON_Z = 1.959964  # 95%


def wilson(successes: int, n: int) -> tuple[float, float]:
    """The 95% Wilson score interval of a binomial proportion."""
    if n == 0:
        return math.nan, math.nan
    p, z2 = successes / n, WILSON_Z ** 2
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = WILSON_Z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class Score:
    trained_level: str
    level: str
    occlusion_mode: str
    episodes: int
    base_seed: int
    mean_return: float
    return_interval: str
    returns: list[float]
    collision_rate: float
    collision_interval: tuple[float, float]
    mean_speed: float


def policy_path(run: Path) -> Path:
    return run if run.suffix == ".pt" else run / policy_file.FILENAME


def score(cfg: RunConfig, policy: ActingPolicy, trained_level: str, seed: int | None) -> Score:
    """The policy over `cfg.train.eval_episodes` episodes of `cfg`'s POMDP."""
    base = builder.eval_base_seed(cfg) if seed is None else seed
    envs = [PomdpEnv(cfg.env, cfg.pomdp, base + j) for j in range(cfg.train.eval_episodes)]
    try:
        result = evaluate(policy, envs, cfg, base)
    finally:
        for env in envs:
            env.close()
    n = cfg.train.eval_episodes
    crashes = round(result.collision_rate * n)
    return Score(trained_level, cfg.pomdp.level, cfg.pomdp.occlusion_mode, n, base,
                 result.mean_return, interval_text(cell_stats(result.returns)), result.returns,
                 result.collision_rate, wilson(crashes, n), result.mean_speed)


def describe(s: Score) -> str:
    low, high = s.collision_interval
    return (f"trained at {s.trained_level}, scored at {s.level} ({s.occlusion_mode} occlusion), "
            f"{s.episodes} episodes from seed {s.base_seed}: return {s.mean_return:.1f} "
            f"{s.return_interval}; collisions {100 * s.collision_rate:.0f}% "
            f"[{100 * low:.0f}%, {100 * high:.0f}%] Wilson 95%; speed {s.mean_speed:.1f} m/s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="a run or results directory, or a policy.pt")
    parser.add_argument("--level", choices=list(POMDP_LEVELS), help="default: the trained one")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, help="episode i is seeded SEED + i")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="FIELD=VALUE", help="any other field, e.g. pomdp.occlusion_mode=markov")
    parser.add_argument("--json", type=Path, help="also write the scores to this file")
    parser.add_argument("--video", type=Path, metavar="OUT.mp4",
                        help="also write the first episode as an MP4, occluded vehicles outlined")
    args = parser.parse_args(argv)
    try:
        cfg, policy, _ = policy_file.load(policy_path(args.run))
        trained = cfg.pomdp.level
        if args.level:
            apply_level(cfg, args.level)
        for item in args.overrides:
            key, sep, value = item.partition("=")
            if not sep:
                raise ConfigError(f"--set: expected FIELD=VALUE, got {item!r}")
            set_field(cfg, key.strip(), value.strip())
        cfg.train.eval_episodes = args.episodes
        cfg.validate()
    except (policy_file.PolicyFileError, ConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    result = score(cfg, policy, trained, args.seed)
    print(describe(result))
    if args.json:
        args.json.write_text(json.dumps(asdict(result), indent=2) + "\n")
    if args.video:
        from experiments.video import record
        frames = record(cfg, policy, args.video, result.base_seed)
        print(f"video: {args.video} ({frames} frames at {cfg.env.policy_frequency} per second)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
