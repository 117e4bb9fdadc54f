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
    reward: float
    native: float


def _header(body: memoryview) -> tuple[int, int]:
    """(stamp_ns, position after std_msgs/Header)."""
    sec, nsec, n = _HEAD.unpack_from(body, 0)
    if nsec < 0 or 12 + n > len(body):
        raise ValueError("bad header")
    return sec * 1_000_000_000 + nsec, 12 + n


def decode_step(data: bytes) -> Optional[StepFields]:
    """Step from CDR bytes, or None when the bytes are not plain little-endian CDR."""
    if data[:2] not in _LE:
        return None
    body = memoryview(data)[4:]
    try:
        stamp, pos = _header(body)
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
    except (struct.error, ValueError):
        return None
    return StepFields(stamp, eid, it, t, *arrays)


def decode_reward(data: bytes) -> Optional[RewardFields]:
    """Reward from CDR bytes, or None when the bytes are not plain little-endian CDR."""
    if data[:2] not in _LE:
        return None
    body = memoryview(data)[4:]
    try:
        stamp, pos = _header(body)
        pos = (pos + 7) & ~7
        r, native = _F64x2.unpack_from(body, pos)
    except (struct.error, ValueError):
        return None
    return RewardFields(stamp, r, native)
