"""Fast little-endian CDR decoding of the messages read on hot paths: Step and Reward (the
learner, the bag rebuild), StateVector and CommandVector (the controller, the sims).

rclpy's deserializer builds Python message objects (~40 us each); these read the fields straight
into arrays (~4 us). Like rclpy (and unlike rosbags' strict decoder) they ignore the
trailing bytes rclpy leaves after the payload. Anything else (big endian, short data) returns
None and the caller falls back to rclpy.
"""
from __future__ import annotations

import array
import struct
import sys
from collections.abc import Callable
from typing import NamedTuple, TypeVar

import numpy as np

_U32 = struct.Struct("<I")
_IDS = struct.Struct("<QII")  # episode_id, iteration, t
_F64x2 = struct.Struct("<dd")
_LE = (b"\x00\x01", b"\x00\x03")  # CDR_LE, PL_CDR_LE encapsulation
#: array.array("d") takes the host's byte order: its readers need a little-endian host
_LE_HOST = sys.byteorder == "little"
#: what a reader raises on data it cannot read (short, bad lengths or text)
_UNREADABLE = (struct.error, ValueError, IndexError, UnicodeDecodeError)
_F = TypeVar("_F")


class StepFields(NamedTuple):
    """The fields of mcem_msgs/msg/Step the episode rebuild needs."""

    stamp_ns: int
    run_id: str
    episode_id: int
    iteration: int
    t: int
    x: np.ndarray
    phi: np.ndarray
    eps: np.ndarray
    u_raw: np.ndarray
    u_applied: np.ndarray


class RewardFields(NamedTuple):
    """The fields of mcem_msgs/msg/Reward."""

    stamp_ns: int
    run_id: str
    reward: float
    native: float


def _string_at(body: memoryview, pos: int) -> tuple[int, int]:
    """(start, end incl. the NUL) of a CDR string at ``pos`` (aligned to 4 first)."""
    pos = (pos + 3) & ~3
    (k,) = _U32.unpack_from(body, pos)
    pos += 4
    if k < 1 or pos + k > len(body):
        raise ValueError("bad string")
    return pos, pos + k


def _string(body: memoryview, pos: int) -> tuple[str, int]:
    """(text, position after it) of a CDR string at ``pos``."""
    start, end = _string_at(body, pos)
    return bytes(body[start:end - 1]).decode("utf-8"), end


def _doubles(body: memoryview, pos: int) -> tuple[int, int]:
    """(start, count) of a CDR float64 sequence at ``pos``; the sequence ends at start + 8 count."""
    pos = (pos + 3) & ~3
    (n,) = _U32.unpack_from(body, pos)
    pos += 4
    if n:
        pos = (pos + 7) & ~7
    if pos + 8 * n > len(body):
        raise ValueError("short sequence")
    return pos, n


def _stamp(body: memoryview) -> int:
    sec, nsec = struct.unpack_from("<ii", body, 0)
    if nsec < 0:
        raise ValueError("bad header")
    return sec * 1_000_000_000 + nsec


def _head(body: memoryview) -> tuple[int, str, str, int]:
    """(stamp_ns, frame_id, run_id, position after them): every mcem_msgs message starts with a
    std_msgs/Header and the run_id string."""
    frame_id, pos = _string(body, 8)
    run_id, pos = _string(body, pos)
    return _stamp(body), frame_id, run_id, pos


def _header(body: memoryview) -> tuple[int, str, int]:
    """(stamp_ns, run_id, position after them), the frame_id skipped (the hot paths: every
    recorded message, every step and reward)."""
    run_id, pos = _string(body, _string_at(body, 8)[1])
    return _stamp(body), run_id, pos


def _decode(data: bytes, read: Callable[[memoryview], _F], host_order: bool = False) -> _F | None:
    """``read(body)`` of the CDR payload, or None when the bytes are not plain little-endian CDR
    (``host_order``: or the host is big-endian) or ``read`` cannot read them."""
    if data[:2] not in _LE or (host_order and not _LE_HOST):
        return None
    try:
        return read(memoryview(data)[4:])
    except _UNREADABLE:
        return None


def peek_run_id(data: bytes) -> str | None:
    """run_id of any serialized mcem_msgs message, or None when it cannot be read."""
    return _decode(data, lambda body: _header(body)[1])


def peek_stamp(data: bytes) -> int | None:
    """header.stamp [ns] of any serialized mcem_msgs message, or None when it cannot be read."""
    return _decode(data, lambda body: _header(body)[0])


def _read_step(body: memoryview) -> StepFields:
    stamp, run_id, pos = _header(body)
    pos = (pos + 7) & ~7
    eid, it, t = _IDS.unpack_from(body, pos)
    pos += 16
    arrays = []
    for _ in range(5):
        start, n = _doubles(body, pos)
        arrays.append(np.frombuffer(body, "<f8", n, start).astype(float) if n else np.zeros(0))
        pos = start + 8 * n
    return StepFields(stamp, run_id, eid, it, t, *arrays)


def decode_step(data: bytes) -> StepFields | None:
    """Step from CDR bytes, or None when the bytes are not plain little-endian CDR."""
    return _decode(data, _read_step)


def _read_reward(body: memoryview) -> RewardFields:
    stamp, run_id, pos = _header(body)
    r, native = _F64x2.unpack_from(body, (pos + 7) & ~7)
    return RewardFields(stamp, run_id, r, native)


def decode_reward(data: bytes) -> RewardFields | None:
    """Reward from CDR bytes, or None when the bytes are not plain little-endian CDR."""
    return _decode(data, _read_reward)


class StateFields(NamedTuple):
    """The fields of mcem_msgs/msg/StateVector."""

    stamp_ns: int
    frame_id: str
    run_id: str
    x: array.array
    terminal: bool
    reason: str


class CommandFields(NamedTuple):
    """The fields of mcem_msgs/msg/CommandVector a system acts on."""

    stamp_ns: int
    run_id: str
    u: array.array
    safe: bool


def _vector(body: memoryview, pos: int) -> tuple[array.array, int]:
    start, n = _doubles(body, pos)
    return array.array("d", bytes(body[start:start + 8 * n])), start + 8 * n


def _read_state(body: memoryview) -> StateFields:
    stamp, frame_id, run_id, pos = _head(body)
    x, pos = _vector(body, pos)
    reason, _ = _string(body, pos + 1)
    return StateFields(stamp, frame_id, run_id, x, bool(body[pos]), reason)


def decode_state(data: bytes) -> StateFields | None:
    """StateVector from CDR bytes, or None when they are not little-endian CDR on a
    little-endian host."""
    return _decode(data, _read_state, host_order=True)


def _read_command(body: memoryview) -> CommandFields:
    stamp, _, run_id, pos = _head(body)
    u, pos = _vector(body, pos)
    return CommandFields(stamp, run_id, u, bool(body[pos]))


def decode_command(data: bytes) -> CommandFields | None:
    """CommandVector from CDR bytes, or None when they are not little-endian CDR on a
    little-endian host."""
    return _decode(data, _read_command, host_order=True)


# -- encoding (the hot-path publications: a publisher takes the bytes as they are) ----------------
_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little endian
_HEAD = struct.Struct("<iI")  # header.stamp sec, nanosec
_PAD = bytes(8)


def _pad(out: bytearray, k: int) -> None:
    """Align the body (everything after the 4-byte encapsulation) to ``k`` bytes."""
    out += _PAD[:-(len(out) - 4) % k]


def _put_string(out: bytearray, text: str) -> None:
    b = text.encode("utf-8")
    _pad(out, 4)
    out += _U32.pack(len(b) + 1)
    out += b
    out += b"\0"


def _put_doubles(out: bytearray, values: object) -> None:
    a = np.ascontiguousarray(values, dtype="<f8")
    _pad(out, 4)
    out += _U32.pack(a.size)
    if a.size:
        _pad(out, 8)
        out += a.tobytes()


def _start(stamp_ns: int, frame_id: str, run_id: str) -> bytearray:
    """The encapsulation, std_msgs/Header and run_id every mcem_msgs message starts with."""
    out = bytearray(_ENCAPSULATION)
    out += _HEAD.pack(*divmod(int(stamp_ns), 1_000_000_000))
    _put_string(out, frame_id)
    _put_string(out, run_id)
    return out


def encode_step(stamp_ns: int, frame_id: str, run_id: str, episode_id: int, iteration: int, t: int,
                x: object, phi: object, eps: object, u_raw: object, u_applied: object) -> bytes:
    """mcem_msgs/msg/Step as CDR bytes (what rclpy would serialize, with zero padding)."""
    out = _start(stamp_ns, frame_id, run_id)
    _pad(out, 8)
    out += _IDS.pack(int(episode_id), int(iteration), int(t))
    for v in (x, phi, eps, u_raw, u_applied):
        _put_doubles(out, v)
    return bytes(out)


def encode_reward(stamp_ns: int, frame_id: str, run_id: str, reward: float, native: float) -> bytes:
    """mcem_msgs/msg/Reward as CDR bytes."""
    out = _start(stamp_ns, frame_id, run_id)
    _pad(out, 8)
    out += _F64x2.pack(float(reward), float(native))
    return bytes(out)


def encode_state(stamp_ns: int, frame_id: str, run_id: str, x: object, terminal: bool, reason: str) -> bytes:
    """mcem_msgs/msg/StateVector as CDR bytes."""
    out = _start(stamp_ns, frame_id, run_id)
    _put_doubles(out, x)
    out += b"\x01" if terminal else b"\x00"
    _put_string(out, reason)
    return bytes(out)


def encode_command(stamp_ns: int, frame_id: str, run_id: str, u: object, safe: bool) -> bytes:
    """mcem_msgs/msg/CommandVector as CDR bytes."""
    out = _start(stamp_ns, frame_id, run_id)
    _put_doubles(out, u)
    out += b"\x01" if safe else b"\x00"
    return bytes(out)
