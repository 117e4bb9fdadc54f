"""The driver kit's contract over DDS: a reward on every state (reset and terminal included),
unique increasing stamps, the run id, the reset seed, lockstep and own-rate stepping, QoS."""
from __future__ import annotations

import math
from typing import Any, Dict, List

import numpy as np
import pytest

from conftest import wait_for
from mcem_ros.interfaces.msgs import reward_from_bytes, stamp_ns, state_from_bytes

DT = 0.05


class Line:
    """x' = x + u on a line; the reward of a step is 10 u + t (distinct per step); terminal
    beyond |x| > 5. Records what the kit called it with."""

    def __init__(self) -> None:
        self.seeds: List[int] = []
        self.us: List[List[float]] = []
        self.x = 0.0
        self.t = 0

    def reset(self, seed: int):
        self.seeds.append(seed)
        self.x, self.t = float(np.random.default_rng(seed).uniform(-1, 1)), 0
        return [self.x, 0.0]

    def step(self, u):
        self.us.append(list(u))
        self.x += float(u[0])
        self.t += 1
        return [self.x, float(u[0])], 10.0 * float(u[0]) + self.t, abs(self.x) > 5, "off the line"


class Peer:
    """The controller's side: reset client, command publisher, state / reward / clock taps."""

    def __init__(self, node, ns: str) -> None:
        from mcem_msgs.msg import CommandVector, Reward, StateVector
        from mcem_msgs.srv import ResetEpisode
        from rosgraph_msgs.msg import Clock
        from mcem_ros.nodes.common import QOS_RELIABLE, QOS_STATE, QOS_STEPS
        self.node, self.ns = node, ns
        self.states: List[Any] = []
        self.rewards: List[Any] = []
        self.clocks: List[int] = []
        self.reset = node.create_client(ResetEpisode, f"{ns}/reset")
        self.cmd = node.create_publisher(CommandVector, f"{ns}/command", QOS_RELIABLE)
        self.subs = [
            node.create_subscription(StateVector, f"{ns}/state",
                                     lambda d: self.states.append(state_from_bytes(d)), QOS_STATE, raw=True),
            node.create_subscription(Reward, f"{ns}/reward",
                                     lambda d: self.rewards.append(reward_from_bytes(d)), QOS_STEPS, raw=True)]
        node.create_subscription(Clock, "/clock", lambda m: self.clocks.append(stamp_ns(m.clock)), 10)

    def ready(self, spin) -> None:
        wait_for(self.reset.service_is_ready, 20, f"{self.ns}/reset service", spin)
        wait_for(lambda: all(s.get_publisher_count() for s in self.subs)
                 and self.cmd.get_subscription_count() > 0, 20, f"{self.ns}: topics matched", spin)

    def call_reset(self, spin, episode_id: int = 2, run_seed: int = 3, run_id: str = "run-a"):
        from mcem_msgs.srv import ResetEpisode
        fut = self.reset.call_async(ResetEpisode.Request(episode_id=episode_id, run_seed=run_seed,
                                                         run_id=run_id))
        wait_for(fut.done, 10, f"{self.ns}/reset answer", spin)
        return fut.result()

    def send(self, u, run_id: str = "run-a") -> None:
        from mcem_msgs.msg import CommandVector
        self.cmd.publish(CommandVector(u=[float(v) for v in u], run_id=run_id))

    def rewards_by_stamp(self) -> Dict[int, float]:
        return {r.stamp_ns: r.reward for r in self.rewards}


@pytest.fixture
def kit(rclpy_context):
    """make(ns, system, **params) -> (driver, peer); spin() runs both."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from mcem_ros.driver import Driver
    ex = SingleThreadedExecutor(context=rclpy_context)
    peer_node = rclpy.create_node("kit_peer", context=rclpy_context)
    ex.add_node(peer_node)
    made: List[Any] = []

    def make(ns: str, system: Line, driver_cls=Driver, **params):
        over = [Parameter(k, value=v) for k, v in params.items()]
        kw = dict(obs_dim=2, action_dim=1, u_low=[-2.0], u_high=[2.0], dt=DT, reset=system.reset,
                  step=system.step) if driver_cls is Driver else {}
        d = driver_cls(namespace=ns, context=rclpy_context, parameter_overrides=over, **kw)
        ex.add_node(d)
        made.append(d)
        return d, Peer(peer_node, ns)
    try:
        yield make, lambda: ex.spin_once(timeout_sec=0.02)
    finally:
        for d in made:
            ex.remove_node(d)
            d.destroy_node()
        ex.remove_node(peer_node)
        peer_node.destroy_node()
        ex.shutdown()


def test_lockstep_every_state_has_its_reward_stamp_and_run(kit):
    """Reset: the answer's state is the first published one and carries reward 0; each command
    one state, stamped dt later, with the reward of the step that led to it, the terminal state
    included; the reset request's run id on all of them; the seed is reset_seed(run_seed, id)."""
    from mcem_ros.core.seeding import reset_seed
    make, spin = kit
    line = Line()
    driver, peer = make("/lock", line)
    peer.ready(spin)
    resp = peer.call_reset(spin)
    assert resp.success, resp.message
    assert line.seeds == [reset_seed(3, 2)]
    t0 = stamp_ns(resp.state.header.stamp)
    commands = [[1.5], [3.0], [1.5], [1.0]]  # 3.0 is clipped to 2.0; the last one leaves the line
    wait_for(lambda: len(peer.states) == 1, 10, "the reset state", spin)
    for k, u in enumerate(commands, start=1):  # one command per state, as the controller sends
        peer.send(u)
        wait_for(lambda: len(peer.states) >= 1 + k, 10, f"state after command {k}", spin)
    wait_for(lambda: len(peer.rewards) >= 1 + len(commands), 10, "a reward per state", spin)
    states = list(peer.states)
    assert len(states) == 1 + len(commands)
    stamps = [s.stamp for s in states]
    assert stamps[0] == t0 and stamps == [t0 + k * round(DT * 1e9) for k in range(len(states))]
    rewards = peer.rewards_by_stamp()
    assert sorted(rewards) == stamps  # one reward per state, with its stamp
    assert rewards[t0] == 0.0
    applied = [min(u[0], 2.0) for u in commands]
    assert line.us == [[u] for u in applied]
    assert [rewards[s] for s in stamps[1:]] == [10.0 * u + t for t, u in enumerate(applied, start=1)]
    assert [s.terminal for s in states] == [False, False, False, False, True]
    assert states[-1].reason == "off the line"
    assert {s.run_id for s in states} == {r.run_id for r in peer.rewards} == {"run-a"}
    # after the end: a command steps nothing
    peer.send([0.5])
    for _ in range(20):
        spin()
    assert len(peer.states) == len(states)
    # the next episode: new seed, stamps go on increasing, /clock followed them
    assert peer.call_reset(spin, episode_id=3).success
    assert line.seeds[-1] == reset_seed(3, 3)
    wait_for(lambda: len(peer.states) == len(states) + 1, 10, "state of the second reset", spin)
    assert peer.states[-1].stamp == stamps[-1] + round(DT * 1e9)
    wait_for(lambda: peer.clocks and peer.clocks[-1] == peer.states[-1].stamp, 10, "/clock", spin)


def test_episode_limit_bad_commands_and_other_runs(kit):
    """max_steps ends an episode ('time limit'); a command of the wrong length or not finite is
    refused; with run_id set, resets and commands of another run are refused."""
    make, spin = kit
    line = Line()
    driver, peer = make("/limit", line, max_steps=2, run_id="mine")
    peer.ready(spin)
    other = peer.call_reset(spin, run_id="theirs")
    assert not other.success and other.run_id == "mine" and "serves run 'mine'" in other.message
    assert line.seeds == []
    assert peer.call_reset(spin, run_id="mine").success
    for bad in ([0.1, 0.2], [math.nan]):
        peer.send(bad, run_id="mine")
    peer.send([0.1], run_id="theirs")
    peer.send([0.1], run_id="mine")
    wait_for(lambda: len(peer.states) == 2, 10, "one step", spin)
    assert driver.rejected == 2 and line.us == [[0.1]]
    peer.send([0.1], run_id="mine")
    wait_for(lambda: len(peer.states) == 3, 10, "the second step", spin)
    last = peer.states[-1]
    assert last.terminal and last.reason == "time limit"
    wait_for(lambda: len(peer.rewards) == 3, 10, "the terminal state's reward", spin)
    assert peer.rewards[-1].stamp_ns == last.stamp and peer.rewards[-1].reward == pytest.approx(1.0 + 2)


def test_realtime_steps_at_its_own_rate_with_the_latest_command(kit):
    """mode realtime: a timer steps the system at rate_hz with the latest command, the safe
    command before the first; every state has its reward; stamps are unique and increasing."""
    make, spin = kit
    line = Line()
    driver, peer = make("/rt", line, mode="realtime", rate_hz=50.0, safe_command=[0.01])
    peer.ready(spin)
    assert peer.call_reset(spin).success
    wait_for(lambda: len(line.us) >= 3, 10, "steps without commands", spin)
    assert all(u == [0.01] for u in line.us)  # the safe command until the first command
    peer.send([-0.02])
    wait_for(lambda: line.us[-1] == [-0.02], 10, "the command held", spin)
    n = len(line.us)
    wait_for(lambda: len(line.us) >= n + 5, 10, "further steps with it", spin)
    assert all(u == [-0.02] for u in line.us[n:])
    wait_for(lambda: len(peer.rewards) >= len(peer.states) > 5, 10, "rewards of the states", spin)
    stamps = [s.stamp for s in peer.states]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    rewards = peer.rewards_by_stamp()
    assert all(s in rewards for s in stamps)
    assert driver.clock_pub is None


def test_qos_is_the_stacks(kit):
    """The kit's endpoints have the QoS of the shipped sims: the controller, the reward node and
    the recorder match them."""
    from rclpy.qos import QoSDurabilityPolicy, QoSReliabilityPolicy
    from mcem_ros.nodes.common import QOS_STATE, QOS_STEPS_OUT
    make, spin = kit
    driver, peer = make("/qos", Line())
    peer.ready(spin)
    node = peer.node

    def qos(infos):
        return [(i.qos_profile.reliability, i.qos_profile.durability) for i in infos
                if i.node_name == driver.get_name()]
    assert qos(node.get_publishers_info_by_topic("/qos/state")) == [(QOS_STATE.reliability, QOS_STATE.durability)]
    assert qos(node.get_publishers_info_by_topic("/qos/reward")) == [
        (QOS_STEPS_OUT.reliability, QoSDurabilityPolicy.TRANSIENT_LOCAL)]
    assert qos(node.get_subscriptions_info_by_topic("/qos/command")) == [
        (QoSReliabilityPolicy.RELIABLE, QoSDurabilityPolicy.VOLATILE)]
    assert qos(node.get_publishers_info_by_topic("/clock")) != []


def test_a_failing_driver_fails_its_reset_or_stops_its_episode(kit):
    """An exception in reset answers success false with its message; one in step ends the
    episode (nothing more is published, so the controller's watchdog aborts it)."""
    make, spin = kit

    class Broken(Line):
        def reset(self, seed):
            if not self.seeds:
                self.seeds.append(seed)
                raise OSError("motor driver not found")
            return super().reset(seed)

        def step(self, u):
            raise RuntimeError("encoder timeout")
    broken = Broken()
    driver, peer = make("/broken", broken)
    peer.ready(spin)
    resp = peer.call_reset(spin)
    assert not resp.success and resp.message == "reset failed: OSError: motor driver not found"
    assert peer.call_reset(spin).success
    wait_for(lambda: len(peer.states) == 1, 10, "the reset state", spin)
    peer.send([0.1])
    for _ in range(30):
        spin()
    assert len(peer.states) == 1 and driver.x is None


def test_a_subclass_declares_its_own_parameters_in_setup(kit):
    """The subclass form: setup() declares a parameter and sets the system's size from it."""
    from mcem_ros.driver import Driver
    from mcem_ros.nodes.common import declare
    make, spin = kit

    class Chain(Driver):
        def __init__(self, **kw):
            super().__init__("chain_driver", **kw)

        def setup(self):
            self.links = declare(self, "links", 3, "links of the chain", lo=1, hi=10)
            self.obs_dim, self.action_dim, self.dt = self.links, 1, 0.1

        def reset(self, seed):
            self.x = np.zeros(self.links)
            return self.x

        def step(self, u):
            self.x = self.x + u[0]
            return self.x, 1.0, False, ""
    driver, peer = make("/chain", Line(), driver_cls=Chain, links=4)
    peer.ready(spin)
    assert peer.call_reset(spin).success
    peer.send([0.5])
    wait_for(lambda: len(peer.states) == 2, 10, "a step", spin)
    assert list(peer.states[-1].x) == [0.5] * 4 and driver.rate_hz == pytest.approx(10.0)
