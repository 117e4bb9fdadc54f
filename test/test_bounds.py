"""theta_bounds and max_theta_step (learning/bounds.py): the default box, parsing, the test of
"inside", the clip, and the learners that never leave the box."""
import numpy as np
import pytest

from mcem_ros.learning.bounds import DEFAULT_SCALE, ThetaBounds
from mcem_ros.learning.cmaes import CmaLearner
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.rollout import rollout
from mcem_ros.learning.schedules import FixedSchedule
from mcem_ros.learning.opening import new_learner
from mcem_ros.learning.settings import LearnerSettings, box_settings
from mcem_ros.learning.tasks import get_task, make_policy

TASK = get_task("mdp2d")
MODEL = TASK.make_model()
POLICY = make_policy(TASK.blocks, MODEL.obs_dim)


def test_default_box_is_theta0_plus_minus_k_max_theta0_sigma0():
    b = ThetaBounds.resolve([], [], 3, (5.0, -1.0, 0.0), (0.5, 2.0, 0.0))
    assert DEFAULT_SCALE == 10.0
    assert b.low.tolist() == [-45.0, -21.0, -10.0] and b.high.tolist() == [55.0, 19.0, 10.0]
    assert b.max_step is None and b.steps() == []
    assert b.pairs() == [-45.0, 55.0, -21.0, 19.0, -10.0, 10.0]


def test_pairs_and_steps_parse_and_round_trip():
    b = ThetaBounds.resolve([0.0, 60.0, -8.0, 0.0], [2.0], 2)
    assert b.low.tolist() == [0.0, -8.0] and b.high.tolist() == [60.0, 0.0]
    assert b.max_step.tolist() == [2.0, 2.0]
    for again in (ThetaBounds.resolve(b.pairs(), b.steps(), 2), ThetaBounds.from_spec(b.to_spec())):
        assert again.pairs() == b.pairs() and again.steps() == [2.0, 2.0]


@pytest.mark.parametrize("pairs,steps,n,theta0,message", [
    ([0.0, 1.0], [], 2, None, r"theta_bounds has 2 values: allowed 4 \(\[lo, hi\] for each of the 2 parameters"),
    ([1.0, 0.0], [], 1, None, r"theta_bounds\[0\] = \[1, 0\]: lo must be <= hi"),
    ([0.0, float("nan")], [], 1, None, "theta_bounds = .*expected 2 finite numbers"),
    ([0.0, 1.0], [0.0], 1, None, r"max_theta_step = \[0.0\]: allowed values > 0"),
    ([0.0, 1.0, 0.0, 1.0], [1.0, 1.0, 1.0], 2, None, "max_theta_step has 3 values: allowed 1, 2 or none"),
    ([], [], 2, None, "theta_bounds is required: \\[lo, hi\\] for each of the 2 parameters"),
])
def test_bad_values_name_the_setting_and_the_allowed_range(pairs, steps, n, theta0, message):
    with pytest.raises(ValueError, match=message):
        ThetaBounds.resolve(pairs, steps, n, theta0, None)


def test_violation_kinds_and_the_clip():
    b = ThetaBounds(np.array([0.0, -8.0]), np.array([60.0, 0.0]), np.array([5.0, 1.0]))
    zero = np.zeros(2)
    assert b.violation(np.array([60.0, -8.0]), zero) is None  # the edges are inside
    assert b.violation(np.array([61.0, -1.0]), zero)[0] == "theta_bounds"
    assert b.violation(np.array([10.0, -1.0]), zero, last=np.array([4.0, -1.0]))[0] == "max_theta_step"
    assert b.violation(np.array([10.0, -1.0]), zero) is None  # no last theta: no step limit
    assert b.violation(np.array([10.0, -1.0]), np.array([30.0, 4.0 + 1e-12]))[0] == "sigma"
    th, sig, clipped = b.clip(np.array([70.0, -0.5]), np.array([40.0, 1.0]), last=np.array([58.0, -1.0]))
    assert th.tolist() == [60.0, -0.5] and sig.tolist() == [30.0, 1.0] and clipped
    th, sig, clipped = b.clip(np.array([50.0, -3.0]), np.array([1.0, 1.0]), last=np.array([58.0, -1.0]))
    assert th.tolist() == [53.0, -2.0] and clipped  # within one step of last
    assert b.clip(np.array([1.0, -1.0]), np.ones(2))[2] is False


def _iteration(lr):
    specs = []
    while (s := lr.ask()) is not None:
        specs.append(s)
    for e in rollout(MODEL, POLICY, specs):
        lr.tell(e)
    return lr.update()


def test_learner_clips_its_update_and_says_so_in_its_result():
    """From theta0 (55, -1) at the edge of the box the update wants to go further: it is
    clipped to theta_bounds and to max_theta_step from the last theta, and reported."""
    box = ThetaBounds(np.array([0.0, -8.0]), np.array([55.5, 0.0]), np.array([0.25, 0.25]))
    lr = Learner.paper(POLICY, FixedSchedule(80), np.array([55.0, -1.0]), 4.0, 20, run_seed=3,
                 exploration="episode", bounds=box)
    free = Learner.paper(POLICY, FixedSchedule(80), np.array([55.0, -1.0]), 4.0, 20, run_seed=3,
                   exploration="episode")
    res, want = _iteration(lr), _iteration(free)
    assert res.updated and not np.array_equal(want.theta, res.theta)
    assert res.clipped and not want.clipped and "clipped to theta_bounds" in res.line()
    expect = np.clip(want.theta, np.maximum(box.low, [54.75, -1.25]), np.minimum(box.high, [55.25, -0.75]))
    assert res.theta.tolist() == expect.tolist()
    for _ in range(4):
        res = _iteration(lr)
        assert box.violation(res.theta, res.sigma, last=res.theta_old) is None
    # the bounds are part of the learner: a checkpoint keeps them
    again = Learner.from_state_dict(lr.state_dict())
    assert again.bounds.pairs() == box.pairs() and again.bounds.steps() == [0.25, 0.25]


def test_learner_refuses_a_start_outside_its_bounds():
    box = ThetaBounds(np.array([0.0, -8.0]), np.array([60.0, 0.0]))
    with pytest.raises(ValueError, match=r"theta0\[1\] = 1 is outside theta_bounds\[1\] = \[-8, 0\]"):
        Learner.paper(POLICY, FixedSchedule(5), np.array([5.0, 1.0]), 0.5, 5, bounds=box)
    with pytest.raises(ValueError, match=r"sigma0\[0\] = 31 exceeds half the width"):
        Learner.paper(POLICY, FixedSchedule(5), np.array([5.0, -1.0]), 31.0, 5, bounds=box)


def test_cma_candidates_and_mean_stay_in_the_box():
    box = ThetaBounds(np.array([4.5, -1.5]), np.array([5.5, -0.5]))
    lr = CmaLearner(POLICY, np.array([5.0, -1.0]), 2.0, popsize=6, horizon=20, run_seed=1, bounds=box)
    clipped = False
    for _ in range(3):
        c = lr.candidates
        assert np.all((c >= box.low) & (c <= box.high))
        res = _iteration(lr)
        assert box.violation(res.theta, np.zeros(2)) is None
        clipped |= res.clipped
    assert clipped  # sigma0 = 2 in a box of half width 0.5: candidates were clipped
    again = CmaLearner.from_state_dict(lr.state_dict(), POLICY)
    assert np.array_equal(again.candidates, lr.candidates)
    with pytest.raises(ValueError, match="max_theta_step is not supported"):
        CmaLearner(POLICY, np.array([5.0, -1.0]), 2.0, popsize=6, bounds=ThetaBounds(box.low, box.high, np.ones(2)))


def test_settings_rows_build_the_bounds_of_both_learners():
    st = LearnerSettings.from_params({"theta0": [5.0, -1.0], "sigma": [0.5], "theta_bounds": [],
                                      "max_theta_step": [1.0]}, section=None)
    lr = new_learner(st, POLICY)
    assert lr.bounds.pairs() == [-45.0, 55.0, -11.0, 9.0] and lr.bounds.steps() == [1.0, 1.0]
    cma = new_learner(st.replace(algorithm="cma", max_theta_step=[], episodes_per_iteration=10,
                                   episodes_per_candidate=2, theta_bounds=[0.0, 10.0, -2.0, 0.0]), POLICY)
    assert cma.bounds.pairs() == [0.0, 10.0, -2.0, 0.0]
    with pytest.raises(ValueError, match=r"max_theta_step = \[1.0\]: not with algorithm cma"):
        st.replace(algorithm="cma")
    with pytest.raises(ValueError, match="theta_bounds has 3 values"):
        new_learner(st.replace(theta_bounds=[1.0, 2.0, 3.0]), POLICY)


def test_the_box_alone_needs_no_other_learner_setting():
    """The controller and `mcem run` take the box from the settings it depends on: Robba's task
    gamma 0.99 with the table's delta 0.99 would fail the learner's gamma < delta check."""
    robba = get_task("robba")
    b = box_settings({}, robba).bounds(4, robba.theta0)
    assert b.pairs()[:2] == [-9.0, 11.0]  # 1 ± 10 max(1, 0.5)
    with pytest.raises(ValueError, match=r"theta_bounds = 'x': must be a list of finite numbers"):
        box_settings({"theta_bounds": "x"}, robba)
    with pytest.raises(ValueError, match="not with algorithm cma"):
        box_settings({"algorithm": "cma", "max_theta_step": [1.0]}, robba)
