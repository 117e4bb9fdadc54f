"""EpisodeSupervisor without ROS: every safety rule of the controller, on a fake clock."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mcem_ros.control.runner import Assignment, EpisodeRunner
from mcem_ros.control.supervisor import (ABORT, END, IDLE, REJECTION_LOG_EVERY, RESETTING, RUNNING, START, Command,
                                         EpisodeSupervisor, Event, Later, Log, PublishStep, ResetAnswer,
                                         SafeCommand, SendReset, StateIn)
from mcem_ros.learning.bounds import ThetaBounds
from mcem_ros.learning.tasks import get_task, make_policy

PERIOD = 0.01  #: the controller's timer period in these tests [s]
TIMEOUT = 0.3  #: state_timeout [s]


class Clock:
    """A fake monotonic clock: time only moves when a test advances it."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self, dt: float = 0.0) -> float:
        self.t += dt
        return self.t


def make(mode: str = "lockstep", u_low=-1e9, u_high=1e9, **kw) -> EpisodeSupervisor:
    task = get_task("mdp2d")
    policy = make_policy(task.blocks, 2)
    runner = EpisodeRunner(policy, np.array([u_low]), np.array([u_high]))
    kw.setdefault("state_timeout", TIMEOUT)
    kw.setdefault("reset_timeout", 2.0)
    return EpisodeSupervisor(runner, mode=mode, **kw)


def assignment(eid: int, theta=(5.0, -1.0), sigma=(0.0, 0.0), horizon: int = 1000) -> Assignment:
    return Assignment(eid, 0, horizon, 7, np.array(theta, float), np.array(sigma, float))


def of(actions, kind):
    return [a for a in actions if isinstance(a, kind)]


def events(actions, kind=None):
    return [a for a in of(actions, Event) if kind is None or a.kind == kind]


class Stack:
    """A supervisor, a fake clock and a tiny system that answers resets with stamped states."""

    def __init__(self, mode: str = "lockstep", **kw) -> None:
        self.sup = make(mode, **kw)
        self.clock = Clock()
        self.stamp = 1_000_000_000
        self.log = []

    def feed(self, actions):
        self.log.extend(actions)
        return actions

    def assign(self, a, stamp: int = 1, run_id: str = "", block_sizes=(2,)):
        return self.feed(self.sup.on_assignment(a, stamp, self.clock(), run_id=run_id,
                                                block_sizes=block_sizes))

    def state(self, x=(0.5, 0.1), dt: float = 0.0, run_id: str = "", terminal: bool = False):
        self.stamp += 10_000_000
        return self.feed(self.sup.on_state(StateIn(self.stamp, x, terminal, "crash" if terminal else "",
                                                   run_id), self.clock(dt)))

    def answer_reset(self, success: bool = True, run_id: str = "", dt: float = 0.0):
        """The system resets: it publishes its start state and answers the reset."""
        eid = self.sup.current.episode_id
        out = self.state(dt=dt)
        out += self.feed(self.sup.on_reset_answer(eid, ResetAnswer(success, "no", run_id, self.stamp),
                                                  self.clock()))
        return out

    def tick(self, dt: float = PERIOD):
        return self.feed(self.sup.on_tick(self.clock(dt)))

    def run(self, a, stamp: int = 1):
        """Assign ``a`` and get it running."""
        out = self.assign(a, stamp)
        assert of(out, SendReset) and events(out, START)
        out += self.answer_reset()
        assert self.sup.phase == RUNNING
        return out


def test_lockstep_episode_start_steps_and_end():
    s = Stack()
    out = s.run(assignment(0, horizon=3))
    assert [type(a) for a in out if not isinstance(a, Log)] == [Event, SendReset, PublishStep, Command]
    assert of(out, SendReset)[0] == SendReset(0, 7, "")
    for _ in range(3):
        out = s.state()
    # t = 3 = horizon: the last step is recorded, no command follows, END is published
    assert [type(a) for a in out] == [PublishStep, Event]
    assert events(out, END)[0].steps == 4 and not events(out, END)[0].terminal
    assert s.sup.phase == IDLE


def test_each_state_is_used_once_in_lockstep():
    s = Stack()
    s.run(assignment(0))
    again = StateIn(s.stamp, (0.5, 0.1))
    out = s.sup.on_state(again, s.clock())
    assert [type(a) for a in out] == [Log]  # reported, not acted on
    assert s.sup.runner.t == 1


def test_terminal_state_ends_the_episode_without_command():
    s = Stack()
    s.run(assignment(0))
    out = s.state(terminal=True)
    assert not of(out, Command)
    end = events(out, END)[0]
    assert end.terminal and end.reason == "crash"


def test_stale_state_gives_safe_command_and_abort_within_one_period():
    s = Stack()
    s.run(assignment(0))
    last = s.clock()
    out = []
    while not events(out, ABORT):
        out = s.tick()
        if not events(out, ABORT):
            assert not of(out, SafeCommand)  # still fresh
    assert s.clock() - last <= TIMEOUT + PERIOD
    assert isinstance(out[0], SafeCommand)  # the safe command comes first
    assert "stale state" in events(out, ABORT)[0].reason
    assert s.sup.phase == IDLE


def test_estop_holds_safe_command_aborts_and_clearing_starts_the_next():
    s = Stack("realtime")
    s.run(assignment(0))
    out = s.feed(s.sup.on_estop(True, s.clock()))
    assert isinstance([a for a in out if not isinstance(a, Log)][0], SafeCommand)  # immediately
    assert "estop" in events(out, ABORT)[0].reason
    # estopped: every tick holds the safe command, a new assignment waits
    out = s.assign(assignment(1), stamp=2)
    assert not events(out, START)
    for _ in range(5):
        s.state()
        assert [type(a) for a in s.tick()] == [SafeCommand]
    out = s.feed(s.sup.on_estop(False, s.clock()))
    assert events(out, START)[0].episode.episode_id == 1 and of(out, SendReset)
    s.answer_reset()
    assert of(s.tick(), Command)


def test_estop_while_idle_holds_safe_command():
    s = Stack()
    out = s.feed(s.sup.on_estop(True, s.clock()))
    assert [type(a) for a in out if not isinstance(a, Log)] == [SafeCommand]
    assert s.sup.on_estop(True, s.clock()) == []  # latched again: nothing new


@pytest.mark.parametrize("theta,sigma", [((math.nan, -1.0), (0.5, 0.5)), ((math.inf, 0.0), (0.5, 0.5)),
                                         ((5.0, -1.0), (-0.1, 0.5)), ((5.0,), (0.5,))])
def test_bad_theta_rejected_keeps_the_running_episode(theta, sigma):
    s = Stack()
    s.run(assignment(0))
    out = s.assign(assignment(1, theta, sigma), stamp=2)
    assert not events(out) and s.sup.rejected_policies == 1
    assert "rejected" in of(out, Log)[0].text and of(out, Log)[0].level == "error"
    assert s.sup.phase == RUNNING and s.sup.current.episode_id == 0
    assert s.sup.last_theta.tolist() == [5.0, -1.0]


#: the default box of the 2-D MDP: theta0 (5, -1) ± 10 max(|theta0|, sigma0 = 0.5 |theta0|)
BOX = ThetaBounds.resolve([], [], 2, (5.0, -1.0), (2.5, 0.5))


@pytest.mark.parametrize("run_id", ["runA", ""])
def test_theta_outside_the_bounds_is_rejected_like_a_non_finite_one(run_id):
    """An injected policy of the run (its run id copied, or none) outside theta_bounds is not
    run: the running episode goes on, one error line for a burst of them, counted by kind."""
    s = Stack(bounds=BOX, run_id="runA")
    s.run(assignment(0))
    out = []
    for k in range(5):
        out += s.assign(assignment(10 + k, theta=(500.0, 500.0)), stamp=10 + k, run_id=run_id)
        s.state(dt=0.01)
    assert not events(out) and not of(out, SendReset)
    assert s.sup.phase == RUNNING and s.sup.current.episode_id == 0 and s.sup.runner.t == 6
    assert s.sup.rejections == {"theta_bounds": 5} and s.sup.rejected_policies == 5
    logs = of(out, Log)
    assert len(logs) == 1 and logs[0].level == "error"
    assert "theta[0] = 500 is outside theta_bounds[0] = [-45, 55]" in logs[0].text
    # the next line of this kind comes after REJECTION_LOG_EVERY, with the count since the first
    s.clock(REJECTION_LOG_EVERY)
    out = s.assign(assignment(20, theta=(5.0, 500.0)), stamp=20, run_id=run_id)
    assert "theta[1] = 500" in of(out, Log)[0].text
    assert "(5 policies rejected as 'theta_bounds' since the last line, 6 in all)" in of(out, Log)[0].text
    # another kind is logged at once
    out = s.assign(assignment(21, theta=(math.nan, 0.0)), stamp=21, run_id=run_id)
    assert len(of(out, Log)) == 1 and s.sup.rejections == {"theta_bounds": 6, "non-finite": 1}
    # the edge of the box is inside
    out = s.assign(assignment(22, theta=(55.0, -11.0)), stamp=22, run_id=run_id)
    assert events(out, START)[0].episode.episode_id == 22


def test_max_theta_step_is_measured_from_the_last_accepted_theta():
    s = Stack(bounds=ThetaBounds(BOX.low, BOX.high, np.array([1.0, 0.5])))
    assert events(s.assign(assignment(0, theta=(40.0, -8.0))), START)  # the first: any theta in the box
    s.answer_reset()
    out = s.assign(assignment(1, theta=(41.0, -8.5)), stamp=2)  # a full step: accepted
    assert events(out, START)[0].episode.episode_id == 1
    s.answer_reset()
    out = s.assign(assignment(2, theta=(42.5, -8.5)), stamp=3)
    assert not events(out) and s.sup.rejections == {"max_theta_step": 1}
    assert ("theta[0] = 42.5 moves 1.5 from the last accepted 41, max_theta_step[0] = 1"
            in of(out, Log)[0].text)
    assert s.sup.current.episode_id == 1
    assert events(s.assign(assignment(3, theta=(42.0, -8.0)), stamp=4), START)  # from 41, -8.5


def test_sigma_wider_than_half_the_box_is_rejected():
    s = Stack(bounds=BOX)
    out = s.assign(assignment(0, sigma=(50.0, 10.0 + 1e-9)))
    assert not events(out) and s.sup.rejections == {"sigma": 1}
    assert "sigma[1] = 10 exceeds half the width of theta_bounds[1], 10" in of(out, Log)[0].text
    assert events(s.assign(assignment(0, sigma=(50.0, 10.0)), stamp=2), START)


def test_deploy_theta_outside_the_bounds_is_refused():
    with pytest.raises(ValueError, match=r"theta = \[60.0, -1.0\] \(deploy\): theta\[0\] = 60 is outside"):
        make(deploy_theta=np.array([60.0, -1.0]), bounds=BOX)
    with pytest.raises(ValueError, match="theta_bounds are for 3 parameters, the controller's features need 2"):
        make(bounds=ThetaBounds.resolve([], [], 3, (1.0, 1.0, 1.0), (1.0, 1.0, 1.0)))


def test_non_finite_state_rejected_and_aborts():
    s = Stack()
    s.run(assignment(0))
    out = s.state(x=(math.nan, 0.0))
    assert not of(out, PublishStep) and not of(out, Command)
    assert "non-finite state" in events(out, ABORT)[0].reason
    assert s.sup.rejected_states == 1
    # idle: rejected all the same, never used as the latest state
    before = s.sup.latest
    s.state(x=(0.0, math.inf))
    assert s.sup.latest is before


def test_theta_changes_only_at_episode_boundaries():
    s = Stack("realtime")
    s.run(assignment(0, theta=(2.0, 0.0)))
    for _ in range(5):
        s.state(x=(1.0, 0.0))
        s.tick()
    s.assign(assignment(1, theta=(-3.0, 0.0)), stamp=2)
    s.answer_reset()
    for _ in range(5):
        s.state(x=(1.0, 0.0))
        s.tick()
    # every step of an episode uses that episode's theta (sigma 0: u_raw = theta^T phi)
    steps = of(s.log, PublishStep)
    assert {st.episode.episode_id for st in steps} == {0, 1}
    for st in steps:
        theta = st.episode.theta
        assert st.out.u_raw[0] == pytest.approx(float(theta @ st.out.phi))
    # and the switch happened at a boundary: ABORT of 0 before START of 1, no step of 0 after
    kinds = [(a.kind, a.episode.episode_id) for a in events(s.log)]
    assert kinds == [(START, 0), (ABORT, 0), (START, 1)]
    i_abort = s.log.index(events(s.log, ABORT)[0])
    assert all(st.episode.episode_id == 1 for st in of(s.log[i_abort:], PublishStep))


def test_duplicate_assignment_ignored_pending_running_and_ended():
    s = Stack()
    a = assignment(0, horizon=1)
    s.assign(a, stamp=5)
    assert s.assign(a, stamp=5) == []  # while resetting
    s.answer_reset()
    assert s.assign(a, stamp=5) == []  # while running
    s.state()
    assert s.sup.phase == IDLE
    assert s.assign(a, stamp=5) == []  # after it ended (the latched topic re-delivers it)
    # the same episode id with another stamp is a new assignment
    assert events(s.assign(a, stamp=6), START)


def test_pending_duplicate_ignored():
    s = Stack()
    s.run(assignment(0))
    s.sup.reset_ready = lambda: False
    s.assign(assignment(1), stamp=2)  # supersedes 0, waits for the reset service
    assert s.sup.pending.episode_id == 1
    assert s.assign(assignment(1), stamp=2) == []


def test_new_assignment_supersedes_the_running_episode():
    s = Stack()
    s.run(assignment(0))
    s.state()
    out = s.assign(assignment(1), stamp=2)
    kinds = [type(a) for a in out if not isinstance(a, Log)]
    assert kinds == [Event, SafeCommand, Event, SendReset]
    abort, start = events(out)
    assert abort.kind == ABORT and abort.episode.episode_id == 0 and "superseded" in abort.reason
    assert abort.steps == 2
    assert start.kind == START and start.episode.episode_id == 1
    assert s.sup.phase == RESETTING


def test_assignment_while_resetting_runs_after_the_current():
    s = Stack()
    s.assign(assignment(0, horizon=0), stamp=1)
    s.assign(assignment(1), stamp=2)
    assert s.sup.current.episode_id == 0 and s.sup.pending.episode_id == 1
    out = s.answer_reset()
    assert [(e.kind, e.episode.episode_id) for e in events(out)] == [(END, 0), (START, 1)]


def test_deploy_mode_runs_fixed_theta_episodes_back_to_back():
    s = Stack(deploy_theta=np.array([10.0, -3.0]), deploy_horizon=2)
    out = s.feed(s.sup.on_start(s.clock()))
    assert events(out, START)[0].episode.episode_id == 0
    s.answer_reset()
    s.state()
    out = s.state()
    assert [(e.kind, e.episode.episode_id) for e in events(out)] == [(END, 0), (START, 1)]
    assert events(out, END)[0].steps == 3
    steps = of(s.log, PublishStep)
    assert all(np.all(st.out.eps == 0.0) for st in steps)
    assert steps[0].out.u_raw[0] == pytest.approx(10.0 * 0.5 - 3.0 * 0.1)


def test_deploy_theta_must_be_finite():
    with pytest.raises(ValueError, match=r"theta = \[nan, 1.0\] \(deploy\): theta is not finite"):
        make(deploy_theta=np.array([math.nan, 1.0]))
    with pytest.raises(ValueError, match="theta has 3 values"):
        make(deploy_theta=np.array([1.0, 1.0, 1.0]))


def test_reset_timeout_aborts():
    s = Stack()
    s.assign(assignment(0))
    assert not events(s.tick(1.9), ABORT)
    out = s.tick(0.2)
    assert "reset not answered within 2.0 s" in events(out, ABORT)[0].reason
    assert s.sup.phase == IDLE


def test_failed_reset_aborts():
    s = Stack()
    s.assign(assignment(0))
    out = s.feed(s.sup.on_reset_answer(0, None, s.clock()))
    assert "reset failed: no response" in events(out, ABORT)[0].reason
    out = s.assign(assignment(1), stamp=2)
    assert of(out, Later) == [Later(pytest.approx(0.1), ("start",))] and not events(out)  # back-off
    s.feed(s.sup.on_retry(("start",), s.clock(0.1)))
    out = s.feed(s.sup.on_reset_answer(1, ResetAnswer(False, "broken"), s.clock()))
    assert "reset failed: broken" in events(out, ABORT)[0].reason


def test_reset_answered_by_another_runs_system_is_sent_again():
    s = Stack()
    s.assign(assignment(0), run_id="mine")
    out = s.feed(s.sup.on_reset_answer(0, ResetAnswer(False, "busy", "theirs"), s.clock()))
    assert out == [Later(0.01, ("reset", 0))] and s.sup.phase == RESETTING
    out = s.feed(s.sup.on_retry(("reset", 0), s.clock()))
    assert out == [SendReset(0, 7, "mine")]
    s.answer_reset(run_id="mine")
    assert s.sup.phase == RUNNING
    # a retry that comes due after the episode moved on does nothing
    assert s.sup.on_retry(("reset", 0), s.clock()) == []


def test_answer_of_an_older_reset_is_ignored():
    s = Stack()
    s.assign(assignment(0))
    s.assign(assignment(1), stamp=2)  # pending behind 0
    assert s.sup.on_reset_answer(5, ResetAnswer(True, stamp=s.stamp), s.clock()) == []
    assert s.sup.phase == RESETTING


def test_waits_for_the_reset_service():
    s = Stack()
    ready = [False]
    s.sup.reset_ready = lambda: ready[0]
    out = s.assign(assignment(0))
    assert of(out, Later) == [Later(0.1, ("start",))] and not events(out)
    assert s.sup.phase == IDLE
    ready[0] = True
    out = s.feed(s.sup.on_retry(("start",), s.clock()))
    assert events(out, START) and of(out, SendReset)


def test_foreign_run_ignored_with_one_warning():
    s = Stack()
    s.assign(assignment(0), run_id="runA")
    s.answer_reset(run_id="runA")
    assert s.sup.scope.own == "runA"
    out = s.assign(assignment(1), stamp=2, run_id="runB")
    assert not events(out) and s.sup.current.episode_id == 0
    assert len(of(out, Log)) == 1 and "runB" in of(out, Log)[0].text
    assert s.assign(assignment(1), stamp=3, run_id="runB") == []  # warned once only
    n = s.sup.runner.t
    out = s.state(run_id="runB")
    assert not of(out, PublishStep) and s.sup.runner.t == n
    out = s.state(run_id="runA")
    assert of(out, PublishStep)[0].run_id == "runA"


def test_block_sizes_mismatch_rejected():
    s = Stack()
    out = s.assign(assignment(0), block_sizes=(1, 1))
    assert not events(out) and s.sup.rejected_policies == 1
    assert "block_sizes [1, 1] differ" in of(out, Log)[0].text
    assert events(s.assign(assignment(0), stamp=2, block_sizes=()), START)  # not given: accepted


def test_saturation():
    s = Stack(u_low=-0.3, u_high=0.3)
    s.run(assignment(0, theta=(40.0, -8.0), sigma=(0.5, 0.5)))
    for i in range(50):
        s.state(x=(math.sin(i), math.cos(i)))
    steps = of(s.log, PublishStep)
    raw = np.array([st.out.u_raw[0] for st in steps])
    applied = np.array([st.out.u_applied[0] for st in steps])
    cmds = np.array([c.u[0] for c in of(s.log, Command)])
    assert np.max(np.abs(raw)) > 0.3
    assert np.array_equal(applied, np.clip(raw, -0.3, 0.3))
    assert len(cmds) == 51 and np.all(np.abs(cmds) <= 0.3)


def test_wrong_state_length_aborts():
    s = Stack()
    s.assign(assignment(0))
    s.answer_reset()
    out = s.state(x=(1.0, 2.0, 3.0))
    assert "state has 3 values, expected obs_dim = 2" in events(out, ABORT)[0].reason


def test_realtime_ticks_act_on_the_latest_state_and_hold_safe_when_idle():
    s = Stack("realtime")
    assert [type(a) for a in s.tick()] == [SafeCommand]  # idle
    s.assign(assignment(0))
    assert [type(a) for a in s.tick()] == [SafeCommand]  # resetting
    out = s.answer_reset()
    assert not of(out, PublishStep)  # realtime: the tick acts, not the state
    s.state(x=(1.0, 0.0))
    out = s.tick()
    assert [type(a) for a in out] == [PublishStep, Command]
    out = s.tick()  # no new state: the same latest state is used again on time
    assert of(out, PublishStep)[0].out.t == 1


def test_constructor_names_bad_fields():
    with pytest.raises(ValueError, match="mode = 'fast', allowed"):
        make("fast")
    with pytest.raises(ValueError, match="state_timeout = 0"):
        make(state_timeout=0)
    with pytest.raises(ValueError, match="deploy_horizon = -1"):
        make(deploy_theta=np.zeros(2), deploy_horizon=-1)
    with pytest.raises(ValueError, match="retry"):
        make().on_retry(("nothing",), 0.0)


def test_abort_causes_are_typed_and_say_whether_a_retry_is_safe():
    from mcem_ros.control.assembly import Dropped, DropKind
    from mcem_ros.core.episode import AbortCause
    assert AbortCause.of("stale state: none for 0.5 s") is AbortCause.STALE_STATE
    assert AbortCause.of("reset failed: no response") is AbortCause.RESET_FAILED
    assert AbortCause.of("my driver's own words") is AbortCause.OTHER
    assert AbortCause.STALE_STATE.retry and AbortCause.SUPERSEDED.retry
    assert not AbortCause.ESTOP.retry and not AbortCause.NON_FINITE.retry and not AbortCause.OTHER.retry
    assert Dropped("/w0", 3, DropKind.ABORTED, "estop").reason == "aborted: estop"
    assert not Dropped("/w0", 3, DropKind.ABORTED, "estop").retry
    assert Dropped("/w0", 3, DropKind.ABORTED, "superseded by a new assignment").retry
    assert Dropped("/w0", 3, DropKind.MISSING_REWARDS, "missing rewards for 1 of 4 steps").retry
    assert Dropped("/w0", 3, DropKind.WORKER_LOST, "no publisher").retry


def _lines(actions):
    return [a.text for a in of(actions, Log)]


@pytest.mark.parametrize("kind,offset", [("repeated", 0), ("backwards", -5_000_000)])
def test_stamps_not_increasing_are_named_once_per_kind_with_a_count_and_end_the_episode(kind, offset):
    s = Stack()
    s.run(assignment(0))
    good = s.stamp
    lines = []
    for _ in range(120):  # a driver that keeps publishing with a stale stamp
        lines += _lines(s.feed(s.sup.on_state(StateIn(good + offset, (0.5, 0.1)), s.clock(0.001))))
    want = (f"state stamp not increasing: got {(good + offset) / 1e9:.9f} s, last {good / 1e9:.9f} s "
            f"({kind}); the state is dropped")
    assert lines == [want]  # the first at once, the next ones counted
    assert s.sup.runner.t == 1  # none of them was acted on
    out = []
    while not events(out, ABORT):
        out = s.tick()
    reason = events(out, ABORT)[0].reason
    assert reason.startswith("state stamp not increasing: got ")
    assert reason.endswith("(120 states since the last new one)")
    assert "stale state" not in reason
    # the next line of the kind comes REJECTION_LOG_EVERY later, with the counts
    s.run(assignment(1), stamp=2)
    late = s.feed(s.sup.on_state(StateIn(s.stamp + offset, (0.5, 0.1)), s.clock(REJECTION_LOG_EVERY)))
    assert _lines(late)[0].endswith(f"({kind}); the state is dropped (120 since the last line, 121 in all)")


def test_a_stamp_that_was_never_set_is_named():
    s = Stack()
    s.assign(assignment(0))
    out = s.feed(s.sup.on_state(StateIn(0, (0.5, 0.1)), s.clock()))
    assert _lines(out) == ["state stamp not increasing: got 0 (header.stamp not set) (unset); the "
                           "state is dropped"]
    assert s.sup.latest is None


def test_a_driver_that_restarts_its_clock_between_episodes_is_accepted():
    s = Stack()
    s.run(assignment(0, horizon=1))
    s.state()
    assert s.sup.phase == IDLE
    s.stamp = 1_000_000_000 - 10_000_000  # the driver restarted: its stamps begin again
    s.assign(assignment(1), stamp=2)
    s.answer_reset()
    assert s.sup.phase == RUNNING and s.sup.bad_stamps == 0


def test_a_reset_that_fails_every_time_backs_off_exponentially_capped_and_logs_once_per_kind():
    s = Stack(reset_backoff=0.1, reset_backoff_max=1.0)
    delays, lines = [], []
    for k in range(12):
        out = s.assign(assignment(k), stamp=k + 1)
        if k:  # after a failure the start waits
            (later,) = of(out, Later)
            delays.append(later.delay)
            out = s.feed(s.sup.on_retry(("start",), s.clock(later.delay)))
        assert of(out, SendReset)
        out = s.feed(s.sup.on_reset_answer(k, ResetAnswer(False, "arm not homed"), s.clock()))
        assert events(out, ABORT)
        lines += _lines(out)
    assert delays == pytest.approx([0.1, 0.2, 0.4, 0.8] + [1.0] * 7)
    # 12 failures in 8.5 s: one line; the next one comes REJECTION_LOG_EVERY after it, with counts
    assert lines == ["episode 0 aborted: reset failed: arm not homed; the next reset in 0.1 s"]
    s.assign(assignment(12), stamp=13)
    s.feed(s.sup.on_retry(("start",), s.clock(REJECTION_LOG_EVERY)))
    out = s.feed(s.sup.on_reset_answer(12, ResetAnswer(False, "arm not homed"), s.clock()))
    assert _lines(out) == ["episode 12 aborted: reset failed: arm not homed; the next reset in 1 s (12 since "
                           "the last line, 13 in all)"]
    # assignments within the back-off wait for the one Later that is on its way
    out = s.assign(assignment(20), stamp=99)  # within the back-off after the last failure
    assert of(out, Later) == [Later(pytest.approx(1.0), ("start",))] and not events(out)
    out = s.assign(assignment(21), stamp=100)
    assert out == [] and s.sup.pending.episode_id == 21
    s.feed(s.sup.on_retry(("start",), s.clock(1.0)))
    s.answer_reset()
    assert s.sup.phase == RUNNING and s.sup.failed_resets == 0  # a good reset ends the back-off


def test_a_reset_answered_without_a_following_state_says_so():
    s = Stack()
    s.assign(assignment(0))
    s.feed(s.sup.on_reset_answer(0, ResetAnswer(True, stamp=5 * 10**9), s.clock()))
    out = s.tick(2.1)
    assert events(out, ABORT)[0].reason == ("stale state: reset answered, but no state stamped "
                                            "5.000000000 s or later within 2.0 s")


@pytest.mark.parametrize("x", [(1.0, 2.0, 3.0), tuple(np.arange(10000.0)), (math.nan,) * 10000])
def test_wrong_length_huge_or_non_finite_states_log_a_few_short_lines(x):
    s = Stack()
    s.run(assignment(0))
    lines = []
    for _ in range(1000):
        lines += _lines(s.state(x=x))
    assert len(lines) == 2, lines  # rejected (the first at once, the rest counted) and the one abort
    assert all(len(t) < 200 for t in lines), max(lines, key=len)
    assert s.sup.rejected_states == 1000 and s.sup.phase == IDLE


# -- causes a run names instead of a plain stale state (and learning from nothing) ----------------
def test_a_terminal_start_state_aborts_naming_it_not_an_episode_of_one_step():
    s = Stack()
    s.assign(assignment(0))
    eid = s.sup.current.episode_id
    out = s.state(terminal=True)
    out += s.feed(s.sup.on_reset_answer(eid, ResetAnswer(True, "", "", s.stamp), s.clock()))
    abort = events(out, ABORT)
    assert abort and abort[0].reason.startswith("terminal at the reset: the state the reset started from is "
                                                "terminal (crash); no command was applied"), out
    assert not events(out, END) and not of(out, Command)


def test_states_of_another_run_abort_naming_that_run():
    s = Stack(run_id="ours")
    s.assign(assignment(0), run_id="ours")
    eid = s.sup.current.episode_id
    s.state(run_id="theirs")
    s.feed(s.sup.on_reset_answer(eid, ResetAnswer(True, "", "theirs", s.stamp), s.clock()))
    out = []
    while not events(out, ABORT):
        out = s.tick(0.1)
    assert events(out, ABORT)[0].reason.startswith("state of another run: 1 states of run 'theirs', none of "
                                                   "this run ('ours')")


@pytest.mark.parametrize("x,cause", [((math.inf, math.inf), "non-finite state: x = [inf, inf]"),
                                     ((1.0, 2.0, 3.0), "state has 3 values, expected obs_dim = 2")])
def test_a_refused_start_state_aborts_with_its_cause(x, cause):
    s = Stack()
    s.assign(assignment(0))
    eid = s.sup.current.episode_id
    s.state(x=x)
    out = s.feed(s.sup.on_reset_answer(eid, ResetAnswer(True, "", "", s.stamp), s.clock()))
    assert events(out, ABORT)[0].reason == cause


def test_realtime_commands_on_a_reused_state_abort_once_they_are_most():
    s = Stack("realtime", rate_hz=20.0)
    s.run(assignment(0))
    out = []
    for k in range(40):  # a new state every fourth tick: 5 Hz states at 20 Hz
        if k % 4 == 0:
            out += s.state()
        out += s.tick(0.05)
        if events(out, ABORT):
            break
    reason = events(out, ABORT)[0].reason
    assert reason.startswith("state reused: ") and "slower than rate_hz = 20 Hz" in reason, reason
    assert any(isinstance(a, Log) and "used for another command" in a.text for a in s.log)


def test_realtime_at_its_rate_does_not_abort():
    s = Stack("realtime", rate_hz=20.0)
    s.run(assignment(0, horizon=30))
    out = []
    for k in range(30):
        out += s.state()
        out += s.tick(0.05)
    assert not events(out, ABORT)
