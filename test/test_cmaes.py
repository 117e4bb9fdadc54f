"""CmaLearner: equals a direct pycma loop, fleet order independence, checkpoints, retry/drop."""
import json

import cma
import numpy as np
import pytest

from mcem_ros.learning.checkpoint import checkpoint_kind
from mcem_ros.learning.cmaes import CmaLearner, build_cma_learner, load_learner_checkpoint, mean_horizon
from mcem_ros.core.episode import discounted_return
from mcem_ros.learning.learner import EpisodeSpec, Learner
from mcem_ros.learning.rollout import evaluate, rollout
from mcem_ros.learning.schedules import FixedSchedule
from mcem_ros.learning.tasks import get_task, make_policy

TASK = get_task("mdp2d")
MODEL = TASK.make_model()
POLICY = make_policy(TASK.blocks, MODEL.obs_dim)
THETA0 = np.array([5.0, -1.0])


def make(**kw):
    args = dict(popsize=4, episodes_per_candidate=2, horizon=25, run_seed=7, gamma=0.95)
    args.update(kw)
    return CmaLearner(POLICY, THETA0, 0.5, **args)


def ask_all(lr):
    specs = []
    while (s := lr.ask()) is not None:
        specs.append(s)
    return specs


def generation(lr):
    """Run one generation in id order on the batch model; the update's result."""
    for e in rollout(MODEL, POLICY, ask_all(lr)):
        assert lr.tell(e) == "used"
    assert lr.ready
    return lr.update()


def test_equals_a_direct_pycma_loop_on_the_same_episodes():
    P, m, H, seed, G = 4, 2, 25, 7, 6
    lr = make()
    got_cands, got_means, got_sigma = [], [], []
    for _ in range(G):
        got_cands.append(lr.candidates)
        res = generation(lr)
        got_means.append(res.theta)
        got_sigma.append(res.sigma)
    # the batch baseline's recipe: global numpy stream seeded with seed + 1, fitness = mean
    # discounted return of the candidate's m deterministic episodes (ids in generation order)
    es = cma.CMAEvolutionStrategy(THETA0.tolist(), 0.5, {
        "popsize": P, "seed": seed + 1, "verbose": -9, "tolfun": 0, "tolx": 0, "tolfunhist": 0,
        "tolstagnation": 10 ** 9})
    for k in range(G):
        cands = es.ask()
        assert np.array_equal(np.array(cands), got_cands[k]), k
        specs = [EpisodeSpec(k * P * m + i, k, np.array(cands[i // m]), np.zeros(2), H, seed)
                 for i in range(P * m)]
        eps = rollout(MODEL, POLICY, specs)
        assert all(np.all(e.eps == 0) for e in eps)
        fit = [np.mean([discounted_return(e.r, 0.95) for e in eps[j * m:(j + 1) * m]]) for j in range(P)]
        es.tell(cands, [-f for f in fit])
        assert np.array_equal(es.mean, got_means[k]), k
        assert np.array_equal(es.sigma * es.sigma_vec.scaling * np.sqrt(es.sm.variances), got_sigma[k])


def test_specs_map_slots_to_candidates_deterministically():
    lr = make()
    specs = ask_all(lr)
    assert [s.episode_id for s in specs] == list(range(8)) and lr.ask() is None
    for i, s in enumerate(specs):
        assert np.array_equal(s.theta, lr.candidates[i // 2])
        assert np.array_equal(s.sigma, np.zeros(2)) and s.horizon == 25 and s.iteration == 0
        assert s.run_seed == 7
    assert lr.pending == 8 and lr.n_collected == 0 and not lr.ready
    assert lr.episodes_per_iteration == 8 and np.array_equal(lr.theta, THETA0)
    res = generation(make())
    assert res.iteration == 0 and res.episodes == 8 and res.ess == 8 and res.reused == 0
    assert res.updated and res.reason == "" and res.episode_ids == tuple(range(8))
    assert np.array_equal(res.theta_old, THETA0) and not np.array_equal(res.theta, THETA0)


def test_fleet_interleaving_does_not_change_the_run():
    G = 4
    ref = make(episodes_per_candidate=5)  # 5 returns per mean: summation order would show
    ref_thetas, ref_fit = [], []
    for _ in range(G):
        for e in rollout(MODEL, POLICY, ask_all(ref)):
            ref.tell(e)
        ref_fit.append(ref.fitness())
        ref_thetas.append(ref.update().theta)
    lr = make(episodes_per_candidate=5)
    rng = np.random.default_rng(3)
    thetas, told = [], []
    for _ in range(G):
        # three workers ask and tell in a random interleaving; one episode is lost and retried
        held = []
        while True:
            if held and rng.random() < 0.5:
                s = held.pop(int(rng.integers(len(held))))
                assert lr.tell(rollout(MODEL, POLICY, [s])[0]) == "used"
                told.append(s.episode_id)
                continue
            s = lr.ask()
            if s is None:
                break
            if rng.random() < 0.2:
                assert lr.retry(s.episode_id)
                s2 = lr.ask()
                assert s2.episode_id == s.episode_id and np.array_equal(s2.theta, s.theta)
                s = s2
            held.append(s)
        for s in reversed(held):
            lr.tell(rollout(MODEL, POLICY, [s])[0])
            told.append(s.episode_id)
        assert np.array_equal(lr.fitness(), ref_fit[len(thetas)])
        thetas.append(lr.update().theta)
    assert told != sorted(told)
    assert all(np.array_equal(a, b) for a, b in zip(thetas, ref_thetas))


@pytest.mark.parametrize("told_before_save", [0, 3, 8])
def test_checkpoint_mid_generation_resumes_bit_for_bit(tmp_path, told_before_save):
    G = 5
    ref = make()
    ref_thetas, ref_cands = [], []
    for _ in range(G):
        ref_cands.append(ref.candidates)
        ref_thetas.append(generation(ref).theta)
    lr = make()
    lr.run_id = "run-a"
    for _ in range(2):
        generation(lr)
    specs = ask_all(lr)
    eps = rollout(MODEL, POLICY, specs)
    for e in eps[:told_before_save]:
        lr.tell(e)
    path = tmp_path / "ckpt.npz"
    lr.save_checkpoint(path)
    assert checkpoint_kind(path) == "cma-es"
    with np.load(path, allow_pickle=False) as z:  # plain arrays, nothing pickled
        assert all(z[k].dtype != object for k in z.files)
    back = CmaLearner.load_checkpoint(path, policy=POLICY)
    assert back.run_id == "run-a" and back.iteration == 2 and back.n_collected == told_before_save
    assert np.array_equal(back.candidates, ref_cands[2])
    # the handed-out, untold specs are asked again under their ids
    again = ask_all(back)
    assert [s.episode_id for s in again] == [s.episode_id for s in specs[told_before_save:]]
    for e in rollout(MODEL, POLICY, again):
        assert back.tell(e) == "used"
    thetas = [back.update().theta]
    for _ in range(G - 3):
        thetas.append(generation(back).theta)
    assert all(np.array_equal(a, b) for a, b in zip(thetas, ref_thetas[2:]))
    assert type(load_learner_checkpoint(path)) is CmaLearner


def test_checkpoint_rejects_a_state_the_replay_does_not_reproduce(tmp_path):
    lr = make()
    generation(lr)
    path = tmp_path / "c.npz"
    lr.save_checkpoint(path)
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["history_fitness"] = arrays["history_fitness"][:, ::-1].copy()  # another ranking
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(ValueError, match="does not reproduce"):
        CmaLearner.load_checkpoint(bad)
    mcem = Learner.paper(POLICY, FixedSchedule(5), THETA0, 0.5, episodes_per_iteration=2)
    mpath = tmp_path / "m.npz"
    mcem.save_checkpoint(mpath)
    assert checkpoint_kind(mpath) == "mcem" and type(load_learner_checkpoint(mpath)) is Learner
    with pytest.raises(ValueError, match="not a CMA-ES checkpoint"):
        CmaLearner.load_checkpoint(mpath)


def test_retry_drop_abort_and_late_episodes():
    lr = make()
    specs = ask_all(lr)
    eps = rollout(MODEL, POLICY, specs)
    assert lr.retry(3) and lr.retry(3)
    s = lr.ask()
    assert s.episode_id == 3 and np.array_equal(s.theta, specs[3].theta) and lr.ask() is None
    # drop: the same slot (candidate) gets a new id
    assert lr.drop(5, "lost worker") and not lr.drop(5)
    r = lr.ask()
    assert r.episode_id == 8 and np.array_equal(r.theta, specs[5].theta) and lr.ask() is None
    with pytest.raises(ValueError, match="never handed out"):
        lr.drop(99)
    # aborted: a replacement too
    ab = eps[1]
    ab.aborted = True
    assert lr.tell(ab) == "aborted"
    r2 = lr.ask()
    assert r2.episode_id == 9 and np.array_equal(r2.theta, specs[1].theta)
    assert lr.tell(eps[0]) == "used" and lr.tell(eps[0]) == "duplicate"
    assert lr.tell(eps[5]) == "duplicate"  # dropped before
    assert not lr.retry(0)
    # invalid data: nothing recorded, the id stays handed out
    wrong = rollout(MODEL, POLICY, [EpisodeSpec(2, 0, specs[2].theta + 1, np.zeros(2), 25, 7)])[0]
    with pytest.raises(ValueError, match="is not its candidate"):
        lr.tell(wrong)
    noisy = rollout(MODEL, POLICY, [EpisodeSpec(2, 0, specs[2].theta, np.full(2, 0.1), 25, 7)])[0]
    with pytest.raises(ValueError, match="sigma must be 0"):
        lr.tell(noisy)
    long = rollout(MODEL, POLICY, [EpisodeSpec(2, 0, specs[2].theta, np.zeros(2), 30, 7)])[0]
    with pytest.raises(ValueError, match="length 31"):
        lr.tell(long)
    for field, row in (("r", 3), ("phi", 5)):
        bad = rollout(MODEL, POLICY, [EpisodeSpec(2, 0, specs[2].theta, np.zeros(2), 25, 7)])[0]
        getattr(bad, field)[row] = np.nan
        with pytest.raises(ValueError, match=rf"episode 2: {field} is not finite \(row {row}\)"):
            lr.tell(bad)
    with pytest.raises(ValueError, match="never handed out"):
        lr.tell(rollout(MODEL, POLICY, [EpisodeSpec(50, 0, specs[2].theta, np.zeros(2), 25, 7)])[0])
    for e in eps[2:5] + eps[6:] + rollout(MODEL, POLICY, [r, r2]):
        if e.episode_id != 7:
            assert lr.tell(e) == "used"
    assert not lr.ready and lr.pending == 1
    with pytest.raises(RuntimeError, match="7 of 8"):
        lr.update()
    # forced with candidate 3 short of one episode: its other one counts
    res = lr.update(force=True)
    assert res.updated and res.episodes == 7 and res.dropped == 3 and res.aborted == 1
    assert res.episode_ids == (0, 2, 3, 4, 6, 8, 9)
    # the generation's late episode: 'dropped'
    assert lr.tell(eps[7]) == "dropped" and not lr.retry(7)
    # forced with a candidate without episodes: pycma is told nothing
    theta = lr.theta.copy()
    old = lr.candidates
    e = rollout(MODEL, POLICY, [lr.ask()])[0]
    lr.tell(e)
    res = lr.update(force=True)
    assert not res.updated and "candidates [1, 2, 3]" in res.reason
    assert np.array_equal(lr.theta, theta) and not np.array_equal(lr.candidates, old)


def test_reweighting_is_refused():
    lr = make()
    assert CmaLearner.reweightable is False and lr.buffer_size == 0
    with pytest.raises(ValueError, match="CMA-ES episodes cannot be reweighted"):
        lr.seed_buffer([])


def test_improves_on_mdp2d():
    lr = make(popsize=6, episodes_per_candidate=2, horizon=99, run_seed=0)
    before = evaluate(MODEL, POLICY, lr.theta, 20, 99, 0.95, seed=100).mean_discounted_return
    for _ in range(8):
        generation(lr)
    after = evaluate(MODEL, POLICY, lr.theta, 20, 99, 0.95, seed=100).mean_discounted_return
    assert after > before + 2.0, (before, after)


def test_build_cma_learner_settings():
    lr = build_cma_learner({}, POLICY, TASK)
    assert lr.popsize == 6 and lr.episodes_per_candidate == 1 and lr.horizon == mean_horizon(0.99) == 99
    assert np.array_equal(lr.theta, np.array(TASK.theta0)) and lr.sigma0 == TASK.sigma
    assert lr.gamma == TASK.gamma and lr.run_seed == 0
    lr = build_cma_learner({"episodes_per_iteration": 50, "episodes_per_candidate": 5, "delta": 0.9,
                            "sigma0": [0.2, 0.7], "theta0": [1, 2], "run_seed": 3, "gamma": 0.9},
                           POLICY, TASK)
    assert (lr.popsize, lr.horizon, lr.sigma0, lr.run_seed, lr.gamma) == (10, 9, 0.7, 3, 0.9)
    assert len(ask_all(lr)) == 50
    for bad, msg in [({"popsize": 1}, "'popsize' must be an integer >= 2"),
                     ({"popsize": 4, "episodes_per_iteration": 10}, "must equal 'popsize'"),
                     ({"episodes_per_iteration": 7, "episodes_per_candidate": 2}, "multiple"),
                     ({"horizon": -1}, "'horizon' must be an integer >= 0"),
                     ({"episodes_per_candidate": float("nan")}, "'episodes_per_candidate' must be"),
                     ({"delta": 1.0}, "'delta' must be in"),
                     ({"sigma0": 0.0}, "'sigma0' must be a number > 0"),
                     ({"theta0": [1.0]}, "'theta0' must be 2 finite"),
                     ({"gamma": 1.5}, "'gamma' must be in"),
                     ({"run_seed": -2}, "'run_seed' must be an integer >= 0"),
                     ({"pop_size": 4}, "unknown settings")]:
        with pytest.raises(ValueError, match=msg):
            build_cma_learner(bad, POLICY, TASK)
    json.dumps(lr.config())
