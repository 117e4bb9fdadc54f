"""Controller safety over DDS: watchdog, estop, non-finite θ, saturation."""
from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from std_msgs.msg import Bool

from conftest import wait_for
from mcem_msgs.msg import CommandVector, EpisodeEvent, PolicyParams, Step
from mcem_ros.nodes.common import QOS_LATCHED, QOS_RELIABLE, QOS_STEPS, make_executor
from mcem_ros.nodes.controller import Controller
from sim_nodes.mdp2d_sim import MDP2DSim


class Rig:
    """A sim and a controller in this process, plus probes on their topics."""

    def __init__(self, ctx, mode: str, ctrl_params=(), rate: float = 50.0) -> None:
        p = [Parameter("mode", value=mode), Parameter("rate_hz", value=rate)]
        self.sim = MDP2DSim(context=ctx, parameter_overrides=p)
        self.ctrl = Controller(context=ctx, parameter_overrides=p + [
            Parameter("state_timeout", value=0.3), Parameter("learner", value="/probe"), *ctrl_params])
        self.probe = rclpy.create_node("probe", context=ctx)
        self.policy_pub = self.probe.create_publisher(PolicyParams, "policy", QOS_LATCHED)
        self.estop_pub = self.probe.create_publisher(Bool, "estop", QOS_LATCHED)
        self.commands, self.events, self.steps = [], [], []
        self.probe.create_subscription(CommandVector, "command",
                                       lambda m: self.commands.append((time.monotonic(), m)), QOS_RELIABLE)
        self.probe.create_subscription(EpisodeEvent, "episode",
                                       lambda m: self.events.append((time.monotonic(), m)), QOS_STEPS)
        self.probe.create_subscription(Step, "steps", lambda m: self.steps.append(m), QOS_STEPS)
        self.ex = make_executor("events", ctx)
        for n in (self.sim, self.ctrl, self.probe):
            self.ex.add_node(n)
        self.next_id = 0

    def spin(self, seconds: float = 0.0) -> None:
        end = time.monotonic() + seconds
        self.ex.spin_once(timeout_sec=0.01)
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.01)

    def assign(self, theta, horizon: int = 100000) -> int:
        eid, self.next_id = self.next_id, self.next_id + 1
        m = PolicyParams(iteration=0, episode_id=eid, horizon=horizon, run_seed=3,
                         theta=[float(v) for v in theta], sigma=[0.5, 0.5], block_sizes=[2],
                         algorithm="mcem")
        m.header.stamp = self.probe.get_clock().now().to_msg()
        self.policy_pub.publish(m)
        return eid

    def events_of(self, kind: int):
        return [(t, m) for t, m in self.events if m.event == kind]

    def close(self) -> None:
        self.ex.shutdown()
        for n in (self.sim, self.ctrl, self.probe):
            n.destroy_node()


@pytest.fixture
def rig_factory(rclpy_context):
    rigs = []

    def make(*a, **kw):
        rigs.append(Rig(rclpy_context, *a, **kw))
        return rigs[-1]
    yield make
    for r in rigs:
        r.close()


def test_stale_state_gives_safe_command_and_abort(rig_factory):
    rig = rig_factory("lockstep")
    rig.assign([5.0, -1.0])
    wait_for(lambda: len(rig.steps) > 20, 20, "steps to flow", rig.spin)
    rig.ex.remove_node(rig.sim)  # the system goes silent
    silent = time.monotonic()
    # (that this takes one state_timeout is tested with a fake clock in test_supervisor; over
    # DDS on a loaded machine only the order is certain)
    wait_for(lambda: rig.events_of(EpisodeEvent.ABORT), 30, "an abort event", rig.spin)
    _, ev = rig.events_of(EpisodeEvent.ABORT)[0]
    assert "stale state" in ev.reason
    wait_for(lambda: any(m.safe and t >= silent for t, m in rig.commands), 30, "a safe command", rig.spin)
    safe = [t for t, m in rig.commands if m.safe and t >= silent]
    assert list(dict(rig.commands)[safe[0]].u) == [0.0]


def _realtime_rig(rig_factory):
    """A rig whose controller and simulator both run in realtime at 50 Hz."""
    rig = rig_factory("realtime", rate=50.0)
    rig.sim.destroy_node()
    rig.ex.remove_node(rig.sim)
    rig.sim = MDP2DSim(context=rig.ctrl.context, parameter_overrides=[
        Parameter("mode", value="realtime"), Parameter("rate_hz", value=50.0)])
    rig.ex.add_node(rig.sim)
    return rig


def test_estop_holds_safe_command_and_stops_the_episode(rig_factory):
    rig = _realtime_rig(rig_factory)
    rig.assign([5.0, -1.0])
    wait_for(lambda: len(rig.steps) > 10, 20, "steps to flow", rig.spin)
    rig.estop_pub.publish(Bool(data=True))
    t_stop = time.monotonic()
    # (the safe command within one period is tested with a fake clock in test_supervisor)
    wait_for(lambda: any(m.safe and t >= t_stop for t, m in rig.commands), 30, "a safe command", rig.spin)
    wait_for(lambda: any("estop" in m.reason for _, m in rig.events_of(EpisodeEvent.ABORT)), 30,
             "the estop abort", rig.spin)
    rig.spin(0.2)  # what was in flight before the estop
    n_steps = len(rig.steps)
    rig.spin(0.5)
    assert len(rig.steps) == n_steps  # no episode progress
    assert rig.commands[-1][1].safe  # what the controller sends now is the safe command
    # cleared: a new assignment runs again
    rig.estop_pub.publish(Bool(data=False))
    rig.assign([5.0, -1.0])
    wait_for(lambda: len(rig.steps) > n_steps + 5, 10, "steps after estop cleared", rig.spin)


def test_nan_theta_rejected_keeps_last_good(rig_factory):
    rig = rig_factory("lockstep")
    good = rig.assign([5.0, -1.0])
    wait_for(lambda: len(rig.steps) > 5, 20, "steps to flow", rig.spin)
    rig.assign([math.nan, -1.0])
    wait_for(lambda: rig.ctrl.sup.rejected_policies == 1, 5, "the NaN policy to be rejected", rig.spin)
    before = len(rig.steps)
    rig.spin(0.3)
    assert len(rig.steps) > before  # the good episode goes on
    assert {m.episode_id for m in rig.steps} == {good}
    assert rig.ctrl.sup.last_theta.tolist() == [5.0, -1.0]
    assert not rig.events_of(EpisodeEvent.ABORT)


def test_commands_never_exceed_limits(rig_factory):
    rig = rig_factory("lockstep", ctrl_params=[Parameter("u_low", value=[-0.3]),
                                               Parameter("u_high", value=[0.3])])
    rig.assign([40.0, -8.0], horizon=300)
    wait_for(lambda: rig.events_of(EpisodeEvent.END), 30, "the episode to end", rig.spin)
    u = np.array([m.u[0] for _, m in rig.commands])
    raw = np.array([m.u_raw[0] for m in rig.steps])
    assert len(u) == 300 and np.all(np.abs(u) <= 0.3)
    assert np.max(np.abs(raw)) > 0.3  # saturation was needed
    assert np.array_equal(np.array([m.u_applied[0] for m in rig.steps]), np.clip(raw, -0.3, 0.3))


def test_deploys_a_fixed_theta_without_learner(rig_factory):
    rig = rig_factory("lockstep", ctrl_params=[Parameter("deploy", value=True), Parameter("theta", value=[10.0, -3.0]),
                                               Parameter("deploy_horizon", value=50)])
    wait_for(lambda: len(rig.events_of(EpisodeEvent.END)) >= 2, 20, "two deployment episodes", rig.spin)
    assert all(list(m.eps) == [0.0, 0.0] for m in rig.steps)
    assert rig.events_of(EpisodeEvent.END)[0][1].steps == 51


def test_realtime_collects_garbage_only_at_episode_boundaries(rig_factory):
    import gc
    assert gc.isenabled()
    rig = _realtime_rig(rig_factory)
    rig.assign([5.0, -1.0])
    wait_for(lambda: len(rig.steps) > 5, 20, "steps to flow", rig.spin)
    assert rig.ctrl.gc_mode == "episodes" and not gc.isenabled()  # no collection mid-episode
    rig.estop_pub.publish(Bool(data=True))
    wait_for(lambda: rig.events_of(EpisodeEvent.ABORT), 5, "the estop abort", rig.spin)
    assert rig.ctrl.sup.phase == "idle" and gc.isenabled()  # idle: automatic collection again
    assert len(rig.ctrl.tick_times()) > 0


def test_bad_gc_and_rt_priority_parameters_are_named(rclpy_context):
    from mcem_ros.nodes.common import ParameterError
    for name, value, allowed in (("gc", "never", "default, freeze, episodes"),
                                 ("rt_priority", 100, "[0, 99]"),
                                 ("isolation", "fork", "process, thread")):
        with pytest.raises(ParameterError, match=rf"parameter '{name}'.*{re.escape(allowed)}"):
            Controller(context=rclpy_context, parameter_overrides=[Parameter(name, value=value)])


@pytest.mark.parametrize("x,frame,run,terminal,reason", [
    ([1.0, -2.5], "w1", "abc123", True, "crash"), ([], "", "", False, ""),
    ([math.inf, 3.0, 1e-300], "base_link", "r", False, "time limit")])
def test_state_and_command_bytes_read_like_rclpy(x, frame, run, terminal, reason):
    from rclpy.serialization import serialize_message
    from mcem_msgs.msg import StateVector
    from mcem_ros.interfaces.msgs import command_from_bytes, state_from_bytes, state_from_msg
    m = StateVector(x=x, run_id=run, terminal=terminal, reason=reason)
    m.header.frame_id, m.header.stamp.sec, m.header.stamp.nanosec = frame, 12, 345
    fast, ref = state_from_bytes(serialize_message(m)), state_from_msg(m)
    assert (fast.stamp, list(fast.x), fast.terminal, fast.reason, fast.run_id, fast.frame_id) == \
        (ref.stamp, list(ref.x), ref.terminal, ref.reason, ref.run_id, ref.frame_id)
    c = CommandVector(u=x, run_id=run, safe=terminal)
    c.header.frame_id, c.header.stamp.sec = frame, 3
    f = command_from_bytes(serialize_message(c))
    assert (f.stamp_ns, f.run_id, list(f.u), f.safe) == (3_000_000_000, run, x, terminal)
