"""Exploration held per episode: parameter-space importance ratios, ESS, the PoWER reduction,
sigma adaptation, relative sigma, and the settings table."""
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from mcem_ros.core.episode import EpisodeBatch
from mcem_ros.learning.importance import episode_importance, parameter_log_ratios
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.mstep import mstep
from mcem_ros.learning.schedules import FixedSchedule, GeometricSchedule
from mcem_ros.core.seeding import episode_streams
from mcem_ros.learning.opening import new_learner
from mcem_ros.learning.settings import FIELDS, LearnerSettings, field_table
from mcem_ros.learning.sigma import relative_sigma

from helpers import LINE, ask_all, held_episode


def test_parameter_ratio_matches_brute_force_density_ratio():
    th_old, s_old = np.array([0.5, -0.2]), np.array([0.3, 0.4])
    eps = [held_episode(i, [0.9, 0.1], [0.5, 0.2], 6) for i in range(5)]
    eps += [held_episode(5 + i, [0.2, -0.5], [0.25, 0.6], 4) for i in range(3)]
    batch = EpisodeBatch.from_episodes(eps)
    lw = parameter_log_ratios(batch, th_old, s_old)
    lb = parameter_log_ratios(batch, th_old, s_old, mixture=True)
    for i, e in enumerate(eps):
        tp = e.theta + e.eps[0]
        p_old = multivariate_normal.pdf(tp, th_old, np.diag(s_old ** 2))
        q_own = multivariate_normal.pdf(tp, e.theta, np.diag(e.sigma ** 2))
        q_mix = (5 * multivariate_normal.pdf(tp, [0.9, 0.1], np.diag([0.25, 0.04]))
                 + 3 * multivariate_normal.pdf(tp, [0.2, -0.5], np.diag([0.0625, 0.36]))) / 8
        assert np.exp(lw[i]) == pytest.approx(p_old / q_own, rel=1e-9)
        assert np.exp(lb[i]) == pytest.approx(p_old / q_mix, rel=1e-9)


def test_ess_is_n_when_sampled_at_theta_old():
    th, sg = np.array([0.5, -0.2]), np.array([0.3, 0.4])
    eps = [held_episode(i, th, sg, 5) for i in range(7)]
    for kind in ("standard", "balance"):
        iw = episode_importance(eps, LINE, th, sg, kind)
        assert iw.ess == pytest.approx(7.0) and np.allclose(iw.episode, 1.0)


def test_mirrored_pairs_are_weighted_as_held_episodes_and_start_in_each_iteration():
    """Each mirrored eps is N(0, sigma^2) on its own, so its eq-16 ratio is the held one's;
    the pair's eps cancel; every iteration starts a pair, also after an odd one."""
    th, sg = np.array([0.5, -0.2]), np.array([0.3, 0.4])
    lr = Learner.paper(LINE, FixedSchedule(3), th, sg, 6, run_seed=4, exploration="mirrored")
    specs = ask_all(lr)
    assert {s.exploration for s in specs} == {"mirrored"} and [s.episode_id for s in specs] == list(range(6))
    mir = [held_episode(s.episode_id, s.theta, s.sigma, 4, seed=4, mode="mirrored") for s in specs]
    for a, b in zip(mir[::2], mir[1::2]):
        assert np.array_equal(a.eps[0], -b.eps[0]) and np.any(a.eps[0] != 0)
    iw = episode_importance(mir, LINE, th, sg)
    assert iw.ess == pytest.approx(6.0) and np.allclose(iw.episode, 1.0)
    th_old, s_old = np.array([0.7, 0.1]), np.array([0.2, 0.5])
    got = np.exp(parameter_log_ratios(EpisodeBatch.from_episodes(mir), th_old, s_old))
    for e, w in zip(mir, got):
        tp = e.theta + e.eps[0]
        want = (multivariate_normal.pdf(tp, th_old, np.diag(s_old ** 2))
                / multivariate_normal.pdf(tp, e.theta, np.diag(e.sigma ** 2)))
        assert w == pytest.approx(want, rel=1e-9)
    used = episode_importance(mir, LINE, th_old, s_old, "standard").episode  # the held ratios, scaled
    np.testing.assert_allclose(used / used.sum(), got / got.sum(), rtol=1e-9)
    for e in mir:
        lr.tell(e)
    assert lr.update().updated
    odd = Learner.paper(LINE, FixedSchedule(3), th, sg, 5, run_seed=4, exploration="mirrored")
    for k in range(3):
        specs = ask_all(odd)
        assert [s.episode_id for s in specs] == list(range(6 * k, 6 * k + 5))  # id 6k + 5 unused
        for s in specs:
            odd.tell(held_episode(s.episode_id, s.theta, s.sigma, 4, seed=4, it=k, mode="mirrored"))
        odd.update()


def test_mixed_modes_are_rejected():
    a = held_episode(0, [0.0, 0.0], [0.3, 0.3], 3)
    b = held_episode(1, [0.0, 0.0], [0.3, 0.3], 3)
    b.exploration = "step"
    with pytest.raises(ValueError, match="mix exploration"):
        episode_importance([a, b], LINE, np.zeros(2), np.full(2, 0.3))


def kober_power_update(theta, episodes, H):
    """Kober's PoWER with parameter exploration, written from the paper: with
    Q_t = sum_{s >= t} r_s / (H + 1) and W_t = phi_t phi_t^T / (phi_t^T phi_t),
    theta' = theta + [sum_i sum_t W_it Q_it]^-1 sum_i sum_t W_it eps_i Q_it."""
    n = len(theta)
    A, g = np.zeros((n, n)), np.zeros(n)
    for e in episodes:
        q = np.cumsum(e.r[::-1])[::-1] / (H + 1)
        for t in range(H + 1):
            ph = e.phi[t]
            W = np.outer(ph, ph) / (ph @ ph)
            A += W * q[t]
            g += W @ e.eps[0] * q[t]
    return theta + np.linalg.solve(A, g)


def test_episode_mode_with_fixed_schedule_is_kobers_power():
    H, th, sg = 7, np.array([0.4, 0.3]), np.array([0.5, 0.5])
    eps = [held_episode(i, th, sg, H + 1) for i in range(30)]
    res = mstep(EpisodeBatch.from_episodes(eps), th, FixedSchedule(H), LINE)
    np.testing.assert_allclose(res.theta, kober_power_update(th, eps, H), rtol=1e-10)
    # and the learner produces the same update from the same data
    lr = Learner.paper(LINE, FixedSchedule(H), th, sg, 30, run_seed=0, exploration="episode")
    specs = ask_all(lr)
    told = [held_episode(s.episode_id, s.theta, s.sigma, H + 1) for s in specs]
    for e in told:
        lr.tell(e)
    np.testing.assert_allclose(lr.update().theta, kober_power_update(th, told, H), rtol=1e-10)


@pytest.mark.parametrize("scheme", ["power", "csa"])
def test_sigma_adaptation_stays_in_bounds_and_converges_on_a_bandit(scheme):
    """Bandit with optimum theta* = (2, -1): theta converges, sigma never leaves [lo, hi] sigma0."""
    s0 = np.array([1.0, 1.0])
    lr = Learner.paper(LINE, FixedSchedule(7), np.zeros(2), s0, 30, run_seed=3, exploration="episode",
                 sigma_adaptation=scheme, sigma_bounds=(0.05, 2.0), reuse_iterations=1)
    late = []
    for k in range(60):
        specs = ask_all(lr)
        for s in specs:
            lr.tell(held_episode(s.episode_id, s.theta, s.sigma, 8, seed=3, it=s.iteration))
        res = lr.update()
        assert np.all(res.sigma >= 0.05 * s0 - 1e-15) and np.all(res.sigma <= 2.0 * s0 + 1e-15)
        if k >= 40:
            late.append(res.theta)
    np.testing.assert_allclose(np.mean(late, axis=0), [2.0, -1.0], atol=0.15)
    assert np.all(lr.sigma < s0)  # sigma shrank towards the optimum


def test_relative_sigma_and_floor():
    np.testing.assert_allclose(relative_sigma(np.array([1.0, 0.1, 16.0, 2.0]), 0.5), [0.5, 0.05, 8.0, 1.0])
    np.testing.assert_allclose(relative_sigma(np.array([2.0, 0.0]), 0.5), [1.0, 0.5])  # 0.5 * mean|theta0|
    np.testing.assert_allclose(relative_sigma(np.zeros(2), 0.5), [5e-4, 5e-4])
    with pytest.raises(ValueError, match="sigma_relative"):
        relative_sigma(np.ones(2), 0.0)


def test_settings_validation_and_table():
    with pytest.raises(ValueError, match="did you mean 'sigma_relative'"):
        LearnerSettings.from_params({"learner": {"sigma_relativ": 0.3}})
    with pytest.raises(ValueError, match=r"learner: delta = 1.5: must be in \(0.0, 1.0\)"):
        LearnerSettings.from_params({"learner": {"ros__parameters": {"delta": 1.5}}})
    with pytest.raises(ValueError, match="exploration = 'held': must be one of"):
        LearnerSettings.from_params({"exploration": "held"}, section=None)
    with pytest.raises(ValueError, match="gamma < delta"):
        LearnerSettings.from_params({"gamma": 0.99, "delta": 0.9}, section=None)
    rows = field_table()
    assert [r["name"] for r in rows] == [f.name for f in FIELDS]
    assert all(set(r) == {"name", "type", "default", "range", "description"} for r in rows)
    st = LearnerSettings.from_params({"learner": {"episodes_per_iteration": 12, "run_seed": 4}})
    lr = new_learner(st, LINE, [1.0, 0.0])
    assert lr.exploration == "episode" and lr.episodes_per_iteration == 12
    np.testing.assert_allclose(lr.sigma, [0.5, 0.25])  # floor 0.5 * mean|theta0|
    paper = LearnerSettings.paper(sigma=[0.1])
    lp = new_learner(paper, LINE, [1.0, 0.0])
    assert lp.exploration == "step" and lp.sigma_rule.scheme == "none" and lp.reuse_iterations == 0
    assert isinstance(lp.schedule, GeometricSchedule)


def test_the_settings_tables_choices_are_the_modules_own():
    """Each choice setting of the table allows exactly what the module that uses it accepts."""
    from mcem_ros.learning.covariance import COVARIANCES
    from mcem_ros.learning.importance import IMPORTANCE_KINDS
    from mcem_ros.learning.mstep import METRICS
    from mcem_ros.learning.policy import EXPLORATION_MODES
    from mcem_ros.learning.rewards import TRANSFORMS
    from mcem_ros.learning.shaping import WEIGHTINGS
    from mcem_ros.learning.sigma import ADAPTATIONS
    from mcem_ros.learning.trust import TRUST_REGIONS
    choices = {f.name: tuple(f.choices) for f in FIELDS if f.choices}
    assert choices == {"algorithm": ("mcem", "power", "cma"), "exploration": EXPLORATION_MODES,
                       "sigma_adaptation": ADAPTATIONS, "importance": IMPORTANCE_KINDS,
                       "metric": METRICS, "weighting": WEIGHTINGS, "trust_region": TRUST_REGIONS,
                       "reward_transform": TRANSFORMS, "covariance": COVARIANCES}


def test_checkpoint_keeps_exploration_and_sigma_state(tmp_path):
    lr = Learner.paper(LINE, FixedSchedule(3), np.zeros(2), np.ones(2), 10, run_seed=1, exploration="episode",
                 sigma_adaptation="csa", reuse_iterations=2, importance="balance")
    for _ in range(2):
        specs = ask_all(lr)
        for s in specs:
            lr.tell(held_episode(s.episode_id, s.theta, s.sigma, 4, seed=1, it=s.iteration))
        lr.update()
    lr.save_checkpoint(tmp_path / "c.npz")
    back = Learner.load_checkpoint(tmp_path / "c.npz")
    assert back.exploration == "episode" and back.importance == "balance"
    assert np.array_equal(back.sigma, lr.sigma) and np.array_equal(back.sigma_rule.path, lr.sigma_rule.path)
    assert np.array_equal(back.sigma_rule.sigma0, np.ones(2))
    assert all(e.exploration == "episode" for e in back._buffer) and len(back._buffer) == len(lr._buffer)
    assert back.ask().exploration == "episode"


def test_identity_metric_is_kobers_weighted_mean():
    """Kober's PoWER code for parameter exploration: theta' = theta + sum_i Q_i eps_i / sum_i Q_i
    with Q_i = sum_t Q_it / (H + 1) here (every episode has H + 1 steps)."""
    H, th, sg = 5, np.array([0.4, 0.3]), np.array([0.5, 0.5])
    eps = [held_episode(i, th, sg, H + 1) for i in range(25)]
    q = np.array([np.sum(np.cumsum(e.r[::-1])[::-1] / (H + 1)) for e in eps])
    want = th + (q[:, None] * np.stack([e.eps[0] for e in eps])).sum(axis=0) / q.sum()
    res = mstep(EpisodeBatch.from_episodes(eps), th, FixedSchedule(H), LINE, metric="identity")
    np.testing.assert_allclose(res.theta, want, rtol=1e-12)


def test_shared_horizon_gives_one_T_per_iteration():
    lr = Learner.paper(LINE, GeometricSchedule(0.9, 0.97), np.zeros(2), 0.3, 6, run_seed=2, shared_horizon=True)
    for _ in range(2):
        specs = ask_all(lr)
        first = specs[0].episode_id
        assert {s.horizon for s in specs} == {GeometricSchedule(0.9, 0.97).sample_horizon(
            episode_streams(2, first).horizon)}
        for s in specs:
            lr.tell(held_episode(s.episode_id, s.theta, s.sigma, s.horizon + 1, seed=2, it=s.iteration))
        lr.update(force=True)


def test_new_defaults_keep_last_iteration_worth_reusing():
    """Offline reuse: the episodes of iteration k, weighted for theta_{k+1} (parameter-space
    ratios, the new defaults), keep an ESS of at least 0.3 of their number."""
    st = LearnerSettings.from_params({"episodes_per_iteration": 40, "run_seed": 1,
                                      "algorithm": "power", "horizon": 7}, section=None)
    lr = new_learner(st, LINE, [0.5, 0.5])
    for k in range(6):
        specs = ask_all(lr)
        batch = [held_episode(s.episode_id, s.theta, s.sigma, 8, seed=1, it=s.iteration) for s in specs]
        for e in batch:
            lr.tell(e)
        lr.update()
        iw = episode_importance(batch, LINE, lr.theta, lr.sigma, st.importance)
        assert iw.ess >= 0.3 * len(batch), (k, iw.ess)
