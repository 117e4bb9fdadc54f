"""What the controller's :class:`mcem_ros.control.supervisor.EpisodeSupervisor` is told (inputs) and
what it tells the controller to do (actions): plain records, no ROS."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mcem_ros.control.runner import StepOut

#: EpisodeEvent kinds (the values of mcem_msgs/EpisodeEvent)
START, END, ABORT = 0, 1, 2


# -- inputs ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StateIn:
    """One `state` message: stamp [ns], observation x, terminal flag and reason."""

    stamp: int
    x: Sequence[float]
    terminal: bool = False
    reason: str = ""
    run_id: str = ""
    frame_id: str = ""


@dataclass(frozen=True)
class ResetAnswer:
    """The reset service's response: success, message, the answering system's run, start stamp."""

    success: bool
    message: str = ""
    run_id: str = ""
    stamp: int = 0


# -- actions --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Command:
    """Publish u (saturated) stamped with the state's stamp."""

    u: np.ndarray
    stamp: int


@dataclass(frozen=True)
class SafeCommand:
    """Publish the safe command (stamped now)."""


@dataclass(frozen=True)
class SendReset:
    """Call the reset service for this episode; answer with :meth:`EpisodeSupervisor.on_reset_answer`."""

    episode_id: int
    run_seed: int
    run_id: str


@dataclass(frozen=True)
class PublishStep:
    """Publish the `steps` record of one control step on ``state``."""

    out: StepOut
    state: StateIn
    episode: Any  #: the running assignment
    run_id: str


@dataclass(frozen=True)
class Event:
    """Publish an `episode` event (START / END / ABORT) of ``episode``."""

    kind: int
    episode: Any
    steps: int
    terminal: bool
    reason: str
    run_id: str


@dataclass(frozen=True)
class Later:
    """Call :meth:`EpisodeSupervisor.on_retry` with ``what`` after ``delay`` seconds."""

    delay: float
    what: tuple[Any, ...]  #: ('start',) or ('reset', episode_id)


@dataclass(frozen=True)
class Log:
    """A log line: level 'info' | 'warning' | 'error'; ``throttle`` [s] (0 = every time)."""

    level: str
    text: str
    throttle: float = 0.0


#: any of the action records above
Action = Any
