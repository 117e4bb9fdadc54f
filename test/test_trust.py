"""The bounded step (mcem_ros.learning.trust): the ESS and KL trust regions hold their bound on
a bandit, a step inside the region is the plain M-step."""
import numpy as np

from mcem_ros.learning.importance import episode_importance
from mcem_ros.learning.schedules import FixedSchedule
from mcem_ros.learning.trust import interpolate, kl_diag

from helpers import LINE, bandit_learner, told_batch


def _far_learner(**kw):
    """A bandit whose optimum (2, -1) is many sigma from theta0: the plain M-step jumps."""
    return bandit_learner("rank", theta0=np.array([-1.0, 1.5]), sigma0=np.array([1.5, 1.5]), sigma_adaptation="power",
                    sigma_bounds=(0.1, 3.0), schedule=FixedSchedule(3), **kw)


def test_ess_trust_region_keeps_the_batch_worth_reusing_on_a_bandit():
    """trust_region 'ess': the batch just collected keeps ESS >= trust_ess N at the next theta,
    sigma, at every iteration; without it the same bandit breaks the floor."""
    broke = False
    for tr in ("none", "ess"):
        lr = _far_learner(trust_region=tr, trust_ess=0.5)
        for _ in range(6):
            eps = told_batch(lr, L=4)
            lr.update()
            ess = episode_importance(eps, LINE, lr.theta, lr.sigma, "standard").ess
            if tr == "ess":
                assert ess >= 0.5 * len(eps), ess
                assert 0.0 < lr.step_fraction <= 1.0
            broke |= tr == "none" and ess < 0.5 * len(eps)
    assert broke


def test_kl_trust_region_holds_its_bound_on_a_bandit():
    broke = False
    for tr in ("none", "kl"):
        lr = _far_learner(trust_region=tr, trust_kl=0.2)
        for _ in range(6):
            th, sg = lr.theta.copy(), lr.sigma.copy()
            told_batch(lr, L=4)
            res = lr.update()
            kl = kl_diag(th, sg, res.theta, res.sigma)
            if tr == "kl":
                assert kl <= 0.2 + 1e-12, kl
            broke |= tr == "none" and kl > 0.2
    assert broke


def test_a_step_inside_the_region_is_the_plain_m_step():
    a, b = bandit_learner("rank"), bandit_learner("rank", trust_region="kl", trust_kl=1e6)
    told_batch(a)
    told_batch(b)
    assert np.array_equal(a.update().theta, b.update().theta) and b.step_fraction == 1.0


def test_interpolation_ends_are_exact():
    t0, s0, t1, s1 = np.array([1.0, 2.0]), np.array([0.5, 0.2]), np.array([1.3, 1.1]), np.array([0.7, 0.1])
    for a, (t, s) in ((0.0, (t0, s0)), (1.0, (t1, s1))):
        th, sg = interpolate(t0, s0, t1, s1, a)
        assert np.array_equal(th, t) and np.array_equal(sg, s)
    assert kl_diag(t0, s0, t0, s0) == 0.0
