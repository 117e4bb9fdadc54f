"""tilt_estimator: Robba's 4-D state from sensor_msgs/Imu + sensor_msgs/JointState (Kalman filter).

Subscribes `imu` and `joint_states` (sensor-data QoS by default, as a robot driver publishes
them), publishes `state` = [tilt deg, tilt rate deg/s, linear velocity m/s, position m] with the
stamp of each imu message, one state per imu message; terminal ("fallen") when |tilt| exceeds
``fall_angle``. An imu sample is paired with the joint_states of the same stamp (waiting up to
``joint_wait`` s for it), else with the newest ones. The filter restarts at every episode START
on `episode` and whenever imu time runs backwards.
"""
from __future__ import annotations

import time
from collections import deque

import numpy as np
from mcem_msgs.msg import EpisodeEvent, StateVector
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Imu, JointState

from mcem_ros.core.params import Field, Table
from mcem_ros.interfaces.msgs import stamp_ns
from mcem_ros.models.estimation import TiltEstimator
from mcem_ros.nodes.common import (
    QOS_RELIABLE,
    QOS_STATE,
    BaseNode,
    ParameterError,
    declare_fields,
    publisher,
    run_node,
    run_scope,
    subscription,
)

#: the QoS kinds of the imu / joint_states subscriptions
SENSOR_QOS = ("sensor_data", "reliable")
#: the parameters of the filter (mcem_ros.models.estimation.TiltEstimator's arguments)
KALMAN = ("q_angle", "q_bias", "r_angle", "wheel_radius", "encoder_ppr", "q_wheel_accel")
#: the estimator's parameters
PARAMETERS: Table = (
    Field("wheel_joints", "str_list", ["left_wheel_joint", "right_wheel_joint"],
          "JointState names of the wheels (their mean is used)"),
    Field("fall_angle", "float", 40.0, "|tilt| beyond this [deg] is terminal ('fallen')", 1.0, 90.0),
    Field("dt", "float", 0.02, "nominal imu period [s] (used when stamps do not give a plausible one)",
          1e-5, 1.0),
    Field("joint_wait", "float", 0.05, "hold an imu sample this long [s] for the joint_states of its "
          "stamp (0 = use the newest at once)", 0.0, 10.0),
    Field("sensor_qos", "str", "sensor_data", "QoS of the imu / joint_states subscriptions",
          choices=SENSOR_QOS),
    Field("reset_on_episode_start", "bool", True, "restart the filter at each START event on `episode`"),
    Field("task", "str", "robba", "task of the run (informational)"),
    Field("run_id", "str", "", "follow only this run's episode events ('' = the first run heard); "
          "the state carries the run id of the current episode"),
    Field("frame_id", "str", "", "frame_id of the state ('' = the namespace, else base_link)"),
    Field("q_angle", "float", 0.001, "Kalman process noise of the angle [deg^2/s]", 1e-12, 1e6),
    Field("q_bias", "float", 0.003, "Kalman process noise of the gyro bias [(deg/s)^2/s]", 1e-12, 1e6),
    Field("r_angle", "float", 0.03, "variance of the accelerometer angle [deg^2]", 1e-12, 1e6),
    Field("wheel_radius", "float", 0.06, "wheel radius [m]", 1e-4, 10.0),
    Field("encoder_ppr", "int", 64, "encoder pulses per revolution", 1, 1_000_000),
    Field("q_wheel_accel", "float", 400.0, "wheel acceleration noise density [rad^2/s^3]", 1e-9, 1e9),
)


class TiltEstimatorNode(BaseNode):
    """Thin wiring around :class:`mcem_ros.models.estimation.TiltEstimator`."""

    def __init__(self, **kwargs) -> None:
        super().__init__("tilt_estimator", **kwargs)
        p = declare_fields(self, PARAMETERS)
        self.wheel_joints = list(p.wheel_joints)
        if not self.wheel_joints or not all(self.wheel_joints):
            raise ParameterError(f"tilt_estimator: parameter 'wheel_joints' = {self.wheel_joints}: "
                                 f"expected one or more non-empty names")
        self.fall_angle, self.dt, self.joint_wait = p.fall_angle, p.dt, p.joint_wait
        qos_kind, self.reset_on_start = p.sensor_qos, p.reset_on_episode_start
        self.scope = run_scope(self, p.run_id, adopt=True)
        self.frame_id = p.frame_id
        kf = {k: p[k] for k in KALMAN}
        try:
            self.estimator = TiltEstimator(dt=self.dt, **kf)
        except ValueError as exc:
            raise ParameterError(f"tilt_estimator: {exc}") from exc
        qos = qos_profile_sensor_data if qos_kind == "sensor_data" else QOS_STATE
        self.state_pub = publisher(self, StateVector, "state", QOS_STATE)
        subscription(self, Imu, "imu", self.on_imu, qos)
        subscription(self, JointState, "joint_states", self.on_joints, qos)
        subscription(self, EpisodeEvent, "episode", self.on_episode, QOS_RELIABLE)
        self.joints: deque[tuple[int, np.ndarray]] = deque(maxlen=50)  #: (stamp, wheel positions)
        self.pending: deque[tuple[Imu, float]] = deque()  #: imu samples waiting for their joints
        self.last_stamp: int | None = None
        self.published = 0
        self.rejected = 0
        self._index: dict[str, int] = {}  #: joint name -> position index, for ``_names``
        self._names: tuple[str, ...] = ()
        if self.joint_wait > 0:
            self.create_timer(min(self.joint_wait, 0.01), self.flush)

    # -- inputs -------------------------------------------------------------------------------
    def on_joints(self, msg: JointState) -> None:
        """Buffer the wheel positions of one joint_states message (joints looked up by name)."""
        names = tuple(msg.name)
        if names != self._names:
            missing = [j for j in self.wheel_joints if j not in names]
            if missing:
                self.get_logger().error(f"joint_states without wheel joint(s) {missing} "
                                        f"(parameter 'wheel_joints')", throttle_duration_sec=5.0)
                return
            self._names, self._index = names, {n: i for i, n in enumerate(names)}
        try:
            pos = np.array([msg.position[self._index[j]] for j in self.wheel_joints], dtype=np.float64)
        except IndexError:
            self.get_logger().error("joint_states: fewer positions than names", throttle_duration_sec=5.0)
            return
        self.joints.append((stamp_ns(msg.header.stamp), pos))
        self.flush()

    def on_imu(self, msg: Imu) -> None:
        """Queue one imu sample until the wheel positions of its stamp are in."""
        self.pending.append((msg, time.monotonic()))
        self.flush()

    def on_episode(self, msg: EpisodeEvent) -> None:
        """Restart the filter when an episode of the served run starts (``reset_on_start``)."""
        if not self.scope.accepts(msg.run_id, "episode event"):
            return
        if self.reset_on_start and msg.event == EpisodeEvent.START:
            self.restart(f"episode {msg.episode_id} starts")

    def restart(self, why: str) -> None:
        """Forget the filter state; the next imu sample initialises it."""
        self.estimator.reset()
        self.last_stamp = None
        self.get_logger().info(f"filter restarted: {why}")

    # -- estimation ---------------------------------------------------------------------------
    def _joints_for(self, stamp: int, waited: float) -> np.ndarray | None:
        """Wheel positions of this stamp; the newest ones once waiting is over; None = keep waiting."""
        if not self.joints:
            return None if waited < self.joint_wait else np.zeros(0)
        best = None
        for s, pos in self.joints:
            if s <= stamp:
                best = pos
        newest_stamp, newest = self.joints[-1]
        if newest_stamp >= stamp:
            return best if best is not None else newest
        return None if waited < self.joint_wait else newest

    def flush(self) -> None:
        """Estimate every queued imu sample whose wheel positions are in (or waited for long enough)."""
        now = time.monotonic()
        while self.pending:
            msg, arrived = self.pending[0]
            pos = self._joints_for(stamp_ns(msg.header.stamp), now - arrived)
            if pos is None:
                return
            self.pending.popleft()
            if pos.size == 0:
                self.get_logger().warning("imu sample without any joint_states yet: skipped",
                                       throttle_duration_sec=5.0)
                continue
            self.estimate(msg, pos)

    def estimate(self, msg: Imu, wheel_positions: np.ndarray) -> None:
        """One filter update from an imu sample and its wheel positions; publishes the state."""
        stamp = stamp_ns(msg.header.stamp)
        if self.last_stamp is not None and stamp < self.last_stamp:
            self.restart("imu time ran backwards")
        dt = None
        if self.last_stamp is not None:
            h = (stamp - self.last_stamp) * 1e-9
            dt = h if 0.0 < h <= 10.0 * self.dt else None
        a, w = msg.linear_acceleration, msg.angular_velocity
        try:
            x = self.estimator.update((a.x, a.y, a.z), (w.x, w.y, w.z), wheel_positions, dt=dt)
        except ValueError as exc:
            self.rejected += 1
            self.get_logger().error(f"sensor sample rejected: {exc}", throttle_duration_sec=1.0)
            return
        self.last_stamp = stamp
        fallen = bool(abs(x[0]) > self.fall_angle)
        out = StateVector(run_id=self.scope.own, x=x.tolist(), terminal=fallen,
                          reason="fallen" if fallen else "")
        out.header.stamp = msg.header.stamp
        out.header.frame_id = self.frame_id or self.get_namespace().strip("/") or "base_link"
        self.state_pub.publish(out)
        self.published += 1


def main(args: list[str] | None = None) -> int:
    """Run the tilt estimator node until shutdown; returns the exit status."""
    return run_node(lambda: TiltEstimatorNode(), "tilt_estimator", __doc__, args)


if __name__ == "__main__":
    raise SystemExit(main())
