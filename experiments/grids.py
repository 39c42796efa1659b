"""Named experiment grids: the paper's protocol (Sec. 4) as lists of run specs.

A run spec is a method preset at a level and seed plus config overrides. Its run id is derived
from what it is, not from the grid it came from, so grids that share a run (the N=5 ablation
and the main bagsac/moderate cell) share one run directory and one run.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from common.config import RunConfig, env_short, preset, set_field

PAPER_SEEDS = (42, 123, 7)
MORE_SEEDS = (3, 11)  # the severe table at 5 seeds: the paper's three and two more
HEADLINE_SEEDS = PAPER_SEEDS + MORE_SEEDS + (1, 2, 5, 8, 13)  # ten: enough to decide (report)
PAPER_LEVELS = ("mild", "moderate", "severe")
PAPER_METHODS = ("sac", "fixed", "gsac", "bagsac", "linear")
ALL_METHODS = PAPER_METHODS + ("threshold", "bagsac-state")
# the paper's untested claims: sudden blind spells, a per-row lambda, a recurrent baseline
CLAIMS_METHODS = ("sac", "gru-sac", "gsac", "linear", "bagsac", "bagsac-state", "bagsac-row")
UNGUIDED = ("sac", "gru-sac")  # no teacher, so no lambda_t
GUIDED_CLAIMS = tuple(m for m in CLAIMS_METHODS if m not in UNGUIDED)
PAPER_STEPS = 50_000
PAPER_ENV = "highway-v0"
SHARED_WARMUP_MODES = ("fixed", "linear")  # the schedules guidance.shared_warmup changes
# The warmup that reproduces the paper's collapse, for every guided method alike
PAPER_WARMUP = (("ensemble.train_start", 800), ("guidance.shared_warmup", True))
# The warmup factorial: the ensemble trained during the W = 800 warmup (or from its end) x GSAC
# updates during it (from sac.learning_starts = 256, or from its end)
WARMUP_CELLS = {"ensemble and GSAC train": (),
                "GSAC only": (("ensemble.train_start", 800),),
                "ensemble only": (("sac.learning_starts", 800),),
                "neither": (("ensemble.train_start", 800), ("sac.learning_starts", 800))}

# Short names of overridden fields in run ids.
OVERRIDE_TAGS = {
    "ensemble.num_members": "N", "pomdp.history_length": "K", "guidance.warmup_steps": "W",
    "guidance.lambda_max": "lmax", "pomdp.occlusion_mode": "occ", "pomdp.mean_burst_length": "L",
    "train.eval_every": "ev", "train.eval_episodes": "ep", "env.normalize": "norm",
    "sac.update": "upd-", "ensemble.train_start": "ets", "sac.learning_starts": "ls",
    "guidance.shared_warmup": "sw",
}
MODES = ("serial", "cluster")


@dataclass(frozen=True)
class RunSpec:
    """One run of a grid; `overrides` are dotted config fields."""

    method: str
    level: str
    seed: int
    env_id: str = PAPER_ENV
    steps: int = PAPER_STEPS
    overrides: tuple[tuple[str, Any], ...] = field(default_factory=tuple)
    mode: str = "cluster"  # or serial, Algorithm 1 in one process: its run id ends -serial
    repeat: str = ""  # the cell made again beside its first run: the run id ends -rep<repeat>

    @property
    def run_id(self) -> str:
        tags = "".join(f"-{OVERRIDE_TAGS.get(k, k.split('.')[-1])}{v}" for k, v in self.overrides)
        steps = f"{self.steps // 1000}k" if self.steps % 1000 == 0 else str(self.steps)
        tags += ("-serial" if self.mode == "serial" else "") + \
            (f"-rep{self.repeat}" if self.repeat else "")
        return f"{self.method}-{self.level}-{env_short(self.env_id)}-s{self.seed}-{steps}{tags}"

    def config(self, runs_dir: str) -> RunConfig:
        cfg = preset(self.method, self.level, self.env_id, self.seed, self.steps)
        for dotted, value in self.overrides:
            set_field(cfg, dotted, value)
        cfg.run_id, cfg.runs_dir, cfg.repeat = self.run_id, runs_dir, self.repeat
        return cfg.validate()

    def cli_args(self) -> list[str]:
        """Flags that rebuild this run's config with the shared CLI."""
        args = ["--method", self.method, "--level", self.level, "--env", self.env_id,
                "--seed", str(self.seed), "--steps", str(self.steps), "--run-id", self.run_id]
        for dotted, value in self.overrides + ((("repeat", self.repeat),) if self.repeat else ()):
            args += ["--set", f"{dotted}={value}"]
        return args


def _non_default(method: str, overrides) -> tuple[tuple[str, Any], ...]:
    """Drop overrides that restate the preset's value (or, like a shared warmup, change
    nothing in it), so equal runs get equal ids."""
    base = preset(method)
    kept = []
    for dotted, value in overrides:
        section, name = dotted.split(".")
        if dotted == "guidance.shared_warmup" and base.guidance.mode not in SHARED_WARMUP_MODES:
            continue
        if dotted == "ensemble.train_start" and not base.ensemble.enabled:
            continue
        if getattr(getattr(base, section), name) != value:
            kept.append((dotted, value))
    return tuple(kept)


def cross(methods, levels, seeds, overrides=((),), **kw) -> list[RunSpec]:
    """Every combination of methods x levels x seeds x override sets."""
    return [RunSpec(m, lv, s, overrides=_non_default(m, o), **kw)
            for m in methods for lv in levels for s in seeds for o in overrides]


def _grids() -> dict[str, list[RunSpec]]:
    moderate, severe = ("moderate",), ("severe",)
    grids = {
        # Table "main results" and the multi-seed table: every method, level and seed, one
        # level after another, so that each level's table completes before the next starts.
        "main": [spec for level in PAPER_LEVELS
                 for spec in cross(ALL_METHODS, (level,), PAPER_SEEDS)],
        "multiseed": cross(ALL_METHODS, severe, PAPER_SEEDS),
        "severe-5seeds": cross(ALL_METHODS, severe, PAPER_SEEDS + MORE_SEEDS),
        # The paper's ablations ran one seed; here each at the paper's three.
        "ablation-mode": cross(("sac", "gsac", "threshold", "bagsac"), moderate, PAPER_SEEDS),
        "ablation-ensemble": cross(("bagsac",), moderate, PAPER_SEEDS,
                                   [[("ensemble.num_members", n)] for n in (1, 3, 5, 7)]),
        "ablation-history": cross(("bagsac",), moderate, PAPER_SEEDS,
                                  [[("pomdp.history_length", k)] for k in (1, 2, 3, 5)]),
        "ablation-warmup": cross(("bagsac",), severe, PAPER_SEEDS,
                                 [[("guidance.warmup_steps", w)] for w in (800, 2000, 3000, 5000)]),
        # what the paper's Limitations ask for: lambda_max and temporally correlated occlusion
        "ablation-lambda-max": cross(("bagsac",), severe, PAPER_SEEDS,
                                     [[("guidance.lambda_max", v)] for v in (0.1, 0.25, 0.5, 1.0)]),
        "ablation-occlusion": cross(("bagsac", "bagsac-state", "linear"), severe, PAPER_SEEDS,
                                    [[], [("pomdp.occlusion_mode", "markov"),
                                          ("pomdp.mean_burst_length", 5.0)]]),
        # Does adaptive guidance win where uncertainty shifts abruptly, per row, or against a GRU?
        # ... and sac with the guided methods' K = 3 window: GRU-SAC's memory against a window.
        # Blackout first, and within it the guided methods, whose lambda_t the onsets question
        # reads, then sac K = 1 and K = 3, then gru-sac, the slowest (its update is ~3x sac's);
        # severe shares main's runs but for bagsac-row, gru-sac and sac K = 3.
        "claims": [spec for level in ("blackout", "severe")
                   for spec in cross(GUIDED_CLAIMS + ("sac",), (level,), PAPER_SEEDS)
                   + cross(("sac",), (level,), PAPER_SEEDS, [[("pomdp.history_length", 3)]])
                   + cross(("gru-sac",), (level,), PAPER_SEEDS)],
        # The paper's "raw (unnormalized) kinematics features" read as `normalize: false`.
        "normalize": cross(("bagsac", "bagsac-state"), severe, (42,), [[("env.normalize", False)]]),
        # obs vs state ensemble target, every level (the paper's proposed fix)
        "target": cross(("bagsac", "bagsac-state"), PAPER_LEVELS, PAPER_SEEDS),
        "target-severe": cross(("bagsac", "bagsac-state"), severe, PAPER_SEEDS),
        # Small enough for this machine, in minutes: the fast env, short runs, 2 eval episodes.
        "smoke": cross(("sac", "bagsac", "bagsac-state"), ("mild",), (42,),
                       [[("train.eval_every", 500), ("train.eval_episodes", 2)]],
                       env_id="highway-fast-v0", steps=1_500),
        # Short runs on the fast env (6K steps, seed 42): docs/results.md's quick table.
        "quick": cross(PAPER_METHODS + ("bagsac-state",), PAPER_LEVELS, (42,),
                       env_id="highway-fast-v0", steps=6_000),
        "target-severe-10k": cross(("bagsac", "bagsac-state"), severe, (42,),
                                   env_id="highway-fast-v0", steps=10_000),
        "severe-fast-10k": cross(PAPER_METHODS + ("bagsac-state",), severe, PAPER_SEEDS,
                                 env_id="highway-fast-v0", steps=10_000),
        # Which warmup reproduces the paper's lambda_t collapse (bagsac, seed 42, 10K steps)
        "warmup-factorial": cross(("bagsac",), ("severe", "mild"), (42,),
                                  list(WARMUP_CELLS.values()), steps=10_000),
        # The paper's warmup, which reproduces its lambda_t collapse (docs/results.md): the
        # ensemble untrained for W steps and every guided method at lambda_max through them
        # (sac, with no teacher, as it is); severe first, then moderate and mild
        "paper-warmup": [spec for level in ("severe", "moderate", "mild")
                         for spec in cross(ALL_METHODS, (level,), PAPER_SEEDS, [PAPER_WARMUP])],
        # The headline cells at ten seeds under the paper's warmup, run with --mode serial:
        # seed by seed, so a sweep stopped early leaves every cell at the same seeds
        "headline": [spec for seed in HEADLINE_SEEDS for level, methods in (
            ("severe", ALL_METHODS), ("moderate", ("sac", "fixed", "gsac", "bagsac")))
            for spec in cross(methods, (level,), (seed,), [PAPER_WARMUP])],
        # Algorithm 1 as written beside the cluster's main table: run with --mode serial
        "synchronous": cross(ALL_METHODS, severe, PAPER_SEEDS)
        + cross(("sac", "fixed", "gsac", "bagsac"), moderate, PAPER_SEEDS),
    }
    grids["ablations"] = [s for name, g in grids.items() if name.startswith("ablation-") for s in g]
    grids["paper"] = list(dict.fromkeys(grids["main"] + grids["ablations"]))
    # The whole evidence, each table complete before the next: main, severe at 5 seeds, ablations
    grids["evidence"] = list(dict.fromkeys(grids["main"] + grids["severe-5seeds"] + grids["ablations"]
                                           + grids["claims"]))
    return grids


GRIDS = _grids()


def grid(name: str, update: str | None = None) -> list[RunSpec]:
    """A named grid, duplicates removed, in order; `update`: every run with that sac.update
    (a run id of its own where it is not the preset's: its rounding makes another trajectory)."""
    if name not in GRIDS:
        raise KeyError(f"unknown grid {name!r}; choose one of {', '.join(GRIDS)}")
    specs = list(dict.fromkeys(GRIDS[name]))
    if update is not None:  # a recurrent method has one update path, autograd
        specs = [s if preset(s.method).recurrent.enabled else
                 replace(s, overrides=s.overrides + _non_default(s.method, [("sac.update", update)]))
                 for s in specs]
    return specs
