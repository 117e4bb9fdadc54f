"""The sim nodes as separate processes: reset, lockstep stepping, realtime rate, bad input."""
from __future__ import annotations

import math
import subprocess
import time
from dataclasses import dataclass, field
from typing import Dict, List

import numpy as np
import pytest

from conftest import wait_for
from mcem_ros.interfaces.msgs import stamp_ns

#: (executable module, namespace used in the test, action length, batch model factory)
SIMS = {
    "mdp2d_sim": 1,
    "helicopter_sim": 4,
    "robba_sim": 1,
}
NS = {name: "/t_" + name.replace("_sim", "") for name in SIMS}
RUN_SEED, EPISODE = 7, 3


def _model(name: str):
    """The batch model the sim wraps, with the sim's default parameters."""
    if name == "mdp2d_sim":
        from mcem_ros.models.mdp2d import MDP2D
        return MDP2D()
    if name == "helicopter_sim":
        from mcem_ros.models.helicopter import Helicopter
        return Helicopter()
    from mcem_ros.models.robba import Robba, RobbaParams
    from sim_nodes.robba_sim import default_params_file
    path = default_params_file()
    return Robba(RobbaParams.from_yaml(path) if path else RobbaParams())


def _start(processes, name: str, *params: str):
    ns = NS[name]
    args = ["-m", f"sim_nodes.{name}", "--ros-args", "-r", f"__ns:={ns}", "-r", f"/clock:={ns}/clock"]
    for p in params:
        args += ["-p", p]
    return processes.python(*args)


@dataclass
class Peer:
    """Test-side endpoints of one sim: reset client, command publisher, state/clock subscribers."""

    node: object
    ns: str
    lockstep: bool = True  #: lockstep sims publish a clock
    states: List = field(default_factory=list)
    clocks: List[int] = field(default_factory=list)
    extra: Dict[str, List] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from rosgraph_msgs.msg import Clock

        from mcem_msgs.msg import CommandVector, StateVector
        from mcem_msgs.srv import ResetEpisode
        from mcem_ros.nodes.common import QOS_RELIABLE, QOS_STATE
        n, ns = self.node, self.ns
        self.reset = n.create_client(ResetEpisode, f"{ns}/reset")
        self.cmd = n.create_publisher(CommandVector, f"{ns}/command", QOS_RELIABLE)
        self.state_sub = n.create_subscription(StateVector, f"{ns}/state", self.states.append, QOS_STATE)
        self.subs = [self.state_sub]
        if self.lockstep:
            self.subs.append(n.create_subscription(
                Clock, f"{ns}/clock", lambda m: self.clocks.append(stamp_ns(m.clock)), 10))

    def listen(self, topic: str, msg_type) -> None:
        from mcem_ros.nodes.common import QOS_STATE
        self.extra[topic] = []
        self.subs.append(self.node.create_subscription(msg_type, f"{self.ns}/{topic}",
                                                       self.extra[topic].append, QOS_STATE))

    def matched(self) -> bool:
        """Every subscription has found its publisher (so nothing published from now is lost)."""
        return all(s.get_publisher_count() > 0 for s in self.subs)

    def send(self, u) -> None:
        from mcem_msgs.msg import CommandVector
        self.cmd.publish(CommandVector(u=[float(v) for v in u]))




def _call_reset(peer: Peer, spin):
    from mcem_msgs.srv import ResetEpisode
    wait_for(peer.reset.service_is_ready, 20, f"{peer.ns}/reset service", spin)
    wait_for(peer.matched, 10, f"{peer.ns}: subscriptions matched", spin)
    fut = peer.reset.call_async(ResetEpisode.Request(episode_id=EPISODE, run_seed=RUN_SEED))
    wait_for(fut.done, 10, f"{peer.ns}/reset response", spin)
    return fut.result()


def _output(processes, proc) -> str:
    processes.stop(proc)
    return proc.stdout.read()


def test_lockstep_reset_step_and_bad_commands(processes, ros):
    """Each sim answers reset, steps once per command (stamp + dt, /clock), ignores bad commands,
    and reproduces the batch model with the episode's dynamics stream."""
    from sensor_msgs.msg import Imu, JointState

    from mcem_ros.core.seeding import episode_streams
    node, spin = ros
    procs = {name: _start(processes, name) for name in SIMS}
    peers = {name: Peer(node, NS[name]) for name in SIMS}
    peers["robba_sim"].listen("imu", Imu)
    peers["robba_sim"].listen("joint_states", JointState)
    trajectory = {}
    for name, peer in peers.items():
        model, a = _model(name), SIMS[name]
        dt_ns = int(round(model.dt * 1e9))
        # the sim's /clock writer may match this peer a moment after the peer sees it, and a
        # /clock of a reset before that match is lost: reset again (the same episode) until the
        # peer gets the reset's /clock
        for attempt in range(30):
            resp = _call_reset(peer, spin)
            assert resp.success, resp.message
            t0 = stamp_ns(resp.state.header.stamp)
            got = lambda: bool(peer.clocks) and peer.clocks[-1] == t0  # noqa: E731
            deadline = time.monotonic() + 1.0
            while not got() and time.monotonic() < deadline:
                spin()
            if got():
                break
        dyn = episode_streams(RUN_SEED, EPISODE).dynamics
        s = model.reset(dyn.standard_normal((1, model.reset_noise_dim)))
        trajectory[name] = [(s, np.zeros(a))]
        np.testing.assert_array_equal(resp.state.x, model.observe(s)[0])
        wait_for(lambda: peer.states and stamp_ns(peer.states[-1].header.stamp) == t0, 10,
                 f"{name}: state of the reset", spin)
        wait_for(lambda: peer.clocks and peer.clocks[-1] == t0, 10, f"{name}: /clock at reset", spin)
        wait_for(lambda: peer.cmd.get_subscription_count() > 0, 10, f"{name}: command subscriber", spin)
        u_good = np.linspace(-0.2, 0.3, a)
        for k in range(1, 3):
            n_before = len(peer.states)
            # wrong length and NaN first: rejected, no step; the good one after them steps once
            peer.send([0.1] * (a + 1))
            peer.send([math.nan] * a)
            peer.send(u_good)
            wait_for(lambda: len(peer.states) > n_before, 10, f"{name}: state after command {k}", spin)
            msg = peer.states[-1]
            assert len(peer.states) == n_before + 1
            assert stamp_ns(msg.header.stamp) == t0 + k * dt_ns
            wait_for(lambda: peer.clocks[-1] == t0 + k * dt_ns, 10, f"{name}: /clock step {k}", spin)
            s, term = model.step(s, np.clip(u_good, model.u_low, model.u_high)[None, :],
                                 dyn.standard_normal((1, model.noise_dim)))
            trajectory[name].append((s, np.clip(u_good, model.u_low, model.u_high)))
            np.testing.assert_array_equal(msg.x, model.observe(s)[0])
            assert msg.terminal == bool(term[0])
    robba = peers["robba_sim"]
    wait_for(lambda: len(robba.extra["imu"]) >= 3 and len(robba.extra["joint_states"]) >= 3, 10,
             "robba imu and joint_states", spin)
    stamps = [stamp_ns(m.header.stamp) for m in robba.states]
    assert [stamp_ns(m.header.stamp) for m in robba.extra["imu"]][-3:] == stamps[-3:]
    js = robba.extra["joint_states"][-1]
    assert list(js.name) == ["left_wheel_joint", "right_wheel_joint"]
    quantum = 2 * math.pi / 64
    assert all(abs(p / quantum - round(p / quantum)) < 1e-9 for p in js.position)
    # the sensors are the sensor model on the true states, noise from the episode's sensor stream
    from mcem_ros.models.robba_sensors import RobbaSensors
    from sim_nodes.robba_sim import sensor_stream
    sensors, rng = RobbaSensors(_model("robba_sim")), sensor_stream(RUN_SEED, EPISODE)
    z = None
    for (s, u), imu, js in zip(trajectory["robba_sim"], robba.extra["imu"][-3:],
                               robba.extra["joint_states"][-3:]):
        if z is None:
            z = sensors.reset(s, rng.standard_normal((1, 1)))
        reading, z = sensors.measure(s, u[None, :], z, rng.standard_normal((1, sensors.noise_dim)))
        acc = imu.linear_acceleration
        np.testing.assert_allclose([acc.x, acc.y, acc.z], reading.linear_acceleration[0], rtol=1e-12)
        assert imu.angular_velocity.y == pytest.approx(reading.angular_velocity[0, 1], rel=1e-12)
        np.testing.assert_allclose(js.position, reading.wheel_position[0], rtol=1e-12)
        assert imu.orientation_covariance[0] == -1.0
    for name, proc in procs.items():
        out = _output(processes, proc)
        assert out.count("command rejected") >= 4, (name, out)


def test_realtime_publishes_state_at_rate(processes, ros):
    """realtime: the system evolves on a wall timer at rate_hz: its states are stamped one period
    apart (the median spacing within 5 %; a loaded machine may delay some periods, so single
    intervals and the received rate over a short window are not the measure)."""
    node, spin = ros
    rate = 50.0
    for name in SIMS:
        _start(processes, name, "mode:=realtime", f"rate_hz:={rate}")
    peers = {name: Peer(node, NS[name], lockstep=False) for name in SIMS}
    for name, peer in peers.items():
        assert _call_reset(peer, spin).success
    for name, peer in peers.items():
        wait_for(lambda: len(peer.states) >= 2, 10, f"{name}: realtime states", spin)
    firsts = {name: len(p.states) for name, p in peers.items()}
    for name, peer in peers.items():
        wait_for(lambda: len(peer.states) >= firsts[name] + 100, 60, f"{name}: 100 more states", spin)
    for name, peer in peers.items():
        got = peer.states[firsts[name]:]
        stamps = np.array([stamp_ns(m.header.stamp) for m in got], dtype=np.int64)
        assert np.all(np.diff(stamps) > 0), name
        period = float(np.median(np.diff(stamps))) * 1e-9
        assert 1.0 / period == pytest.approx(rate, rel=0.05), (name, 1.0 / period)
        # the system evolves on its own (zero-order hold of the last command, here none = 0)
        assert len({tuple(m.x) for m in got}) > 1 or got[-1].terminal, name


@pytest.mark.parametrize("name,param,text", [
    ("mdp2d_sim", "sigma_kappa:=-1.0", "sigma_kappa"),
    ("mdp2d_sim", "rate_hz:=-5.0", "rate_hz"),
    ("helicopter_sim", "wind_n:=50.0", "wind_n"),
    ("robba_sim", "accel_noise_std:=-1.0", "accel_noise_std"),
    ("robba_sim", "mode:=fast", "mode"),
])
def test_out_of_range_parameter_fails_at_start(processes, name, param, text):
    proc = _start(processes, name, param)
    try:
        out, _ = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{name} with {param} did not exit")
    assert proc.returncode != 0
    assert f"parameter '{text}'" in out, out
    assert "allowed" in out, out
    if "rate_hz" in param:
        assert "[0.1, 2000.0]" in out, out


def test_robba_bad_params_file_fails_at_start(processes, tmp_path):
    bad = tmp_path / "robba_model.yaml"
    bad.write_text("body_mass: -1.0\n")
    proc = _start(processes, "robba_sim", f"params_file:={bad}")
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode != 0
    assert "params_file" in out and "body_mass" in out, out


def test_robba_sensors_only_keep_reporting_after_the_fall(processes, ros):
    """With publish_state false (an estimator in the loop) every command still yields one imu and
    one joint_states sample, also after the fall: the robot falls on to the floor and lies there."""
    from sensor_msgs.msg import Imu, JointState

    from mcem_ros.models.estimation import accel_tilt_deg
    from mcem_ros.core.seeding import episode_streams
    from sim_nodes.robba_sim import FLOOR_TILT_DEG
    node, spin = ros
    _start(processes, "robba_sim", "publish_state:=false")
    peer = Peer(node, NS["robba_sim"])
    peer.listen("imu", Imu)
    peer.listen("joint_states", JointState)
    model = _model("robba_sim")
    dyn = episode_streams(RUN_SEED, EPISODE).dynamics
    s = model.reset(dyn.standard_normal((1, model.reset_noise_dim)))
    fell_at = None
    for k in range(200):  # the batch model says when it falls with u = 0
        s, term = model.step(s, np.zeros((1, 1)), dyn.standard_normal((1, 1)))
        if term[0]:
            fell_at = k + 1
            break
    assert fell_at is not None
    assert _call_reset(peer, spin).success
    wait_for(lambda: peer.cmd.get_subscription_count() > 0, 10, "command subscriber", spin)
    imus = peer.extra["imu"]
    wait_for(lambda: len(imus) == 1, 10, "imu at reset", spin)
    t0 = stamp_ns(imus[0].header.stamp)
    dt_ns = int(round(model.dt * 1e9))
    n = fell_at + 40
    for k in range(1, n + 1):
        peer.send([0.0])
        wait_for(lambda: len(imus) == k + 1, 10, f"imu after command {k}", spin)
    assert [stamp_ns(m.header.stamp) for m in imus] == [t0 + k * dt_ns for k in range(n + 1)]
    wait_for(lambda: len(peer.extra["joint_states"]) == n + 1, 10, "all joint_states", spin)
    a = imus[-1].linear_acceleration
    assert abs(accel_tilt_deg((a.x, a.y, a.z))) == pytest.approx(FLOOR_TILT_DEG, abs=3.0)
    assert abs(imus[-1].angular_velocity.y) < 0.2  # at rest: gyro bias and noise only
    assert peer.states == []  # the true state stays private
