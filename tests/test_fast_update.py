"""The fast update (common.algo.gsac) against the reference update (bench/reference_gsac.py).

Both learners start from the same seed, so from the same weights, and get the same batches,
lambdas and noise (the global generator reseeded before each update). The fast update runs the
same floating-point operations on the same operands, in fewer calls: the four actor losses'
gradients from one backward of their sum (each is the only term on its own parameters, and the
sum passes each a gradient of exactly 1), the Adam kernel of torch.optim.Adam(fused=True) called
directly, in-place ReLUs. So the check is exact equality, of every metric and every parameter,
after every one of 20 updates.
"""

import json

import pytest
import torch

from bench.reference_gsac import ReferenceGSACLearner
from bench.update import fixed_batch
from common.algo.gsac import FusedAdam, GSACLearner, UpdateMetrics
from common.config import preset

UPDATES = 20
MODULES = {"bagsac": ("critic", "critic_target", "control", "control_temp", "guiding",
                      "guiding_temp", "distill"),
           "sac": ("critic", "critic_target", "control", "control_temp")}
MODULES["bagsac-row"] = MODULES["bagsac"]


pytestmark = pytest.mark.usefixtures("one_thread")


def state(learner, method):
    return {f"{name}.{k}": v.clone() for name in MODULES[method]
            for k, v in getattr(learner, name).state_dict().items()}


def assert_same_state(ref, fast, method, when):
    a, b = state(ref, method), state(fast, method)
    assert a.keys() == b.keys()
    differ = [k for k in a if not torch.equal(a[k], b[k])]
    assert not differ, f"{when}: {differ}"


@pytest.mark.parametrize("method", ["bagsac", "sac"])
def test_fast_update_equals_the_reference_bit_for_bit(method):
    cfg = preset(method).validate()
    torch.manual_seed(0)
    ref = ReferenceGSACLearner(cfg)
    torch.manual_seed(0)
    fast = GSACLearner(cfg)
    assert_same_state(ref, fast, method, "initial weights")
    for k in range(UPDATES):
        batch = fixed_batch(cfg, cfg.sac.batch_size, seed=k)
        lam = 0.05 * (k % 7)  # nonzero lambdas, changing as the adaptive schedule's do
        torch.manual_seed(100 + k)
        ref_metrics = ref.update(batch, lam)
        torch.manual_seed(100 + k)
        fast_metrics = fast.update(batch, lam)
        assert list(fast_metrics.items()) == list(ref_metrics.items()), f"update {k}"
        assert_same_state(ref, fast, method, f"after update {k}")
    assert fast.updates == ref.updates == UPDATES


def test_fast_update_leaves_no_gradients_behind():
    cfg = preset("bagsac").validate()
    learner = GSACLearner(cfg)
    learner.update(fixed_batch(cfg, 32), lam=0.1)
    nets = (learner.critic, learner.guiding, learner.control, learner.distill)
    assert all(p.grad is None and p.requires_grad for net in nets for p in net.parameters())


def test_fused_adam_equals_torch_adam_fused():
    """Including a gradient that autograd hands back as a broadcast (stride-0) view."""
    torch.manual_seed(0)
    ours = [torch.nn.Parameter(torch.randn(5, 3)), torch.nn.Parameter(torch.randn(3))]
    theirs = [torch.nn.Parameter(p.detach().clone()) for p in ours]
    fused, adam = FusedAdam(ours, lr=1e-2), torch.optim.Adam(theirs, lr=1e-2, fused=True)

    def loss(params, x):
        w, b = params
        return ((w @ x).sum() + b.sum()) ** 2  # d/db is an expanded scalar

    for _ in range(5):
        x = torch.randn(3)
        fused.minimise(loss(ours, x))
        adam.zero_grad()
        loss(theirs, x).backward()
        adam.step()
        assert all(torch.equal(a, b) for a, b in zip(ours, theirs))


def test_update_metrics_read_as_a_mapping_of_floats():
    metrics = UpdateMetrics({"a": torch.tensor(1.5), "b": torch.tensor(-2.0)})
    assert list(metrics) == ["a", "b"] and len(metrics) == 2
    assert dict(metrics) == {"a": 1.5, "b": -2.0} and {**metrics}["b"] == -2.0
    assert all(type(v) is float for v in metrics.values())
    assert json.loads(json.dumps({**metrics})) == {"a": 1.5, "b": -2.0}
