"""The hand-written gradients (common.algo.manual_gsac) against autograd (common.algo.gsac.GSACLearner).

Both learners start from the same weights and get the same batches, lambdas and noise (the
global generator reseeded before each update). Their sums run in different orders, so they
agree to float32 rounding, not bit for bit: every metric to a relative 1e-5 and every
parameter, moment and target to 2e-6 absolute (seen: 2.4e-7 at most) after every one of 20 updates. An Adam step is
about lr = 3e-4 whatever the gradient's size, so a wrong or missing gradient term moves a
parameter by orders of magnitude more than that.
"""

from unittest import mock

import pytest
import torch

from bench.update import fixed_batch
from common.algo.gsac import FusedAdam, GSACLearner
from common.algo.manual_gsac import (
    CriticPass,
    ManualGradientGSACLearner,
    Sample,
    adam_in_torch_ops,
    linears,
    mlp_backward,
    mlp_forward,
)
from common.algo.networks import SquashedGaussianActor
from common.config import ConfigError, preset
from common.env.spec import dims
from common.run.builder import make_learner
from tests.test_fast_update import MODULES

UPDATES = 20


pytestmark = pytest.mark.usefixtures("one_thread")


def learner_state(learner, method):
    """Every parameter and buffer, and the optimisers' moments, by name."""
    out = {f"{name}.{k}": v.clone() for name in MODULES[method]
           for k, v in getattr(learner, name).state_dict().items()}
    for name, opt in learner.optimizers.items():
        for key, tensors in opt.state_dict().items():
            out.update({f"{name}.{key}.{i}": t.clone() for i, t in enumerate(tensors)})
    return out


def assert_close_states(a, b, when, atol=2e-6):
    assert a.keys() == b.keys()
    worst = {k: (a[k] - b[k]).abs().max().item() for k in a}
    off = {k: w for k, w in worst.items() if w > atol}
    assert not off, f"{when}: {off}"


def run_side_by_side(method, fast, updates, tol_metrics=1e-5, atol=2e-6):
    """bagsac-row (per-row guidance): each update gets one lambda_i per row, drawn at random."""
    cfg = preset(method).validate()
    per_row = method == "bagsac-row"
    torch.manual_seed(0)
    ref = GSACLearner(cfg)
    torch.manual_seed(0)
    other = fast(cfg)
    assert_close_states(learner_state(ref, method), learner_state(other, method), "start", 0.0)
    for k in range(updates):
        batch = fixed_batch(cfg, cfg.sac.batch_size, seed=k)
        lam = (torch.rand(cfg.sac.batch_size, generator=torch.Generator().manual_seed(k)) * 0.5
               if per_row else 0.05 * (k % 7))
        torch.manual_seed(100 + k)
        ref_metrics = ref.update(batch, lam)
        torch.manual_seed(100 + k)
        metrics = other.update(batch, lam)
        assert list(metrics) == list(ref_metrics), f"update {k}"
        for key, value in ref_metrics.items():
            assert metrics[key] == pytest.approx(value, rel=tol_metrics, abs=1e-7), \
                f"update {k}: {key}"
        assert_close_states(learner_state(ref, method), learner_state(other, method),
                            f"after update {k}", atol)
    assert other.updates == ref.updates == updates


@pytest.mark.parametrize("method", ["bagsac", "sac", "bagsac-row"])
def test_manual_gradients_follow_autograd(method):
    run_side_by_side(method, ManualGradientGSACLearner, UPDATES)


def compiled_as_services_make_it(cfg):
    """A compiled learner whose graph was first compiled on a throwaway one (compile_now)."""
    learner = ManualGradientGSACLearner(cfg, compiled=True)
    learner.compile_now()
    return learner


@pytest.mark.slow
@pytest.mark.parametrize("method", ["bagsac", "sac", "bagsac-row"])
def test_compiled_update_follows_autograd(method):
    """Inductor fuses the elementwise tails and the Adam steps, so its rounding differs again.
    Adam divides by sqrt(v): on an element whose gradient is ~1e-10 one way and 0 the other
    (a ReLU at its kink) a rounding becomes a step of up to lr. So parameters are held to
    1e-3 (~3 steps of lr 3e-4; sac's worst over 5 updates was 1.1e-4, bagsac's 1.4e-6),
    every metric to 1e-5 relative. A first compile takes ~30 s, a later one (Inductor's
    on-disk cache) a few."""
    run_side_by_side(method, compiled_as_services_make_it, 5, atol=1e-3)


def test_adam_in_torch_ops_is_the_fused_kernels_step():
    """The compiled update's Adam against torch._fused_adam_, eagerly, over 30 steps with
    gradients from 1 down to 1e-8: within a few float32 ulps of the parameters' size."""
    torch.manual_seed(0)
    params = [torch.randn(128, 75), torch.randn(128), torch.randn(())]
    fused, ops = (FusedAdam([p.clone() for p in params], 3e-4) for _ in range(2))
    for k in range(30):
        grads = [torch.randn_like(p) * 10.0 ** -(k % 9) for p in params]
        fused.step([g.clone() for g in grads])
        adam_in_torch_ops(ops, [g.clone() for g in grads])
    for state in ("params", "exp_avgs", "exp_avg_sqs"):
        for a, b in zip(getattr(fused, state), getattr(ops, state)):
            torch.testing.assert_close(b, a, rtol=1e-6, atol=1e-6)
    assert torch.equal(fused.step_count, ops.step_count)


def test_mlp_backward_matches_autograd_on_inputs_and_parameters():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(6, 8), torch.nn.ReLU(), torch.nn.Linear(8, 8),
                              torch.nn.ReLU(), torch.nn.Linear(8, 3))
    x = torch.randn(16, 6, requires_grad=True)
    dy = torch.randn(16, 3)
    net(x).backward(dy)
    with torch.no_grad():
        out, inputs = mlp_forward(linears(net), x.detach())
        grads, dx = mlp_backward(linears(net), inputs, dy, input_columns=slice(4, None))
    torch.testing.assert_close(out, net(x).detach())
    torch.testing.assert_close(grads, [p.grad for p in net.parameters()])
    torch.testing.assert_close(dx, x.grad[:, 4:])


def test_a_tie_between_the_critics_splits_the_gradient_as_torch_min_does():
    """Where Q1 = Q2, torch.min's backward gives each head half the gradient; elsewhere the
    lower head all of it. The pass's values are set to tie on the even rows."""
    cfg = preset("bagsac").validate()
    torch.manual_seed(0)
    critic = ManualGradientGSACLearner(cfg).critic
    x, a = torch.randn(8, dims(cfg).state), torch.rand(8, 2) * 2 - 1
    a_req = a.clone().requires_grad_(True)
    q1, q2 = critic(x, a_req)
    d1, d2 = (torch.autograd.grad(q.sum(), a_req, retain_graph=True)[0] for q in (q1, q2))
    tie = torch.arange(8) % 2 == 0
    with torch.no_grad():
        critic_pass = CriticPass(critic, x, a)
        critic_pass.q = [q1.detach(), torch.where(tie, q1, q2).detach()]
        _, d_action = critic_pass.min_q_action_grad(torch.ones(8))
    lower_is_q1 = (q1 < q2).unsqueeze(-1)
    expected = torch.where(tie.unsqueeze(-1), 0.5 * (d1 + d2), torch.where(lower_is_q1, d1, d2))
    torch.testing.assert_close(d_action, expected)


@pytest.mark.parametrize("mode, cls", [("autograd", GSACLearner),
                                       ("manual", ManualGradientGSACLearner),
                                       ("compiled", ManualGradientGSACLearner)])
def test_sac_update_picks_the_learner(mode, cls):
    cfg = preset("bagsac")
    cfg.sac.update = mode
    learner = make_learner(cfg.validate())
    assert type(learner) is cls
    assert getattr(learner, "compiled", False) == (mode == "compiled")


def test_sample_backward_matches_autograd_with_the_log_std_clamp_active():
    """Upstream gradients on the action, log pi and the mean at once; one log-sigma output
    pushed above LOG_STD_MAX, so the clamp's zero gradient is exercised."""
    torch.manual_seed(0)
    actor = SquashedGaussianActor(5, 2, hidden=16, layers=2)
    with torch.no_grad():
        actor.body[-1].bias[3] = 6.0  # log sigma of the second action dim, clamped to 2
    x, noise = torch.randn(32, 5), torch.randn(32, 2)
    d_action, d_logp, d_mean = torch.randn(32, 2), torch.randn(32), torch.randn(32, 2)
    with torch.no_grad():
        sample = Sample(actor, x, noise)
        grads = sample.backward(d_action, d_logp, d_mean)
    torch.manual_seed(1)
    with mock.patch("torch.randn_like", lambda t: noise):
        action, logp, _ = actor(x)
    mean = actor._mean_log_std(x)[0]
    torch.testing.assert_close(sample.action, action.detach())
    torch.testing.assert_close(sample.logp, logp.detach())
    expected = torch.autograd.grad((action * d_action).sum() + (logp * d_logp).sum()
                                   + (mean * d_mean).sum(), list(actor.parameters()))
    torch.testing.assert_close(grads, list(expected))
    assert expected[-1][3] == 0.0 and (sample.inside[:, 1] == 0).all()


def test_a_compiled_update_that_cannot_compile_says_so_in_one_line():
    cfg = preset("bagsac")
    cfg.sac.update = "compiled"
    learner = make_learner(cfg.validate())
    failing = mock.Mock(side_effect=RuntimeError(  # as Inductor words it, hint line included
        "InvalidCxxCompiler: No working C++ compiler\n\nSet TORCHDYNAMO_VERBOSE=1 for more"))
    with mock.patch("common.algo.manual_gsac.torch.compile", failing), \
            pytest.raises(ConfigError) as caught:
        learner.compile_now()
    message = str(caught.value)
    assert message.startswith("sac.update: compiled, but torch.compile fails here")
    assert "No working C++ compiler" in message and "sac.update=manual" in message
    assert "\n" not in message and "VERBOSE" not in message


def test_guards_are_skipped_only_while_the_inputs_layout_is_the_last_guarded_calls():
    """A guard-free call of the graph compiled for another minibatch shape would run its
    kernels on the wrong sizes: every new layout (a batch size, a per-row lambda, a column)
    goes through Dynamo's guards first."""
    cfg = preset("bagsac").validate()
    learner = ManualGradientGSACLearner(cfg)
    learner.compiled = True  # the guard logic without a compile: _steps records its stance
    stances = []
    learner._steps = lambda batch, lam, noises: stances.append(
        torch._dynamo.eval_frame._stance.skip_guard_eval_unsafe)
    noises = [torch.zeros(8, 2)] * 3
    wide, narrow = fixed_batch(cfg, 8), fixed_batch(cfg, 4)
    calls = [(wide, torch.tensor(0.1)), (wide, torch.tensor(0.2)), (narrow, torch.tensor(0.1)),
             (narrow, torch.tensor(0.1)), (narrow, torch.zeros(4)), (narrow, torch.zeros(4)),
             ({**narrow, "reward": narrow["reward"].double()}, torch.zeros(4))]
    for batch, lam in calls:
        learner.run_steps(batch, lam, noises)
    assert stances == [False, True, False, True, False, True, False]
    assert not torch._dynamo.eval_frame._stance.skip_guard_eval_unsafe  # restored
