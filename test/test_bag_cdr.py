"""The fast Step/Reward CDR decoders agree with rclpy, including empty sequences."""
from __future__ import annotations

import math

import numpy as np
from rclpy.serialization import serialize_message

from mcem_msgs.msg import Reward, Step
from mcem_ros.bag.cdr import decode_reward, decode_step


def test_step_matches_rclpy_for_all_shapes():
    rng = np.random.default_rng(0)
    for k in range(300):
        sizes = rng.integers(0, 5, size=5)
        arrays = [rng.normal(size=int(n)) for n in sizes]
        s = Step(episode_id=int(rng.integers(0, 2**63)), iteration=int(rng.integers(0, 2**32)),
                 t=k, x=arrays[0].tolist(), phi=arrays[1].tolist(), eps=arrays[2].tolist(),
                 u_raw=arrays[3].tolist(), u_applied=arrays[4].tolist())
        s.header.frame_id = "f" * int(rng.integers(0, 9))
        s.header.stamp.sec, s.header.stamp.nanosec = int(rng.integers(0, 2**31)), 999_999_999
        f = decode_step(serialize_message(s))
        assert f is not None
        assert f.stamp_ns == s.header.stamp.sec * 10**9 + 999_999_999
        assert (f.episode_id, f.iteration, f.t) == (s.episode_id, s.iteration, k)
        for got, want in zip((f.x, f.phi, f.eps, f.u_raw, f.u_applied), arrays):
            assert got.dtype == np.float64 and got.tobytes() == want.tobytes()


def test_reward_and_bad_data():
    r = Reward(reward=0.25, native=math.nan)
    r.header.frame_id = "robba"
    r.header.stamp.sec, r.header.stamp.nanosec = 3, 4
    f = decode_reward(serialize_message(r))
    assert f.stamp_ns == 3 * 10**9 + 4 and f.reward == 0.25 and math.isnan(f.native)
    assert decode_step(b"\x00\x00\x00\x00" + b"\x00" * 40) is None  # big endian: rclpy decides
    assert decode_step(serialize_message(Step(x=[1.0, 2.0]))[:30]) is None
    assert decode_reward(b"\x00\x01\x00\x00\x01") is None
