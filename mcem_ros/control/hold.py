"""The command a realtime driver applies between commands (:class:`CommandHold`)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class CommandHold:
    """The latest accepted command while it is younger than ``timeout`` s (0: for ever), else
    the ``safe`` command: a controller that stops sending (its process died, the link to its
    computer went down) leaves the robot on the safe command, not on its last one. An episode
    starts on the safe command (:meth:`reset`)."""

    safe: np.ndarray
    timeout: float = 1.0
    u: np.ndarray = field(init=False)
    at: float = field(default=-math.inf, init=False)  #: when the held command arrived
    expired: bool = field(default=False, init=False)  #: the held command timed out

    def __post_init__(self) -> None:
        self.u = self.safe.copy()

    def reset(self) -> None:
        self.u, self.at, self.expired = self.safe.copy(), -math.inf, False

    def take(self, u: np.ndarray, now: float) -> None:
        self.u, self.at, self.expired = u, now, False

    def current(self, now: float) -> np.ndarray:
        """The command to apply at ``now``; sets :attr:`expired` when the held one timed out."""
        if self.timeout > 0 and self.at > -math.inf and now - self.at > self.timeout:
            self.expired = True
            return self.safe
        return self.u


__all__ = ["CommandHold"]
