"""Full-covariance exploration (eps held per episode, Sigma = L L^T): the draw, the density and
eq-16 weights, the Sigma step, the bounded step on the full Gaussian, the learner with it
(checkpoint, resume, settings) and the rotated quadratic bandit it is for."""
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from mcem_ros.core.episode import Episode, EpisodeBatch
from mcem_ros.learning.covariance import (
    cap_condition,
    condition,
    correlation,
    covariance_step,
    factor_sigma,
    kl_full,
    log_density,
    pack_factor,
    rank_mu_rate,
    unpack_factor,
    weighted_second_moment,
)
from mcem_ros.learning.importance import episode_importance, parameter_log_ratios
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.policy import FeatureBlock, LinearGaussianPolicy, draw_eps
from mcem_ros.learning.settings import LearnerSettings
from mcem_ros.learning.trust import bounded_step, kl_diag

D = 4
POLICY = LinearGaussianPolicy([FeatureBlock(tuple(range(D)))], D)


def random_factor(rng, n, scale=1.0):
    A = rng.standard_normal((n, n))
    return np.linalg.cholesky(scale * (A @ A.T / n + 0.2 * np.eye(n)))


def held_episode(eid, theta, eps, factor, r=1.0, it=0):
    n = theta.size
    return Episode(eid, it, np.array(theta, float), factor_sigma(factor) if factor is not None else np.ones(n),
                   0, np.ones((1, n)), np.ones((1, n)), np.array(eps, float)[None, :],
                   np.array([[float(np.sum(theta + eps))]]), np.array([[float(np.sum(theta + eps))]]),
                   np.array([float(r)]), exploration="episode", factor=factor)


# -- the draw --------------------------------------------------------------------------------------
def test_diagonal_factor_draws_the_diagonal_eps_bit_for_bit():
    sigma = np.array([0.5, 1.0, 0.0, 2.0, 1e-3])
    for seed in range(20):
        a = draw_eps(np.random.default_rng(seed), sigma)
        b = draw_eps(np.random.default_rng(seed), sigma, factor=np.diag(sigma))
        assert np.array_equal(a, b)
    pol = LinearGaussianPolicy([FeatureBlock(tuple(range(5)))], 5)
    for mode in ("episode", "mirrored"):
        for eid in range(6):
            a = pol.episode_exploration(3, eid, sigma, mode).block(4)
            b = pol.episode_exploration(3, eid, sigma, mode, np.diag(sigma)).block(4)
            assert np.array_equal(a, b)


def test_full_draw_has_the_covariance_and_step_mode_refuses_a_factor():
    rng = np.random.default_rng(0)
    L = random_factor(rng, D)
    eps = np.stack([POLICY.episode_exploration(1, i, factor_sigma(L), "episode", L).next() for i in range(20000)])
    assert np.allclose(np.cov(eps.T), L @ L.T, atol=0.05 * np.abs(L @ L.T).max())
    m = [POLICY.episode_exploration(1, i, factor_sigma(L), "mirrored", L).next() for i in (4, 5)]
    assert np.array_equal(m[0], -m[1])
    with pytest.raises(ValueError, match="keeps a diagonal sigma"):
        POLICY.episode_exploration(1, 0, factor_sigma(L), "step", L)


# -- density and eq-16 weights --------------------------------------------------------------------
def test_log_density_matches_scipy_and_point_masses():
    rng = np.random.default_rng(1)
    L = random_factor(rng, D)
    x, mu = rng.standard_normal((7, D)), rng.standard_normal(D)
    assert np.allclose(log_density(x, mu, L), multivariate_normal(mu, L @ L.T).logpdf(x))
    L0 = L.copy()
    L0[2, :] = L0[:, 2] = 0.0
    x0 = x.copy()
    x0[:3, 2] = mu[2]
    lp = log_density(x0, mu, L0)
    keep = [0, 1, 3]
    ref = multivariate_normal(mu[keep], (L0 @ L0.T)[np.ix_(keep, keep)]).logpdf(x0[:, keep])
    assert np.allclose(lp[:3], ref[:3]) and np.all(np.isneginf(lp[3:]))


def test_full_importance_weight_is_the_density_ratio_by_monte_carlo():
    """Episodes sampled under N(theta_i, L_i L_i^T) (two iterations), weighted by eq 16 with the
    full density for N(theta_old, L_old L_old^T): the weighted sample has the target's mean and
    covariance (a diagonal density would not: the target is strongly correlated)."""
    rng = np.random.default_rng(2)
    L_a = np.linalg.cholesky(2.0 * np.eye(D) + 0.5 * (np.ones((D, D)) - np.eye(D)))
    L_b = np.diag([1.5, 2.0, 1.2, 1.8])
    th_a, th_b = np.zeros(D), 0.3 * np.ones(D)
    C_old = np.array([[1.0, 0.8, 0.0, 0.0], [0.8, 1.0, 0.0, 0.0], [0.0, 0.0, 0.5, -0.3], [0.0, 0.0, -0.3, 0.5]])
    L_old, th_old = np.linalg.cholesky(C_old), np.array([0.2, -0.1, 0.1, 0.0])
    eps = []
    for i in range(40000):
        L, th = (L_a, th_a) if i % 2 else (L_b, th_b)
        eps.append(held_episode(i, th, L @ rng.standard_normal(D), L))
    batch = EpisodeBatch.from_episodes(eps)
    tp = batch.theta + batch.eps[:, 0, :]
    for mixture in (False, True):
        w = np.exp(parameter_log_ratios(batch, th_old, factor_sigma(L_old), mixture, factor_old=L_old))
        assert np.mean(w) == pytest.approx(1.0, abs=0.05)
        mean = (w @ tp) / w.sum()
        cov = ((tp - th_old) * w[:, None]).T @ (tp - th_old) / w.sum()
        assert np.allclose(mean, th_old, atol=0.05)
        assert np.allclose(cov, C_old, atol=0.08)
    # the ratio itself, one episode: N(x; old) / N(x; own)
    e = eps[0]
    x = e.theta + e.eps[0]
    want = (multivariate_normal(th_old, C_old).logpdf(x)
            - multivariate_normal(e.theta, e.factor @ e.factor.T).logpdf(x))
    got = parameter_log_ratios(EpisodeBatch.from_episodes([e]), th_old, factor_sigma(L_old), factor_old=L_old)
    assert got[0] == pytest.approx(want, rel=1e-9)


# -- the Sigma step --------------------------------------------------------------------------------
def test_sigma_step_is_the_weighted_covariance_at_rate_one_and_blends_at_rate_c():
    rng = np.random.default_rng(3)
    et, w = rng.standard_normal((30, D)) @ random_factor(rng, D).T, rng.uniform(0.0, 2.0, 30)
    C = sum(wi * np.outer(e, e) for wi, e in zip(w, et)) / w.sum()
    assert np.allclose(weighted_second_moment(et, w), C)
    L_old = random_factor(rng, D)
    L = covariance_step(L_old, et, w, np.sqrt(np.diag(C)), rate=1.0, max_condition=1e12)
    assert np.allclose(L @ L.T, C) and np.allclose(L, np.tril(L))
    c = 0.3
    blend = (1 - c) * L_old @ L_old.T + c * C
    L = covariance_step(L_old, et, w, np.sqrt(np.diag(blend)), rate=c, max_condition=1e12)
    assert np.allclose(L @ L.T, blend)
    # the automatic rate: CMA-ES's rank-mu rate of mu_eff = (sum w)^2 / sum w^2
    mu = w.sum() ** 2 / (w @ w)
    blend = (1 - rank_mu_rate(mu, D)) * L_old @ L_old.T + rank_mu_rate(mu, D) * C
    L = covariance_step(L_old, et, w, np.sqrt(np.diag(blend)), max_condition=1e12)
    assert np.allclose(L @ L.T, blend)
    assert 0 < rank_mu_rate(mu, 108) < rank_mu_rate(mu, 18) < rank_mu_rate(mu, 2) <= 1


def test_sigma_step_with_fewer_episodes_than_parameters_stays_positive_definite_and_capped():
    rng = np.random.default_rng(4)
    n = 18
    L = np.diag(np.full(n, 0.5))
    for _ in range(200):  # 10 episodes a time, a rank-10 C* each time
        et = L @ rng.standard_normal((n, 10))
        w = np.exp(-np.sum(et[:3] ** 2, axis=0))
        L = covariance_step(L, et.T, w, np.full(n, 0.5), max_condition=100.0)
        assert np.all(np.diag(L) > 0) and np.allclose(factor_sigma(L), 0.5)
        assert np.linalg.cond(correlation(L @ L.T)) <= 100.0 * (1 + 1e-6)
    assert np.all(np.isfinite(L))


def test_cap_condition_shrinks_to_the_cap_and_leaves_a_good_matrix_alone():
    R = np.array([[1.0, 0.999], [0.999, 1.0]])
    for k in (2.0, 10.0, 100.0):
        out = cap_condition(R, k)
        assert np.linalg.cond(out) <= k * (1 + 1e-6) and np.linalg.cond(out) == pytest.approx(k, rel=1e-3)
        assert np.allclose(np.diag(out), 1.0)
    assert cap_condition(R, 1e4) is R


# -- the bounded step on the full Gaussian ---------------------------------------------------------
def test_kl_full_matches_the_closed_form_and_kl_diag():
    rng = np.random.default_rng(5)
    L0, L1 = random_factor(rng, D), random_factor(rng, D)
    t0, t1 = rng.standard_normal(D), rng.standard_normal(D)
    S0, S1 = L0 @ L0.T, L1 @ L1.T
    S1i = np.linalg.inv(S1)
    want = 0.5 * (np.trace(S1i @ S0) + (t1 - t0) @ S1i @ (t1 - t0) - D
                  + np.log(np.linalg.det(S1) / np.linalg.det(S0)))
    assert kl_full(t0, L0, t1, L1) == pytest.approx(want, rel=1e-10)
    s0, s1 = np.array([0.5, 1, 2, 0.1]), np.array([0.7, 0.9, 1, 0.2])
    assert kl_full(t0, np.diag(s0), t1, np.diag(s1)) == pytest.approx(kl_diag(t0, s0, t1, s1), rel=1e-10)


def test_bounded_step_on_the_full_gaussian_keeps_its_kl_and_ess_bounds():
    rng = np.random.default_rng(6)
    L_old = np.diag(np.full(D, 0.5))
    th_old, th_new = np.zeros(D), np.array([1.0, 1.0, 0.0, 0.0])
    L_new = np.linalg.cholesky(np.array([[0.3, 0.28, 0, 0], [0.28, 0.3, 0, 0], [0, 0, 0.2, 0], [0, 0, 0, 0.2]]))
    s_old, s_new = factor_sigma(L_old), factor_sigma(L_new)
    st = bounded_step("kl", 0.5, [], POLICY, th_old, s_old, th_new, s_new, factor_old=L_old, factor_new=L_new)
    assert 0 < st.fraction < 1 and st.figure <= 0.5 and st.figure == pytest.approx(0.5, rel=1e-3)
    assert kl_full(th_old, L_old, st.theta, st.factor) == pytest.approx(st.figure)
    assert np.allclose(factor_sigma(st.factor), st.sigma)
    full = bounded_step("kl", 100.0, [], POLICY, th_old, s_old, th_new, s_new, factor_old=L_old, factor_new=L_new)
    assert full.fraction == 1.0 and np.array_equal(full.factor, L_new)
    eps = [held_episode(i, th_old, L_old @ rng.standard_normal(D), L_old) for i in range(40)]
    st = bounded_step("ess", 0.5, eps, POLICY, th_old, s_old, th_new, s_new, factor_old=L_old, factor_new=L_new)
    ess = episode_importance(eps, POLICY, st.theta, st.sigma, factor=st.factor).ess / len(eps)
    assert 0 < st.fraction < 1 and ess >= 0.5 and ess == pytest.approx(st.figure)


# -- the learner -----------------------------------------------------------------------------------
def rotated_quadratic(d, cond, seed):
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    return Q @ np.diag(np.logspace(0, np.log10(cond), d)) @ Q.T


def bandit_learner(covariance, d, seed, n=20, **kw):
    pol = LinearGaussianPolicy([FeatureBlock(tuple(range(d)))], d)
    st = LearnerSettings.from_params(dict(algorithm="power", horizon=0, gamma=1.0, sigma=[0.5], theta0=[0.0] * d,
                                          episodes_per_iteration=n, covariance=covariance, run_seed=seed,
                                          theta_bounds=[-20, 20] * d, **kw), section=None)
    return Learner.from_settings(pol, st), pol


def bandit_iteration(lr, pol, f):
    """One iteration of the one-step bandit r = 1 / (1 + f(theta + eps))."""
    while (sp := lr.ask()) is not None:
        eps = pol.episode_exploration(sp.run_seed, sp.episode_id, sp.sigma, sp.exploration, sp.factor).block(1)
        tp = sp.theta + eps[0]
        u = np.array([[tp.sum()]])
        lr.tell(Episode(sp.episode_id, sp.iteration, sp.theta, sp.sigma, sp.horizon, np.ones((1, tp.size)),
                        np.ones((1, tp.size)), eps, u, u, np.array([1.0 / (1.0 + f(tp))]),
                        exploration=sp.exploration, factor=sp.factor))
    return lr.update()


def episodes_to_optimum(covariance, d=6, cond=1e3, seed=0, tol=1e-3, iterations=60):
    H, star = rotated_quadratic(d, cond, seed), np.ones(d)

    def f(th):
        return 0.5 * (th - star) @ H @ (th - star)
    lr, pol = bandit_learner(covariance, d, seed)
    for it in range(iterations):
        bandit_iteration(lr, pol, f)
        if f(lr.theta) < tol * f(np.zeros(d)):
            return (it + 1) * lr.episodes_per_iteration
    return iterations * lr.episodes_per_iteration


def test_full_covariance_reaches_the_optimum_of_a_rotated_ill_conditioned_quadratic_sooner():
    diag = [episodes_to_optimum("diagonal", seed=s) for s in range(3)]
    full = [episodes_to_optimum("full", seed=s) for s in range(3)]
    ratio = sum(diag) / sum(full)
    assert ratio >= RATIO_FLOOR, (diag, full)


#: measured on seeds 0-2 (d = 6, cond 1e3, 20 episodes an iteration, f to 1e-3 of its start):
#: diagonal 1200 (the 60-iteration limit), 860, 1200 episodes; full 340, 360, 720: ratio >= 2.3
RATIO_FLOOR = 1.8


def test_learner_full_covariance_checkpoint_resume_is_bit_exact_and_old_checkpoints_load():
    H, star = rotated_quadratic(D, 100.0, 1), np.ones(D)

    def f(th):
        return 0.5 * (th - star) @ H @ (th - star)
    a, pol = bandit_learner("full", D, 1, reuse_iterations=2, exploration="mirrored")
    for _ in range(3):
        res = bandit_iteration(a, pol, f)
    assert a.factor is not None and not np.allclose(a.factor, np.diag(np.diag(a.factor)))
    assert np.allclose(factor_sigma(a.factor), a.sigma)
    assert res.sigma_condition == pytest.approx(condition(a.factor), rel=1e-9)
    b = Learner.from_state_dict(a.state_dict())
    assert np.array_equal(b.factor, a.factor)
    for _ in range(2):
        ra, rb = bandit_iteration(a, pol, f), bandit_iteration(b, pol, f)
        assert np.array_equal(ra.theta, rb.theta) and np.array_equal(a.factor, b.factor)
    old = a.state_dict()
    del old["arrays"]["sigma_factor"]  # a checkpoint of a diagonal run: diag(sigma)
    c = Learner.from_state_dict(old)
    assert np.array_equal(c.factor, np.diag(a.sigma))
    d, _ = bandit_learner("diagonal", D, 1)
    assert d.factor is None and d.ask().factor is None


def test_diagonal_setting_is_the_old_learner_and_full_needs_held_exploration():
    H, star = rotated_quadratic(D, 100.0, 2), np.ones(D)

    def f(th):
        return 0.5 * (th - star) @ H @ (th - star)
    a, pol = bandit_learner("diagonal", D, 2)
    b, _ = bandit_learner("full", D, 2, covariance_rate=1e-12)  # no correlation learned: diagonal
    ra, rb = bandit_iteration(a, pol, f), bandit_iteration(b, pol, f)
    assert np.array_equal(ra.theta, rb.theta)  # the same eps (bit for bit) and the same update
    with pytest.raises(ValueError, match="covariance = 'full' needs eps held per episode"):
        LearnerSettings.from_params({"covariance": "full", "exploration": "step"}, section=None)


def test_pack_factor_round_trip_and_its_error_names_the_field():
    L = random_factor(np.random.default_rng(7), D)
    assert np.array_equal(unpack_factor(pack_factor(L), D), L)
    with pytest.raises(ValueError, match="sigma_factor has 3 values: expected 10"):
        unpack_factor(np.ones(3), D)


def test_controller_runner_and_policy_message_carry_the_full_covariance():
    """The controller's runner draws the batch rollout's eps from (run_seed, episode_id) and the
    factor; PolicyParams.sigma_factor round-trips it, and an empty one (an old bag) is diagonal."""
    from mcem_ros.control.runner import EpisodeRunner
    from mcem_ros.core.episode import EpisodeSpec
    from mcem_ros.interfaces.msgs import policy_from_msg, policy_to_msg
    L = random_factor(np.random.default_rng(8), D)
    spec = EpisodeSpec(7, 1, np.zeros(D), factor_sigma(L), 5, 42, "mirrored", L)
    runner = EpisodeRunner(POLICY, np.full(1, -np.inf), np.full(1, np.inf))
    runner.start(spec)
    got = np.stack([runner.step(np.ones(D)).eps for _ in range(6)])
    want = POLICY.episode_exploration(42, 7, spec.sigma, "mirrored", L).block(6)
    assert np.array_equal(got, want) and not np.allclose(want[0], np.diag(L) * 0)
    back = policy_from_msg(policy_to_msg(spec, run_id="", block_sizes=[D], algorithm="mcem"))
    assert np.array_equal(back.factor, L)
    diag = policy_from_msg(policy_to_msg(EpisodeSpec(7, 1, np.zeros(D), np.ones(D), 5, 42, "episode"),
                                         run_id="", block_sizes=[D], algorithm="mcem"))
    assert diag.factor is None
