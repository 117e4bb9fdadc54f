"""Dispatcher: the learner node's worker rules on a fake clock, without DDS."""
from __future__ import annotations

import numpy as np
import pytest

from mcem_ros.control.assembly import Dropped, DropKind
from mcem_ros.control.dispatch import Assign, Dispatcher, Links, Lost, Resend, Waiting
from mcem_ros.core.episode import Episode
from mcem_ros.learning.schedules import FixedSchedule
from mcem_ros.learning.learner import Learner

from helpers import linear_policy

POLICY = linear_policy(0, 1)
UP = Links((), 1)  #: every link of a worker up


def learner(n: int = 4) -> Learner:
    return Learner.paper(POLICY, FixedSchedule(3), np.array([1.0, -1.0]), 0.5, n, run_seed=1)


def episode(spec, r: float = 1.0) -> Episode:
    L = spec.horizon + 1
    phi = np.ones((L, 2))
    return Episode(spec.episode_id, spec.iteration, spec.theta, spec.sigma, x=np.ones((L, 2)), phi=phi,
                   eps=np.zeros((L, 2)), u_raw=phi @ spec.theta[:, None], u_applied=phi @ spec.theta[:, None],
                   r=np.full(L, r), horizon=spec.horizon)


def up(_: str) -> Links:
    return UP


def assigned(actions):
    return {a.worker: a.spec.episode_id for a in actions if isinstance(a, Assign)}


def test_waits_for_the_links_then_the_startup_grace():
    d = Dispatcher(["a"], learner(), startup_grace=1.0)
    assert [type(a) for a in d.assign(0.0, lambda w: Links(("steps",), 1))] == [Waiting]
    assert [type(a) for a in d.assign(0.0, lambda w: Links((), 0))] == [Waiting]  # no policy subscriber
    assert d.assign(0.5, up) == []  # links up since 0.5: grace
    assert d.assign(1.4, up) == []
    assert assigned(d.assign(1.5, up)) == {"a": 0}
    assert d.assign(1.6, up) == []  # busy


def test_every_free_worker_gets_an_episode_and_an_end_frees_it():
    d = Dispatcher(["a", "b"], learner(), startup_grace=0.0)
    assert assigned(d.assign(0.0, up)) == {"a": 0, "b": 1}
    assert d.started("a", 0) is not None
    assert not d.ended("b", 1, aborted=False, now=1.0)  # never started: an old run's end
    assert d.ended("a", 0, aborted=False, now=1.0)
    assert assigned(d.assign(1.0, up)) == {"a": 2}
    assert d.busy() == {"a": 2, "b": 1}


def test_events_of_other_episodes_are_ignored():
    d = Dispatcher(["a"], learner(), startup_grace=0.0)
    d.assign(0.0, up)
    assert d.started("a", 7) is None and d.started("zz", 0) is None
    assert not d.ended("a", 7, aborted=False, now=0.0)
    assert d.busy() == {"a": 0}


def test_an_assignment_not_started_is_resent_then_taken_back_with_several_workers():
    lr = learner()
    d = Dispatcher(["a", "b"], lr, startup_grace=0.0, resend_after=2.0, start_timeout=5.0)
    d.assign(0.0, up)
    d.started("b", 1)
    assert d.check(1.9, up) == []
    assert d.check(2.1, up) == [Resend("a")]
    assert d.check(3.0, up) == []  # the resend restarted its clock
    assert d.check(4.2, up) == [Resend("a")]
    lost = d.check(5.1, up)
    assert len(lost) == 1 and isinstance(lost[0], Lost) and lost[0].episode_id == 0
    assert "did not start episode 0 within 5 s" in lost[0].message
    # the episode runs again under its id, and "a" avoids work while "b" is free
    assert d.ended("b", 1, aborted=False, now=5.2)
    assert assigned(d.assign(5.2, up)) == {"b": 0}


def test_one_worker_is_only_resent_never_taken_back():
    d = Dispatcher(["a"], learner(), startup_grace=0.0, resend_after=2.0, start_timeout=5.0)
    d.assign(0.0, up)
    for now in (2.1, 4.2, 6.3, 100.0):
        assert d.check(now, up) == [Resend("a")]
    assert d.busy() == {"a": 0}


def test_a_worker_whose_publishers_vanish_mid_episode_is_lost_and_its_episode_runs_elsewhere():
    d = Dispatcher(["a", "b"], learner(), startup_grace=0.0)
    d.assign(0.0, up)
    d.started("a", 0)
    d.started("b", 1)
    gone = {"a": Links(("a/steps", "a/episode"), 1), "b": UP}
    out = d.check(1.0, lambda w: gone[w])
    assert out == [Lost("a", 0, "worker a lost (no publisher on a/steps, a/episode); episode 0 goes "
                              "to the other workers")]
    assert d.ended("b", 1, aborted=False, now=1.5)
    assert assigned(d.assign(1.5, lambda w: gone[w])) == {"b": 0}  # the same id, run again


def test_an_aborted_worker_gets_work_only_when_nobody_else_is_free():
    d = Dispatcher(["a", "b"], learner(n=8), startup_grace=0.0, avoid_s=10.0)
    d.assign(0.0, up)
    d.started("a", 0)
    d.started("b", 1)
    assert d.ended("a", 0, aborted=True, now=1.0)
    assert d.ended("b", 1, aborted=False, now=1.0)
    assert assigned(d.assign(1.0, up)) == {"b": 2}  # both free: b first, a waits
    assert assigned(d.assign(2.0, up)) == {"a": 3}  # nobody else free: a gets work after all
    d2 = Dispatcher(["a"], learner(), startup_grace=0.0, avoid_s=10.0)
    d2.assign(0.0, up)
    d2.started("a", 0)
    d2.ended("a", 0, aborted=True, now=1.0)
    assert assigned(d2.assign(1.0, up)) == {"a": 1}  # one worker: no avoidance


def test_retries_are_bounded_then_the_episode_is_replaced():
    lr = learner()
    d = Dispatcher(["a"], lr, startup_grace=0.0, max_retries=2)
    spec = lr.ask()
    lost = Dropped("a", spec.episode_id, DropKind.MISSING_REWARDS)
    assert d.give_back(lost) and d.give_back(lost)
    assert not d.give_back(lost)  # third time: dropped, a fresh id replaces it
    d.new_iteration()
    assert d.retries == {}


def test_an_abort_that_may_depend_on_the_policy_is_never_retried():
    lr = learner()
    d = Dispatcher(["a"], lr)
    spec = lr.ask()
    assert not d.give_back(Dropped("a", spec.episode_id, DropKind.ABORTED, "theta not finite"))


def test_invalid_episodes_are_dropped_with_their_reason_and_done_ends_the_handing_out():
    lr = learner(n=1)
    d = Dispatcher(["a"], lr, startup_grace=0.0, iterations=1)
    (a,) = d.assign(0.0, up)
    d.started("a", a.spec.episode_id)
    d.ended("a", a.spec.episode_id, aborted=False, now=0.1)
    bad = episode(a.spec)
    bad.r[0] = -1.0
    assert "reward" in d.tell(bad)
    (b,) = d.assign(0.2, up)
    assert b.spec.episode_id != a.spec.episode_id  # a replacement under a fresh id
    assert d.tell(episode(b.spec)) is None
    assert not d.done
    lr.update()
    assert d.done and d.assign(1.0, up) == []


def test_no_workers_is_an_error():
    with pytest.raises(ValueError, match="at least one worker"):
        Dispatcher([], learner())


def _ended(d: Dispatcher, now: float = 0.0):
    """Hand out one episode to worker 'a' and see it start and end; its spec."""
    (a,) = [x for x in d.assign(now, up) if isinstance(x, Assign)]
    d.started("a", a.spec.episode_id)
    d.ended("a", a.spec.episode_id, aborted=False, now=now)
    return a.spec


def _drive(d: Dispatcher, dropped, now: float = 0.0):
    """Hand out one episode and lose it as ``dropped(spec)`` says; the dispatcher's answer."""
    return d.give_back(dropped(_ended(d, now)))


def _aborted(reason: str):
    """``dropped`` for :func:`_drive`: the controller aborted the episode for ``reason``."""
    return lambda spec: Dropped("a", spec.episode_id, DropKind.ABORTED, reason)


def test_a_run_without_a_usable_episode_stops_after_max_unusable_with_one_line():
    lr = learner(n=50)
    d = Dispatcher(["a"], lr, startup_grace=0.0, max_unusable=20)
    no_reward = lambda s: Dropped("a", s.episode_id, DropKind.MISSING_REWARDS,  # noqa: E731
                                  "missing rewards for 1 of 4 steps (first t=0)", 0)
    for k in range(19):
        _drive(d, no_reward, now=float(k))
        assert not d.stopped and not d.done
    _drive(d, no_reward, now=19.0)
    assert d.stopped == ("20 episodes in a row unusable: missing reward for t = 0 — every state, "
                         "the reset state included, needs a reward with its stamp (docs/robot.md); "
                         "run `mcem check-driver CONFIG`")
    assert d.done and d.assign(20.0, up) == []  # nothing more is handed out


def test_a_usable_episode_starts_the_count_again():
    lr = learner(n=50)
    d = Dispatcher(["a"], lr, startup_grace=0.0, max_unusable=3)
    stale = _aborted("stale state: none for 2 s")
    _drive(d, stale)
    _drive(d, stale)
    assert d.tell(episode(_ended(d, 1.0))) is None
    assert d.streak == []
    _drive(d, stale)
    _drive(d, stale)
    assert not d.stopped
    _drive(d, stale)
    assert d.stopped.startswith("3 episodes in a row unusable: stale state: none for 2 s — no new "
                                "state arrived within the controller's state_timeout")


def test_the_line_names_the_most_frequent_problem_in_the_drivers_own_words():
    lr = learner(n=50)
    d = Dispatcher(["a"], lr, startup_grace=0.0, max_unusable=5)
    failed = _aborted("reset failed: arm not homed")
    stamps = _aborted("state stamp not increasing: got 1 s, last 2 s (4 states)")
    for f in (failed, stamps, failed, stamps, failed):
        _drive(d, f)
    assert d.stopped.startswith("5 episodes in a row unusable: reset failed: arm not homed — the "
                                "driver's `reset` answered success: false")


def test_episodes_the_learner_refuses_count_too_and_zero_never_stops():
    lr = learner(n=50)
    d = Dispatcher(["a"], lr, startup_grace=0.0, max_unusable=2)
    for _ in range(2):
        bad = episode(_ended(d))
        bad.r[1] = -1.0
        assert "rewards must be >= 0" in d.tell(bad)
    assert d.stopped.startswith("2 episodes in a row unusable: reward of episode 1 step 1 is -1.0")
    lr2 = learner(n=50)
    never = Dispatcher(["a"], lr2, startup_grace=0.0, max_unusable=0)
    lost = lambda s: Dropped("a", s.episode_id, DropKind.MISSING_STEPS, "missing 1 of 4 steps", 0)  # noqa: E731
    for k in range(100):
        _drive(never, lost, now=float(k))
    assert not never.stopped and len(never.streak) == 100


def test_no_more_than_max_unusable_episodes_run_while_their_results_are_pending():
    lr = learner(n=50)
    d = Dispatcher(["a"], lr, startup_grace=0.0, max_unusable=5)
    ran = []
    for k in range(5):  # rewards take a while: every episode ends before the last is judged
        ran.append(_ended(d, float(k)).episode_id)
    assert d.assign(5.0, up) == []  # the sixth waits until the five are judged
    for eid in ran:
        d.give_back(Dropped("a", eid, DropKind.MISSING_REWARDS, "missing rewards for 1 of 4 steps (first t=0)", 0))
    assert d.stopped.startswith("5 episodes in a row unusable: missing reward for t = 0")
    # in a run that makes progress the judging never holds anything up
    lr2 = learner(n=50)
    ok = Dispatcher(["a"], lr2, startup_grace=0.0, max_unusable=2)
    for k in range(6):
        assert ok.tell(episode(_ended(ok, float(k)))) is None


def test_an_episode_waiting_only_for_the_recorder_holds_nothing_up():
    d = Dispatcher(["a"], learner(n=50), startup_grace=0.0, max_unusable=2)
    for k in range(6):  # every episode arrives whole, its acknowledgment comes later
        d.complete(_ended(d, float(k)).episode_id)
    assert d.unjudged == set() and not d.stopped


def test_episodes_of_which_no_step_arrived_count_only_once_that_lasts_the_steps_link_window():
    # a learner restarted while the controllers run: their steps reach it only a moment later
    lr = learner(n=50)
    d = Dispatcher(["a"], lr, startup_grace=0.0, max_unusable=3, steps_link_window=10.0)
    nothing = lambda s: Dropped("a", s.episode_id, DropKind.MISSING_STEPS,  # noqa: E731
                                "missing 4 of 4 steps (first t=0)", 0, True)
    for k in range(30):  # within the window: the run goes on, handing out as usual
        _drive(d, nothing, now=0.3 * k)
    assert not d.stopped and d.streak == []
    assert d.tell(episode(_ended(d, 9.5))) is None  # the link came up: the count starts afresh
    assert d.no_steps_since is None
    for k in range(6):  # a link that never comes up stops the run once the window has passed:
        _drive(d, nothing, now=10.0 + 2.0 * k)  # the window from 10 s, the first count at 20 s
    assert not d.stopped and len(d.streak) == 1
    for k in range(2):
        _drive(d, nothing, now=22.0 + k)
    assert d.stopped.startswith("3 episodes in a row unusable: missing steps")
    # ... and so does one without a single reward; one of which some steps arrived counts at once
    d3 = Dispatcher(["a"], learner(n=50), startup_grace=0.0, max_unusable=3)
    no_rewards = lambda s: Dropped("a", s.episode_id, DropKind.MISSING_REWARDS,  # noqa: E731
                                   "missing rewards for 4 of 4 steps (first t=0)", 0, True)
    for k in range(10):
        _drive(d3, no_rewards, now=0.5 * k)
    assert not d3.stopped
    d2 = Dispatcher(["a"], learner(n=50), startup_grace=0.0, max_unusable=3)
    some = lambda s: Dropped("a", s.episode_id, DropKind.MISSING_STEPS, "missing 1 of 4 steps (first t=0)", 0)  # noqa: E731
    for _ in range(3):
        _drive(d2, some)
    assert d2.stopped


def test_a_run_whose_only_worker_stays_disconnected_stops_after_link_timeout():
    from mcem_ros.control.dispatch import Dispatcher, Links, Waiting
    from mcem_ros.learning.learner import Learner
    from mcem_ros.learning.schedules import FixedSchedule
    lr = Learner.paper(linear_policy(0, 1), FixedSchedule(3),
                       np.array([1.0, -1.0]), 0.5, 4, run_seed=1)
    d = Dispatcher(["/a"], lr, startup_grace=0.0, link_timeout=5.0)
    down = lambda _w: Links(("/a/reward",), 1)  # noqa: E731
    assert any(isinstance(a, Waiting) for a in d.assign(0.0, down))
    d.assign(4.9, down)
    assert not d.stopped
    d.assign(5.0, down)
    assert d.stopped.startswith("no worker connected for 5 s (learner.link_timeout): worker /a has no publisher "
                                "on /a/reward that reaches the learner")
    assert Dispatcher(["/a"], lr, startup_grace=0.0).link_timeout == 0.0  # by default it waits
