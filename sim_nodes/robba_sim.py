"""Robba, the two-wheeled balancing robot, as a ROS 2 node (`ros2 run mcem_ros robba_sim`).

Besides the true state on `state` (``publish_state``) it publishes what the real robot's driver
does: sensor_msgs/Imu on `imu` and the wheel encoders as sensor_msgs/JointState on
`joint_states`, so `tilt_estimator` can stand in for the true state.
"""
from __future__ import annotations

import numpy as np
from mcem_msgs.srv import ResetEpisode
from sensor_msgs.msg import Imu, JointState

from mcem_ros.core.params import Field, Table
from mcem_ros.interfaces.msgs import set_stamp
from mcem_ros.learning.tasks import default_params_file
from mcem_ros.models.robba import Robba, RobbaParams
from mcem_ros.models.robba_sensors import RobbaSensors
from mcem_ros.nodes.common import QOS_STATE, ParameterError, declare_fields, publisher, run_node
from sim_nodes.base import SimNode

#: a fallen robot comes to rest lying at this tilt (body on the floor) [deg]
FLOOR_TILT_DEG = 80.0

#: spawn key of the sensor-noise stream beside the three episode streams (horizon, policy, dynamics)
SENSOR_STREAM_KEY = 3


def sensor_stream(run_seed: int, episode_id: int) -> np.random.Generator:
    """The episode's sensor-noise generator, independent of its dynamics stream."""
    seq = np.random.SeedSequence([int(run_seed), int(episode_id)], spawn_key=(SENSOR_STREAM_KEY,))
    return np.random.default_rng(seq)


def fallen_step(model: Robba, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """One step after the fall: it keeps falling until it lies at FLOOR_TILT_DEG, then rests."""
    floor = np.deg2rad(FLOOR_TILT_DEG)
    out = s.copy()
    moving = np.abs(s[:, 1]) < floor
    if np.any(moving):
        nxt, _ = model.step(s, u, w)
        out[moving] = nxt[moving]
    landed = np.abs(out[:, 1]) >= floor
    out[landed, 1] = np.sign(out[landed, 1]) * floor
    out[landed, 2:4] = 0.0  # wheel and tilt rates stop on the floor
    return out


#: the parameters of the sensor model (mcem_ros.models.robba_sensors.RobbaSensors's arguments)
SENSOR_PARAMETERS = ("accel_height", "accel_noise_std", "gyro_noise_density_deg", "gyro_bias_std_deg",
                     "gyro_bias_walk_deg", "encoder_ppr")
#: the physical model's parameter, declared first (the kit needs the model's spaces)
MODEL_PARAMETERS: Table = (
    Field("params_file", "str", lambda c: default_params_file(), "YAML file of the physical "
          "parameters (RobbaParams); '' = built-in values", doc_default="config/robba_model.yaml"),
)
#: the simulator's sensor parameters
PARAMETERS: Table = (
    Field("publish_sensors", "bool", True, "publish sensor_msgs/Imu on `imu` and the wheel encoders "
          "as sensor_msgs/JointState on `joint_states`"),
    Field("wheel_joints", "str_list", ["left_wheel_joint", "right_wheel_joint"],
          "JointState names of the left and right wheel"),
    Field("imu_frame", "str", "imu_link", "frame_id of the Imu messages"),
    Field("accel_height", "float", 0.05, "IMU height above the axle [m]", 0.0, 1.0),
    Field("accel_noise_std", "float", 0.05, "accelerometer noise per sample [m/s^2]", 0.0, 10.0),
    Field("gyro_noise_density_deg", "float", 0.1, "gyro white noise [deg/s/sqrt(Hz)]", 0.0, 100.0),
    Field("gyro_bias_std_deg", "float", 1.0, "std of the initial gyro bias [deg/s]", 0.0, 100.0),
    Field("gyro_bias_walk_deg", "float", 0.02, "gyro bias random walk [deg/s/sqrt(s)]", 0.0, 100.0),
    Field("encoder_ppr", "int", 64, "encoder pulses per wheel revolution", 1, 1_000_000),
)


class RobbaSim(SimNode):
    """Robba: state [tilt deg, tilt rate deg/s, velocity m/s, position m], u = motor voltage (V)."""

    TASK = "robba"
    model: Robba  #: built by make_model

    def __init__(self, **kwargs) -> None:
        self._sensor_rng: np.random.Generator | None = None
        self._z: np.ndarray | None = None  #: sensor state (gyro bias, previous counts)
        self._u_now = np.zeros(1)  #: voltage command held right now
        super().__init__("robba_sim", **kwargs)
        p = declare_fields(self, PARAMETERS)
        self.publish_sensors, self.wheel_joints = p.publish_sensors, p.wheel_joints
        if len(self.wheel_joints) != 2 or not all(self.wheel_joints):
            raise ParameterError(f"robba_sim: parameter 'wheel_joints' = {list(self.wheel_joints)}: "
                                 f"expected two non-empty names (left, right)")
        self.imu_frame = p.imu_frame
        sp = {k: p[k] for k in SENSOR_PARAMETERS}
        self.sensors = RobbaSensors(self.model, **sp)
        qos = QOS_STATE  # reliable: matches reliable and best-effort (sensor data) subscribers
        self.imu_pub = publisher(self, Imu, "imu", qos)
        self.joint_pub = publisher(self, JointState, "joint_states", qos)
        self._acc_var = self.sensors.accel_noise_std ** 2
        self._gyro_var = float(self.sensors.gyro_noise_std) ** 2

    def make_model(self) -> Robba:
        """Robba with the physical parameters of ``params_file`` (built-in values if empty)."""
        path = declare_fields(self, MODEL_PARAMETERS).params_file
        try:
            params = RobbaParams.from_yaml(path) if path else RobbaParams()
        except (OSError, ValueError, TypeError) as exc:
            raise ParameterError(f"robba_sim: parameter 'params_file' = {path!r}: {exc}") from exc
        return Robba(params)

    # -- episode ------------------------------------------------------------------------------
    def on_reset(self, req: ResetEpisode.Request, resp: ResetEpisode.Response) -> ResetEpisode.Response:
        """New episode: fresh sensor-noise stream and sensor state, then the SimNode reset."""
        self._sensor_rng = sensor_stream(req.run_seed, req.episode_id)
        self._z = None
        self._u_now = np.zeros(1)
        return super().on_reset(req, resp)

    def advance(self, u: np.ndarray, tick: bool = True) -> None:
        """One control step; after a fall without ``publish_state`` the robot keeps falling."""
        self._u_now = np.asarray(u, dtype=float).reshape(1)
        if self.s is not None and self.terminal and not self.publish_state:
            # fallen: the robot falls on to the floor and its sensors keep reporting, as a real
            # robot's do, until the estimator (fed by them) declares the fall
            assert self._sensor_rng is not None, "a running episode has its sensor stream (set by reset)"
            self.s = fallen_step(self.model, self.s, self._u_now[None, :],
                                 self._sensor_rng.standard_normal((1, self.model.noise_dim)))
            self.t += 1
            self.set_state(self.observed(True, self.reason, self.t))
            if tick:
                self._tick_clock()
            self.publish()
            return
        super().advance(u, tick)

    def on_timer(self) -> None:
        """Realtime mode: a fallen robot keeps falling on to the floor, else as SimNode."""
        if self.s is not None and self.terminal and not self.publish_state:
            self._tick_clock()
            self.advance(self.u, tick=False)  # falls on to the floor in real time too
            return
        super().on_timer()

    # -- sensors ------------------------------------------------------------------------------
    def publish_extra(self, s: np.ndarray) -> None:
        """Imu and JointState of this state from the sensor model (when ``publish_sensors``)."""
        if not getattr(self, "publish_sensors", False) or self._sensor_rng is None:
            return
        rng = self._sensor_rng
        if self._z is None:
            self._z = self.sensors.reset(s, rng.standard_normal((1, self.sensors.reset_noise_dim)))
        w = rng.standard_normal((1, self.sensors.noise_dim))
        reading, self._z = self.sensors.measure(s, self._u_now[None, :], self._z, w)
        acc = reading.linear_acceleration[0]
        if self.terminal and abs(s[0, 1]) >= np.deg2rad(FLOOR_TILT_DEG) - 1e-12:
            # lying on the floor: the accelerometer feels gravity only
            g, psi = self.model.params.gravity, s[0, 1]
            acc = (np.array([-g * np.sin(psi), 0.0, g * np.cos(psi)])
                   + self.sensors.accel_noise_std * w[0, :3])
        js = JointState(name=list(self.wheel_joints),
                        position=reading.wheel_position[0].tolist(),
                        velocity=reading.wheel_velocity[0].tolist())
        set_stamp(js.header, self.now_ns)
        js.header.frame_id = "base_link"
        imu = Imu()
        set_stamp(imu.header, self.now_ns)
        imu.header.frame_id = self.imu_frame
        imu.orientation_covariance[0] = -1.0  # REP 145: orientation not provided
        gyro = reading.angular_velocity[0]
        imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = map(float, gyro)
        imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = map(float, acc)
        imu.angular_velocity_covariance[4] = self._gyro_var
        imu.linear_acceleration_covariance[0] = imu.linear_acceleration_covariance[4] = \
            imu.linear_acceleration_covariance[8] = self._acc_var
        # joint states first: the estimator pairs each imu sample with the encoders of its stamp
        self.joint_pub.publish(js)
        self.imu_pub.publish(imu)


def main(args: list[str] | None = None) -> int:
    """Run the Robba simulator until shutdown; returns the exit status."""
    return run_node(lambda: RobbaSim(), "robba_sim", RobbaSim.__doc__, args)


if __name__ == "__main__":
    raise SystemExit(main())
