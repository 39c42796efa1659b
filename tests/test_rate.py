"""The one rate-control rule: updates due per inserted transition, and its inverse."""

import math

import pytest

from common.algo.rate import UpdateRatio


@pytest.mark.parametrize("ups", [1.0, 0.5, 2.0, 0.3, 0.29])
def test_target_is_the_ratio_of_steps_since_learning_started(ups):
    rate = UpdateRatio(ups, learning_starts=256)
    assert rate.target_updates(0) == rate.target_updates(255) == 0
    for inserted in (256, 257, 300, 1000, 50_000):
        exact = ups * (inserted - 255)
        assert rate.target_updates(inserted) == math.floor(round(exact, 6))


def test_the_ratio_is_one_update_per_step_once_caught_up():
    rate = UpdateRatio(1.0, learning_starts=256)
    assert rate.target_updates(50_000) == 50_000 - 256 + 1
    assert rate.ratio(50_000, rate.target_updates(50_000)) == 1.0


@pytest.mark.parametrize("ups", [1.0, 0.5, 2.0])
def test_consumed_inverts_the_target_and_backlog_has_the_right_sign(ups):
    rate = UpdateRatio(ups, learning_starts=100)
    for inserted in (100, 150, 999):
        caught_up = rate.target_updates(inserted)
        assert 0 <= rate.backlog(inserted, caught_up) < 1.0 / ups  # within one update
        assert rate.backlog(inserted, 0) > 0  # nothing done yet: all of it is owed
        assert rate.backlog(inserted, caught_up + 10) < 0  # the learner is ahead
    assert rate.backlog(50, 0) < 0  # before learning starts nothing is owed
