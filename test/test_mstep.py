"""M-step of eq 23: closed forms, PoWER reduction, degenerate batches, re-centred eps."""
import numpy as np
import pytest

from mcem_ros.core.episode import Episode, EpisodeBatch
from mcem_ros.learning.mstep import exploration_update, mstep, q_values
from mcem_ros.learning.policy import FeatureBlock, LinearGaussianPolicy
from mcem_ros.learning.schedules import FixedSchedule, GeometricSchedule

from helpers import linear_policy


def make_episode(i, theta, phi, eps, r, policy):
    u = policy.action(theta, eps, phi)
    return Episode(episode_id=i, iteration=0, theta=np.asarray(theta, float), sigma=np.ones(len(theta)),
                   horizon=len(r) - 1, x=phi[:, :1].copy(), phi=phi, eps=eps, u_raw=u, u_applied=u,
                   r=np.asarray(r, float))


def random_episodes(policy, theta, lengths, seed, obs=None):
    rng = np.random.default_rng(seed)
    eps_list = []
    for i, L in enumerate(lengths):
        x = rng.normal(size=(L, policy.obs_dim))
        phi = policy.features(x)
        eps = rng.normal(size=(L, policy.n_theta)) * 0.3
        r = rng.uniform(0, 1, L)
        eps_list.append(make_episode(i, theta, phi, eps, r, policy))
    return eps_list


def test_eq22_by_hand():
    """1-D: theta* = theta + sum_i L_i^-1 sum_t Q_it eps_it / sum_i L_i^-1 sum_t Q_it."""
    p = linear_policy(constant=True)
    s = GeometricSchedule(0.5, 0.8)  # gamma/delta = 0.625, b(t) = 0.375 * 0.625^t
    b0, b1 = 0.375, 0.375 * 0.625
    th = np.array([2.0])
    e1 = make_episode(0, th, np.ones((2, 1)), np.array([[0.5], [-1.0]]), [1.0, 2.0], p)
    e2 = make_episode(1, th, np.ones((1, 1)), np.array([[0.25]]), [4.0], p)
    # episode 1: Q_0 = b0*1 + b1*2, Q_1 = b1*2, weight 1/2; episode 2: Q_0 = b0*4, weight 1
    Q10, Q11, Q20 = b0 + 2 * b1, 2 * b1, 4 * b0
    num = 0.5 * (Q10 * 0.5 + Q11 * -1.0) + Q20 * 0.25
    den = 0.5 * (Q10 + Q11) + Q20
    res = mstep(EpisodeBatch.from_episodes([e1, e2]), th, s, p)
    assert res.updated and res.reason == ""
    assert res.theta[0] == pytest.approx(2.0 + num / den, rel=1e-14)


def test_q_values_reversed_cumsum():
    p = linear_policy(0, 1)
    eps = random_episodes(p, np.zeros(2), [5, 1, 3], 0)
    s = GeometricSchedule(0.9, 0.95)
    Q = q_values(EpisodeBatch.from_episodes(eps), s)
    for i, e in enumerate(eps):
        for t in range(5):
            want = sum(s.b(np.array(k)) * e.r[k] for k in range(t, e.length)) if t < e.length else 0.0
            assert Q[i, t] == pytest.approx(want, rel=1e-12, abs=1e-15)


def eq23_loop(episodes, theta_old, schedule, policy):
    """Straight per-step transcription of eq 23, block by block."""
    theta = np.array(theta_old, float)
    for sl in policy.block_slices:
        k = sl.stop - sl.start
        A, g = np.zeros((k, k)), np.zeros(k)
        for e in episodes:
            L = e.length
            for t in range(L):
                Q = sum(float(schedule.b(np.array(tau))) * e.r[tau] for tau in range(t, L))
                ph = e.phi[t, sl]
                W = np.outer(ph, ph) / (ph @ ph)
                et = e.theta[sl] + e.eps[t, sl] - theta_old[sl]
                A += Q * W / L
                g += Q * W @ et / L
        theta[sl] = theta_old[sl] + np.linalg.solve(A, g)
    return theta


def test_mcem_matches_loop_with_variable_lengths_and_blocks():
    p = LinearGaussianPolicy([FeatureBlock((0, 2), constant=True), FeatureBlock((1,))], obs_dim=3)
    th = np.array([0.3, -0.2, 1.0, 0.5])
    eps = random_episodes(p, th, [7, 3, 12, 1, 5], 1)
    s = GeometricSchedule(0.95, 0.99)
    res = mstep(EpisodeBatch.from_episodes(eps), th, s, p)
    np.testing.assert_allclose(res.theta, eq23_loop(eps, th, s, p), rtol=1e-10)


def kober_power(episodes, theta, H):
    """PoWER update with state-dependent exploration (Kober & Peters 2009), written from their
    paper: theta' = theta + <sum_t W_t Q_t>^-1 <sum_t W_t eps_t Q_t>, W_t = phi phi^T (phi^T Sigma phi)^-1,
    Q_t = sum_{tau=t}^{H} r_tau, Sigma = sigma^2 I; scalar output."""
    d = len(theta)
    sigma2 = 0.7 ** 2
    den, num = np.zeros((d, d)), np.zeros(d)
    for e in episodes:
        for t in range(H + 1):
            Q = np.sum(e.r[t:H + 1])
            ph = e.phi[t]
            W = np.outer(ph, ph) / (ph @ (sigma2 * ph))
            den += W * Q
            num += W @ e.eps[t] * Q
    return theta + np.linalg.solve(den / len(episodes), num / len(episodes))


def test_power_reduction_is_kober_update():
    H = 9
    p = linear_policy(0, 1, 2, constant=True)
    th = np.array([0.1, -0.4, 0.2, 1.0])
    eps = random_episodes(p, th, [H + 1] * 6, 2)
    res = mstep(EpisodeBatch.from_episodes(eps), th, FixedSchedule(H), p)
    assert res.updated
    np.testing.assert_allclose(res.theta, kober_power(eps, th, H), rtol=1e-10)


def test_reused_episode_uses_recentred_eps():
    """An episode run under theta_other with eps equals one run under theta_old with
    eps' = theta_other + eps - theta_old (same u, same update)."""
    p = linear_policy(0, 1)
    th_old, th_other = np.array([1.0, -1.0]), np.array([1.5, -0.5])
    rng = np.random.default_rng(3)
    phi, eps, r = rng.normal(size=(6, 2)), rng.normal(size=(6, 2)) * 0.3, rng.uniform(0, 1, 6)
    a = make_episode(0, th_other, phi, eps, r, p)
    b = make_episode(0, th_old, phi, th_other + eps - th_old, r, p)
    np.testing.assert_allclose(a.u_raw, b.u_raw)
    s = GeometricSchedule(0.9, 0.95)
    ra = mstep(EpisodeBatch.from_episodes([a]), th_old, s, p)
    rb = mstep(EpisodeBatch.from_episodes([b]), th_old, s, p)
    np.testing.assert_allclose(ra.theta, rb.theta, rtol=1e-12)


def test_all_zero_rewards_keep_theta():
    p = linear_policy(0, 1)
    th = np.array([0.5, 0.5])
    eps = random_episodes(p, th, [4, 4], 4)
    for e in eps:
        e.r[:] = 0.0
    res = mstep(EpisodeBatch.from_episodes(eps), th, FixedSchedule(3), p)
    assert not res.updated and "Q = 0" in res.reason
    np.testing.assert_array_equal(res.theta, th)


def test_singular_block_keeps_theta():
    p = linear_policy(0, 1)
    th = np.array([0.5, 0.5])
    phi = np.tile([[1.0, 2.0]], (4, 1))  # always the same direction: rank-1 sum of W
    e = make_episode(0, th, phi, np.random.default_rng(5).normal(size=(4, 2)), np.ones(4), p)
    res = mstep(EpisodeBatch.from_episodes([e]), th, FixedSchedule(3), p)
    assert not res.updated and "singular" in res.reason
    assert np.all(np.isfinite(res.theta)) and np.array_equal(res.theta, th)


def test_zero_features_are_ignored_not_nan():
    p = linear_policy(0)
    th = np.array([1.0])
    phi = np.array([[0.0], [2.0], [0.0]])
    e = make_episode(0, th, phi, np.array([[0.3], [0.4], [0.5]]), [1.0, 1.0, 1.0], p)
    res = mstep(EpisodeBatch.from_episodes([e]), th, FixedSchedule(2), p)
    assert res.updated and res.theta[0] == pytest.approx(1.4)


def test_weights_validation_and_effect():
    p = linear_policy(constant=True)
    th = np.array([0.0])
    e1 = make_episode(0, th, np.ones((1, 1)), np.array([[1.0]]), [1.0], p)
    e2 = make_episode(1, th, np.ones((1, 1)), np.array([[-1.0]]), [1.0], p)
    batch = EpisodeBatch.from_episodes([e1, e2])
    s = FixedSchedule(0)
    assert mstep(batch, th, s, p).theta[0] == pytest.approx(0.0)
    assert mstep(batch, th, s, p, episode_weights=np.array([3.0, 1.0])).theta[0] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="episode_weights"):
        mstep(batch, th, s, p, episode_weights=np.array([-1.0, 1.0]))
    with pytest.raises(ValueError, match="reward_weights"):
        mstep(batch, th, s, p, reward_weights=np.ones((2, 3)))


def test_bandit_converges_to_optimum():
    """One-step bandit r = exp(-(u - u*)^2), u = theta + eps: repeated eq-22 updates -> u*."""
    p = linear_policy(constant=True)
    u_star, sigma, N = 1.7, 0.5, 400
    th = np.array([-1.0])
    rng = np.random.default_rng(6)
    for _ in range(40):
        eps = rng.normal(size=(N, 1, 1)) * sigma
        u = th + eps[:, :, 0]
        batch = EpisodeBatch(phi=np.ones((N, 1, 1)), eps=eps, u_raw=u[:, :, None], r=np.exp(-(u - u_star) ** 2),
                             mask=np.ones((N, 1), bool), theta=np.tile(th, (N, 1)),
                             sigma=np.full((N, 1), sigma), lengths=np.ones(N, int))
        th = mstep(batch, th, FixedSchedule(0), p).theta
    assert abs(th[0] - u_star) < 0.05


def test_exploration_update_is_weighted_variance():
    p = linear_policy(constant=True)
    th = np.array([0.0])
    e1 = make_episode(0, th, np.ones((1, 1)), np.array([[1.0]]), [3.0], p)
    e2 = make_episode(1, th, np.ones((1, 1)), np.array([[-2.0]]), [1.0], p)
    sig = exploration_update(EpisodeBatch.from_episodes([e1, e2]), th, FixedSchedule(0), np.ones(1))
    assert sig[0] == pytest.approx(np.sqrt((3 * 1 + 1 * 4) / 4))
