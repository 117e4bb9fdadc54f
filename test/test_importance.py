"""Importance weights of eq 16: identity, brute force, per-decision, self-normalization,
ESS, and unbiased reuse."""
import numpy as np
import pytest
from scipy.stats import norm

from mcem_ros.core.episode import Episode, EpisodeBatch
from mcem_ros.learning.importance import effective_sample_size, importance_weights, self_normalize, step_log_ratios
from mcem_ros.learning.mstep import block_stats, mstep, recentered_eps
from mcem_ros.learning.policy import FeatureBlock, LinearGaussianPolicy
from mcem_ros.learning.schedules import FixedSchedule, GeometricSchedule

from helpers import linear_policy


def log_importance_weights(batch, policy, theta_old, sigma_old, per_decision=False):
    """Trajectory log ratios (eq 16), or prefix log ratios, from the per-step ratios."""
    lr = step_log_ratios(batch, policy, theta_old, sigma_old)
    return np.cumsum(lr, axis=1) if per_decision else lr.sum(axis=1)


def projected_exploration(batch, policy, theta_old):
    """phi_j^T eps~_j per block from the logged pre-saturation u: u_raw_j - theta_old_j^T phi_j."""
    n, L, k = batch.phi.shape
    mean = policy.mean_action(theta_old, batch.phi.reshape(-1, k)).reshape(n, L, -1)
    return (batch.u_raw - mean) * batch.mask[:, :, None]

P = LinearGaussianPolicy([FeatureBlock((0, 1), constant=True), FeatureBlock((2,))], obs_dim=3)


def episodes_under(theta, sigma, lengths, seed):
    rng = np.random.default_rng(seed)
    out = []
    for i, L in enumerate(lengths):
        phi = P.features(rng.normal(size=(L, 3)))
        eps = rng.normal(size=(L, P.n_theta)) * sigma
        u = P.action(theta, eps, phi)
        out.append(Episode(i, 0, np.array(theta, float), np.array(sigma, float), L - 1, phi[:, :3].copy(),
                           phi, eps, u, u, rng.uniform(0, 1, L)))
    return out


TH_OLD = np.array([0.2, -0.3, 0.5, 1.0])
SIG = np.array([0.3, 0.2, 0.4, 0.5])


def test_ratio_is_one_for_same_theta():
    batch = EpisodeBatch.from_episodes(episodes_under(TH_OLD, SIG, [5, 2, 8], 0))
    lw = log_importance_weights(batch, P, TH_OLD, SIG)
    assert np.array_equal(lw, np.zeros(3))
    iw = importance_weights(batch, P, TH_OLD, SIG, per_decision=True)
    assert np.array_equal(iw.reward, batch.mask.astype(float))
    assert iw.ess == pytest.approx(3.0)


def test_ratio_matches_brute_force_product():
    th_other = TH_OLD + np.array([0.3, 0.1, -0.2, 0.4])
    sig_other = SIG * 1.5
    eps = episodes_under(th_other, sig_other, [4, 6], 1)
    batch = EpisodeBatch.from_episodes(eps)
    lw = log_importance_weights(batch, P, TH_OLD, SIG)
    pd = log_importance_weights(batch, P, TH_OLD, SIG, per_decision=True)
    for i, e in enumerate(eps):
        ratio, prefix = 1.0, []
        for t in range(e.length):
            for j, sl in enumerate(P.block_slices):
                ph = e.phi[t, sl]
                p_old = norm.pdf(e.u_raw[t, j], ph @ TH_OLD[sl], np.sqrt(ph ** 2 @ SIG[sl] ** 2))
                p_oth = norm.pdf(e.u_raw[t, j], ph @ th_other[sl], np.sqrt(ph ** 2 @ sig_other[sl] ** 2))
                ratio *= p_old / p_oth
            prefix.append(ratio)
        assert np.exp(lw[i]) == pytest.approx(ratio, rel=1e-9)
        np.testing.assert_allclose(np.exp(pd[i, :e.length]), prefix, rtol=1e-9)


def test_step_log_ratios_reject_impossible_logs():
    e = episodes_under(TH_OLD, np.zeros(4), [3], 2)[0]
    e.u_raw[1, 0] += 1.0  # not what theta/sigma = 0 could have produced
    with pytest.raises(ValueError, match="episode 0 step 1"):
        step_log_ratios(EpisodeBatch.from_episodes([e]), P, TH_OLD, SIG)


def test_projection_recoverable_from_u_raw():
    th_other = TH_OLD + 0.3
    batch = EpisodeBatch.from_episodes(episodes_under(th_other, SIG, [5, 3], 3))
    et = recentered_eps(batch, TH_OLD)
    proj = projected_exploration(batch, P, TH_OLD)
    for j, sl in enumerate(P.block_slices):
        np.testing.assert_allclose(proj[:, :, j], np.einsum("nlk,nlk->nl", batch.phi[:, :, sl], et[:, :, sl]),
                                   atol=1e-12)


def test_self_normalize_and_ess():
    w = self_normalize(np.array([0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(w, np.ones(4))
    assert effective_sample_size(w) == pytest.approx(4.0)
    w = self_normalize(np.array([1000.0, 0.0, -1000.0]))  # no overflow in log space
    assert np.all(np.isfinite(w)) and w.mean() == pytest.approx(1.0)
    assert effective_sample_size(w) == pytest.approx(1.0)
    assert np.array_equal(self_normalize(np.full(3, -np.inf)), np.zeros(3))
    # prefix weights: an ended episode keeps its last ratio in later normalizers
    mask = np.array([[True, False], [True, True]])
    lw = np.array([[np.log(2.0), -np.inf], [0.0, np.log(3.0)]])
    w = self_normalize(lw, mask)
    np.testing.assert_allclose(w, [[2 / 1.5, 0.0], [1 / 1.5, 3 / 2.5]])


def one_step_batch(theta, sigma, u_star, N, rng):
    eps = rng.normal(size=(N, 1, 1)) * sigma
    u = theta + eps[:, :, 0]
    return EpisodeBatch(phi=np.ones((N, 1, 1)), eps=eps, u_raw=u[:, :, None], r=np.exp(-(u - u_star) ** 2),
                        mask=np.ones((N, 1), bool), theta=np.full((N, 1), theta),
                        sigma=np.full((N, 1), sigma), lengths=np.ones(N, int))


def test_reuse_is_unbiased_in_expectation():
    """E_other[w * stats] = E_old[stats], and the reused update matches the fresh one and the
    closed form (theta/s^2 + 2 u*) / (1/s^2 + 2) of the one-step bandit r = exp(-(u-u*)^2)."""
    p = linear_policy(constant=True)
    s = FixedSchedule(0)
    th_old, th_other, sigma, u_star, N = 0.0, 0.3, 0.5, 1.0, 200000
    rng = np.random.default_rng(4)
    fresh = one_step_batch(th_old, sigma, u_star, N, rng)
    reused = one_step_batch(th_other, sigma, u_star, N, rng)
    raw = np.exp(log_importance_weights(reused, p, np.array([th_old]), np.array([sigma])))
    st_f = block_stats(fresh, np.array([th_old]), s, p)
    st_r = block_stats(reused, np.array([th_old]), s, p, episode_weights=raw)
    # sufficient statistics: per-episode means agree within Monte Carlo error
    ef = fresh.r[:, 0] * 1.0
    er = raw * reused.r[:, 0]
    se = np.sqrt(ef.var() / N + er.var() / N)
    assert abs(st_f.A[0][0, 0] / N - st_r.A[0][0, 0] / N) < 4 * se
    gf = fresh.r[:, 0] * fresh.eps[:, 0, 0]
    gr = raw * reused.r[:, 0] * (th_other + reused.eps[:, 0, 0] - th_old)
    se_g = np.sqrt(gf.var() / N + gr.var() / N)
    assert abs(st_f.g[0][0] / N - st_r.g[0][0] / N) < 4 * se_g
    closed = (th_old / sigma ** 2 + 2 * u_star) / (1 / sigma ** 2 + 2)
    iw = importance_weights(reused, p, np.array([th_old]), np.array([sigma]))
    t_fresh = mstep(fresh, np.array([th_old]), s, p).theta[0]
    t_reuse = mstep(reused, np.array([th_old]), s, p, episode_weights=iw.episode).theta[0]
    assert abs(t_fresh - closed) < 0.01
    assert abs(t_reuse - closed) < 0.01
    assert iw.ess < N


def test_per_decision_weights_enter_q():
    s = GeometricSchedule(0.9, 0.95)
    eps = episodes_under(TH_OLD + 0.2, SIG, [6, 4, 5], 5)
    batch = EpisodeBatch.from_episodes(eps)
    iw = importance_weights(batch, P, TH_OLD, SIG, per_decision=True)
    assert iw.episode is None and iw.reward.shape == batch.r.shape
    res = mstep(batch, TH_OLD, s, P, reward_weights=iw.reward)
    assert res.updated and np.all(np.isfinite(res.theta))
