"""Learner: ask/tell bookkeeping, reward checks, determinism, reuse, best-N, checkpoints."""
import os

import numpy as np
import pytest

from mcem_ros.core.episode import Episode
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.schedules import FixedSchedule, GeometricSchedule
from mcem_ros.core.seeding import episode_streams

from helpers import linear_policy

P = linear_policy(0, constant=True)  # u = th0 x + th1


def run(spec, a=2.0, c=-1.0, reward_offset=0.0, aborted=False):
    """Contextual bandit, repeated each step: x ~ N(0,1), r = exp(-(u - (a x + c))^2)."""
    st = episode_streams(spec.run_seed, spec.episode_id)
    L = spec.horizon + 1
    x = st.dynamics.standard_normal((L, 1))
    eps = np.stack([P.sample_eps(st.policy, spec.sigma) for _ in range(L)])
    phi = P.features(x)
    u = P.action(spec.theta, eps, phi)
    r = np.exp(-(u[:, 0] - (a * x[:, 0] + c)) ** 2) + reward_offset
    return Episode(spec.episode_id, spec.iteration, spec.theta, spec.sigma, spec.horizon, x, phi, eps,
                   u, u, r, aborted=aborted)


def make(**kw):
    args = dict(policy=P, schedule=FixedSchedule(0), theta0=np.zeros(2), sigma0=0.4,
                episodes_per_iteration=10, run_seed=5)
    args.update(kw)
    return Learner.paper(**args)


def ask_all(lr):
    specs = []
    while (s := lr.ask()) is not None:
        specs.append(s)
    return specs


def test_ask_hands_out_exactly_one_iteration():
    lr = make(schedule=GeometricSchedule(0.9, 0.95))
    specs = ask_all(lr)
    assert [s.episode_id for s in specs] == list(range(10))
    assert lr.ask() is None and lr.pending == 10 and not lr.ready
    sch = GeometricSchedule(0.9, 0.95)
    for s in specs:
        assert s.horizon == sch.sample_horizon(episode_streams(5, s.episode_id).horizon)
        assert s.iteration == 0 and np.array_equal(s.theta, np.zeros(2))
    for s in specs:
        lr.tell(run(s))
    assert lr.ready
    lr.update()
    assert [s.episode_id for s in ask_all(lr)] == list(range(10, 20))


def test_aborted_and_dropped_get_replacements():
    lr = make()
    specs = ask_all(lr)
    assert lr.tell(run(specs[0], aborted=True)) == "aborted"
    assert lr.drop(specs[1].episode_id) is True
    assert lr.drop(specs[1].episode_id) is False
    extra = ask_all(lr)
    assert [s.episode_id for s in extra] == [10, 11]
    for s in specs[2:] + extra:
        lr.tell(run(s))
    res = lr.update()
    assert res.episodes == 10 and res.aborted == 1 and res.dropped == 1
    assert res.episode_ids == tuple(range(2, 12))


def test_update_requires_ready():
    lr = make()
    ask_all(lr)
    with pytest.raises(RuntimeError, match="0 of 10"):
        lr.update()
    res = lr.update(force=True)
    assert not res.updated and res.reason == "no episodes" and np.array_equal(res.theta, np.zeros(2))


def test_tell_validation():
    lr = make()
    specs = ask_all(lr)
    with pytest.raises(ValueError, match="never handed out"):
        lr.tell(run(specs[0].__class__(99, 0, specs[0].theta, specs[0].sigma, 0, 5)))
    bad = run(specs[0], reward_offset=-2.0)
    with pytest.raises(ValueError, match=r"episode 0 step 0 .*>= 0"):
        lr.tell(bad)
    assert lr.pending == 10  # nothing recorded; the caller may drop it
    e = run(specs[1])
    e.r[0] = np.nan
    with pytest.raises(ValueError, match=r"episode 1 step 0 .*finite"):
        lr.tell(e)
    e = run(specs[2])
    e.iteration = 3
    with pytest.raises(ValueError, match="iteration"):
        lr.tell(e)
    assert lr.tell(run(specs[3])) == "used"
    assert lr.tell(run(specs[3])) == "duplicate"


def test_constructor_validation():
    with pytest.raises(ValueError, match="episodes_per_iteration"):
        make(episodes_per_iteration=0)
    with pytest.raises(ValueError, match="theta0"):
        make(theta0=np.zeros(3))
    with pytest.raises(ValueError, match="sigma"):
        make(sigma0=-1.0)
    with pytest.raises(ValueError, match="exclusive"):
        make(best_n=5, reuse_iterations=1)
    with pytest.raises(ValueError, match="reward_transform"):
        make(reward_transform="log")


def test_reward_transform_keeps_native():
    lr = make(reward_transform="shift", reward_shift=2.0)
    for s in ask_all(lr):
        lr.tell(run(s, reward_offset=-1.5))
    res = lr.update()
    assert res.updated and res.mean_native_return is not None
    assert res.mean_return == pytest.approx(res.mean_native_return + 2.0)


def test_order_of_tells_does_not_matter():
    out = []
    for order in (None, np.random.default_rng(0).permutation(10)):
        lr = make(schedule=GeometricSchedule(0.9, 0.95))
        specs = ask_all(lr)
        eps = [run(s) for s in specs]
        for i in (range(10) if order is None else order):
            lr.tell(eps[i])
        out.append(lr.update().theta)
    assert np.array_equal(out[0], out[1])


def test_contextual_bandit_converges():
    lr = make(episodes_per_iteration=100, sigma0=0.3)
    thetas = []
    for _ in range(50):
        for s in ask_all(lr):
            lr.tell(run(s))
        res = lr.update()
        assert res.updated and res.reused == 0 and res.ess == 100
        thetas.append(res.theta)
    np.testing.assert_allclose(np.mean(thetas[-20:], axis=0), [2.0, -1.0], atol=0.06)
    np.testing.assert_array_equal(lr.sigma, [0.3, 0.3])  # fixed sigma by default


def test_late_episode_dropped_or_reused():
    for reuse in (0, 1):
        lr = make(reuse_iterations=reuse)
        specs = ask_all(lr)
        for s in specs[:9]:
            lr.tell(run(s))
        r0 = lr.update(force=True)
        assert r0.episodes == 9
        late = run(specs[9])
        assert lr.tell(late) == ("buffered" if reuse else "dropped")
        for s in ask_all(lr):
            lr.tell(run(s))
        r1 = lr.update()
        if reuse:
            assert r1.reused == 10 and r1.dropped == 0 and r1.ess < 20
            assert 9 in r1.episode_ids
        else:
            assert r1.reused == 0 and r1.dropped == 1 and r1.ess == 10


def test_reuse_buffer_is_bounded():
    lr = make(reuse_iterations=2, schedule=GeometricSchedule(0.9, 0.95))
    for _ in range(5):
        for s in ask_all(lr):
            lr.tell(run(s))
        res = lr.update()
        assert lr.buffer_size <= 20 and res.updated
    assert res.reused == 20 and 0 < res.ess <= 30


def test_degenerate_batch_keeps_theta():
    lr = make()
    for s in ask_all(lr):
        e = run(s)
        e.r[:] = 0.0
        lr.tell(e)
    res = lr.update()
    assert not res.updated and "Q = 0" in res.reason
    assert np.array_equal(res.theta, np.zeros(2)) and lr.iteration == 1


def test_best_n_keeps_the_best_rollouts():
    lr = make(best_n=4)
    specs = ask_all(lr)
    eps = [run(s) for s in specs]
    for e in eps:
        lr.tell(e)
    res = lr.update()
    top = sorted(range(10), key=lambda i: -eps[i].r.sum())[:4]
    assert res.episode_ids == tuple(sorted(top)) and lr.buffer_size == 4
    for s in ask_all(lr):
        lr.tell(run(s))
    res = lr.update()
    assert len(res.episode_ids) == 4 and lr.buffer_size == 4


def test_adapt_sigma():
    lr = make(sigma_adaptation="em")
    for s in ask_all(lr):
        lr.tell(run(s))
    res = lr.update()
    assert not np.array_equal(res.sigma, np.full(2, 0.4)) and np.all(res.sigma > 0)


def test_sigma_min_is_a_setting_the_adaptation_keeps():
    from mcem_ros.learning.settings import LearnerSettings
    free, floored = make(sigma_adaptation="em"), make(sigma_adaptation="em", sigma_min=1.0)
    for lr in (free, floored):
        for s in ask_all(lr):
            lr.tell(run(s))
    assert np.all(free.update().sigma < 1.0) and np.all(floored.update().sigma >= 1.0)
    with pytest.raises(ValueError, match=r"sigma_min = -1: must be in \[0.0, inf\]"):
        LearnerSettings.from_params({"sigma_min": -1}, section=None)


def drive(lr, n_iter):
    for _ in range(n_iter):
        for s in ask_all(lr):
            lr.tell(run(s))
        lr.update()


def test_checkpoint_round_trip(tmp_path):
    kw = dict(schedule=GeometricSchedule(0.9, 0.95), reuse_iterations=1, reward_transform="clip")
    a = make(**kw)
    drive(a, 2)
    specs = ask_all(a)
    for s in specs[:6]:
        a.tell(run(s))
    path = tmp_path / "ck" / "learner.npz"
    a.save_checkpoint(path)
    assert os.listdir(path.parent) == ["learner.npz"]  # atomic: no temporary left behind
    b = Learner.load_checkpoint(path)
    assert b.iteration == a.iteration and b.n_collected == 6 and b.buffer_size == a.buffer_size
    re = ask_all(b)  # the handed-out, untold specs come back
    assert [(s.episode_id, s.horizon) for s in re] == [(s.episode_id, s.horizon) for s in specs[6:]]
    for lr in (a, b):
        for s in specs[6:]:
            lr.tell(run(s))
        lr.update()
        drive(lr, 2)
    np.testing.assert_array_equal(a.theta, b.theta)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    assert a.settings == b.settings and a.schedule.to_spec() == b.schedule.to_spec()


#: a checkpoint written before the learner kept its settings (the constructor's arguments in
#: its config): GeometricSchedule(0.9, 0.95), theta0 [0.5, -0.2], sigma0 [0.4, 0.3], 6 episodes,
#: run seed 5, reuse 1, episode exploration, power sigma, balance, identity, rank, ess, shift
#: 0.5 scale 2, theta_bounds [-5, 5, -5, 5], max_theta_step 1; two iterations done, 3 of the
#: third's episodes told (run_id 'old-run')
OLD_CHECKPOINT = os.path.join(os.path.dirname(__file__), "fixtures", "learner_before_settings.npz")


def test_a_checkpoint_from_before_the_settings_resumes_where_it_stopped():
    lr = Learner.load_checkpoint(OLD_CHECKPOINT)
    st = lr.settings
    assert (lr.iteration, lr.buffer_size, lr.n_collected, lr.run_id) == (2, 6, 3, "old-run")
    assert (st.algorithm, st.gamma, st.delta, st.episodes_per_iteration, st.run_seed) == ("mcem", 0.9, 0.95, 6, 5)
    assert (st.exploration, st.sigma_adaptation, st.importance, st.metric, st.weighting, st.trust_region,
            st.reuse_iterations, st.reward_transform, st.reward_shift, st.reward_scale) == (
        "episode", "power", "balance", "identity", "rank", "ess", 1, "shift", 0.5, 2.0)
    assert lr.bounds.max_step.tolist() == [1.0, 1.0]
    rest = ask_all(lr)
    assert [s.episode_id for s in rest] == [15, 16, 17]
    for s in rest:
        lr.tell(run(s))
    lr.update()
    # what the learner that wrote it computes for the same episodes
    np.testing.assert_allclose(lr.theta, [0.4258704722547147, -0.2323023989899795], rtol=1e-12)
    np.testing.assert_allclose(lr.sigma, [0.3194184443563273, 0.24711880541399744], rtol=1e-12)


def test_stale_theta_in_current_iteration_is_weighted():
    lr = make()
    specs = ask_all(lr)
    for i, s in enumerate(specs):
        if i == 0:  # ran with an older policy than handed out
            s = s.__class__(s.episode_id, s.iteration, s.theta + 0.5, s.sigma, s.horizon, s.run_seed)
        lr.tell(run(s))
    res = lr.update()
    assert res.updated and res.ess < 10


def test_per_decision_reuse():
    lr = make(reuse_iterations=1, per_decision=True, schedule=GeometricSchedule(0.9, 0.95))
    for _ in range(3):
        for s in ask_all(lr):
            lr.tell(run(s))
        res = lr.update()
        assert res.updated and np.all(np.isfinite(res.theta))
    assert res.reused == 10 and res.ess < 20
