"""The E-step's return shaping (mcem_ros.learning.shaping: rank, elite, exp) and theta_best:
each option's defining property, on bandits."""
import numpy as np
import pytest

from mcem_ros.core.episode import EpisodeBatch
from mcem_ros.learning.importance import episode_importance
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.mstep import episode_coverage, episode_returns
from mcem_ros.learning.schedules import GeometricSchedule
from mcem_ros.learning.opening import new_learner
from mcem_ros.learning.settings import LearnerSettings
from mcem_ros.learning.shaping import elite_share, exp_utilities, rank_utilities, upper_fractions, utilities

from helpers import LINE, bandit_learner, told_batch


# -- rank ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("g", [lambda r: r ** 3, lambda r: np.expm1(4 * r), lambda r: np.sqrt(r) + 5 * r])
def test_rank_update_is_invariant_to_a_monotone_transform_of_the_returns(g):
    """rank: the update depends on the returns only through their order (g increasing, g(0) = 0)."""
    a, b = bandit_learner("rank"), bandit_learner("rank")
    for _ in range(3):
        told_batch(a)
        told_batch(b, transform=g)
        ra, rb = a.update(), b.update()
        assert ra.updated and rb.updated
        np.testing.assert_allclose(ra.theta, rb.theta, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(ra.sigma, rb.sigma, rtol=1e-12, atol=1e-14)


def test_return_weighting_is_not_invariant_to_a_monotone_transform():
    """The same check fails for the paper's E-step (so the rank test can fail)."""
    a, b = bandit_learner("return"), bandit_learner("return")
    told_batch(a)
    told_batch(b, transform=lambda r: r ** 3)
    assert not np.allclose(a.update().theta, b.update().theta)


def test_rank_utilities_are_cma_log_weights_without_importance_weights():
    """Equal weights: the best of N gets log(2 rho N), the median and below get 0, in score order."""
    s = np.array([0.3, 0.9, 0.1, 0.5, 0.7, 0.2])
    u = rank_utilities(s, np.ones(6), 0.5)
    rank = np.argsort(np.argsort(-s))  # 0 = best
    p = (rank + 0.5) / 6
    np.testing.assert_allclose(u, np.maximum(0.0, np.log(0.5 / p)))
    assert u[1] == pytest.approx(np.log(6.0)) and np.all(u[s <= 0.3] == 0.0)


def test_rank_counts_an_episode_by_its_importance_weight():
    """A reused episode of weight 0.1 ranking first moves the others' quantiles by 0.1 of one."""
    lo, hi = upper_fractions(np.array([4.0, 3.0, 2.0, 1.0]), np.array([0.1, 1.0, 1.0, 1.0]))
    np.testing.assert_allclose(lo, [0.0, 0.1 / 3.1, 1.1 / 3.1, 2.1 / 3.1])
    np.testing.assert_allclose(hi, [0.1 / 3.1, 1.1 / 3.1, 2.1 / 3.1, 1.0])


def test_ties_share_one_utility():
    s = np.array([2.0, 1.0, 2.0, 0.5])
    lo, hi = upper_fractions(s, np.ones(4))
    assert lo[0] == lo[2] == 0.0 and hi[0] == hi[2] == 0.5
    u = rank_utilities(s, np.ones(4), 0.5)
    assert u[0] == u[2] == pytest.approx(np.log(2.0)) and u[1] == u[3] == 0.0


def test_no_selection_without_differences_or_reward():
    for R in (np.full(5, 0.7), np.zeros(5)):
        for w in ("rank", "elite", "exp"):
            assert np.all(utilities(R, np.ones(5), R, None, w) == 0.0)
    lr = bandit_learner("rank")
    told_batch(lr, transform=lambda r: np.zeros_like(r))
    res = lr.update()
    assert not res.updated and np.array_equal(res.theta, [0.3, 0.2])


def test_rank_ranks_the_horizon_free_return_under_mcem():
    """MCEM: an episode with a short T and the same per-step reward ranks as high as a long one;
    its utility is scaled by the b-weight its horizon covers."""
    sched = GeometricSchedule(0.9, 0.95)
    lr = bandit_learner("rank", schedule=sched, episodes_per_iteration=8)
    told_batch(lr, L=0, transform=lambda r: np.full_like(r, 0.5))
    batch = EpisodeBatch.from_episodes(list(lr._current.values()))
    R, c = episode_returns(batch, sched), episode_coverage(batch, sched)
    np.testing.assert_allclose(R / c, 0.5)  # the same mean reward whatever T_i
    assert len(set(batch.lengths.tolist())) > 1
    assert np.all(utilities(R, c, R, None, "rank") == 0.0)  # all equal: nothing to select


# -- elite ---------------------------------------------------------------------------------------
def test_elite_is_best_n_with_importance_weights():
    """elite, rho = n / N, equal weights: the update is PoWER's best-n mean of eps~ weighted by the
    eq-23 score; with importance weights an elite counts by its weight."""
    lr = bandit_learner("elite", elite_fraction=0.2)
    eps = told_batch(lr)
    res = lr.update()
    R = np.array([float(e.r[0]) for e in eps])
    best = np.argsort(-R)[:6]
    d = np.array([e.eps[0] for e in eps])
    expect = np.array([0.3, 0.2]) + (R[best, None] * d[best]).sum(axis=0) / R[best].sum()
    np.testing.assert_allclose(res.theta, expect, rtol=1e-12)
    # weighted: the top 20 % of the mass
    m = elite_share(np.array([5.0, 4.0, 3.0, 2.0, 1.0]), np.array([0.5, 0.5, 2.0, 1.0, 1.0]), 0.2)
    np.testing.assert_allclose(m, [1.0, 1.0, 0.0, 0.0, 0.0])
    m = elite_share(np.array([5.0, 4.0, 3.0, 2.0, 1.0]), np.array([0.25, 0.25, 2.0, 1.0, 1.5]), 0.2)
    np.testing.assert_allclose(m, [1.0, 1.0, 0.25, 0.0, 0.0])  # 0.5 of the mass 2 of 5


def test_elite_reused_episodes_keep_their_importance_weight():
    """With reuse, the learner's elite utilities are w_i s_i m_i for the eq-16 weights w_i."""
    lr = bandit_learner("elite", elite_fraction=0.3, reuse_iterations=1, importance="balance")
    told_batch(lr)
    lr.update()
    told_batch(lr)
    chosen = sorted(list(lr._current.values()) + lr._buffer, key=lambda e: e.episode_id)
    iw = episode_importance(chosen, LINE, lr.theta, lr.sigma, "balance")
    batch = EpisodeBatch.from_episodes(chosen)
    R = episode_returns(batch, lr.schedule)
    u = lr.shaped_weights(batch, iw.episode) * R  # PoWER H = 0: the eq-23 score is R
    expect = iw.episode * R * elite_share(R, iw.episode, 0.3)
    np.testing.assert_allclose(u, expect, rtol=1e-12)
    assert np.count_nonzero(u[:30]) > 0 and np.count_nonzero(u[30:]) > 0  # old and new elites


# -- exp -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("target", [0.1, 0.3, 0.7])
def test_exp_temperature_meets_its_ess_target(target):
    rng = np.random.default_rng(4)
    s, w = rng.uniform(0.1, 2.0, 40), rng.uniform(0.2, 1.0, 40)
    u, eta = exp_utilities(s, w, target)
    ess = lambda v: v.sum() ** 2 / (v * v).sum()  # noqa: E731
    assert ess(u) == pytest.approx(target * ess(w), rel=1e-6)
    # invariant to a positive affine map of the returns
    u2, _ = exp_utilities(3.0 * s + 1.0, w, target)
    np.testing.assert_allclose(u2 / u2.sum(), u / u.sum(), rtol=1e-6)


# -- theta_best ----------------------------------------------------------------------------------
def test_theta_best_is_the_theta_of_the_best_estimate_and_is_checkpointed(tmp_path):
    lr = bandit_learner("rank", reuse_iterations=1)
    estimates = []
    for _ in range(5):
        th = lr.theta.copy()
        told_batch(lr)
        lr.update()
        estimates.append((lr.value_estimate, th))
    k = int(np.argmax([v for v, _ in estimates]))
    assert lr.iteration_best == k and lr.value_best == estimates[k][0]
    assert np.array_equal(lr.theta_best, estimates[k][1])
    lr.save_checkpoint(tmp_path / "c.npz")
    back = Learner.load_checkpoint(tmp_path / "c.npz")
    assert np.array_equal(back.theta_best, lr.theta_best) and back.iteration_best == k
    assert back.value_best == lr.value_best and back.weighting == "rank"


def test_settings_rows_reach_the_learner_and_reject_bad_combinations():
    st = LearnerSettings.from_params({"weighting": "elite", "elite_fraction": 0.2, "trust_region": "kl",
                                      "trust_kl": 0.5}, section=None)
    lr = new_learner(st, LINE, [0.1, 0.2])
    assert (lr.weighting, lr.elite_fraction, lr.trust_region, lr.trust_kl) == ("elite", 0.2, "kl", 0.5)
    with pytest.raises(ValueError, match="per_decision"):
        LearnerSettings.from_params({"weighting": "rank", "per_decision": True}, section=None)
    with pytest.raises(ValueError, match="elite_fraction"):
        LearnerSettings.from_params({"elite_fraction": 0.0}, section=None)
    with pytest.raises(ValueError, match="trust_region"):
        LearnerSettings.from_params({"trust_region": "clip"}, section=None)
