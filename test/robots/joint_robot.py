"""A ros2_control-shaped robot in plain rclpy: a gymnasium MuJoCo env (InvertedPendulum-v5) that
publishes `/joint_states` (sensor_msgs/JointState, joints 'slider' and 'hinge'), takes
`/effort_controller/commands` (std_msgs/Float64MultiArray, the slider's effort) and offers
`/reset_simulation` (std_srvs/Empty), as joint_state_broadcaster, a forward effort controller and a
simulator would. It steps on a wall timer at `rate_hz` with the newest effort, like hardware.

    python test/robots/joint_robot.py [--rate-hz 50] [--env InvertedPendulum-v5] [--seed 0] \
        [--ros-args -r __ns:=/robot1]

(names relative, so a namespace moves them: /robot1/joint_states ...)

Imports neither mcem_ros nor mcem_msgs: a robot as the stack finds it.
"""
from __future__ import annotations

import argparse

import gymnasium
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Empty
from spin import spin  # test/robots/spin.py: init, spin, shut down


class JointRobot(Node):
    def __init__(self, env_id: str, rate_hz: float, seed: int) -> None:
        super().__init__("joint_robot")
        self.env = gymnasium.make(env_id)
        self.sim = self.env.unwrapped
        model = self.sim.model
        self.names = [model.joint(i).name for i in range(model.njnt)]
        self.low, self.high = self.env.action_space.low, self.env.action_space.high
        self.effort = np.zeros(self.env.action_space.shape)
        self.seed = seed
        self.frozen = False  # the pole fell: the sim holds still until a reset
        self.env.reset(seed=self.seed)
        self.pub = self.create_publisher(JointState, "joint_states", 10)
        self.create_subscription(Float64MultiArray, "effort_controller/commands", self.on_command, 10)
        self.create_service(Empty, "reset_simulation", self.on_reset)
        self.create_timer(1.0 / rate_hz, self.on_timer)
        self.resets = 0

    def on_command(self, msg: Float64MultiArray) -> None:
        if len(msg.data) == self.effort.size:
            self.effort = np.clip(np.asarray(msg.data, dtype=float), self.low, self.high)

    def on_reset(self, request: Empty.Request, response: Empty.Response) -> Empty.Response:
        self.resets += 1
        self.env.reset(seed=self.seed + self.resets)
        self.effort[:] = 0.0
        self.frozen = False
        return response

    def on_timer(self) -> None:
        if not self.frozen:
            _, _, terminated, _, _ = self.env.step(self.effort)
            self.frozen = bool(terminated)
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = list(reversed(self.names))  # name[] order is the broadcaster's, not the model's
        qpos, qvel = self.sim.data.qpos, self.sim.data.qvel
        msg.position = [float(qpos[i]) for i in reversed(range(len(self.names)))]
        msg.velocity = [float(qvel[i]) for i in reversed(range(len(self.names)))]
        msg.effort = [0.0, float(self.effort[0])]
        self.pub.publish(msg)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--rate-hz", type=float, default=50.0)
    parser.add_argument("--seed", type=int, default=0)
    args, ros_args = parser.parse_known_args(argv)
    return spin(lambda: JointRobot(args.env, args.rate_hz, args.seed), ros_args)


if __name__ == "__main__":
    raise SystemExit(main())
