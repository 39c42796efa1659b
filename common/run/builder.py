"""Builds every component of a run from its config, with every seed offset in this one place
(the role of Acme's builder). The serial trainer and each distributed service call the same
functions, so a seed means the same networks, replays and scenarios in every mode.

Seeds drawn from `train.seed` (s):
- learner networks: torch seeded with s, then the GSAC networks built in a fixed order; an actor
  process builds the same initial actors the same way, so version 0 is identical everywhere;
- learner replay sampling: s; ensemble init and replay sampling: s + ENSEMBLE_OFFSET;
- the serial trainer's env: s; train actor i's env e: s + ACTOR_ENV_OFFSET + 1000 i + e, clear
  of the eval scenarios; actor i's action noise: torch seeded with s + ACTOR_NOISE_OFFSET + i;
- evaluation episode j: s + EVAL_OFFSET + j (traffic, occlusion, noise), in every mode.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch
from torch import nn

from common.algo.ensemble import DisagreementEnsemble, forward_models
from common.algo.gru_sac import GRUSACLearner
from common.algo.gsac import GSACLearner
from common.algo.guidance import Schedule
from common.algo.guidance import make_schedule as schedule_from_config
from common.algo.manual_gsac import ManualGradientGSACLearner
from common.algo.replay import ReplayBuffer
from common.algo.sequence_replay import SequenceReplay
from common.algo.transitions import replay_columns
from common.config import RunConfig
from common.env.pomdp import PomdpEnv
from common.run.acting import ActingPolicy
from common.run.onsets import OnsetProfile

EVAL_OFFSET = 10_000
ENSEMBLE_OFFSET = 2
ACTOR_ENV_OFFSET = 2 * EVAL_OFFSET
ACTOR_NOISE_OFFSET = 3
ENVS_PER_ACTOR_MAX = 1000  # actor i's env seeds span [1000 i, 1000 (i + 1))


def seed_process(seed: int, threads: int) -> None:
    """Seed torch's and numpy's global generators and fix the thread count of this process."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    torch.set_num_threads(threads)


def make_learner(cfg: RunConfig) -> GSACLearner | GRUSACLearner:
    """The GSAC (or, recurrent, GRU-SAC) networks and optimisers, initialised from
    `train.seed`, with the update of `sac.update`. The update to read is `GSACLearner.update`
    (common/algo/gsac.py, Algorithm 1 as written, `autograd`); `manual` (the default) and
    `compiled` compute the same gradients by hand, faster, and are tested against it."""
    torch.manual_seed(cfg.train.seed)
    if cfg.recurrent.enabled:
        return GRUSACLearner(cfg)
    if cfg.sac.update == "autograd":
        return GSACLearner(cfg)
    return ManualGradientGSACLearner(cfg, compiled=cfg.sac.update == "compiled")


def make_training_learner(cfg: RunConfig) -> GSACLearner | GRUSACLearner:
    """make_learner for a process that trains: a compiled update is compiled before it returns,
    so that no update waits for it (the first compile on a machine is the slow one)."""
    learner = make_learner(cfg)
    if isinstance(learner, ManualGradientGSACLearner):
        learner.compile_now()
    return learner


def make_initial_policy(cfg: RunConfig) -> ActingPolicy:
    """The learner's initial actors (policy version 0), for a process that acts on its own."""
    return ActingPolicy(make_learner(cfg).policy_modules())


def seed_actor_noise(cfg: RunConfig, actor_index: int) -> None:
    """Seed the action noise of train actor `actor_index` (torch's global generator)."""
    torch.manual_seed(cfg.train.seed + ACTOR_NOISE_OFFSET + actor_index)


def make_replay(cfg: RunConfig, streams: int = 1) -> ReplayBuffer | SequenceReplay:
    """The learner's replay of the method's transition columns; a recurrent method's keeps
    each of the `streams` envs that feed it in its own order."""
    if cfg.recurrent.enabled:
        return SequenceReplay(cfg.sac.buffer_size, replay_columns(cfg), streams,
                              cfg.recurrent.sequence_length, cfg.train.seed)
    return ReplayBuffer(cfg.sac.buffer_size, replay_columns(cfg), cfg.train.seed)


def make_ensemble(cfg: RunConfig) -> DisagreementEnsemble | None:
    """The forward-model ensemble, or None when the method has none."""
    if not cfg.ensemble.enabled:
        return None
    return DisagreementEnsemble(cfg, cfg.train.seed + ENSEMBLE_OFFSET)


def ensemble_modules(cfg: RunConfig) -> dict[str, nn.Module]:
    """The ensemble's forward models as its weights message names them (at their initial
    weights): what a learner under per-row guidance scores its minibatch rows with."""
    return {"ensemble": forward_models(cfg, cfg.train.seed + ENSEMBLE_OFFSET)}


def make_onset_profile(cfg: RunConfig) -> OnsetProfile | None:
    """lambda_t and u_t around blind-spell onsets, for a run with blind spells and an
    ensemble; else None."""
    if cfg.pomdp.occlusion_mode != "blackout" or not cfg.ensemble.enabled:
        return None
    return OnsetProfile()


def make_schedule(cfg: RunConfig) -> Schedule:
    """The lambda_t schedule of the method."""
    return schedule_from_config(cfg.guidance, cfg.train.total_steps)


def make_actor_env(cfg: RunConfig, actor_index: int | None = None, env_index: int = 0) -> PomdpEnv:
    """A training env: the serial trainer's (no actor index) or env `env_index` of actor i."""
    if actor_index is None:
        return PomdpEnv(cfg.env, cfg.pomdp, cfg.train.seed)
    if not 0 <= env_index < ENVS_PER_ACTOR_MAX:
        raise ValueError(f"env_index {env_index} out of [0, {ENVS_PER_ACTOR_MAX})")
    seed = cfg.train.seed + ACTOR_ENV_OFFSET + ENVS_PER_ACTOR_MAX * actor_index + env_index
    return PomdpEnv(cfg.env, cfg.pomdp, seed)


def eval_base_seed(cfg: RunConfig) -> int:
    """Evaluation episode j is seeded eval_base_seed + j."""
    return cfg.train.seed + EVAL_OFFSET


def make_eval_envs(cfg: RunConfig) -> list[PomdpEnv]:
    """One evaluation env per evaluation episode (at least one), which `evaluate` steps
    together; every episode is reseeded from `eval_base_seed`."""
    return [PomdpEnv(cfg.env, cfg.pomdp, eval_base_seed(cfg) + j)
            for j in range(max(cfg.train.eval_episodes, 1))]


def learner_fingerprint(learner: GSACLearner | GRUSACLearner) -> str:
    """The fingerprint of the learner's actors and critic (e.g. its initial weights)."""
    return fingerprint({"critic": learner.critic, **learner.policy_modules()})


def fingerprint(modules: dict[str, nn.Module]) -> str:
    """A short SHA-256 of every parameter and buffer, to compare weights across processes."""
    digest = hashlib.sha256()
    for name in sorted(modules):
        for key, tensor in sorted(modules[name].state_dict().items()):
            digest.update(f"{name}.{key}".encode())
            digest.update(tensor.detach().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]
