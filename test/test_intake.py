"""EpisodeIntake: the learner node's way from topics to the learner, on a fake clock without DDS."""
from __future__ import annotations

import numpy as np

from mcem_ros.control.assembly import DropKind, StepRecord
from mcem_ros.control.dispatch import Assign, Dispatcher, Links
from mcem_ros.control.intake import EpisodeIntake
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.schedules import FixedSchedule

from helpers import linear_policy

POLICY = linear_policy(0, 1)


def up(_: str) -> Links:
    return Links((), 1)


def setup(recorded_timeout=None, n: int = 4, max_unusable: int = 20):
    lr = Learner.paper(POLICY, FixedSchedule(3), np.array([1.0, -1.0]), 0.5, n, run_seed=1)
    d = Dispatcher(["/a"], lr, startup_grace=0.0, max_unusable=max_unusable)
    return lr, d, EpisodeIntake(d, reward_timeout=1.0, recorded_timeout=recorded_timeout)


def run_one(intake: EpisodeIntake, now: float, rewards: bool = True, aborted: bool = False,
            first_reward: bool = True) -> int:
    """Hand out the next episode and feed all of its messages as a controller would; its id."""
    (a,) = [a for a in intake.dispatch.assign(now, up) if isinstance(a, Assign)]
    eid, L = a.spec.episode_id, a.spec.horizon + 1
    assert intake.started("/a", eid) is not None
    for t in range(L):
        stamp = 10**9 * (eid + 1) + t
        intake.step("/a", eid, StepRecord(t, stamp, np.ones(2), np.ones(2), np.zeros(2), np.ones(1), np.ones(1)))
        if rewards and (t > 0 or first_reward):
            intake.reward("/a", stamp, 1.0, float("nan"))
    assert intake.ended("/a", eid, L, False, aborted, "estop" if aborted else "horizon", now)
    return eid


def test_a_complete_episode_goes_to_the_learner_and_frees_the_worker():
    lr, d, intake = setup()
    eid = run_one(intake, 0.0)
    c = intake.collect(0.0)
    assert [(w, e.episode_id) for w, e in c.assembled] == [("/a", eid)]
    assert c.dropped == [] and c.errors == [] and c.warnings == []
    assert lr.n_collected == 1 and not d.unjudged


def test_with_the_recorder_an_episode_waits_for_its_acknowledgment():
    lr, d, intake = setup(recorded_timeout=5.0)
    eid = run_one(intake, 0.0)
    c = intake.collect(0.0)
    assert len(c.assembled) == 1 and lr.n_collected == 0  # whole, but not in the bag yet
    assert not d.unjudged  # ... it no longer holds up the handing out
    intake.acked("/a", eid, 3 + 1, 1.0)
    assert intake.collect(1.0).assembled == [] and lr.n_collected == 1


def test_an_episode_the_recorder_never_acknowledges_runs_again_under_its_id():
    lr, d, intake = setup(recorded_timeout=5.0)
    eid = run_one(intake, 0.0)
    intake.collect(0.0)
    c = intake.collect(5.1)
    assert [x.kind for x in c.dropped] == [DropKind.NOT_RECORDED] and lr.n_collected == 0
    assert c.warnings == [f"/a episode {eid} not recorded: the recorder did not acknowledge it within 5 s"]
    assert d.retries == {eid: 1}
    assert intake.started("/a", eid) is None  # not handed out yet
    (a,) = [a for a in d.assign(5.1, up) if isinstance(a, Assign)]
    assert a.spec.episode_id == eid


def test_missing_rewards_are_reported_once_per_kind_with_counts_and_stop_the_run():
    lr, d, intake = setup(max_unusable=3)
    lines = []
    for k in range(3):
        run_one(intake, float(k), first_reward=False)
        intake.collect(float(k))  # rewards may still come
        lines += intake.collect(float(k) + 1.5).warnings
    assert len(lines) == 1 and "not usable: missing rewards for 1 of 4 steps (first t=0)" in lines[0]
    assert d.stopped.startswith("3 episodes in a row unusable: missing reward for t = 0")
    assert lr.n_collected == 0


def test_an_episode_the_learner_refuses_is_an_error_line_and_is_replaced():
    lr, d, intake = setup()
    eid = run_one(intake, 0.0)
    intake.reward("/a", 10**9 * (eid + 1), -1.0, float("nan"))  # a negative reward replaces the first
    c = intake.collect(0.0)
    assert len(c.errors) == 1 and c.errors[0].startswith(f"/a episode {eid} rejected: ")
    assert lr.n_collected == 0 and len(d.streak) == 1


def test_a_lost_episode_is_forgotten():
    lr, d, intake = setup()
    (a,) = [a for a in d.assign(0.0, up) if isinstance(a, Assign)]
    eid = a.spec.episode_id
    intake.started("/a", eid)
    intake.step("/a", eid, StepRecord(0, 1, np.ones(2), np.ones(2), np.zeros(2), np.ones(1), np.ones(1)))
    assert intake.assembler.pending == 1
    intake.lost("/a", eid)
    assert intake.assembler.pending == 0


def test_an_episode_of_which_nothing_arrived_is_marked_so():
    lr, d, intake = setup()
    run_one(intake, 0.0, rewards=False)
    (dropped,) = intake.collect(1.5).dropped
    assert dropped.kind is DropKind.MISSING_REWARDS and dropped.none_arrived
    eid = run_one(intake, 2.0, rewards=False)
    intake.reward("/a", 10**9 * (eid + 1), 1.0, float("nan"))  # the reset state's reward came
    (dropped,) = intake.collect(3.5).dropped
    assert dropped.kind is DropKind.MISSING_REWARDS and not dropped.none_arrived


def test_events_and_steps_of_an_episode_this_learner_did_not_assign_are_ignored_and_named():
    lr, d, intake = setup()
    rec = StepRecord(0, 1, np.ones(2), np.ones(2), np.zeros(2), np.ones(1), np.ones(1))
    assert intake.started("/a", 900, 5000) is None
    intake.step("/a", 900, rec)
    assert not intake.ended("/a", 900, 1, False, False, "horizon", 1.0)
    c = intake.collect(1.0)
    assert c.warnings == ["/a START of episode 900 (horizon 5000) ignored: this learner did not assign it",
                          "/a steps of episode 900 ignored: this learner did not assign it",
                          "/a end event of episode 900 ignored: this learner did not assign it"]
    assert c.dropped == [] and not d.streak  # it does not count towards max_unusable
    # an assigned episode id run with another horizon than the one assigned is not the run's
    (a,) = [a for a in d.assign(2.0, up) if isinstance(a, Assign)]
    assert intake.started("/a", a.spec.episode_id, a.spec.horizon + 7) is None
    assert intake.started("/a", a.spec.episode_id, a.spec.horizon) is not None


def test_refused_episodes_are_reported_once_per_kind_with_counts():
    lr, d, intake = setup(max_unusable=50)
    lines = []
    for k in range(5):
        eid = run_one(intake, float(k))
        intake.reward("/a", 10**9 * (eid + 1), -1.0, float("nan"))
        lines += intake.collect(float(k)).errors
    assert len(lines) == 1 and " rejected: " in lines[0], lines
    eid = run_one(intake, 20.0)
    intake.reward("/a", 10**9 * (eid + 1), -1.0, float("nan"))
    (line,) = intake.collect(20.0).errors  # ten seconds on: again, with the counts
    assert line.endswith("(5 since the last line, 6 in all)"), line
