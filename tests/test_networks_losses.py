"""Networks, the pure loss functions, and where their gradients go."""

import copy

import numpy as np
import pytest
import torch

from common.algo import losses
from common.algo.gsac import GSACLearner, to_tensors
from common.algo.networks import BatchedEnsemble, SquashedGaussianActor, mlp
from common.algo.transitions import replay_columns
from common.config import preset


def test_batched_ensemble_equals_a_loop_of_member_mlps():
    ens = BatchedEnsemble(members=4, in_dim=6, out_dim=3, hidden=8, layers=2,
                          generator=torch.Generator().manual_seed(0))
    x = torch.randn(5, 6)
    out = ens(x)
    assert out.shape == (4, 5, 3)
    for i in range(4):
        member = mlp(6, 3, 8, 2)
        linears = [m for m in member if isinstance(m, torch.nn.Linear)]
        with torch.no_grad():
            for lin, w, b in zip(linears, ens.weights, ens.biases):
                lin.weight.copy_(w[i].T)
                lin.bias.copy_(b[i, 0])
        torch.testing.assert_close(member(x), out[i])
    # one minibatch per member
    per_member = torch.randn(4, 5, 6)
    assert ens(per_member).shape == (4, 5, 3)
    torch.testing.assert_close(ens(per_member)[2], ens(per_member[2])[2])


def test_members_start_different_and_use_one_matmul_per_layer():
    ens = BatchedEnsemble(5, 77, 25, 64, 2, generator=torch.Generator().manual_seed(1))
    assert len(ens.weights) == 3 and ens.weights[0].shape == (5, 77, 64)
    assert losses.disagreement(ens(torch.randn(3, 77))).min() > 0


def test_squashed_gaussian_log_prob_matches_change_of_variables():
    torch.manual_seed(0)
    actor = SquashedGaussianActor(4, 2, 16, 2)
    x = torch.randn(1000, 4)
    action, logp, mean_action = actor(x)
    assert action.shape == (1000, 2) and logp.shape == (1000,)
    assert action.abs().max() < 1 and torch.allclose(mean_action, actor.deterministic(x))
    mean, log_std = actor._mean_log_std(x)
    base = torch.distributions.Normal(mean, log_std.exp())
    pre = torch.atanh(action.clamp(-1 + 1e-6, 1 - 1e-6))
    expected = base.log_prob(pre).sum(-1) - torch.log(1 - action ** 2 + 1e-12).sum(-1)
    close = action.abs().max(-1).values < 0.99  # atanh is ill-conditioned near +-1
    torch.testing.assert_close(logp[close], expected[close], atol=2e-3, rtol=1e-3)


def test_polyak_update():
    src, tgt = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    with torch.no_grad():
        for p in src.parameters():
            p.fill_(1.0)
        for p in tgt.parameters():
            p.fill_(3.0)
    losses.polyak_update(tgt, src, tau=0.25)
    for p in tgt.parameters():
        assert torch.allclose(p, torch.full_like(p, 0.75 * 3.0 + 0.25 * 1.0))


def test_td_target_uses_the_min_of_the_twin_and_stops_at_terminals():
    y = losses.td_target(reward=torch.tensor([1.0, 1.0]), terminal=torch.tensor([0.0, 1.0]),
                         next_q1=torch.tensor([5.0, 5.0]), next_q2=torch.tensor([4.0, 4.0]),
                         next_logp=torch.tensor([-1.0, -1.0]), alpha=0.5, gamma=0.9)
    assert y.tolist() == pytest.approx([1.0 + 0.9 * (4.0 + 0.5), 1.0])


def test_control_loss_gradients_reach_the_control_actor_and_never_d():
    control = torch.nn.Linear(3, 2)
    distill = torch.nn.Linear(3, 2)
    h = torch.randn(8, 3)
    c_mean, d_out = control(h), distill(h)
    loss = losses.control_actor_loss(q=torch.zeros(8), logp=torch.zeros(8), alpha=0.1,
                                     control_action=c_mean, distilled_action=d_out, lam=0.5)
    loss.backward()
    assert control.weight.grad is not None and control.weight.grad.abs().sum() > 0
    assert distill.weight.grad is None
    expected = 0.5 * ((c_mean - d_out) ** 2).sum(-1).mean()
    assert loss.item() == pytest.approx(expected.item())


def test_lambda_scales_only_the_distillation_term():
    a, d = torch.tensor([[0.5, 0.0]]), torch.tensor([[0.0, 0.0]])
    q, logp = torch.tensor([2.0]), torch.tensor([-1.0])
    base = losses.max_entropy_actor_loss(q, logp, 0.2).item()
    assert base == pytest.approx(0.2 * -1.0 - 2.0)
    assert losses.control_actor_loss(q, logp, 0.2, a, d, lam=0.0).item() == pytest.approx(base)
    assert losses.control_actor_loss(q, logp, 0.2, a, d, lam=2.0).item() == \
        pytest.approx(base + 2.0 * 0.25)


def test_a_lambda_per_row_weights_each_rows_distillation_term():
    a, d = torch.tensor([[0.5, 0.0], [0.0, 1.0]]), torch.zeros(2, 2)  # ||a - d||^2: 0.25, 1.0
    q, logp = torch.tensor([2.0, 1.0]), torch.tensor([-1.0, -2.0])
    base = (0.2 * -1.0 - 2.0 + 0.2 * -2.0 - 1.0) / 2  # -1.8
    rows = torch.tensor([0.1, 0.5])
    loss = losses.control_actor_loss(q, logp, 0.2, a, d, lam=rows)
    assert loss.item() == pytest.approx(base + (0.1 * 0.25 + 0.5 * 1.0) / 2)  # -1.5375
    # not the mean lambda on the mean penalty: 0.3 x 0.625 = 0.1875, not 0.2625
    assert losses.control_actor_loss(q, logp, 0.2, a, d, lam=0.3).item() == pytest.approx(base + 0.1875)


def test_distillation_and_temperature_losses_leave_their_targets_alone():
    teacher = torch.randn(4, 2, requires_grad=True)
    student = torch.randn(4, 2, requires_grad=True)
    losses.distillation_loss(student, teacher).backward()
    assert teacher.grad is None and student.grad is not None
    log_alpha = torch.zeros((), requires_grad=True)
    logp = torch.full((4,), -1.0, requires_grad=True)
    loss = losses.temperature_loss(log_alpha, logp, target_entropy=-2.0)
    loss.backward()
    assert logp.grad is None
    # entropy 1 > target -2, so log_alpha's gradient is positive (alpha decreases)
    assert log_alpha.grad.item() == pytest.approx(-(-1.0 - 2.0))


def fake_batch(cfg, n=32, seed=0):
    rng = np.random.default_rng(seed)
    batch = {k: rng.normal(size=(n, *shape)).astype(np.float32)
             for k, shape in replay_columns(cfg).items()}
    batch["terminal"] = (rng.random(n) < 0.1).astype(np.float32)
    return batch


def snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def changed(before, module):
    return any(not torch.equal(a, b) for a, b in zip(before, module.parameters()))


def test_learner_update_moves_every_network_and_reports_finite_losses():
    torch.manual_seed(0)
    cfg = preset("gsac").validate()
    learner = GSACLearner(cfg)
    nets = {n: getattr(learner, n) for n in ("critic", "guiding", "control", "distill")}
    before = {n: snapshot(m) for n, m in nets.items()}
    target_before = snapshot(learner.critic_target)
    metrics = learner.update(to_tensors(fake_batch(cfg)), lam=0.1)
    assert all(changed(before[n], m) for n, m in nets.items())
    assert changed(target_before, learner.critic_target)
    assert all(np.isfinite(v) for v in metrics.values())
    assert {"critic_loss", "guiding_loss", "control_loss", "distill_loss", "alpha_guiding",
            "alpha_control", "distill_gap"} <= metrics.keys()
    # actor losses must not leave stale gradients on the critic
    assert all(p.requires_grad for p in learner.critic.parameters())


def test_lambda_changes_the_control_actor_and_nothing_else():
    cfg = preset("gsac").validate()
    results = {}
    for lam in (0.0, 5.0):
        torch.manual_seed(0)
        learner = GSACLearner(cfg)
        torch.manual_seed(1)
        learner.update(to_tensors(fake_batch(cfg)), lam=lam)
        results[lam] = {n: snapshot(getattr(learner, n))
                        for n in ("critic", "guiding", "control", "distill")}
    for name in ("critic", "guiding", "distill"):
        assert all(torch.equal(a, b) for a, b in zip(results[0.0][name], results[5.0][name]))
    assert any(not torch.equal(a, b) for a, b in zip(results[0.0]["control"], results[5.0]["control"]))


@pytest.mark.parametrize("method", ["bagsac", "sac"])
def test_the_critic_regresses_onto_eq1_computed_by_hand(method):
    """y = r + gamma (1 - d) (min_i Q'_i(x', a') - alpha log pi(a'|x')), a' ~ pi(.|x'): pi_g on
    s' with alpha_g for a guided critic (on s), pi_c on o' with alpha_c for vanilla SAC (on o)."""
    torch.manual_seed(0)
    cfg = preset(method).validate()
    learner = GSACLearner(cfg)
    batch = to_tensors(fake_batch(cfg))
    x = "state" if cfg.sac.guided else "history"
    actor, temp = ((learner.guiding, learner.guiding_temp) if cfg.sac.guided
                   else (learner.control, learner.control_temp))
    actor, alpha = copy.deepcopy(actor), temp.alpha.item()
    critic, target = copy.deepcopy(learner.critic), copy.deepcopy(learner.critic_target)
    with torch.no_grad():
        torch.manual_seed(5)  # the update's first draw is a' ~ pi(.|x')
        next_action, next_logp, _ = actor(batch["next_" + x])
        next_q = torch.min(*target(batch["next_" + x], next_action))
        y = batch["reward"] + cfg.sac.gamma * (1 - batch["terminal"]) * (next_q - alpha * next_logp)
        q1, q2 = critic(batch[x], batch["action"])
        want = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
    torch.manual_seed(5)
    metrics = learner.update(batch, lam=0.1)
    assert metrics["critic_loss"] == pytest.approx(want.item(), rel=1e-5)
    assert metrics["q_mean"] == pytest.approx(q1.mean().item(), rel=1e-5)


def test_d_regresses_the_updated_guiding_actors_deterministic_action():
    torch.manual_seed(0)
    cfg = preset("bagsac").validate()
    learner = GSACLearner(cfg)
    batch = to_tensors(fake_batch(cfg))
    distill = copy.deepcopy(learner.distill)  # D before its step: the loss is of that D
    metrics = learner.update(batch, lam=0.1)
    with torch.no_grad():
        teacher = learner.guiding.deterministic(batch["state"])  # pi_g after its own step
        want = ((distill(batch["history"]) - teacher) ** 2).sum(-1).mean()
    assert metrics["distill_loss"] == pytest.approx(want.item(), rel=1e-5)
