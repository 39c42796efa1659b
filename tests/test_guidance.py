"""lambda_t schedules and the disagreement of paper Eq. 4, against hand-computed values."""

import numpy as np
import pytest
import torch

from common.algo.guidance import AdaptiveLambda, LinearDecay, PerRowLambda, ThresholdLambda, make_schedule
from common.algo.losses import disagreement
from common.config import GuidanceConfig


def test_eq4_on_a_three_member_toy_ensemble():
    # members predict, for one input, the points (0,0), (1,0), (0,2)
    preds = torch.tensor([[[0.0, 0.0]], [[1.0, 0.0]], [[0.0, 2.0]]])
    # pairs: |(0,0)-(1,0)|^2 = 1, |(0,0)-(0,2)|^2 = 4, |(1,0)-(0,2)|^2 = 5; 2/(3*2) * 10 = 10/3
    assert disagreement(preds).item() == pytest.approx(10.0 / 3.0)


def test_eq4_matches_the_explicit_pair_sum():
    preds = torch.randn(5, 7, 25, generator=torch.Generator().manual_seed(0))
    n = preds.shape[0]
    explicit = sum(((preds[i] - preds[j]) ** 2).sum(-1) for i in range(n) for j in range(i + 1, n))
    torch.testing.assert_close(disagreement(preds), 2 * explicit / (n * (n - 1)))


def test_one_member_has_zero_disagreement():
    assert disagreement(torch.ones(1, 3, 4)).tolist() == [0.0, 0.0, 0.0]


def adaptive(warmup=10, **kw) -> AdaptiveLambda:
    return AdaptiveLambda(GuidanceConfig(mode="adaptive", warmup_steps=warmup, **kw))


def test_adaptive_holds_lambda_max_through_warmup_then_calibrates_p10_p90():
    sched = adaptive(warmup=11)
    warm = [float(v) for v in range(11)]  # 0..10: P10 = 1, P90 = 9
    assert [sched(t, u) for t, u in enumerate(warm)] == [0.5] * 11
    assert sched.calibration() == {}
    lam = sched(11, 5.0)  # halfway between u_lo and u_hi
    assert sched.calibration() == {"u_lo": pytest.approx(1.0), "u_hi": pytest.approx(9.0)}
    assert lam == pytest.approx(0.01 + 0.49 * 0.5)
    assert sched(12, 3.0) == pytest.approx(0.01 + 0.49 * 0.25)


def test_adaptive_clips_below_u_lo_and_above_u_hi():
    sched = adaptive(warmup=11)
    for t in range(11):
        sched(t, float(t))
    assert sched(11, -100.0) == pytest.approx(0.01)
    assert sched(12, 0.5) == pytest.approx(0.01)
    assert sched(13, 1e9) == pytest.approx(0.5)


def test_adaptive_requires_disagreement():
    with pytest.raises(ValueError):
        adaptive()(0, None)


def test_threshold_gates_on_the_warmup_median():
    sched = ThresholdLambda(GuidanceConfig(mode="threshold", warmup_steps=5))
    for t, u in enumerate([1.0, 2.0, 3.0, 4.0, 5.0]):
        assert sched(t, u) == 0.5
    assert sched(5, 3.5) == 0.5
    assert sched.calibration() == {"tau": 3.0}
    assert sched(6, 3.0) == 0.01
    assert sched(7, 0.1) == 0.01


def test_linear_decay_end_points_and_midpoint():
    sched = LinearDecay(0.01, 0.5, total_steps=1000)
    assert sched(0) == pytest.approx(0.5)
    assert sched(500) == pytest.approx(0.255)
    assert sched(1000) == pytest.approx(0.01)
    assert sched(5000) == pytest.approx(0.01)


def test_make_schedule_by_mode():
    assert make_schedule(GuidanceConfig(mode="fixed", lambda_fixed=0.1), 10)(3) == 0.1
    assert make_schedule(GuidanceConfig(mode="none"), 10)(3) == 0.0
    assert make_schedule(GuidanceConfig(mode="adaptive"), 10).needs_disagreement
    assert not make_schedule(GuidanceConfig(mode="linear"), 10).needs_disagreement


def test_per_row_gives_each_row_eq5_of_its_own_disagreement():
    sched = PerRowLambda(GuidanceConfig(mode="per-row", warmup_steps=11))
    u_rows = np.array([-1.0, 1.0, 3.0, 5.0, 9.0, 20.0])
    assert sched.row_lambdas(u_rows, {}).tolist() == [0.5] * 6  # warmup: lambda_max, every row
    for t in range(11):  # u_t = 0..10: u_lo = P10 = 1, u_hi = P90 = 9
        sched(t, float(t))
    lam_t = sched(11, 5.0)
    rows = sched.row_lambdas(u_rows, sched.calibration())
    # each row's place in [1, 9]: 0 (clipped), 0, 0.25, 0.5, 1, 1 (clipped)
    assert rows.dtype == np.float32
    assert rows.tolist() == pytest.approx([0.01, 0.01, 0.1325, 0.255, 0.5, 0.5], rel=1e-6)
    assert lam_t == pytest.approx(0.255)  # lambda_t still follows the newest transition's u_t

