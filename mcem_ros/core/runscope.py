"""Run identity: which learning run a node serves, and which messages it acts on (no ROS).

Every mcem_msgs message carries a ``run_id``. A learner creates a random one (and keeps it in its
checkpoint); the nodes of the run act only on messages of that run, so several runs can share a
ROS domain and topic names without corrupting each other. An empty ``run_id`` on a message means
"not scoped to a run" (e.g. a robot driver that knows nothing about runs) and is accepted.
"""
from __future__ import annotations

import re
import uuid
from collections.abc import Callable

_RUN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def new_run_id() -> str:
    """A fresh random run id (12 hex digits)."""
    return uuid.uuid4().hex[:12]


def check_run_id(run_id: str, field: str = "run_id") -> str:
    """``run_id`` if it is '' or 1..64 characters of [A-Za-z0-9_.-], else a ValueError naming ``field``."""
    if not isinstance(run_id, str) or (run_id and not _RUN_ID.match(run_id)):
        raise ValueError(f"{field} = {run_id!r}: allowed '' or 1..64 characters of A-Z a-z 0-9 _ . -")
    return run_id


class RunScope:
    """Decides per message whether a node acts on it; warns once per foreign run.

    ``own``: the run served ('' = not yet known). With ``adopt`` the first non-empty run id
    accepted becomes ``own`` (a controller follows the first learner it hears); without it an
    empty ``own`` accepts every run (a simulator serves whoever resets it).
    """

    def __init__(self, own: str = "", adopt: bool = False,
                 warn: Callable[[str], None] | None = None, since_ns: int = 0) -> None:
        self.own = check_run_id(own)
        #: messages of another run stamped before this [ns, wall clock] are what a transient-local
        #: publisher (e.g. a driver's `reward`) keeps of runs that have ended: ignored without a
        #: warning that another run shares the domain
        self.since_ns = int(since_ns)
        self.earlier = 0  #: such messages ignored
        self.adopt = bool(adopt)
        self.warn = warn
        self.foreign: set[str] = set()  #: run ids seen and ignored
        self.ignored = 0  #: messages ignored
        self.invalid = False  #: a message with an invalid run id was seen (and ignored)

    def accepts(self, run_id: str, what: str = "message", stamp_ns: int = 0) -> bool:
        """True when a message of ``run_id`` belongs to this node's run (never one whose run id
        is not a valid one: it is ignored, with one warning). ``stamp_ns``: the message's stamp,
        for telling a kept message of an ended run (before ``since_ns``) from a live one."""
        if not run_id or run_id == self.own:
            return True
        if not _RUN_ID.match(run_id):
            self.ignored += 1
            if not self.invalid:  # one warning for all of them
                self.invalid = True
                if self.warn is not None:
                    self.warn(f"ignoring {what} with the invalid run id {run_id[:80]!r} (allowed: "
                              f"1..64 characters of A-Z a-z 0-9 _ . -)")
            return False
        if not self.own:
            if self.adopt:
                self.own = run_id
            return True
        self.ignored += 1
        if 0 < stamp_ns < self.since_ns:
            self.earlier += 1
            return False
        if run_id not in self.foreign:
            self.foreign.add(run_id)
            if self.warn is not None:
                self.warn(f"ignoring {what} of run '{run_id}': this node serves run '{self.own}' "
                          f"(another run shares this ROS domain and topic names; give it its own "
                          f"ROS_DOMAIN_ID or namespace)")
        return False
