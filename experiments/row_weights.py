"""How per-row guidance weighs blind and clear states, read from a finished blackout run.

A run's last checkpoint holds what the learner sampled from (its replay), the models that
scored those rows (the ensemble's) and Eq. 5's calibration (u_lo, u_hi). This module scores
every replay row with those models, turns u_i into lambda_i by Eq. 5, and splits the rows by
spell. The replay stores no spell flag, so a row's spell is inferred from its newest
observation against the privileged state beside it: in a blind spell a present vehicle is
hidden with probability blind_occlusion_prob and the visible rows carry noise of
blind_noise_std, against the clear spell's occlusion_prob and noise_std. `spell_posterior`
is that Bayes rule; its test measures it against the env's own spell flags. A row with no
other vehicle in view has only the ego row's noise to go by, so a few are misread; the
posterior says how many to expect (`misread`).

    python -m experiments.row_weights RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from common.algo.ensemble import disagreement, forward_models
from common.algo.guidance import eq5
from common.config import RunConfig, from_saved
from common.run import checkpoint

CHUNK = 8192  # replay rows scored at a time


def spell_posterior(history: np.ndarray, state: np.ndarray, cfg: RunConfig) -> np.ndarray:
    """P(blind spell | o_t, s_t) per row, from the newest observation of each history (B, K*R*F)
    and the clean state beside it (B, R*F), under the blackout model's spell prior (the share
    of blind steps in a spell cycle)."""
    rows, p = cfg.env.observed_vehicles, cfg.pomdp
    s = state.reshape(len(state), rows, -1)
    o = history[:, -s.shape[1] * s.shape[2]:].reshape(s.shape)
    present = s[:, :, 0] > 0.5
    visible = present & (o[:, :, 0] > 0.5)
    hidden = (present & ~visible)[:, 1:].sum(axis=1)  # the ego row is never occluded
    shown = visible[:, 1:].sum(axis=1)
    squares = np.where(visible[:, :, None], (o - s)[:, :, 1:] ** 2, 0.0).sum(axis=(1, 2))
    values = visible.sum(axis=1) * (s.shape[2] - 1)  # noisy features: all but presence

    def log_likelihood(p_hide: float, sigma: float) -> np.ndarray:
        return (hidden * np.log(p_hide) + shown * np.log1p(-p_hide)
                - 0.5 * squares / sigma ** 2 - values * np.log(sigma))

    prior = p.mean_blind_steps / (p.mean_blind_steps + p.mean_clear_steps)
    log_odds = (np.log(prior) - np.log1p(-prior) + log_likelihood(p.blind_occlusion_prob, p.blind_noise_std)
                - log_likelihood(p.p_occlude, p.sigma))
    return 1.0 / (1.0 + np.exp(-np.clip(log_odds, -50.0, 50.0)))


@dataclass
class RowWeights:
    """lambda_i and u_i of one run's replay rows, blind against clear (medians of u_i)."""

    run_id: str
    env_step: int  # of the checkpoint
    rows: int
    blind_share: float
    misread: float  # expected share of rows whose spell is misread: mean of min(P, 1 - P)
    lambda_blind: float
    lambda_clear: float
    lambda_std: float  # over all rows
    u_blind: float
    u_clear: float
    at_max_blind: float  # share of the rows whose lambda_i is lambda_max
    at_max_clear: float


def row_weights(run_dir: Path) -> RowWeights:
    """Score `run_dir`'s final replay with its final ensemble; lambda_i by Eq. 5."""
    cfg, _ = from_saved(json.loads((run_dir / "config.json").read_text()))
    if cfg.pomdp.occlusion_mode != "blackout" or not cfg.ensemble.enabled:
        raise ValueError(f"{run_dir.name}: needs a blackout run with an ensemble "
                         f"(occlusion_mode={cfg.pomdp.occlusion_mode}, ensemble.enabled={cfg.ensemble.enabled})")
    learner = checkpoint.load(run_dir / "checkpoints" / "learner-0.pt")
    ensemble = checkpoint.load(run_dir / "checkpoints" / "ensemble-0.pt")
    calibration = learner["calibration"]
    if not calibration:
        raise ValueError(f"{run_dir.name}: its checkpoint is from the warmup (no calibration yet)")
    size, data = learner["replay"]["size"], learner["replay"]["data"]
    history, action, state = (data[k][:size].numpy() for k in ("history", "action", "state"))
    model = forward_models(cfg, cfg.train.seed)  # its init is overwritten
    model.load_state_dict(ensemble["ensemble"]["model"])
    u = np.concatenate([disagreement(model, {"history": history[i:i + CHUNK], "action": action[i:i + CHUNK]})
                        for i in range(0, size, CHUNK)])
    lam = eq5(u, calibration["u_lo"], calibration["u_hi"], cfg.guidance)
    posterior = spell_posterior(history, state, cfg)
    blind = posterior > 0.5
    at_max = np.isclose(lam, cfg.guidance.lambda_max)
    return RowWeights(run_id=cfg.run_id, env_step=int(ensemble["env_step"]), rows=int(size),
                      blind_share=float(blind.mean()),
                      misread=float(np.minimum(posterior, 1 - posterior).mean()), lambda_blind=float(lam[blind].mean()),
                      lambda_clear=float(lam[~blind].mean()), lambda_std=float(lam.std()),
                      u_blind=float(np.median(u[blind])), u_clear=float(np.median(u[~blind])),
                      at_max_blind=float(at_max[blind].mean()), at_max_clear=float(at_max[~blind].mean()))


def table(results: list[RowWeights]) -> str:
    """The runs as a markdown table."""
    lines = ["| run | replay rows (blind, misread) | mean λ_i blind / clear | sd of λ_i | median u_i blind / clear "
             "| λ_i = λ_max, blind / clear |", "|---|---|---|---|---|---|"]
    lines += [f"| {r.run_id} @{r.env_step} | {r.rows:,} ({100 * r.blind_share:.0f}%, {100 * r.misread:.1f}%) | "
              f"{r.lambda_blind:.3f} / {r.lambda_clear:.3f} | {r.lambda_std:.3f} | "
              f"{r.u_blind:.4f} / {r.u_clear:.4f} | {100 * r.at_max_blind:.1f}% / "
              f"{100 * r.at_max_clear:.1f}% |" for r in results]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dirs", nargs="+", type=Path, help="finished blackout runs with checkpoints")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    results = [row_weights(d) for d in args.run_dirs]
    print(table(results))
    if args.json:
        args.json.write_text(json.dumps([asdict(r) for r in results], indent=1) + "\n")


if __name__ == "__main__":
    main()
