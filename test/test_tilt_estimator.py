"""tilt_estimator as its own process, fed sensor_msgs/Imu + JointState built from the sensor model."""
from __future__ import annotations

import dataclasses
import math
import subprocess
import threading
from dataclasses import dataclass
from typing import List, Optional

import numpy as np
import pytest

from conftest import wait_for
from mcem_ros.models.estimation import TiltEstimator, accel_tilt_deg
from mcem_ros.models.robba import Robba, RobbaParams
from mcem_ros.models.robba_sensors import RobbaSensors
from mcem_ros.interfaces.msgs import set_stamp, stamp_ns
from sim_nodes.robba_sim import default_params_file, fallen_step

JOINTS = ["left_wheel_joint", "right_wheel_joint"]
T0_NS = 1_000_000_000
#: stamps of the warm-up probes: after every recording of the tests
PROBE_NS = 10**15


@dataclass
class Recording:
    """Truth and sensor readings of one episode."""

    x: np.ndarray  #: (L, 4) true state in observation units
    acc: np.ndarray  #: (L, 3)
    gyro: np.ndarray  #: (L, 3)
    wheels: np.ndarray  #: (L, 2)
    stamps: List[int]
    fell_at: Optional[int]  #: first sample past the model's fall angle (None = never)


def _robba() -> Robba:
    path = default_params_file()
    return Robba(RobbaParams.from_yaml(path) if path else RobbaParams())


def _record(seed: int, steps: int, controlled: bool, kick: bool = True) -> Recording:
    """An episode (with or without the start kick): LQR on the true state or no control."""
    model = _robba()
    if not kick:
        model = Robba(dataclasses.replace(model.params, kick_duration=0.0))
    sensors = RobbaSensors(model)
    theta = model.lqr_gain() if controlled else np.zeros(4)
    rng = np.random.default_rng(seed)
    s = model.reset(rng.standard_normal((1, model.reset_noise_dim)))
    z = sensors.reset(s, rng.standard_normal((1, 1)))
    xs, acc, gyro, wheels = [], [], [], []
    fallen, fell_at = False, None
    for _ in range(steps):
        x = model.observe(s)
        u = np.clip(x @ theta[:, None], model.u_low, model.u_high)
        reading, z = sensors.measure(s, u, z, rng.standard_normal((1, sensors.noise_dim)))
        xs.append(x[0])
        acc.append(reading.linear_acceleration[0])
        gyro.append(reading.angular_velocity[0])
        wheels.append(reading.wheel_position[0])
        if fallen:
            s = fallen_step(model, s, u, rng.standard_normal((1, model.noise_dim)))
        else:
            s, term = model.step(s, u, rng.standard_normal((1, model.noise_dim)))
            fallen = bool(term[0])
            fell_at = len(xs) if fallen else None
    dt_ns = int(round(model.dt * 1e9))
    return Recording(np.array(xs), np.array(acc), np.array(gyro), np.array(wheels),
                     [T0_NS + k * dt_ns for k in range(len(xs))], fell_at)


def _offline(rec: Recording) -> np.ndarray:
    est = TiltEstimator(dt=_robba().dt)
    return np.array([est.update(a, g, w) for a, g, w in zip(rec.acc, rec.gyro, rec.wheels)])


class Feeder:
    """Test publisher of imu / joint_states (as a driver would) and subscriber of `state`."""

    def __init__(self, node, ns: str, qos) -> None:
        from sensor_msgs.msg import Imu, JointState

        from mcem_msgs.msg import EpisodeEvent, StateVector
        from mcem_ros.nodes.common import QOS_RELIABLE, QOS_STATE
        self.imu = node.create_publisher(Imu, f"{ns}/imu", qos)
        self.js = node.create_publisher(JointState, f"{ns}/joint_states", qos)
        self.episode = node.create_publisher(EpisodeEvent, f"{ns}/episode", QOS_RELIABLE)
        self.states: list = []
        self.probes = 0  #: states of warm_up's probe samples (not kept)
        self.sub = node.create_subscription(StateVector, f"{ns}/state", self.on_state, QOS_STATE)

    def matched(self) -> bool:
        return (self.imu.get_subscription_count() > 0 and self.js.get_subscription_count() > 0
                and self.episode.get_subscription_count() > 0 and self.sub.get_publisher_count() > 0)

    def send(self, rec: Recording, k: int, imu_first: bool = False, acc=None) -> None:
        from sensor_msgs.msg import Imu, JointState
        js = JointState(name=JOINTS, position=[float(v) for v in rec.wheels[k]])
        imu = Imu()
        for m in (js, imu):
            set_stamp(m.header, rec.stamps[k])
        imu.orientation_covariance[0] = -1.0
        a = rec.acc[k] if acc is None else acc
        imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = map(float, a)
        imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = map(float, rec.gyro[k])
        for pub, m in ((self.imu, imu), (self.js, js)) if imu_first else ((self.js, js), (self.imu, imu)):
            pub.publish(m)

    def start_episode(self, episode_id: int = 1) -> None:
        from mcem_msgs.msg import EpisodeEvent
        self.episode.publish(EpisodeEvent(event=EpisodeEvent.START, episode_id=episode_id))

    def warm_up(self, rec: Recording, spin) -> None:
        """Samples published before the estimator's best-effort readers have matched this
        node's writers are lost (matching is seen here only from the writers' side): send
        probe samples until a state comes back. The probes are stamped after the recording, so
        the recording's first sample restarts the filter ("imu time ran backwards") whatever
        the probes left in it, and their states are not kept."""
        probe = dataclasses.replace(rec, stamps=[PROBE_NS + k * 1_000_000 for k in range(len(rec.stamps))])
        for k in range(len(probe.stamps)):
            self.send(probe, k)
            try:
                wait_for(lambda: self.probes > 0, 0.5, "a probe's state", spin)
                return
            except pytest.fail.Exception:
                continue
        pytest.fail(f"no state for any of {len(probe.stamps)} probe samples")

    def on_state(self, m) -> None:
        if stamp_ns(m.header.stamp) >= PROBE_NS:
            self.probes += 1
        else:
            self.states.append(m)


def _start(processes, ns: str, *params: str):
    args = ["-m", "mcem_ros.nodes.tilt_estimator", "--ros-args", "-r", f"__ns:={ns}"]
    for p in params:
        args += ["-p", p]
    return processes.python(*args)


def _collect(proc) -> List[str]:
    """Lines of the process output, appended as they come (a reader thread)."""
    lines: List[str] = []
    threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True).start()
    return lines


def test_estimate_tracks_truth_and_matches_the_filter(processes, ros):
    """One state per imu sample with its stamp, equal to the offline filter; tilt within 1 deg RMS
    of truth (after 1 s of the kick), better than the accelerometer alone; restart on START."""
    from rclpy.qos import qos_profile_sensor_data
    node, spin = ros
    proc = _start(processes, "/t_est")
    log = _collect(proc)
    feed = Feeder(node, "/t_est", qos_profile_sensor_data)
    wait_for(feed.matched, 20, "estimator endpoints", spin)
    rec = _record(seed=4, steps=500, controlled=True)
    assert rec.fell_at is None  # it balances through the kick
    feed.warm_up(rec, spin)
    for k in range(len(rec.stamps)):
        feed.send(rec, k, imu_first=(k % 3 == 1))  # either order: paired by stamp
        wait_for(lambda: len(feed.states) == k + 1, 10, f"state {k}", spin)
    got = np.array([m.x for m in feed.states])
    assert [stamp_ns(m.header.stamp) for m in feed.states] == rec.stamps
    np.testing.assert_allclose(got, _offline(rec), rtol=1e-9, atol=1e-9)
    assert [m.terminal for m in feed.states] == list(np.abs(got[:, 0]) > 40.0)
    assert all(m.reason == ("fallen" if m.terminal else "") for m in feed.states)
    settle = 50  # 1 s at 50 Hz: the filter starts from an accelerometer angle taken during the kick
    rms = math.sqrt(np.mean((got[settle:, 0] - rec.x[settle:, 0]) ** 2))
    acc_only = np.array([accel_tilt_deg(a) for a in rec.acc])
    rms_acc = math.sqrt(np.mean((acc_only[settle:] - rec.x[settle:, 0]) ** 2))
    assert rms < 1.0, rms
    assert rms_acc > rms, (rms_acc, rms)
    vel_rms = math.sqrt(np.mean((got[settle:, 2] - rec.x[settle:, 2]) ** 2))
    assert vel_rms < 0.1, vel_rms

    # a new episode: START restarts the filter; falling over is terminal ("fallen")
    fall = _record(seed=5, steps=200, controlled=False, kick=False)
    feed.start_episode()
    wait_for(lambda: any("filter restarted: episode 1" in line for line in log), 10,
             "the restart at START", spin)
    fall.stamps = [s + rec.stamps[-1] for s in fall.stamps]
    n0 = len(feed.states)
    for k in range(len(fall.stamps)):
        feed.send(fall, k)
        wait_for(lambda: len(feed.states) == n0 + k + 1, 10, f"fall state {k}", spin)
        if feed.states[-1].terminal:
            break
    np.testing.assert_allclose(np.array([m.x for m in feed.states[n0:]]),
                               _offline(fall)[:len(feed.states) - n0], rtol=1e-9, atol=1e-9)
    last = feed.states[-1]
    assert last.terminal and last.reason == "fallen"
    assert abs(last.x[0]) > 40.0 and all(abs(m.x[0]) <= 40.0 for m in feed.states[n0:-1])
    # declared after the model's fall (the lagging estimate), while the robot falls to the floor
    assert fall.fell_at is not None and 20 < fall.fell_at <= len(feed.states) - n0 - 1 < fall.fell_at + 25

    # a non-finite sample is rejected with an error, no state; the next good one is used
    n1 = len(feed.states)
    fall.stamps = [s + 10_000_000_000 for s in fall.stamps]
    feed.send(fall, 0, acc=[math.nan, 0.0, 9.81])
    feed.send(fall, 1)
    wait_for(lambda: len(feed.states) == n1 + 1, 10, "state after the bad sample", spin)
    assert stamp_ns(feed.states[-1].header.stamp) == fall.stamps[1]
    wait_for(lambda: any("sensor sample rejected" in line for line in log), 10, "the error log", spin)


def test_bad_parameter_fails_at_start(processes):
    proc = _start(processes, "/t_est_bad", "fall_angle:=100.0")
    try:
        out, _ = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        pytest.fail("tilt_estimator with fall_angle:=100.0 did not exit")
    assert proc.returncode != 0
    assert "parameter 'fall_angle'" in out and "[1.0, 90.0]" in out, out
