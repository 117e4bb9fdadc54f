"""Task gym: the batch model against gymnasium itself, step for step, and its refusals."""
from __future__ import annotations

import gymnasium
import numpy as np
import pytest

from mcem_ros.core.episode import EpisodeSpec
from mcem_ros.core.seeding import episode_streams, reset_seed, seed_of
from mcem_ros.learning.rollout import evaluate, rollout
from mcem_ros.learning.tasks import get_task, make_policy, task_of
from mcem_ros.models.base import state_reward
from mcem_ros.models.gym import GymEnv, GymModel, parse_env_kwargs

ENVS = ("InvertedPendulum-v5", "MountainCarContinuous-v0", "Swimmer-v5")


@pytest.mark.parametrize("env_id", ENVS)
def test_rows_step_exactly_as_gymnasium(env_id):
    """Each row is its own env: the same seeds and actions give gymnasium's observations,
    rewards and terminations bit for bit; actions are clipped to the Box first; each reward
    arrives with the state it leads to, 0 with the reset state."""
    model = GymModel(env_id)
    rng = np.random.default_rng(3)
    w0 = rng.standard_normal((3, 1))
    s = model.reset(w0)
    refs = [gymnasium.make(env_id, max_episode_steps=-1) for _ in range(3)]
    obs = np.array([r.reset(seed=seed_of(w[0]))[0] for r, w in zip(refs, w0)])
    assert np.array_equal(model.observe(s), obs)
    assert np.array_equal(state_reward(model, s, model.observe(s)), np.zeros(3))
    done = np.zeros(3, dtype=bool)
    for _ in range(60):
        u = 2.0 * model.u_high * rng.standard_normal((3, model.action_dim))  # beyond the Box too
        rows = np.flatnonzero(~done)
        s_new, term = model.step(s[rows], u[rows], np.zeros((rows.size, 0)))
        for k, i in enumerate(rows):
            x, r, terminated, truncated, _ = refs[i].step(np.clip(u[i], model.u_low, model.u_high))
            assert np.array_equal(model.observe(s_new[k:k + 1])[0], np.asarray(x, float))
            assert state_reward(model, s_new[k:k + 1], None)[0] == r
            assert term[k] == (terminated or truncated)
        s = s.copy()
        s[rows] = s_new
        done[rows] = term
        if done.all():
            break


def test_the_episode_limit_ends_episodes_as_gymnasiums_time_limit():
    """max_steps ends an episode where gymnasium's TimeLimit truncates it (reason 'time
    limit'); terminated ends it with reason 'terminated'."""
    env = GymEnv("MountainCarContinuous-v0", max_steps=25)
    ref = gymnasium.make("MountainCarContinuous-v0", max_episode_steps=25)
    env.reset(7), ref.reset(seed=7)
    for t in range(25):
        x, r, terminal, reason = env.step([0.3])
        _, r_ref, terminated, truncated, _ = ref.step(np.array([0.3]))
        assert (r, terminal) == (r_ref, terminated or truncated)
    assert reason == "time limit" and truncated
    with pytest.raises(RuntimeError, match="reset first"):
        env.step([0.0])
    pend = GymEnv("InvertedPendulum-v5")
    assert pend.max_steps == 1000 and pend.limit == 1000
    pend.reset(1)
    for _ in range(1000):
        _, _, terminal, reason = pend.step([3.0])  # pushed over
        if terminal:
            break
    assert (terminal, reason) == (True, "terminated")


def test_a_rollout_sees_the_reward_of_each_transition_with_the_state_it_reached():
    """Through the batch rollout an episode's r_0 = 0 and r_t = gymnasium's reward of the step
    into x_t; the env of an episode is seeded by reset_seed(run_seed, episode_id)."""
    task = get_task("gym", env="MountainCarContinuous-v0")
    model = task.make_model()
    policy = make_policy(task.blocks, model.obs_dim)
    theta = np.array([0.0, 20.0, 0.1])
    specs = [EpisodeSpec(eid, 0, theta, np.full(3, 0.5), 40, 5, "episode") for eid in (0, 1)]
    episodes = rollout(model, policy, specs)
    for spec, ep in zip(specs, episodes):
        ref = gymnasium.make("MountainCarContinuous-v0", max_episode_steps=-1)
        x, _ = ref.reset(seed=reset_seed(spec.run_seed, spec.episode_id))
        assert np.array_equal(ep.x[0], x) and ep.r[0] == 0.0
        for t in range(1, ep.length):
            x, r, _, _, _ = ref.step(ep.u_applied[t - 1])
            assert np.array_equal(ep.x[t], x) and ep.r[t] == r
    # the seed is the one the shipped sims' reset noise comes from
    w0 = episode_streams(5, 1).dynamics.standard_normal((1, 1))
    assert reset_seed(5, 1) == seed_of(w0[0, 0])


def test_deterministic_evaluation_counts_inverted_pendulum_survival():
    """The value of a theta is its return: InvertedPendulum's survival steps over 1000 steps; a
    stabilizing gain survives them all, theta = 0 falls within 50."""
    task = get_task("gym")
    model = task.make_model()
    policy = make_policy(task.blocks, model.obs_dim)
    good = evaluate(model, policy, np.array([0.5, 5.0, 0.5, 1.0, 0.0]), 5, 1000, 1.0, seed=12345)
    assert good.returns.tolist() == [1000.0] * 5
    zero = evaluate(model, policy, np.zeros(5), 5, 1000, 1.0, seed=12345)
    assert zero.returns.max() < 50


def test_states_of_an_earlier_reset_are_refused():
    model = GymModel("MountainCarContinuous-v0")
    old = model.reset(np.zeros((2, 1)))
    model.reset(np.ones((2, 1)))
    with pytest.raises(ValueError, match="earlier reset"):
        model.step(old, np.zeros((2, 1)), np.zeros((2, 0)))
    with pytest.raises(ValueError, match="transition"):
        model.reward(model.observe(old))


def test_the_task_takes_its_spaces_from_the_env():
    t = get_task("gym", env="Swimmer-v5")
    assert t.sim == "gym_sim" and t.blocks == (((0, 1, 2, 3, 4, 5, 6, 7), True),) * 2
    assert t.theta0 == (0.0,) * 18
    m = t.make_model(max_steps=10)
    assert (m.obs_dim, m.action_dim, m.max_steps) == (8, 2, 10)
    assert m.u_low.tolist() == [-1.0, -1.0] and m.dt == pytest.approx(0.04)
    assert task_of("gym", {"env": "Swimmer-v5", "other": 1}) is t
    wide = get_task("gym", env="Swimmer-v5", env_kwargs="{exclude_current_positions_from_observation: false}")
    assert wide.make_model().obs_dim == 10


@pytest.mark.parametrize("kwargs, match", [
    ({"env": "CartPole-v1"}, r"action space Discrete\(2\) is not a 1-D Box"),
    ({"env": "InvertedPendulm-v5"}, "Did you mean"),
    ({"env": "InvertedPendulum-v5", "env_kwargs": "{no_such: 1}"}, "no_such"),
    ({"env": "InvertedPendulum-v5", "env_kwargs": "[1, 2]"}, "expected a YAML mapping"),
    ({"environment": "x"}, "unknown model parameter 'environment'"),
])
def test_bad_envs_are_one_line_errors(kwargs, match):
    with pytest.raises(ValueError, match=match) as info:
        get_task("gym", **kwargs)
    assert "\n" not in str(info.value)


def test_env_kwargs_from_text_or_mapping():
    assert parse_env_kwargs("") == {} and parse_env_kwargs(None) == {}
    assert parse_env_kwargs("{a: 1, b: [2]}") == {"a": 1, "b": [2]}
    assert parse_env_kwargs({"a": 1}) == {"a": 1}
    with pytest.raises(ValueError):
        parse_env_kwargs("a: [")
