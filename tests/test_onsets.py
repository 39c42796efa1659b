"""lambda_t and u_t aligned to blind-spell onsets, per env, on hand-made rows."""

import numpy as np
import pytest

from common.run.onsets import OnsetProfile


def feed(profile, env, blind, start=0, counted=True):
    """Rows of `env` whose lambda is the row's own index and u = 10**index."""
    for k, b in enumerate(blind):
        profile.add(env, bool(b), 10.0 ** (start + k), float(start + k), counted)


def test_each_onset_is_averaged_from_its_own_envs_rows():
    profile = OnsetProfile(before=2, after=3)
    # env a: an onset at its row 4 and another at row 9; env b, interleaved: one at row 5
    a = [0, 0, 0, 0, 1, 1, 0, 0, 0, 1, 1, 1, 1, 0]
    b = [0, 0, 0, 0, 0, 1, 0, 0, 0]
    for k in range(max(len(a), len(b))):  # the rows of the two envs arrive interleaved
        if k < len(a):
            feed(profile, "a", [a[k]], start=k)
        if k < len(b):
            feed(profile, "b", [b[k]], start=100 + k)
    out = profile.result()
    assert out["offsets"] == [-2, -1, 0, 1, 2, 3] and out["onsets"] == 3
    # windows: a rows 2..7, a rows 7..12, b rows 103..108
    expected = (np.arange(2, 8) + np.arange(7, 13) + np.arange(103, 109)) / 3
    assert out["lambda"] == pytest.approx(expected.tolist())
    assert out["log10_u"] == pytest.approx(expected.tolist())


def test_onsets_in_the_warmup_or_without_a_full_window_are_left_out():
    profile = OnsetProfile(before=3, after=2)
    feed(profile, "a", [0, 1, 0, 0, 0, 0])  # an onset with one row before it
    feed(profile, "b", [0, 0, 0, 1, 0, 0], counted=False)  # in the warmup
    feed(profile, "c", [0, 0, 0, 1, 0])  # its window never fills
    assert profile.result()["onsets"] == 0 and profile.result()["lambda"] is None


def test_the_profile_resumes_from_its_state():
    blind = [0, 0, 0, 1, 1, 0, 0, 1, 0, 0, 0, 0]
    whole, first = OnsetProfile(2, 2), OnsetProfile(2, 2)
    feed(whole, "a", blind)
    feed(first, "a", blind[:5])
    second = OnsetProfile(2, 2)
    second.load_state_dict(first.state_dict())
    feed(second, "a", blind[5:], start=5)
    assert second.result() == whole.result() and whole.result()["onsets"] == 2
