"""Rewards: >= 0 and finite, or a named transform."""
import numpy as np
import pytest

from mcem_ros.learning.rewards import RewardTransform, make_transform


def validate_rewards(r, episode_id=None, transform=None):
    """Rewards checked (and transformed if configured), through the public transform."""
    return make_transform(transform).apply(r, episode_id)


def test_valid_rewards_pass_unchanged():
    r = np.array([0.0, 0.5, 1.0])
    np.testing.assert_array_equal(validate_rewards(r, 3), r)


def test_negative_reward_names_episode_and_step():
    with pytest.raises(ValueError, match=r"episode 12 step 2 .*>= 0"):
        validate_rewards(np.array([0.1, 0.2, -0.3]), 12)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_rejected_even_with_transform(bad):
    for tr in ("none", "exp", "shift", "clip"):
        with pytest.raises(ValueError, match=r"episode 4 step 1 .*finite"):
            validate_rewards(np.array([0.0, bad]), 4, tr)


def test_transforms():
    r = np.array([-2.0, 0.0, 1.0])
    np.testing.assert_allclose(validate_rewards(r, 0, "exp"), np.exp(r))
    np.testing.assert_allclose(validate_rewards(r, 0, {"name": "exp", "scale": 0.5}), np.exp(0.5 * r))
    np.testing.assert_allclose(validate_rewards(r, 0, {"name": "shift", "shift": 2.0}), r + 2.0)
    np.testing.assert_allclose(validate_rewards(r, 0, "clip"), [0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match=r"step 0 .*shift"):
        validate_rewards(r, 0, {"name": "shift", "shift": 1.0})


def test_transform_config_errors():
    with pytest.raises(ValueError, match="name"):
        RewardTransform("log")
    with pytest.raises(ValueError, match="scale"):
        RewardTransform("exp", scale=0.0)
    with pytest.raises(ValueError, match="unknown keys"):
        make_transform({"name": "exp", "offset": 1})
    with pytest.raises(ValueError):
        make_transform(3)
    assert make_transform(None).identity
