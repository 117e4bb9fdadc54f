"""Linear-Gaussian controller with per-output feature blocks (eq 17)."""
import numpy as np
import pytest
from scipy.stats import norm

from mcem_ros.learning.policy import FeatureBlock, LinearGaussianPolicy

from helpers import linear_policy


def heli_like_policy():
    # the competition controller's structure (DESIGN §3): aileron, elevator, rudder, collective
    return LinearGaussianPolicy([
        FeatureBlock((4, 1, 9), constant=True),
        FeatureBlock((3, 0, 10), constant=True),
        FeatureBlock((11,)),
        FeatureBlock((5, 2), constant=True),
    ], obs_dim=12)


def test_block_layout():
    p = heli_like_policy()
    assert p.n_theta == 12 and p.action_dim == 4
    assert p.block_sizes == (4, 4, 1, 3)
    assert p.block_slices == (slice(0, 4), slice(4, 8), slice(8, 9), slice(9, 12))


def test_helicopter_equations_expressible():
    W = np.array([0.0196, 0.7475, 0.0367, 0.0185, 0.7904, 0.0322, 0.1969, 0.0513, 0.1348, 0.02, 0, 0.23])
    theta = np.array([-W[0], -W[2], -W[1], W[9], -W[3], -W[5], W[4], W[10], -W[6], W[7], W[8], W[11]])
    p = heli_like_policy()
    o = np.random.default_rng(0).normal(size=(5, 12))
    u = p.action(theta, np.zeros(12), p.features(o))
    np.testing.assert_allclose(u[:, 0], -W[0] * o[:, 4] - W[2] * o[:, 1] - W[1] * o[:, 9] + W[9])
    np.testing.assert_allclose(u[:, 1], -W[3] * o[:, 3] - W[5] * o[:, 0] + W[4] * o[:, 10] + W[10])
    np.testing.assert_allclose(u[:, 2], -W[6] * o[:, 11])
    np.testing.assert_allclose(u[:, 3], W[7] * o[:, 5] + W[8] * o[:, 2] + W[11])


def test_action_is_theta_plus_eps_dot_phi():
    p = LinearGaussianPolicy([FeatureBlock((0, 1)), FeatureBlock((1,), constant=True)], obs_dim=2)
    rng = np.random.default_rng(1)
    x = rng.normal(size=(6, 2))
    th, eps = rng.normal(size=4), rng.normal(size=(6, 4))
    phi = p.features(x)
    np.testing.assert_array_equal(phi[:, 3], 1.0)
    u = p.action(th, eps, phi)
    w = th + eps
    np.testing.assert_allclose(u[:, 0], w[:, 0] * x[:, 0] + w[:, 1] * x[:, 1])
    np.testing.assert_allclose(u[:, 1], w[:, 2] * x[:, 1] + w[:, 3])


def test_batch_of_one_is_bit_identical():
    p = heli_like_policy()
    rng = np.random.default_rng(2)
    x, th, eps = rng.normal(size=(50, 12)), rng.normal(size=(50, 12)), rng.normal(size=(50, 12))
    u = p.action(th, eps, p.features(x))
    for i in (0, 17, 49):
        ui = p.action(th[i:i + 1], eps[i:i + 1], p.features(x[i:i + 1]))
        assert np.array_equal(ui[0], u[i])


def test_log_prob_matches_gaussian_per_block():
    p = heli_like_policy()
    rng = np.random.default_rng(3)
    x = rng.normal(size=(7, 12))
    th, sig = rng.normal(size=12), rng.uniform(0.1, 1.0, 12)
    phi = p.features(x)
    u = rng.normal(size=(7, 4))
    lp = p.log_prob(th, sig, phi, u)
    ref = np.zeros(7)
    for j, sl in enumerate(p.block_slices):
        mean = phi[:, sl] @ th[sl]
        sd = np.sqrt((phi[:, sl] ** 2) @ (sig[sl] ** 2))
        ref += norm.logpdf(u[:, j], mean, sd)
    np.testing.assert_allclose(lp, ref, rtol=1e-12)


def test_sampled_actions_have_the_stated_variance():
    p = linear_policy(0, 1, constant=True)
    sig = np.array([0.5, 0.2, 0.1])
    x = np.array([[1.5, -2.0]])
    phi = p.features(x)
    rng = np.random.default_rng(4)
    eps = np.stack([p.sample_eps(rng, sig) for _ in range(20000)])
    u = p.action(np.zeros(3), eps, np.repeat(phi, len(eps), axis=0))[:, 0]
    var = p.action_variance(sig, phi)[0, 0]
    assert var == pytest.approx(0.25 * 2.25 + 0.04 * 4 + 0.01)
    assert abs(u.var() / var - 1) < 0.05


def test_zero_variance_block_is_point_mass():
    p = linear_policy(0)
    phi = np.zeros((2, 1))
    assert np.array_equal(p.log_prob(np.ones(1), np.ones(1), phi, np.array([[0.0], [1.0]])),
                          np.array([0.0, -np.inf]))


def test_spec_round_trip():
    p = heli_like_policy()
    q = LinearGaussianPolicy.from_spec(p.to_spec())
    assert q.to_spec() == p.to_spec() and q.n_theta == 12
    lin = LinearGaussianPolicy.from_spec({"obs_dim": 2})
    assert lin.n_theta == 2 and lin.action_dim == 1


@pytest.mark.parametrize("spec,match", [
    ({"blocks": []}, "obs_dim"),
    ({"obs_dim": 2, "blocks": []}, "blocks"),
    ({"obs_dim": 2, "blocks": [{"indices": [2]}]}, r"indices must be in \[0, 1\]"),
    ({"obs_dim": 2, "blocks": [{"indices": [0, 0]}]}, "distinct"),
    ({"obs_dim": 2, "blocks": [{"indices": [0], "bias": True}]}, "unknown keys"),
    ({"obs_dim": 0}, "obs_dim"),
])
def test_bad_specs(spec, match):
    with pytest.raises(ValueError, match=match):
        LinearGaussianPolicy.from_spec(spec)


def test_shape_errors():
    p = heli_like_policy()
    with pytest.raises(ValueError, match=r"\(N, 12\)"):
        p.features(np.zeros((3, 11)))
    with pytest.raises(ValueError, match="phi"):
        p.action(np.zeros(12), np.zeros(12), np.zeros((3, 5)))


@pytest.mark.parametrize("mode", ["step", "episode", "mirrored"])
def test_block_draw_equals_one_draw_per_step(mode):
    pol = linear_policy(0, 1, constant=True)
    sigma = np.array([0.5, 2.0, 0.1])
    a = pol.exploration(np.random.default_rng(3), sigma, mode)
    b = pol.exploration(np.random.default_rng(3), sigma, mode)
    per_step = np.stack([a.next() for _ in range(7)])
    block = b.block(7)
    assert np.array_equal(per_step, block)
    # the stream is left in the same place: the next draws agree too
    assert np.array_equal(a.block(3), np.stack([b.next() for _ in range(3)]))
    if mode != "step":
        assert np.array_equal(block, np.repeat(block[:1], 7, axis=0))


def test_mirrored_pairs_hold_opposite_eps_from_the_first_episodes_stream():
    """Episode 2k holds the eps 'episode' exploration would give it; 2k + 1 holds exactly -eps;
    the next pair draws afresh."""
    pol = linear_policy(0, 1, constant=True)
    sigma = np.array([0.5, 2.0, 0.1])
    for k in range(4):
        a = pol.episode_exploration(7, 2 * k, sigma, "mirrored").block(5)
        b = pol.episode_exploration(7, 2 * k + 1, sigma, "mirrored").block(5)
        held = pol.episode_exploration(7, 2 * k, sigma, "episode").block(5)
        assert np.array_equal(a, held) and np.array_equal(b, -a)
        assert np.array_equal(a, np.repeat(a[:1], 5, axis=0))
    first = [pol.episode_exploration(7, e, sigma, "mirrored").next() for e in (0, 2, 4)]
    assert not np.allclose(first[0], first[1]) and not np.allclose(first[1], first[2])
    with pytest.raises(ValueError, match="exploration must be one of"):
        pol.episode_exploration(7, 0, sigma, "antithetic")


def test_block_sums_are_the_left_to_right_numpy_sums_bit_for_bit():
    """The compiled per-row block sums do the numpy sums' operations in the same order."""
    pol = LinearGaussianPolicy([FeatureBlock((0, 1, 2), True), FeatureBlock((3,)),
                                FeatureBlock((1, 2, 3, 0), True)], 4)
    rng = np.random.default_rng(1)

    def numpy_sums(w, phi):
        prod = np.broadcast_to(w, phi.shape) * phi
        return np.stack([sum(prod[:, k] for k in range(sl.start, sl.stop)) for sl in pol.block_slices], 1)

    for _ in range(50):
        n = int(rng.integers(1, 40))
        phi = rng.standard_normal((n, pol.n_theta)) * rng.exponential(10, (n, pol.n_theta))
        theta, eps = rng.standard_normal(pol.n_theta) * 100, rng.standard_normal((n, pol.n_theta))
        sigma = rng.exponential(1.0, pol.n_theta)
        assert np.array_equal(pol.action(theta, eps, phi), numpy_sums(theta + eps, phi))
        assert np.array_equal(pol.mean_action(theta, phi), numpy_sums(theta, phi))
        assert np.array_equal(pol.action_variance(sigma, phi), numpy_sums(sigma ** 2, phi * phi))
    phi.setflags(write=False)  # e.g. decoded from a message buffer
    assert np.array_equal(pol.mean_action(theta, phi), numpy_sums(theta, phi))
    with pytest.raises(ValueError, match="weights must have shape"):
        pol.action(np.zeros((2, pol.n_theta)), 0.0, phi)


def test_next_and_block_interleaved_across_draw_ahead_boundaries_give_one_stream():
    pol = linear_policy(0, constant=True)
    sigma = np.array([0.3, 1.5])
    a = pol.exploration(np.random.default_rng(9), sigma, "step")
    b = pol.exploration(np.random.default_rng(9), sigma, "step")
    got = [a.next() for _ in range(70)] + list(a.block(100)) + [a.next() for _ in range(5)]
    assert np.array_equal(np.stack(got), b.block(175))
