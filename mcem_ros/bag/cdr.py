"""Fast little-endian CDR decoding of the two bulk messages, Step and Reward.

rclpy's deserializer builds Python message objects (~40 us each); these read the fields straight
into numpy arrays (~4 us). Like rclpy (and unlike rosbags' strict decoder) they ignore the
trailing bytes rclpy leaves after the payload. Anything else (big endian, short data) returns
None and the caller falls back to rclpy.
"""
from __future__ import annotations

import struct
from typing import NamedTuple, Optional

import numpy as np

_HEAD = struct.Struct("<iiI")  # sec, nanosec, frame_id length (incl. NUL)
_U32 = struct.Struct("<I")
_IDS = struct.Struct("<QII")  # episode_id, iteration, t
_F64x2 = struct.Struct("<dd")
_LE = (b"\x00\x01", b"\x00\x03")  # CDR_LE, PL_CDR_LE encapsulation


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


def _header(body: memoryview) -> tuple[int, str, int]:
    """(stamp_ns, run_id, position after std_msgs/Header and the run_id string).

    Every mcem_msgs message starts with a header and the run_id string.
    """
    sec, nsec, n = _HEAD.unpack_from(body, 0)
    if nsec < 0 or 12 + n > len(body):
        raise ValueError("bad header")
    pos = (12 + n + 3) & ~3
    (k,) = _U32.unpack_from(body, pos)
    pos += 4
    if k < 1 or pos + k > len(body):
        raise ValueError("bad run_id")
    run_id = bytes(body[pos:pos + k - 1]).decode("utf-8")
    return sec * 1_000_000_000 + nsec, run_id, pos + k


def peek_run_id(data: bytes) -> Optional[str]:
    """run_id of any serialized mcem_msgs message, or None when it cannot be read."""
    if data[:2] not in _LE:
        return None
    try:
        return _header(memoryview(data)[4:])[1]
    except (struct.error, ValueError, UnicodeDecodeError):
        return None


def decode_step(data: bytes) -> Optional[StepFields]:
    """Step from CDR bytes, or None when the bytes are not plain little-endian CDR."""
    if data[:2] not in _LE:
        return None
    body = memoryview(data)[4:]
    try:
        stamp, run_id, pos = _header(body)
        pos = (pos + 7) & ~7
        eid, it, t = _IDS.unpack_from(body, pos)
        pos += 16
        arrays = []
        for _ in range(5):
            pos = (pos + 3) & ~3
            (n,) = _U32.unpack_from(body, pos)
            pos += 4
            if n:
                pos = (pos + 7) & ~7
                if pos + 8 * n > len(body):
                    return None
                arrays.append(np.frombuffer(body, "<f8", n, pos).astype(float))
                pos += 8 * n
            else:
                arrays.append(np.zeros(0))
    except (struct.error, ValueError, UnicodeDecodeError):
        return None
    return StepFields(stamp, run_id, eid, it, t, *arrays)


def decode_reward(data: bytes) -> Optional[RewardFields]:
    """Reward from CDR bytes, or None when the bytes are not plain little-endian CDR."""
    if data[:2] not in _LE:
        return None
    body = memoryview(data)[4:]
    try:
        stamp, run_id, pos = _header(body)
        pos = (pos + 7) & ~7
        r, native = _F64x2.unpack_from(body, pos)
    except (struct.error, ValueError, UnicodeDecodeError):
        return None
    return RewardFields(stamp, run_id, r, native)
