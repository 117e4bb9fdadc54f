"""Every custom message crosses a process boundary over DDS intact; the service type works too."""
from __future__ import annotations

import rclpy
from rclpy.qos import QoSDurabilityPolicy, QoSProfile

from conftest import wait_for
from ros_peer import samples


def _fields(msg):
    return {k: (list(v) if hasattr(v, "__len__") and not isinstance(v, str) else v)
            for k, v in ((f, getattr(msg, f)) for f in msg.get_fields_and_field_types())
            if k != "header"}


def test_each_message_crosses_processes(processes, rclpy_context):
    peer = processes.python("test/ros_peer.py")
    node = rclpy.create_node("interface_probe", context=rclpy_context)
    qos = QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    expected = samples()
    got = {}
    for name, m in expected.items():
        node.create_subscription(type(m), f"iface/{name}", lambda msg, n=name: got.setdefault(n, msg), qos)
    ex = rclpy.executors.SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    wait_for(lambda: len(got) == len(expected) or peer.poll() is not None, 30,
             "one sample of every message type", spin=lambda: ex.spin_once(timeout_sec=0.1))
    assert peer.poll() is None, peer.stdout.read()
    for name, m in expected.items():
        assert _fields(got[name]) == _fields(m), name
        assert got[name].header.frame_id == "peer" and got[name].header.stamp.nanosec == 345
    assert processes.stop(peer) == 0
    node.destroy_node()


def test_reset_service_roundtrip(rclpy_context):
    from mcem_msgs.srv import ResetEpisode

    node = rclpy.create_node("reset_probe", context=rclpy_context)

    def handle(req, resp):
        resp.success = req.episode_id == 3 and req.run_seed == 9
        resp.state.x = [1.0, 0.0]
        return resp

    node.create_service(ResetEpisode, "reset", handle)
    cli = node.create_client(ResetEpisode, "reset")
    ex = rclpy.executors.SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    wait_for(cli.service_is_ready, 10, "reset service", spin=lambda: ex.spin_once(timeout_sec=0.05))
    fut = cli.call_async(ResetEpisode.Request(episode_id=3, run_seed=9))
    ex.spin_until_future_complete(fut, timeout_sec=10)
    assert fut.result().success and list(fut.result().state.x) == [1.0, 0.0]
    node.destroy_node()


def test_stats_say_that_the_step_was_clipped():
    import numpy as np
    from mcem_ros.core.episode import IterationResult
    from mcem_ros.interfaces.msgs import result_row, stats_to_msg

    res = IterationResult(iteration=3, theta_old=np.array([1.0, 2.0]), theta=np.array([1.5, 2.0]),
                          sigma=np.ones(2), episodes=5, reused=0, dropped=0, ess=5.0, mean_return=1.0,
                          mean_discounted_return=0.5, updated=True, clipped=True)
    m = stats_to_msg(res, run_id="r1")
    assert m.clipped is True and result_row(m)["clipped"] is True and result_row(res)["clipped"] is True
    assert stats_to_msg(res.__class__(**{**res.__dict__, "clipped": False}), run_id="r1").clipped is False
