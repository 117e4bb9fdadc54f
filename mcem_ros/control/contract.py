"""The driver contract of docs/robot.md as data: what each item asks of a driver, how to fix a
driver that breaks it, and when two QoS profiles match (DDS's request-offered rules), on plain
values without ROS.

`mcem check-driver` (:mod:`mcem_ros.control.preflight`), the learner's no-progress stop
(:class:`mcem_ros.control.dispatch.Dispatcher`) and the nodes' incompatible-QoS reports all take
their wording from here, so that a driver author reads the same fix wherever a problem shows.
"""
from __future__ import annotations

import errno
import os
from collections.abc import Sequence
from dataclasses import dataclass

#: where the contract is written down
DOC = "docs/robot.md"
#: the preflight a user runs against a driver
CHECK = "run `mcem check-driver CONFIG`"


@dataclass(frozen=True)
class Item:
    """One contract item: its short name, what it asks and how to fix a driver that breaks it."""

    key: str
    asks: str
    fix: str


ITEMS: dict[str, Item] = {i.key: i for i in (
    Item("reset", "`reset` answers within reset_timeout with success: true and the first state",
         "serve `reset` (mcem_msgs/srv/ResetEpisode), bring the system to its start state and "
         "return success: true with that state; answer within the controller's reset_timeout"),
    Item("lockstep", "a new `state` after each `command` (mode lockstep)",
         "publish one new state after applying each command; subscribe `command` reliable and "
         "volatile"),
    Item("rate", "`state` at the controller's rate_hz (mode realtime)",
         "publish state at the controller's rate_hz, or set rate_hz to the rate you publish"),
    Item("stamps", "every state has its own header.stamp, increasing",
         "stamp each state with the time it was measured (e.g. the node clock's now()), never 0, "
         "never repeated, never going back"),
    Item("state", "state.x has obs_dim finite values",
         "publish exactly obs_dim finite values in x, or set obs_dim (and features) to what the "
         "driver publishes"),
    Item("reward", "a `reward` with the stamp of every state, the reset state and the terminal "
                   "state included",
         "publish a reward for every state with that state's header.stamp, the reset state "
         "included (a step's reward goes on the state it arrives at, 0 on the reset state), "
         "finite and >= 0 (or set learner.reward_transform: exp, shift or clip, docs/robot.md); "
         "with a shipped task's model, the reward node (mcem_run.reward_node) can compute them"),
    Item("qos", "QoS of `state`, `command` and `reward` compatible with the stack's",
         "publish state and reward reliable (or state best effort, with controller.state_qos: "
         "sensor_data) and subscribe command reliable and volatile, not transient local"),
    Item("terminal", "a terminal state has terminal: true and a reason",
         "set terminal: true with a reason on the state that ends an episode, and publish "
         "nothing new until the next reset"),
)}

#: the learner's no-progress stop: an unusable episode's category -> (what it means, what to do)
PROBLEMS: dict[str, str] = {
    "missing reward for t = 0": "every state, the reset state included, needs a reward with its "
                                "stamp",
    "missing rewards": "every state needs a reward with its stamp; the reward of a step goes on "
                       "the state it arrives at",
    "missing steps": "steps of the controller did not reach the learner: check that the "
                     "controller runs and that nothing else publishes on its topics",
    "stale state": "no new state arrived within the controller's state_timeout after a command: "
                   "the driver must subscribe `command` reliable and volatile and publish a state "
                   "after each command (lockstep) or at rate_hz (realtime); see the controller's "
                   "log for incompatible QoS",
    "reset failed": "the driver's `reset` answered success: false: fix what its message says",
    "reset not answered": "the driver's `reset` service did not answer within reset_timeout, or "
                          "no state with the answer's stamp or later followed it",
    "non-finite state": "the driver published NaN or inf in state.x",
    "state has": "state.x does not have obs_dim values: set obs_dim and features to what the "
                 "driver publishes",
    "state stamp not increasing": "every state needs a new, increasing header.stamp",
    "state of another run": "the driver's states carry another run's run_id: put the run_id of "
                            "the reset request on the states (or leave it empty)",
    "terminal at the reset": "the state a reset starts from must not be terminal: the reset must "
                             "bring the system to a start state from which commands apply",
    "state reused": "states arrive slower than the controller's rate_hz: publish state at rate_hz, "
                    "or set controller.rate_hz to the rate the driver publishes",
    "rejected": "the learner refused the episode (see the reason)",
    "worker lost": "a worker's nodes went away mid-episode",
    "not recorded": "the recorder did not acknowledge the episodes within learner.recorded_timeout: "
                    "see the recorder's log (disk full or slow?)",
}


#: the causes that a change of the config may fix (learner.reward_transform, obs_dim, rate_hz):
#: `mcem run --resume` keeps the run's config, so that fix needs a new run
CONFIG_CAUSES = ("rejected", "state has", "state reused")
#: what a stop line of such a cause says (and `mcem run` looks for)
CONFIG_FIX = "a fix in the config needs a new run"


def problem_hint(category: str) -> str:
    """What to check for an unusable episode of ``category`` (a key of :data:`PROBLEMS`)."""
    base = PROBLEMS.get(category, "see the learner's and the controller's log")
    tail = f"; {CONFIG_FIX}" if category in CONFIG_CAUSES else ""
    return f"{base} ({DOC}); {CHECK}{tail}"


#: what an OSError of a full disk (or of a full quota) carries
FULL_DISK = (errno.ENOSPC, errno.EDQUOT)


def write_failure_line(exc: OSError, what: str) -> str:
    """The one line of a run that could not write ``what`` (a file of its run folder or bag):
    the folder, and for a full disk that it is full, without the stack; what was written before
    is kept (every file is replaced atomically), so the run goes on by a resume after the fix."""
    name = str(exc.filename or what)
    folder = os.path.dirname(os.path.abspath(name))
    why = exc.strerror or str(exc)
    if exc.errno in FULL_DISK:
        return f"the disk of {folder} is full ({why}, writing {name}): free space on it"
    return f"{name} cannot be written ({why}): make {folder} writable"


def resume_advice(status: str, out: str) -> str:
    """How to go on after a run stopped with ``status``: resume it after a fix of the driver;
    start a new run after a fix of the config (the resume keeps the run's config)."""
    resume = f"`mcem run --resume {out}`"
    if CONFIG_FIX in status:
        return (f"after a fix of the driver, continue with {resume}; after a fix of the config, start a "
                f"new run (the resume keeps the run's config)")
    return f"after the fix, continue with {resume}"


# -- QoS ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Qos:
    """The QoS policies that decide whether a publisher and a subscription match (DDS's
    request-offered rules): reliability 'reliable' | 'best_effort', durability 'volatile' |
    'transient_local', deadline and liveliness lease [s, inf = none], liveliness 'automatic' |
    'manual_by_topic'. History and depth never prevent a match."""

    reliability: str = "reliable"
    durability: str = "volatile"
    deadline: float = float("inf")
    liveliness: str = "automatic"
    lease: float = float("inf")

    def describe(self) -> str:
        return f"{self.reliability.replace('_', ' ')}, {self.durability.replace('_', ' ')}"


_LIVELINESS_ORDER = {"automatic": 0, "manual_by_topic": 1}


def qos_mismatch(offered: Qos, requested: Qos) -> str | None:
    """Why a publisher offering ``offered`` never reaches a subscription requesting
    ``requested`` (the first policy that fails, e.g. 'durability: the subscription requests
    transient local, the publisher offers volatile'), or None when they match."""
    if requested.reliability == "reliable" and offered.reliability != "reliable":
        return (f"reliability: the subscription requests reliable, the publisher offers "
                f"{offered.reliability.replace('_', ' ')}")
    if requested.durability == "transient_local" and offered.durability != "transient_local":
        return (f"durability: the subscription requests transient local, the publisher offers "
                f"{offered.durability.replace('_', ' ')}")
    if offered.deadline > requested.deadline:
        return (f"deadline: the subscription requests {requested.deadline:g} s, the publisher "
                f"offers {offered.deadline:g} s")
    if _LIVELINESS_ORDER.get(offered.liveliness, 0) < _LIVELINESS_ORDER.get(requested.liveliness, 0):
        return (f"liveliness: the subscription requests {requested.liveliness}, the publisher "
                f"offers {offered.liveliness}")
    if offered.lease > requested.lease:
        return (f"liveliness lease: the subscription requests {requested.lease:g} s, the "
                f"publisher offers {offered.lease:g} s")
    return None


def incompatible_qos_line(topic: str, publisher: bool, ours: Qos,
                          others: Sequence[tuple[str, Qos]], policy: str) -> str:
    """The one line a node logs when DDS reports an incompatible QoS on its ``topic``: the
    other node, the policy that fails with both values, and what to change. ``publisher``: this
    node publishes ``topic``; ``others``: (node name, QoS) of the endpoints on the other side
    (from the ROS graph); ``policy``: the policy DDS names (used when none of ``others`` is
    found incompatible, e.g. when it has left the graph meanwhile)."""
    side = "subscription" if publisher else "publisher"
    why = ""
    for name, q in others:
        fails = qos_mismatch(ours, q) if publisher else qos_mismatch(q, ours)
        if fails:
            who = (f"the {side} of {name}" if "_UNKNOWN_" not in name else  # the graph has no name yet
                   f"a {side} ({q.describe()}) of a node the graph does not name yet")
            why = f"with {who}: {fails}"
            break
    if not why:
        why = f"with a {side} of another node: policy {policy.lower()}"
    fix = (ITEMS["qos"].fix if topic.rsplit("/", 1)[-1] in ("state", "command", "reward")
           else "see the QoS column of")
    return f"incompatible QoS on {topic} {why}; no messages pass between them — {fix} ({DOC})"
