"""recorder: subscribes to the contract topics (serialized, no decoding) and writes an MCAP bag.

Parameters:
  topics      (string[]) relative topic names; default: state command steps reward episode
              policy stats imu joint_states. An entry "name:pkg/msg/Type" records another type.
  namespaces  (string[]) worker namespaces for fleets, e.g. [/w0, /w1]; each topic is recorded
              under each namespace, except the learner's `stats` (recorded in the node's own
              namespace). Empty: the node's own namespace.
  bag_dir     (string) new bag folder; default bags/<YYYYmmdd-HHMMSS>. Never overwritten.
  chunk_kib   (int, 4..1024) MCAP chunk size (uncompressed); a crash loses at most one chunk.
  flush_period (double, 0.05..60 s) a non-empty chunk older than this is written.
  compression (string) chunk compression: zstd (default), lz4 or none.
Log times are wall-clock receive times (ns); episode joins use the header stamps.

Per worker namespace it publishes ``recorded``: the END event of each episode, once the episode
is complete in the bag (its policy, steps, a reward per step and its END written, the chunk
flushed to the file; :mod:`mcem_ros.control.recorded`). A learner with ``wait_recorded`` uses an
episode only after that acknowledgment.

close() (on Ctrl-C, SIGTERM, executor shutdown or normal end) first takes every message still
queued in the subscriptions and writes it, then the last chunk, the summary and metadata.yaml.
It is idempotent and safe from a signal handler: called while a message is being written (the
handler interrupted the write), it closes the bag as soon as that write has finished.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

from mcem_msgs.msg import EpisodeEvent
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from rclpy.subscription import Subscription

from mcem_ros.bag.errors import BagExistsError
from mcem_ros.bag.types import TOPIC_TYPES, python_class
from mcem_ros.bag.writer import COMPRESSIONS, BagWriter
from mcem_ros.control.assembly import StepRecord
from mcem_ros.control.recorded import RecordedEpisodes
from mcem_ros.control.source import LearnerSource, check_learner_name
from mcem_ros.core.params import Field, Table
from mcem_ros.interfaces.cdr import peek_run_id, peek_stamp
from mcem_ros.interfaces.msgs import message_from_bytes, policy_from_msg, reward_from_bytes, step_from_bytes
from mcem_ros.nodes.common import (
    QOS_STEPS,
    QOS_STEPS_OUT,
    BaseNode,
    ParameterError,
    TakenSubscription,
    declare_fields,
    publisher,
    qos_events,
    run_node,
    run_scope,
    topic_publishers,
)

DEFAULT_TOPICS = ("state", "command", "steps", "reward", "episode", "policy", "assignments", "stats",
                  "imu", "joint_states")
#: best effort subscriptions match both best-effort (sensor data) and reliable publishers
_BEST_EFFORT = {"state", "imu", "joint_states"}
#: transient_local: the latest policy of a publisher that started earlier is recorded too
_LATCHED = {"policy"}
#: the learner's assignments: recorded only from the run's learner (parameter ``learner``)
ASSIGNMENT_TOPICS = {"policy", "assignments"}
#: assignments held at most while the graph does not know their publisher yet
HELD_ASSIGNMENTS = 10000
#: assignments are taken from their subscriptions this often [s]
TAKE_PERIOD = 0.05
#: published by the learner in its own namespace, not per worker: recorded once, unprefixed
LEARNER_TOPICS = {"stats"}


#: transient local with a deep history: what was published before the recorder's subscription
#: matched the publisher is recorded too. The learner's `assignments` log holds every assignment
#: (the latched `policy` keeps only the latest one, which a recorder that lags behind can miss);
#: the controller's `steps` and `episode` and the sim's or reward node's `reward` keep their last
#: 5000, so that the first steps of a worker whose topics match late are not lost. A volatile
#: publisher (e.g. a driver's own `reward`) cannot serve such a subscription: the recorder then
#: subscribes that topic volatile (see Recorder._without_backlog).
_BACKLOG = {"assignments", "steps", "episode", "reward"}


def topic_qos(name: str) -> QoSProfile:
    """QoS the recorder subscribes ``name`` with (compatible with the contract publishers)."""
    if name in _BACKLOG:
        return QOS_STEPS_OUT  # the publishers' own: reliable, transient local, depth 5000
    if name in _LATCHED:
        return QoSProfile(depth=100, reliability=QoSReliabilityPolicy.RELIABLE,
                          durability=QoSDurabilityPolicy.TRANSIENT_LOCAL,
                          history=QoSHistoryPolicy.KEEP_LAST)
    if name in _BEST_EFFORT:
        return QoSProfile(depth=200, reliability=QoSReliabilityPolicy.BEST_EFFORT,
                          history=QoSHistoryPolicy.KEEP_LAST)
    return QOS_STEPS  # reliable, volatile, depth 5000


def parse_topic(entry: str) -> tuple[str, str]:
    """'steps' -> ('steps', 'mcem_msgs/msg/Step'); 'x:pkg/msg/T' -> ('x', 'pkg/msg/T')."""
    name, sep, msgtype = entry.partition(":")
    name = name.strip()
    if not name:
        raise ParameterError(f"recorder: parameter 'topics' has an empty entry {entry!r}")
    if not sep:
        if name.rsplit("/", 1)[-1] not in TOPIC_TYPES:
            raise ParameterError(
                f"recorder: parameter 'topics' entry {entry!r} has no known type; allowed names "
                f"{', '.join(TOPIC_TYPES)} or 'name:pkg/msg/Type'")
        msgtype = TOPIC_TYPES[name.rsplit("/", 1)[-1]]
    return name, msgtype.strip()


def default_bag_dir(root: Path = Path("bags")) -> Path:
    """bags/<YYYYmmdd-HHMMSS>, with a suffix if that folder exists."""
    base = root / time.strftime("%Y%m%d-%H%M%S")
    path, k = base, 1
    while path.exists():
        path, k = Path(f"{base}_{k}"), k + 1
    return path


def _join(ns: str, name: str) -> str:
    if name.startswith("/"):
        return name
    ns = "/" + ns.strip("/") if ns.strip("/") else ""
    return f"{ns}/{name}"


#: the recorder's parameters
PARAMETERS: Table = (
    Field("topics", "str_list", list(DEFAULT_TOPICS), "relative topic names (or name:pkg/msg/Type)"),
    Field("namespaces", "str_list", [""], "worker namespaces; empty: this node's namespace"),
    Field("bag_dir", "str", "", "new bag folder; empty: bags/<timestamp>"),
    Field("task", "str", "", "task of the run (written to the bag's metadata.yaml, custom_data.task: "
          "`mcem offline` refuses a config of another task)"),
    Field("learner", "str", "/learner", "fully qualified name of the run's learner: `policy` and "
          "`assignments` are recorded only from its endpoints ('' = from any publisher)"),
    Field("run_id", "str", "", "record only this run's mcem_msgs messages ('' = every run; bags keep "
          "runs apart by the run id of each message)"),
    Field("chunk_kib", "int", 128, "MCAP chunk size in KiB", 4, 1024),
    Field("flush_period", "float", 1.0, "seconds before a pending chunk is written", 0.05, 60.0),
    Field("compression", "str", "zstd", "MCAP chunk compression", choices=tuple(COMPRESSIONS)),
)


class Recorder(BaseNode):
    """Records serialized messages of the configured topics into one MCAP bag."""

    def __init__(self, **kw) -> None:
        super().__init__("recorder", **kw)
        p = declare_fields(self, PARAMETERS)
        topics, namespaces, bag_dir = p.topics, p.namespaces or [""], p.bag_dir
        try:
            check_learner_name(p.learner)
        except ValueError as exc:
            raise ParameterError(f"recorder: parameter {exc}") from None
        self.learner = p.learner
        #: topic -> who may publish it (policy, assignments: only the run's learner)
        self.sources: dict[str, LearnerSource[bytes]] = {}
        self.taken: dict[str, TakenSubscription] = {}  #: assignment topic -> its subscription
        self.scope = run_scope(self, p.run_id)
        chunk_kib, period, compression = p.chunk_kib, p.flush_period, p.compression
        entries = [parse_topic(t) for t in topics]
        for _, msgtype in entries:
            try:
                python_class(msgtype)
            except ValueError as err:
                raise ParameterError(f"recorder: parameter 'topics': {err}") from None
        own = self.get_namespace()
        path = Path(bag_dir) if bag_dir else default_bag_dir()
        try:
            self.writer = BagWriter(path, chunk_bytes=int(chunk_kib) * 1024,
                                    flush_period_s=float(period), compression=compression,
                                    custom_data={"recorder_namespace": own,
                                                 **({"task": p.task} if p.task else {})})
        except BagExistsError as err:
            raise ParameterError(f"recorder: parameter 'bag_dir' = {str(path)!r}: {err}") from None
        self.bag_dir = path
        self.drained = 0
        self._lock = threading.RLock()
        self._busy = 0
        self._close_requested = False
        self._subs: list[tuple[Subscription, str, str]] = []
        self._volatile: list[str] = []  #: backlog topics with a volatile publisher, to resubscribe
        self.topics: dict[str, str] = {}
        self.recorded = RecordedEpisodes()
        self._acks: dict[str, Any] = {}  #: worker (topic namespace) -> its `recorded` publisher
        for ns in namespaces:
            for name, msgtype in entries:
                full = _join(own if not ns or name in LEARNER_TOPICS else ns, name)
                if full in self.topics:
                    continue
                self.topics[full] = msgtype
                self.writer.add_topic(full, msgtype)
                self._subs.append((self._subscribe(full, msgtype, topic_qos(name.rsplit("/", 1)[-1])),
                                   full, msgtype))
            worker = _join(own if not ns else ns, "episode").rpartition("/")[0]
            if _join(worker, "episode") in self.topics and worker not in self._acks:
                self._acks[worker] = publisher(self, EpisodeEvent, _join(worker, "recorded"), QOS_STEPS_OUT)
        self._timer = self.create_timer(min(float(period), 0.5), self._flush_if_due)
        if self.taken:
            self.create_timer(TAKE_PERIOD, self._take_assignments)
        self.get_logger().info(f"recording {len(self.topics)} topics to {path} "
                               f"({compression} chunks of {chunk_kib} KiB)")

    def _subscribe(self, topic: str, msgtype: str, qos: QoSProfile) -> Subscription:
        """A raw subscription of ``topic``; a transient-local one takes a volatile publisher as
        the cue to resubscribe; other incompatible QoS is reported (:func:`qos_events`)."""
        def volatile(info: Any) -> bool:
            durability = "DURABILITY" in getattr(info.last_policy_kind, "name", str(info.last_policy_kind))
            if durability and qos.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL:
                self._volatile.append(topic)
                return True
            return False
        sub = self.create_subscription(python_class(msgtype), topic, self._callback(topic, msgtype), qos,
                                       raw=True, event_callbacks=qos_events(self, topic, qos, False, volatile))
        self._judged(sub, topic)
        return sub

    def _without_backlog(self) -> None:
        """Subscribe again, volatile, each backlog topic that a volatile publisher could not match
        (a volatile subscription matches both kinds of publisher)."""
        while self._volatile:
            topic = self._volatile.pop()
            for k, (sub, name, msgtype) in enumerate(self._subs):
                if name == topic and sub.qos_profile.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL:
                    self.get_logger().warning(f"{topic}: a publisher is volatile; recording it without "
                                              "the publishers' backlog")
                    if topic in self.taken:
                        self.taken.pop(topic).restore()
                    self._subs[k] = (self._subscribe(topic, msgtype, QOS_STEPS), topic, msgtype)
                    self.destroy_subscription(sub)

    def _callback(self, topic: str, msgtype: str) -> Callable[[bytes], None]:
        """The subscription callback of ``topic``: one serialized message -> the bag."""
        def cb(data: bytes) -> None:
            self._write(topic, msgtype, data)
        return cb

    def _judged(self, sub: Subscription, topic: str) -> None:
        """``sub`` (an assignment topic) is taken by :meth:`_take_assignments`, with each
        message's publisher, which must be the run's learner (:class:`LearnerSource`)."""
        if not self.learner or topic.rpartition("/")[2] not in ASSIGNMENT_TOPICS:
            return
        self.taken[topic] = TakenSubscription(self, sub)
        self.sources.setdefault(topic, LearnerSource(self.learner, topic, keep=HELD_ASSIGNMENTS,
                                                     ours=self._run_ids_match if self.scope.own else None))

    def _take_assignments(self) -> None:
        """The assignments waiting in their subscriptions, and those held until the graph knows
        their publisher: recorded when the run's learner published them."""
        for topic, taken in list(self.taken.items()):
            source, graph = self.sources[topic], partial(topic_publishers, self, topic)
            for data, info in taken.take():
                self._taken(topic, source.offer(info.get("publisher_gid"), data, time.monotonic(), graph))
            if source.held:
                self._taken(topic, source.poll(time.monotonic(), graph))

    def _taken(self, topic: str, judged: tuple[list[bytes], list[str]]) -> None:
        taken, lines = judged
        for line in lines:
            self.get_logger().warning(line)
        for data in taken:
            self._write(topic, self.topics[topic], data)

    def _write(self, topic: str, msgtype: str, data: bytes) -> None:
        """Write one message (log time: now); a close() requested meanwhile runs right after.

        Messages of another learning run (their run_id) are not recorded when ``run_id`` is set.
        """
        if not self._of_this_run(topic, msgtype, data):
            return
        with self._lock:
            if self.writer.closed:
                return
            self._busy += 1
            try:
                self.writer.write(topic, msgtype, data, time.time_ns())
                self._track(topic, data)
            finally:
                self._busy -= 1
                if self._close_requested and not self._busy:
                    self.close()

    def _track(self, topic: str, data: bytes) -> None:
        """Follow the episodes of a worker's topics; acknowledge those now complete in the bag."""
        worker, _, name = topic.rpartition("/")
        if worker not in self._acks:
            return
        rec = self.recorded
        if name == "steps":
            f = step_from_bytes(data)
            rec.step(worker, f.episode_id, StepRecord(f.t, f.stamp_ns, f.x, f.phi, f.eps, f.u_raw,
                                                      f.u_applied))
        elif name == "reward":
            r = reward_from_bytes(data)
            rec.reward(worker, r.stamp_ns, r.reward, r.native)
        elif name in ("policy", "assignments"):
            rec.policy(worker, policy_from_msg(message_from_bytes(data, "PolicyParams")))
        elif name == "episode":
            m = message_from_bytes(data, "EpisodeEvent")
            if m.event == EpisodeEvent.START:
                return
            rec.end(worker, int(m.episode_id), int(m.steps), bool(m.terminal),
                    m.event == EpisodeEvent.ABORT, m.reason, time.monotonic(), data)
        else:
            return
        if rec.waiting:
            self._acknowledge()

    def _acknowledge(self) -> None:
        """Flush the chunk, then publish the END of every episode now complete in the bag."""
        done = self.recorded.poll(time.monotonic())
        if not done:
            return
        self.writer.flush()  # in the file before anyone counts on it
        for worker, _, end in done:
            self._acks[worker].publish(end)

    def _flush_if_due(self) -> None:
        self._without_backlog()
        with self._lock:
            if self._busy or self.writer.closed:
                return
            self._busy += 1
            try:
                self._acknowledge()  # and forget episodes that stay incomplete
                self.writer.flush_if_due()
            finally:
                self._busy -= 1
                if self._close_requested and not self._busy:
                    self.close()

    def _run_ids_match(self, data: bytes) -> bool:
        """Whether an assignment (CDR bytes) may be of this run: its run id or none (judged by
        its publisher); another run's is not."""
        return (peek_run_id(data) or "") in ("", self.scope.own)

    def _of_this_run(self, topic: str, msgtype: str, data: bytes) -> bool:
        """False for an mcem_msgs message of another learning run (when ``run_id`` is set)."""
        return not msgtype.startswith("mcem_msgs/") or self.scope.accepts(peek_run_id(data) or "", topic,
                                                                          peek_stamp(data) or 0)

    def drain(self) -> int:
        """Take and write every message still queued in the subscriptions; returns the count.

        At most twice the history depth per subscription, so a publisher that keeps publishing
        cannot hold the close up.
        """
        n = 0
        for sub, topic, msgtype in self._subs:
            for _ in range(2 * max(int(sub.qos_profile.depth), 1)):
                try:
                    with sub.handle:
                        taken = sub.handle.take_message(sub.msg_type, sub.raw)
                except Exception:  # destroyed subscription or context already shut down
                    break
                if taken is None:
                    break
                datas = [taken[0]]
                source = self.sources.get(topic)
                if source is not None:  # an assignment: only the run's learner's
                    info = taken[1] if isinstance(taken[1], dict) else {}
                    datas, _ = source.offer(info.get("publisher_gid"), taken[0], time.monotonic(),
                                            partial(topic_publishers, self, topic))
                for data in datas:
                    if self._of_this_run(topic, msgtype, data):
                        self.writer.write(topic, msgtype, data, time.time_ns())
                        n += 1
        return n

    def destroy_node(self) -> None:
        for taken in getattr(self, "taken", {}).values():
            taken.restore()
        super().destroy_node()

    @property
    def counts(self) -> dict[str, int]:
        """Messages recorded per topic."""
        return self.writer.counts

    def close(self) -> None:
        """Drain the subscriptions, write the last chunk, the summary and metadata.yaml.

        Idempotent. From a signal handler that interrupted a write (same thread), the close is
        deferred to the end of that write; another thread waits for the write to finish.
        """
        if not hasattr(self, "writer"):
            return  # the constructor failed before the bag existed
        with self._lock:
            if self.writer.closed:
                return
            if self._busy:
                self._close_requested = True
                return
            self._busy += 1
            try:
                self.drained += self.drain()
                self.writer.close()
            finally:
                self._busy -= 1
                self._close_requested = False
        self.get_logger().info(
            f"closed {self.bag_dir}: {sum(self.writer.counts.values())} messages "
            f"({self.drained} taken from the queues at close)")


def main(argv: list[str] | None = None) -> int:
    """Spin the recorder until Ctrl-C / shutdown, then close the bag cleanly."""
    return run_node(Recorder, "recorder", "record the mcem_ros topics to a rosbag2 MCAP bag", argv)


if __name__ == "__main__":
    raise SystemExit(main())
