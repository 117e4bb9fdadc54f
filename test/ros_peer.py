"""A peer process for the interface tests: publishes one sample of every mcem_msgs message."""
from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSDurabilityPolicy, QoSProfile

from mcem_msgs import msg as M


def samples():
    """One filled sample per message type, keyed by type name."""
    s = M.StateVector(x=[1.0, -2.0], terminal=True, reason="crash")
    c = M.CommandVector(u=[0.5], safe=True)
    r = M.Reward(reward=0.25, native=-3.5)
    st = M.Step(episode_id=7, iteration=2, t=3, x=[1.0, 2.0], phi=[1.0, 2.0], eps=[0.1, -0.1],
                u_raw=[3.0], u_applied=[2.5])
    ev = M.EpisodeEvent(event=M.EpisodeEvent.ABORT, episode_id=7, iteration=2, horizon=9, steps=4,
                        terminal=False, worker="/w1", reason="stale state")
    p = M.PolicyParams(iteration=2, episode_id=7, horizon=9, run_seed=42, theta=[5.0, -1.0],
                       sigma=[0.5, 0.5], block_sizes=[2], algorithm="mcem")
    it = M.IterationStats(iteration=2, episodes=50, reused=10, dropped=1, mean_return=1.5,
                          mean_discounted_return=0.7, ess=33.3, theta_old=[5.0, -1.0],
                          theta=[5.5, -1.2], sigma=[0.5, 0.5], updated=True, reason="", clipped=True)
    for m in (s, c, r, st, ev, p, it):
        m.header.frame_id = "peer"
        m.header.stamp.sec = 12
        m.header.stamp.nanosec = 345
    return {type(m).__name__: m for m in (s, c, r, st, ev, p, it)}


def main() -> None:
    rclpy.init()
    node = rclpy.create_node("interface_peer")
    qos = QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    pubs = [(node.create_publisher(type(m), f"iface/{name}", qos), m) for name, m in samples().items()]
    node.create_timer(0.05, lambda: [pub.publish(m) for pub, m in pubs])
    print("peer ready", flush=True)
    spin_until_stopped(node)
    sys.exit(0)


def spin_until_stopped(node) -> None:
    """Spin a peer's node until Ctrl-C or shutdown, then destroy it and shut rclpy down (short
    waits, so that a Python signal handler also runs at once)."""
    try:
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
