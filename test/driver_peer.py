"""A stand-in robot driver: publishes only its state (no reward) and serves a reset service,
under its own topic names. It runs the 2-D MDP batch model with one system."""
from __future__ import annotations

import numpy as np
import rclpy
from rclpy.qos import QoSProfile, QoSReliabilityPolicy

from mcem_msgs.msg import CommandVector, StateVector
from mcem_msgs.srv import ResetEpisode
from mcem_ros.models.mdp2d import MDP2D
from mcem_ros.core.seeding import episode_streams
from ros_peer import spin_until_stopped


def main() -> None:
    rclpy.init()
    node = rclpy.create_node("robot_driver")
    model = MDP2D()
    qos = QoSProfile(depth=1000, reliability=QoSReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(StateVector, "odom_state", qos)
    sys = {"s": None, "rng": None, "ns": 1_000_000_000}

    def publish():
        sys["ns"] += 10_000_000
        m = StateVector(x=model.observe(sys["s"])[0].tolist())
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(sys["ns"], 1_000_000_000)
        pub.publish(m)
        return m

    def on_reset(req, resp):
        sys["rng"] = episode_streams(req.run_seed, req.episode_id).dynamics
        sys["s"] = model.reset(sys["rng"].standard_normal((1, model.reset_noise_dim)))
        resp.state, resp.success = publish(), True
        return resp

    def on_cmd(msg):
        if sys["s"] is None:
            return
        sys["s"], _ = model.step(sys["s"], np.array([msg.u]), sys["rng"].standard_normal((1, 2)))
        publish()

    node.create_service(ResetEpisode, "start_episode", on_reset)
    node.create_subscription(CommandVector, "cmd_in", on_cmd, qos)
    spin_until_stopped(node)


if __name__ == "__main__":
    main()
