"""A second process on the ROS domain that tries to make a controller run its own theta.

    python test/policy_injector.py copy|empty THETA0 THETA1

It waits for the learner's latched `policy`, then publishes an assignment of episode 900 with
that theta on the same topic and QoS, with the run id copied from the learner's message
(``copy``) or with an empty one (``empty``), and spins until it is stopped.
"""
from __future__ import annotations

import sys

import rclpy

from mcem_msgs.msg import PolicyParams
from mcem_ros.nodes.common import QOS_ASSIGNMENTS, QOS_LATCHED
from ros_peer import spin_until_stopped

INJECTED_EPISODE = 900


def main() -> None:
    mode, theta = sys.argv[1], [float(v) for v in sys.argv[2:4]]
    rclpy.init()
    node = rclpy.create_node("policy_injector")
    pub = node.create_publisher(PolicyParams, "policy", QOS_LATCHED)

    sent = []

    def on_policy(m: PolicyParams) -> None:
        if m.episode_id == INJECTED_EPISODE or sent:
            return
        fake = PolicyParams(run_id=m.run_id if mode == "copy" else "", iteration=m.iteration,
                            episode_id=INJECTED_EPISODE, horizon=5000, run_seed=m.run_seed,
                            theta=theta, sigma=list(m.sigma), block_sizes=list(m.block_sizes),
                            algorithm=m.algorithm, exploration=m.exploration)
        fake.header.stamp = node.get_clock().now().to_msg()
        pub.publish(fake)
        sent.append(fake)
        print(f"injected theta {theta} with run id {fake.run_id!r}", flush=True)

    node.create_subscription(PolicyParams, "policy", on_policy, QOS_ASSIGNMENTS)
    spin_until_stopped(node)


if __name__ == "__main__":
    main()
