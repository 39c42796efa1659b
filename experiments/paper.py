"""The paper's published numbers, transcribed exactly from its text (seed 000_dcaccc8a71b5d2fa).

Methods and levels use this repo's names: sac (Vanilla SAC), fixed (Fixed lambda=0.01), gsac
(GSAC lambda=0.1), bagsac (BA-GSAC), linear (Linear decay), threshold (guidance mode
"Threshold"). A number the paper does not give is absent here; the report prints `n/a`.
Returns are last-5 evaluation averages; rates and shares are fractions (0.178 = 17.8%).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Score:
    """A last-5 average: mean ± std over `seeds` seeds; with one seed (42) the std is over the
    last 5 checkpoints."""

    mean: float
    std: float
    seeds: int


@dataclass(frozen=True)
class MultiSeed:
    """One row of the multi-seed table: last-5 average per seed, their mean, CV (%) and min."""

    per_seed: dict[int, float]
    mean: float
    cv: float
    min: float


@dataclass(frozen=True)
class Activity:
    """Training steps with lambda_t > lambda_min + 0.01 ("~" numbers in the paper)."""

    count: float
    share: float


# Table tab:main_results, "Performance on Highway-v0 (last-5 eval avg ± std)". Mild/moderate:
# one seed for sac, gsac, bagsac (± over the last 5 checkpoints), 3 seeds for fixed (± across
# seeds, marked *); severe: 3 seeds for all (± across seeds).
MAIN: dict[tuple[str, str], Score] = {
    ("sac", "mild"): Score(136.6, 6.6, 1),
    ("sac", "moderate"): Score(81.9, 23.6, 1),
    ("sac", "severe"): Score(75.2, 12.6, 3),
    ("fixed", "mild"): Score(138.2, 8.5, 3),
    ("fixed", "moderate"): Score(121.7, 13.9, 3),
    ("fixed", "severe"): Score(96.2, 28.7, 3),
    ("gsac", "mild"): Score(114.2, 37.3, 1),
    ("gsac", "moderate"): Score(117.0, 32.1, 1),
    ("gsac", "severe"): Score(105.6, 23.4, 3),
    ("bagsac", "mild"): Score(138.8, 9.4, 1),
    ("bagsac", "moderate"): Score(126.6, 7.6, 1),
    ("bagsac", "severe"): Score(89.2, 11.9, 3),
}

# Table tab:multiseed, "Multi-seed severe POMDP (last-5 avg per seed)"; columns s42, s123, s7,
# Mean, CV%, Min.
MULTISEED_LEVEL = "severe"
MULTISEED: dict[str, MultiSeed] = {
    "sac": MultiSeed({42: 71.8, 123: 61.7, 7: 92.0}, 75.2, 16.8, 61.7),
    "fixed": MultiSeed({42: 55.6, 123: 115.8, 7: 117.3}, 96.2, 29.8, 55.6),
    "gsac": MultiSeed({42: 131.1, 123: 74.7, 7: 110.9}, 105.6, 22.2, 74.7),
    "linear": MultiSeed({42: 117.7, 123: 128.5, 7: 103.3}, 116.5, 8.9, 103.3),
    "bagsac": MultiSeed({42: 98.8, 123: 72.5, 7: 96.3}, 89.2, 13.3, 72.5),
}

# Sec. 4.2 (Main Results), after Finding 4, text only: "fixed lambda=0.01 collision rates rise
# from 17.8% (mild) to 20.9% (moderate) to 26.7% (severe)". No other method's rate is given.
COLLISION: dict[tuple[str, str], float] = {
    ("fixed", "mild"): 0.178,
    ("fixed", "moderate"): 0.209,
    ("fixed", "severe"): 0.267,
}

# Sec. 4.4 (Adaptive Guidance Dynamics), text: severe, "~2,800 of 50,000 training steps (5.6%,
# measured on seed 42)"; "Under mild and moderate POMDP, the duration is even shorter (~1,500
# steps, 3%)": no seed named, but BA-GSAC ran mild and moderate on seed 42 only (Sec. 4.1).
LAMBDA_ACTIVITY: dict[tuple[str, str, int], Activity] = {
    ("bagsac", "severe", 42): Activity(2800, 0.056),
    ("bagsac", "mild", 42): Activity(1500, 0.03),
    ("bagsac", "moderate", 42): Activity(1500, 0.03),
}

# Table tab:ablation_mode, "Ablation: guidance mode (moderate POMDP, Highway-v0)": Last-5 Avg, Std.
ABLATION_MODE: dict[str, tuple[float, float]] = {
    "sac": (81.9, 23.6),
    "gsac": (117.0, 32.1),
    "threshold": (122.4, 15.8),
    "bagsac": (126.6, 7.6),
}

# Table tab:ablation_ensemble, "Ablation: ensemble size N (moderate POMDP)": N -> Last-5 Avg,
# extra parameters (thousands, "+82K"), training time relative to N=1 ("1.25x").
ABLATION_ENSEMBLE: dict[int, tuple[float, int, float]] = {
    1: (112.4, 0, 1.0),
    3: (121.8, 49, 1.15),
    5: (126.6, 82, 1.25),
    7: (125.1, 115, 1.38),
}

# Table tab:ablation_history, "Ablation: history length K (moderate POMDP)": K -> Last-5 Avg,
# input dim.
ABLATION_HISTORY: dict[int, tuple[float, int]] = {
    1: (108.7, 25),
    2: (118.3, 50),
    3: (126.6, 75),
    5: (121.9, 125),
}

# Table tab:ablation_warmup, "Ablation: warmup period W (severe POMDP, seed 42, separate runs
# from Table tab:multiseed)": W -> Last-5 Avg, Std, Best.
ABLATION_WARMUP: dict[int, tuple[float, float, float]] = {
    800: (134.0, 10.3, 145.4),
    2000: (78.3, 52.5, 145.5),
    3000: (96.9, 28.4, 146.9),
    5000: (106.8, 34.5, 147.7),
}
