"""recorder node over DDS: latched policy, best-effort state, clean close on Ctrl-C."""
from __future__ import annotations

import signal

import pytest
import rclpy
from rclpy.duration import Duration
from rclpy.qos import (QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.serialization import deserialize_message

from mcem_msgs.msg import StateVector
from mcem_ros.bag.export import records_for
from mcem_ros.bag.reader import open_bag
from mcem_ros.bag.reconstruct import reconstruct
from mcem_ros.bag.types import python_class
from mcem_ros.nodes.common import QOS_STEPS_OUT
from mcem_ros.nodes.recorder import parse_topic, topic_qos

from helpers import assert_episodes_equal, record_publishers, synthetic_episodes
from conftest import wait_for


def test_records_fleet_topics_and_closes_on_sigint(processes, rclpy_context, tmp_path):
    eps = synthetic_episodes(5, seed=11, worker="/w0")
    recs = list(records_for(eps, namespace="/w0"))
    node = rclpy.create_node("learner", context=rclpy_context)
    pubs = record_publishers(node, recs)
    state_pub = node.create_publisher(StateVector, "/w0/state", qos_profile_sensor_data)
    # every policy is published before the recorder exists: it must get them as a late joiner
    for topic, msgtype, data, _ in recs:
        if topic.endswith("/policy"):
            pubs[topic].publish(deserialize_message(data, python_class(msgtype)))

    bag = tmp_path / "run_bag"
    proc = processes.python("-m", "mcem_ros.nodes.recorder", "--ros-args",
                            "-p", f"bag_dir:={bag}", "-p", "namespaces:=[/w0]")
    wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
             and state_pub.get_subscription_count() > 0, 30, "recorder subscriptions")
    for topic, msgtype, data, _ in recs:
        if not topic.endswith("/policy"):
            pubs[topic].publish(deserialize_message(data, python_class(msgtype)))
    state_pub.publish(StateVector(x=[1.0, 2.0]))
    for p in pubs.values():
        assert p.wait_for_all_acked(Duration(seconds=10))
    assert processes.stop(proc, signal.SIGINT) == 0, proc.stdout.read()
    out = proc.stdout.read()
    assert "closed" in out, out
    assert (bag / "metadata.yaml").is_file()
    b = open_bag(bag)
    assert not b.truncated and "/w0/state" in b.topics and "/w0/joint_states" in b.topics
    assert "/stats" in b.topics and "/w0/stats" not in b.topics  # the learner's, unprefixed
    rec = reconstruct(bag)
    assert rec.skipped == []
    assert_episodes_equal(rec.episodes, eps)


def test_topic_parameters_and_qos():
    assert parse_topic("steps") == ("steps", "mcem_msgs/msg/Step")
    assert parse_topic("clock:rosgraph_msgs/msg/Clock") == ("clock", "rosgraph_msgs/msg/Clock")
    with pytest.raises(ValueError, match="topics"):
        parse_topic("nonsense")
    assert topic_qos("policy").durability == QoSDurabilityPolicy.TRANSIENT_LOCAL
    assert topic_qos("state").reliability == QoSReliabilityPolicy.BEST_EFFORT
    assert topic_qos("steps").reliability == QoSReliabilityPolicy.RELIABLE


def test_existing_bag_dir_is_refused(processes, tmp_path):
    (tmp_path / "taken").mkdir()
    proc = processes.python("-m", "mcem_ros.nodes.recorder", "--ros-args",
                            "-p", f"bag_dir:={tmp_path / 'taken'}")
    proc.wait(30)
    out = proc.stdout.read()
    assert proc.returncode != 0 and "exists" in out, out


def test_close_writes_every_queued_message_and_is_idempotent(rclpy_context, tmp_path):
    """Messages received but not yet taken by an executor are written by close()."""
    from rclpy.parameter import Parameter

    from mcem_msgs.msg import Step
    from mcem_ros.nodes.recorder import Recorder

    rec = Recorder(context=rclpy_context, parameter_overrides=[
        Parameter("bag_dir", value=str(tmp_path / "b")), Parameter("topics", value=["steps"]),
        Parameter("compression", value="lz4"), Parameter("task", value="helicopter")])
    node = rclpy.create_node("drain_test_publisher", context=rclpy_context)
    pub = node.create_publisher(Step, "/steps", QOS_STEPS_OUT)  # the controller's QoS
    wait_for(lambda: pub.get_subscription_count() > 0, 30, "recorder subscription")
    for t in range(300):
        pub.publish(Step(episode_id=7, t=t, x=[float(t)]))
    assert pub.wait_for_all_acked(Duration(seconds=10))  # all in the recorder's reader queue
    assert rec.counts["/steps"] == 0  # nothing spun: every message is still queued
    rec.close()
    rec.close()
    assert rec.drained == 300 and rec.counts["/steps"] == 300 and rec.writer.closed
    b = open_bag(tmp_path / "b")
    assert not b.truncated
    from mcem_ros.bag.reader import decode
    assert [decode(m).t for m in b.messages()] == list(range(300))
    from mcem_ros.bag.reader import bag_task
    assert bag_task(tmp_path / "b") == "helicopter"  # `mcem offline` refuses a config of another task
    rec.destroy_node()
    node.destroy_node()


def test_bad_compression_is_refused(rclpy_context, tmp_path):
    from rclpy.parameter import Parameter

    from mcem_ros.nodes.common import ParameterError
    from mcem_ros.nodes.recorder import Recorder

    with pytest.raises(ParameterError, match=r"compression.*zstd, lz4, none"):
        Recorder(context=rclpy_context, parameter_overrides=[
            Parameter("bag_dir", value=str(tmp_path / "b")), Parameter("compression", value="gzip")])
    assert not (tmp_path / "b").exists()


def test_close_from_a_signal_handler_during_a_write_waits_for_the_write(rclpy_context, tmp_path):
    """A handler that interrupts a write and calls close(): the bag closes after that write."""
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from mcem_msgs.msg import Step
    from mcem_ros.nodes.recorder import Recorder

    rec = Recorder(context=rclpy_context, parameter_overrides=[
        Parameter("bag_dir", value=str(tmp_path / "b")), Parameter("topics", value=["steps"])])
    seen = []
    previous = signal.signal(signal.SIGUSR1, lambda *_: (rec.close(), seen.append(rec.writer.closed)))
    write = rec.writer.write

    def write_interrupted(*args):  # the real write, with the signal arriving as it starts
        signal.raise_signal(signal.SIGUSR1)
        return write(*args)
    rec.writer.write = write_interrupted
    try:
        rec._write("/steps", "mcem_msgs/msg/Step", serialize_message(Step(t=3)))
    finally:
        signal.signal(signal.SIGUSR1, previous)
    assert seen == [False] and rec.writer.closed  # deferred, then closed after the write
    assert (tmp_path / "b" / "metadata.yaml").is_file()
    from mcem_ros.bag.reader import decode
    assert [decode(m).t for m in open_bag(tmp_path / "b").messages()] == [3]
    rec.close()
    rec.destroy_node()


def test_what_was_published_before_the_recorder_matched_is_recorded_and_volatile_publishers_too(
        rclpy_context, tmp_path):
    """Steps published before the recorder's subscription matched come from the publisher's
    backlog; a driver's volatile `reward` publisher is recorded too (without backlog)."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from mcem_msgs.msg import Reward, Step
    from mcem_ros.bag.reader import decode
    from mcem_ros.nodes.recorder import Recorder

    node = rclpy.create_node("backlog_test_publisher", context=rclpy_context)
    steps = node.create_publisher(Step, "/steps", QOS_STEPS_OUT)
    for t in range(50):  # nobody subscribes yet
        steps.publish(Step(episode_id=3, t=t, x=[float(t)]))
    rewards = node.create_publisher(Reward, "/reward", QoSProfile(depth=100, reliability=QoSReliabilityPolicy.RELIABLE))
    rec = Recorder(context=rclpy_context, parameter_overrides=[
        Parameter("bag_dir", value=str(tmp_path / "b")), Parameter("topics", value=["steps", "reward"])])
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(rec)
    spin = lambda: ex.spin_once(timeout_sec=0.05)  # noqa: E731
    wait_for(lambda: rec.counts["/steps"] == 50, 30, "the 50 earlier steps", spin)
    wait_for(lambda: rewards.get_subscription_count() > 0, 30, "a subscription the volatile reward matches", spin)
    for t in range(20):
        rewards.publish(Reward(reward=float(t)))
    wait_for(lambda: rec.counts["/reward"] == 20, 30, "the volatile publisher's rewards", spin)
    ex.remove_node(rec)
    rec.close()
    got = [decode(m) for m in open_bag(tmp_path / "b").messages()]
    assert [m.t for m in got if hasattr(m, "t")] == list(range(50))
    assert [m.reward for m in got if hasattr(m, "reward")] == [float(t) for t in range(20)]
    rec.destroy_node()
    node.destroy_node()


def test_acknowledges_each_episode_once_the_bag_holds_all_of_it(processes, rclpy_context, tmp_path):
    """`recorded` carries an episode's END once its policy, steps, rewards and END are in the
    bag's file; an episode whose last reward has not come is not acknowledged until it comes."""
    from mcem_msgs.msg import EpisodeEvent
    from mcem_ros.nodes.common import QOS_STEPS

    eps = synthetic_episodes(4, seed=12, worker="/w0")
    recs = list(records_for(eps, namespace="/w0"))
    held = [r for r in recs if r[0] == "/w0/reward"][-1]  # the last reward of the last episode
    node = rclpy.create_node("learner", context=rclpy_context)
    pubs = record_publishers(node, recs)
    acks = []
    node.create_subscription(EpisodeEvent, "/w0/recorded", acks.append, QOS_STEPS)
    ex = rclpy.executors.SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    spin = lambda: ex.spin_once(timeout_sec=0.02)  # noqa: E731
    bag = tmp_path / "b"
    proc = processes.python("-m", "mcem_ros.nodes.recorder", "--ros-args", "-p", f"bag_dir:={bag}",
                            "-p", "namespaces:=[/w0]")
    wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
             and node.count_publishers("/w0/recorded") > 0, 30, "recorder subscriptions", spin)
    for topic, msgtype, data, _ in recs:
        if (topic, data) != (held[0], held[2]):
            pubs[topic].publish(deserialize_message(data, python_class(msgtype)))
    wait_for(lambda: len(acks) >= 3, 30, "the acknowledgments of the complete episodes", spin)
    assert [(m.episode_id, m.event, m.steps) for m in acks] == [
        (e.episode_id, EpisodeEvent.END, e.length) for e in eps[:3]]
    # each acknowledged episode is in the file already (the recorder is still running)
    got = reconstruct(bag)
    assert {e.episode_id for e in got.episodes} >= {m.episode_id for m in acks}
    assert eps[3].episode_id not in {m.episode_id for m in acks}
    pubs[held[0]].publish(deserialize_message(held[2], python_class(held[1])))
    wait_for(lambda: len(acks) == 4, 30, "the acknowledgment of the last episode", spin)
    assert acks[3].episode_id == eps[3].episode_id
    assert processes.stop(proc, signal.SIGINT) == 0
    assert_episodes_equal(reconstruct(bag).episodes, eps)
    ex.shutdown()
    node.destroy_node()


def test_records_assignments_only_from_the_runs_learner(rclpy_context, tmp_path):
    """`policy` and `assignments` of another node (the run id copied, theta inside the bounds)
    are not written to the bag; the learner's are, those it published before the recorder
    started too."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from mcem_msgs.msg import PolicyParams
    from mcem_ros.bag.reader import decode
    from mcem_ros.nodes.common import QOS_LATCHED
    from mcem_ros.nodes.recorder import Recorder

    learner = rclpy.create_node("learner", context=rclpy_context)
    intruder = rclpy.create_node("intruder", context=rclpy_context)
    pubs = {n: (n.create_publisher(PolicyParams, "/policy", QOS_LATCHED),
                n.create_publisher(PolicyParams, "/assignments", QOS_STEPS_OUT)) for n in (learner, intruder)}
    sent = {learner: 0, intruder: 0}

    def publish(n, eid: int) -> None:
        m = PolicyParams(run_id="runa1", episode_id=eid, horizon=10, theta=[5.0, -1.0], sigma=[0.5, 0.5],
                         block_sizes=[2])
        for p in pubs[n]:
            p.publish(m)
        sent[n] += 1
    publish(learner, 0)  # before the recorder exists: the publishers' backlog
    rec = Recorder(context=rclpy_context, parameter_overrides=[
        Parameter("bag_dir", value=str(tmp_path / "b")), Parameter("topics", value=["policy", "assignments"]),
        Parameter("run_id", value="runa1")])
    ex = SingleThreadedExecutor(context=rclpy_context)
    for n in (rec, learner, intruder):
        ex.add_node(n)
    spin = lambda: ex.spin_once(timeout_sec=0.05)  # noqa: E731
    wait_for(lambda: all(p.get_subscription_count() > 0 for ps in pubs.values() for p in ps), 30,
             "the recorder's subscriptions", spin)
    for eid in (1, 2):
        publish(intruder, 900 + eid)
        publish(learner, eid)
    wait_for(lambda: rec.counts["/assignments"] == 3 and rec.counts["/policy"] >= 1
             and rec.sources["/assignments"].refused >= 2, 30, "the learner's assignments", spin)
    ex.remove_node(rec)
    rec.close()
    got = [(m.topic, decode(m).episode_id) for m in open_bag(tmp_path / "b").messages()]
    assert sorted(e for t, e in got if t == "/assignments") == [0, 1, 2]
    assert {e for t, e in got if t == "/policy"} <= {0, 1, 2}
    rec.destroy_node()
    learner.destroy_node()
    intruder.destroy_node()
