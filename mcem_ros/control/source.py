"""Whose assignments count: only the run's own learner steers a controller or fills a bag.

A controller runs, and a recorder writes, a `policy` (or `assignments`) message only when the
endpoint that published it belongs to the node named ``learner`` (its fully qualified name,
e.g. ``/learner``, the one `mcem run` starts). The middleware tells each message's publisher
(its endpoint GID) and the graph tells which node each publisher of the topic belongs to, so
the rule is, per message from endpoint ``gid``:

- ``learner`` empty: every publisher is taken (no check; a node of one's own launch file);
- ``gid`` is the pinned endpoint (the learner endpoint taken before): taken;
- ``gid`` is not on the graph yet, or its node's name is not known yet (discovery lags behind
  the data): held, judged again on every :meth:`LearnerSource.poll`, refused after ``wait`` s;
- ``gid`` belongs to another node: refused, naming that node;
- a message that is another run's (``ours``: another run id, two runs share the domain)
  is dropped before any of this, so that another run's learner, also named ``learner``, makes
  no claim;
- ``gid`` claims the learner's name while several endpoints claim it, none is pinned, and
  another of them has sent this run's messages too; or while the pinned endpoint is still on
  the graph: held (a learner that died without closing, e.g.
  SIGKILL, stays on the graph until the middleware's lease runs out) and refused after ``wait``;
- otherwise (the one endpoint with the learner's name; the pinned one is gone: the run's learner
  restarted) it is pinned and taken.

Without DDS Security a GID is not a cryptographic identity (docs/security.md): this stops every
ordinary second process, not one that sets out to impersonate the learner's node name.
Refusals are reported per kind, the first at once and then at most every few seconds
(:class:`mcem_ros.control.repeats.Repeats`). No DDS here: the node passes the GID and a function
that lists the topic's publishers.
"""
from __future__ import annotations

import re
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any, Generic, TypeVar

from mcem_ros.control.repeats import Repeats

#: (fully qualified node name, endpoint GID) of one publisher of a topic
Publisher = tuple[str, bytes]
Graph = Callable[[], Sequence[Publisher]]
T = TypeVar("T")

#: how long a message of a publisher the graph does not know yet (or of a second endpoint with
#: the learner's name) is held before it is refused [s]; covers Fast DDS's default lease (20 s)
WAIT = 30.0
#: what the graph names a node it does not know yet
UNKNOWN = "_NODE_NAME_UNKNOWN_"
_NAME = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")

TAKE, HOLD, REFUSE = "take", "hold", "refuse"


def check_learner_name(name: str) -> str:
    """``name`` if it is '' or a fully qualified node name ('/learner', '/ns/learner'), else a
    ValueError naming the parameter."""
    if not isinstance(name, str) or (name and not _NAME.match(name)):
        raise ValueError(f"learner = {name!r}, allowed: the fully qualified name of the run's "
                         "learner node, e.g. '/learner' ('' = take assignments from any publisher)")
    return name


def gid_bytes(gid: Any) -> bytes:
    """An endpoint or publisher GID as bytes (rclpy gives lists of ints, or a dict with 'data')."""
    if isinstance(gid, dict):
        gid = gid.get("data", b"")
    return bytes(int(b) & 0xFF for b in (gid or b""))


def same_gid(a: bytes, b: bytes) -> bool:
    """The middlewares pad GIDs with zeros to their storage size; compare without the padding."""
    return a.rstrip(b"\0") == b.rstrip(b"\0")


class LearnerSource(Generic[T]):
    """Judges the publisher of each message of one topic (see the module docstring).

    ``topic``: for the log lines; ``keep``: how many held messages are kept (the oldest go
    first; a controller needs only the latest assignment, a recorder every one)."""

    def __init__(self, learner: str, topic: str = "policy", *, wait: float = WAIT, keep: int = 1,
                 repeats: Repeats | None = None, ours: Callable[[T], bool] | None = None) -> None:
        self.learner = check_learner_name(learner)
        self.topic = topic
        self.wait = float(wait)
        self.pinned: bytes | None = None  #: the learner endpoint taken so far
        self.held: deque[tuple[bytes, T, float]] = deque(maxlen=max(1, int(keep)))
        self.repeats = repeats or Repeats()
        self.refused = 0  #: messages refused so far
        self.ours = ours  #: whether a message is of this run (None: every message)
        self.senders: set = set()  #: endpoints that sent this run's messages

    def judge(self, gid: bytes, publishers: Sequence[Publisher]) -> tuple[str, str]:
        """(TAKE | HOLD | REFUSE, why) for a message of endpoint ``gid``; a TAKE may pin it."""
        if not self.learner:
            return TAKE, ""
        if self.pinned is not None and same_gid(gid, self.pinned):
            return TAKE, ""
        names = sorted({n for n, g in publishers if same_gid(g, gid)})
        claims = [g for n, g in publishers if n == self.learner]
        if not names or names == [UNKNOWN] or (UNKNOWN in names and self.learner not in names):
            return HOLD, "its publisher is not on the ROS graph yet"
        if self.learner not in names:
            return REFUSE, f"published by {', '.join(names)}, not by the run's learner {self.learner}"
        pinned_on_graph = self.pinned is not None and any(same_gid(g, self.pinned) for g in claims)
        if pinned_on_graph:
            return HOLD, (f"a second endpoint claims to be {self.learner} while the one followed so "
                          "far is still on the ROS graph")
        others = {g.rstrip(b'\0') for g in claims} - {gid.rstrip(b'\0')}
        if others & self.senders:
            return HOLD, f"{len(claims)} endpoints claim to be {self.learner} and send this run's messages"
        restarted = self.pinned is not None
        self.pinned = gid
        return TAKE, (f"following a new {self.learner} endpoint (the run's learner restarted)"
                      if restarted else "")

    def offer(self, gid: Any, item: T, now: float, graph: Graph) -> tuple[list[T], list[str]]:
        """A message ``item`` of endpoint ``gid`` at ``now`` [s]: (the items to take now, in
        order, log lines). Held items that are taken now come first."""
        gid = gid_bytes(gid)
        if self.ours is not None and not self.ours(item):
            return [], []  # another run's (its learner's claim is no concern of this run)
        if not self.learner or (self.pinned is not None and same_gid(gid, self.pinned)):
            return [item], []  # the fast path: no graph query
        self.senders.add(gid.rstrip(b"\0"))
        self.held.append((gid, item, now))
        return self.poll(now, graph)

    def poll(self, now: float, graph: Graph) -> tuple[list[T], list[str]]:
        """Judge the held items again: (items taken, in order; log lines)."""
        if not self.held:
            return [], []
        publishers = list(graph())
        taken: list[T] = []
        lines: list[str] = []
        keep: list[tuple[bytes, T, float]] = []
        for gid, item, since in self.held:
            verdict, why = self.judge(gid, publishers)
            if verdict == TAKE:
                taken.append(item)
                if why:
                    lines.append(f"{self.topic}: {why}")
            elif verdict == HOLD and now - since < self.wait:
                keep.append((gid, item, since))
            else:
                self.refused += 1
                line = self.repeats.line(f"foreign {self.topic}", f"{self.topic} refused: {why}; only the "
                                         f"run's learner {self.learner} is followed", now)
                if line:
                    lines.append(line)
        self.held.clear()
        self.held.extend(keep)
        return taken, lines


__all__ = ["HOLD", "LearnerSource", "Publisher", "REFUSE", "TAKE", "UNKNOWN", "WAIT",
           "check_learner_name", "gid_bytes", "same_gid"]
