"""The builder: one seed gives the same networks everywhere, and seeds that never collide."""

import torch

from common.config import preset
from common.run import builder


def test_actor_env_seeds_stay_off_the_eval_scenarios_and_apart():
    cfg = preset("bagsac").validate()
    eval_seeds = {builder.eval_base_seed(cfg) + j for j in range(100)}
    actor_seeds = {builder.make_actor_env(cfg, i, e).seed for i in range(3) for e in range(2)}
    assert len(actor_seeds) == 6 and not actor_seeds & eval_seeds
    serial = builder.make_actor_env(cfg).seed
    assert serial == cfg.train.seed and serial not in eval_seeds | actor_seeds  # the serial env
    eval_envs = builder.make_eval_envs(cfg)
    assert [env.seed for env in eval_envs] == [builder.eval_base_seed(cfg) + j
                                               for j in range(cfg.train.eval_episodes)]


def test_an_actor_process_starts_from_the_learners_initial_actors():
    cfg = preset("bagsac").validate()
    learner = builder.make_learner(cfg)
    torch.manual_seed(999)  # whatever the process drew before
    policy = builder.make_initial_policy(cfg)
    for name, module in learner.policy_modules().items():
        for (key, want), got in zip(module.state_dict().items(),
                                    getattr(policy, name).state_dict().values()):
            assert torch.equal(want, got), f"{name}.{key}"


def test_the_fingerprint_tells_seeds_apart():
    cfg = preset("bagsac").validate()
    same = builder.learner_fingerprint(builder.make_learner(cfg))
    assert builder.learner_fingerprint(builder.make_learner(cfg)) == same
    cfg.train.seed += 1
    assert builder.learner_fingerprint(builder.make_learner(cfg)) != same
