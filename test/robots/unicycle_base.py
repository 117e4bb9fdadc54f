"""A differential-drive base in plain rclpy, as a mobile robot's driver offers it: a unicycle
(x' = v cos(yaw), y' = v sin(yaw), yaw' = w) that publishes `/odom` (nav_msgs/Odometry: the pose
with the yaw as a quaternion, the twist), `/imu` (sensor_msgs/Imu: orientation, angular velocity,
linear acceleration with gravity) and takes `/cmd_vel` (geometry_msgs/Twist, or TwistStamped with
`--stamped` as Jazzy's diff_drive_controller does: linear.x = v, angular.z = w). Like that
controller it clips the speeds to its limits and stops when no command came for
`--cmd-timeout` s. `/reset_pose` (std_srvs/Trigger) puts it back at a start pose: x = 0, y and
yaw drawn within small ranges from a seed that grows by one per reset.

`--home-assist` gives it a docking funnel at the start, as a charging dock has: behind the
dock's mouth (x < `--dock-x`) its guide rails pull y and yaw toward 0 (at `--dock-rate` per
second of its own time). No linear law brings a unicycle's whole pose home by itself; with the
funnel the drive-home reset of config/diff_drive_base.yaml (back up, keep the heading) does.

It steps on a wall timer at `--rate-hz` with the newest command, `--dt` seconds of its own time
per tick (0.05 s: at 50 Hz it runs 2.5 times faster than the wall clock), like hardware would
at its control rate. `--odom-every N` publishes the odometry on every N-th tick only (the IMU on
every tick), as a base whose odometry is slower than its IMU.

    python test/robots/unicycle_base.py [--rate-hz 50] [--dt 0.05] [--seed 0] [--stamped]
        [--home-assist]

Imports neither mcem_ros nor mcem_msgs: a robot as the stack finds it.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_srvs.srv import Trigger
from spin import spin  # test/robots/spin.py: init, spin, shut down

GRAVITY = 9.80665


def quaternion(yaw: float):
    """(x, y, z, w) of a rotation by ``yaw`` about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


class UnicycleBase(Node):
    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__("unicycle_base")
        self.args = args
        self.pose = np.zeros(3)  # x, y, yaw
        self.v = self.w = 0.0  # the speeds it moves at
        self.cmd = (0.0, 0.0)  # the newest command, clipped
        self.last_cmd = -math.inf  # when it came (monotonic) [s]
        self.resets = self.ticks = 0
        self.place(args.seed)
        self.odom = self.create_publisher(Odometry, "/odom", 10)
        self.imu = self.create_publisher(Imu, "/imu", 10)
        cls = TwistStamped if args.stamped else Twist
        self.create_subscription(cls, "/cmd_vel", self.on_cmd_vel, 10)
        self.create_service(Trigger, "/reset_pose", self.on_reset)
        self.create_timer(1.0 / args.rate_hz, self.on_timer)

    def place(self, seed: int) -> None:
        """The start pose of ``seed``: x = 0, y and yaw within their ranges; at rest."""
        rng = np.random.default_rng(seed)
        a = self.args
        self.pose = np.array([0.0, rng.uniform(-a.y_range, a.y_range), rng.uniform(-a.yaw_range, a.yaw_range)])
        self.v = self.w = 0.0
        self.cmd, self.last_cmd = (0.0, 0.0), -math.inf

    def on_cmd_vel(self, msg) -> None:
        twist = msg.twist if self.args.stamped else msg
        v, w = float(twist.linear.x), float(twist.angular.z)
        if math.isfinite(v) and math.isfinite(w):
            a = self.args
            self.cmd = (min(max(v, -a.v_max), a.v_max), min(max(w, -a.w_max), a.w_max))
            self.last_cmd = time.monotonic()

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.resets += 1
        self.place(self.args.seed + self.resets)
        response.success = True
        response.message = f"at x={self.pose[0]:.3f} y={self.pose[1]:.3f} yaw={self.pose[2]:.3f}"
        return response

    def on_timer(self) -> None:
        dt = self.args.dt
        fresh = time.monotonic() - self.last_cmd <= self.args.cmd_timeout
        v_cmd, w_cmd = self.cmd if fresh else (0.0, 0.0)  # no command for a while: stop
        dv = v_cmd - self.v
        self.v, self.w = v_cmd, w_cmd
        x, y, yaw = self.pose
        # exact unicycle motion over dt (an arc of a circle; a straight line when w = 0)
        if abs(self.w) > 1e-9:
            x += self.v / self.w * (math.sin(yaw + self.w * dt) - math.sin(yaw))
            y -= self.v / self.w * (math.cos(yaw + self.w * dt) - math.cos(yaw))
        else:
            x += self.v * dt * math.cos(yaw)
            y += self.v * dt * math.sin(yaw)
        yaw = math.atan2(math.sin(yaw + self.w * dt), math.cos(yaw + self.w * dt))
        if self.args.home_assist and x < self.args.dock_x:  # the dock's guide rails
            pull = math.exp(-self.args.dock_rate * dt)
            y, yaw = y * pull, yaw * pull
        self.pose = np.array([x, y, yaw])
        stamp = self.get_clock().now().to_msg()
        q = quaternion(yaw)
        odom = Odometry()
        odom.header.stamp, odom.header.frame_id, odom.child_frame_id = stamp, "odom", "base_link"
        odom.pose.pose.position.x, odom.pose.pose.position.y = float(x), float(y)
        o = odom.pose.pose.orientation
        o.x, o.y, o.z, o.w = q
        odom.twist.twist.linear.x, odom.twist.twist.angular.z = self.v, self.w
        if self.ticks % self.args.odom_every == 0:
            self.odom.publish(odom)
        self.ticks += 1
        imu = Imu()
        imu.header.stamp, imu.header.frame_id = stamp, "imu_link"
        o = imu.orientation
        o.x, o.y, o.z, o.w = q
        imu.angular_velocity.z = self.w
        imu.linear_acceleration.x = dv / dt
        imu.linear_acceleration.y = self.v * self.w  # centripetal
        imu.linear_acceleration.z = GRAVITY
        self.imu.publish(imu)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate-hz", type=float, default=50.0, help="ticks per second of wall time")
    parser.add_argument("--dt", type=float, default=0.05, help="the base's own time per tick [s]")
    parser.add_argument("--seed", type=int, default=0, help="the seed of the first start pose")
    parser.add_argument("--stamped", action="store_true", help="take geometry_msgs/TwistStamped")
    parser.add_argument("--v-max", type=float, default=1.0, help="largest |linear.x| [m/s]")
    parser.add_argument("--w-max", type=float, default=2.0, help="largest |angular.z| [rad/s]")
    parser.add_argument("--cmd-timeout", type=float, default=0.5, help="stop after this long without a command [s]")
    parser.add_argument("--y-range", type=float, default=0.2, help="start y in [-y_range, y_range] [m]")
    parser.add_argument("--yaw-range", type=float, default=0.3, help="start yaw in [-yaw_range, yaw_range] [rad]")
    parser.add_argument("--odom-every", type=int, default=1, help="publish /odom on every N-th tick only")
    parser.add_argument("--home-assist", action="store_true",
                        help="a docking funnel at the start: behind x = dock_x, y and yaw are pulled toward 0")
    parser.add_argument("--dock-x", type=float, default=0.25, help="the dock's mouth [m]")
    parser.add_argument("--dock-rate", type=float, default=5.0, help="how fast the funnel pulls [1/s]")
    args, ros_args = parser.parse_known_args(argv)
    return spin(lambda: UnicycleBase(args), ros_args)


if __name__ == "__main__":
    raise SystemExit(main())
