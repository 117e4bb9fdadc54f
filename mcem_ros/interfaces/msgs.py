"""The one place where mcem_msgs messages are built and read (to_msg / from_msg).

Nodes, the bag export and the bag reconstruction all go through these functions, so a field
added to a message is handled once. The hot-path messages (Step, Reward, StateVector,
CommandVector) are read from CDR bytes by
the fast decoders of :mod:`mcem_ros.interfaces.cdr` with rclpy as the fallback, and published as CDR
bytes its encoders write (``*_to_bytes``; a publisher sends bytes as they are).
"""
from __future__ import annotations

import array
import math
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np

from mcem_ros.control.supervisor_io import ResetAnswer, StateIn
from mcem_ros.core.episode import EpisodeSpec
from mcem_ros.interfaces.cdr import (
    CommandFields,
    RewardFields,
    StepFields,
    decode_command,
    decode_reward,
    decode_state,
    decode_step,
    encode_command,
    encode_reward,
    encode_state,
    encode_step,
)
from mcem_ros.learning.covariance import pack_factor, unpack_factor
from mcem_ros.learning.learner import IterationResult

NS = 1_000_000_000
_F = TypeVar("_F")


def stamp_ns(stamp: Any) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


def set_stamp(header: Any, ns: int) -> None:
    """Write integer nanoseconds into a header's stamp."""
    header.stamp.sec, header.stamp.nanosec = divmod(int(ns), NS)


def _floats(v: Any) -> list:
    return np.asarray(v, dtype=float).tolist()


def _doubles(v: Any) -> array.array:
    """A float64[] field value that message setters take as it is (no per-element checks)."""
    if isinstance(v, array.array) and v.typecode == "d":
        return v
    return array.array("d", np.ascontiguousarray(v, dtype=float).tobytes())


# -- PolicyParams <-> EpisodeSpec -----------------------------------------------------------------
def policy_to_msg(spec: EpisodeSpec, *, run_id: str, block_sizes: Sequence[int], algorithm: str,
                  stamp: int = 0) -> Any:
    """The `policy` assignment of ``spec``."""
    from mcem_msgs.msg import PolicyParams  # mcem_msgs: mcem offline runs without ROS
    m = PolicyParams(run_id=run_id, iteration=int(spec.iteration), episode_id=int(spec.episode_id),
                     horizon=int(spec.horizon), run_seed=int(spec.run_seed),
                     theta=_floats(spec.theta), sigma=_floats(spec.sigma),
                     block_sizes=[int(b) for b in block_sizes], algorithm=algorithm,
                     exploration=spec.exploration,
                     sigma_factor=_floats([] if spec.factor is None else pack_factor(spec.factor)))
    set_stamp(m.header, stamp)
    return m


def policy_factor(m: Any, n: int) -> np.ndarray | None:
    """The covariance factor L (n, n) a `policy` message carries, None for a diagonal one (an
    empty sigma_factor, or a message of a bag recorded before the field); ValueError naming the
    field for a wrong number of values."""
    flat = getattr(m, "sigma_factor", None)
    if flat is None or len(flat) == 0:
        return None
    return unpack_factor(np.asarray(flat, dtype=float), n, "sigma_factor")


def policy_from_msg(m: Any) -> EpisodeSpec:
    """EpisodeSpec of a `policy` assignment (validation is the receiver's; a sigma_factor of the
    wrong size is passed on as a factor of the wrong shape, for the receiver to reject)."""
    theta = np.asarray(m.theta, dtype=float)
    try:
        factor = policy_factor(m, theta.size)
    except ValueError:
        factor = np.asarray(m.sigma_factor, dtype=float)
    return EpisodeSpec(episode_id=int(m.episode_id), iteration=int(m.iteration),
                       theta=theta, sigma=np.asarray(m.sigma, dtype=float),
                       horizon=int(m.horizon), run_seed=int(m.run_seed),
                       exploration=m.exploration or "step", factor=factor)


# -- Step / Reward --------------------------------------------------------------------------------
def step_to_bytes(*, run_id: str, episode_id: int, iteration: int, t: int, x: Any, phi: Any, eps: Any,
                  u_raw: Any, u_applied: Any, stamp: int, frame_id: str = "") -> bytes:
    """A serialized `steps` message (the bytes rclpy would publish, with zero padding)."""
    return encode_step(stamp, frame_id, run_id, episode_id, iteration, t, x, phi, eps, u_raw, u_applied)


def _from_bytes(data: bytes, fast: Callable[[bytes], _F | None], msg_type: str,
                fields: Callable[[Any], _F]) -> _F:
    """``fast(data)`` (a CDR decoder of :mod:`mcem_ros.interfaces.cdr`), or when it returns None the
    mcem_msgs message ``msg_type`` deserialized by rclpy and read by ``fields``."""
    f = fast(data)
    if f is not None:
        return f
    return fields(message_from_bytes(data, msg_type))


def _step_fields(m: Any) -> StepFields:
    return StepFields(stamp_ns(m.header.stamp), m.run_id, int(m.episode_id), int(m.iteration),
                      int(m.t), *(np.asarray(v, dtype=float) for v in
                                  (m.x, m.phi, m.eps, m.u_raw, m.u_applied)))


def step_from_bytes(data: bytes) -> StepFields:
    """StepFields of serialized `steps` bytes (fast CDR path, rclpy fallback)."""
    return _from_bytes(data, decode_step, "Step", _step_fields)


def reward_to_bytes(*, run_id: str, reward: float, native: float = float("nan"), stamp: int,
                    frame_id: str = "") -> bytes:
    """A serialized `reward` message for the state stamped ``stamp``."""
    return encode_reward(stamp, frame_id, run_id, reward, native)


def _reward_fields(m: Any) -> RewardFields:
    return RewardFields(stamp_ns(m.header.stamp), m.run_id, float(m.reward), float(m.native))


def reward_from_bytes(data: bytes) -> RewardFields:
    """RewardFields of serialized `reward` bytes (fast CDR path, rclpy fallback)."""
    return _from_bytes(data, decode_reward, "Reward", _reward_fields)


# -- StateVector / reset answer (controller inputs) ----------------------------------------------
def state_from_msg(m: Any) -> StateIn:
    """The controller's view of a `state` message (x is kept as received)."""
    return StateIn(stamp_ns(m.header.stamp), m.x, bool(m.terminal), m.reason, m.run_id,
                   m.header.frame_id)


def _state_in(data: bytes) -> StateIn | None:
    f = decode_state(data)
    return None if f is None else StateIn(f.stamp_ns, f.x, f.terminal, f.reason, f.run_id, f.frame_id)


def state_from_bytes(data: bytes) -> StateIn:
    """The controller's view of serialized `state` bytes (fast CDR path, rclpy fallback)."""
    return _from_bytes(data, _state_in, "StateVector", state_from_msg)


def _command_fields(m: Any) -> CommandFields:
    return CommandFields(stamp_ns(m.header.stamp), m.run_id, array.array("d", m.u), bool(m.safe))


def command_from_bytes(data: bytes) -> CommandFields:
    """CommandFields of serialized `command` bytes (fast CDR path, rclpy fallback)."""
    return _from_bytes(data, decode_command, "CommandVector", _command_fields)


def reset_answer_from_msg(resp: Any) -> ResetAnswer | None:
    """The controller's view of a ResetEpisode response (None when there was none)."""
    if resp is None:
        return None
    return ResetAnswer(bool(resp.success), resp.message, resp.run_id, stamp_ns(resp.state.header.stamp))


def command_to_bytes(*, run_id: str, u: Any, safe: bool, stamp: int) -> bytes:
    """A serialized `command` message stamped ``stamp`` [ns]."""
    return encode_command(stamp, "", run_id, u, safe)


def state_to_bytes(*, run_id: str, x: Any, terminal: bool, reason: str, stamp: int, frame_id: str) -> bytes:
    """A serialized `state` message."""
    return encode_state(stamp, frame_id, run_id, x, terminal, reason)


def state_to_msg(*, run_id: str, x: Any, terminal: bool, reason: str, stamp: int, frame_id: str) -> Any:
    """A `state` message object (the reset service's answer carries one)."""
    from mcem_msgs.msg import StateVector  # mcem_msgs: mcem offline runs without ROS
    m = StateVector(run_id=run_id, x=_doubles(x), terminal=bool(terminal), reason=reason)
    set_stamp(m.header, stamp)
    m.header.frame_id = frame_id
    return m


# -- EpisodeEvent ---------------------------------------------------------------------------------
def event_to_msg(kind: int, spec: EpisodeSpec, *, run_id: str, steps: int, terminal: bool,
                 worker: str, reason: str, stamp: int = 0) -> Any:
    """START / END / ABORT of the episode ``spec``."""
    from mcem_msgs.msg import EpisodeEvent  # mcem_msgs: mcem offline runs without ROS
    m = EpisodeEvent(run_id=run_id, event=int(kind), episode_id=int(spec.episode_id),
                     iteration=int(spec.iteration), horizon=int(spec.horizon), steps=int(steps),
                     terminal=bool(terminal), worker=worker, reason=reason)
    set_stamp(m.header, stamp)
    return m


# -- IterationStats <-> rows ----------------------------------------------------------------------
STAT_FIELDS = ("iteration", "episodes", "reused", "dropped", "mean_return",
               "mean_discounted_return", "ess", "updated", "reason", "clipped")


def result_row(res: Any) -> dict[str, Any]:
    """The one row form of an iteration (from an IterationResult or an IterationStats message)."""
    row: dict[str, Any] = {}
    for k in STAT_FIELDS:
        v = getattr(res, k)
        row[k] = v if isinstance(v, str) else (bool(v) if k in ("updated", "clipped") else
                                                (int(v) if k in ("iteration", "episodes", "reused",
                                                                 "dropped") else float(v)))
    for k in ("theta_old", "theta", "sigma"):
        row[k] = _floats(getattr(res, k))
    native = getattr(res, "mean_native_return", None)  # an IterationResult's (the message has none)
    if native is not None and math.isfinite(float(native)):
        row["mean_native_return"] = float(native)
    cond = getattr(res, "sigma_condition", None)  # none in a bag recorded before the field
    if cond is not None and not math.isnan(float(cond)):
        row["sigma_condition"] = float(cond)
    return row


def stats_to_msg(res: IterationResult, *, run_id: str, stamp: int = 0) -> Any:
    """The `stats` message of one finished iteration."""
    from mcem_msgs.msg import IterationStats  # mcem_msgs: mcem offline runs without ROS
    row = result_row(res)
    m = IterationStats(run_id=run_id, **row)
    set_stamp(m.header, stamp)
    return m


def message_from_bytes(data: bytes, msg_type: str) -> Any:
    """The mcem_msgs message ``msg_type`` (e.g. 'EpisodeEvent') of its CDR bytes (rclpy)."""
    import mcem_msgs.msg  # mcem_msgs: mcem offline runs without ROS
    from rclpy.serialization import deserialize_message  # rclpy: mcem offline runs without ROS
    return deserialize_message(data, getattr(mcem_msgs.msg, msg_type))


def run_id_of(m: Any) -> str | None:
    """The run id of a message object (None for types without one)."""
    return getattr(m, "run_id", None)
