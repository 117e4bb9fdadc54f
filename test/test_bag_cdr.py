"""The fast Step/Reward CDR decoders agree with rclpy, including empty sequences."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from mcem_msgs.msg import Reward, Step
from mcem_ros.interfaces.cdr import decode_reward, decode_step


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


def _rosbags_message(ts, m, msgtype: str):
    """The rclpy message m as a rosbags message of the typestore ts (field by field)."""
    kwargs = {}
    for name, typ in m.get_fields_and_field_types().items():
        v = getattr(m, name)
        if "/" in typ:  # a nested message, e.g. std_msgs/Header
            pkg, _, msg = typ.partition("/")
            kwargs[name] = _rosbags_message(ts, v, f"{pkg}/msg/{msg}")
        elif typ.startswith("sequence<double"):
            kwargs[name] = np.asarray(v, dtype=np.float64)
        else:
            kwargs[name] = v
    return ts.types[msgtype](**kwargs)


def _big_endian(msg, msgtype: str) -> bytes:
    """The same message as big-endian CDR (rosbags' serializer), which the fast decoders leave
    to rclpy."""
    from mcem_ros.bag.types import typestore
    ts = typestore()
    return bytes(ts.serialize_cdr(_rosbags_message(ts, msg, msgtype), msgtype, little_endian=False))


def test_rclpy_fallback_reads_what_the_fast_path_reads():
    from mcem_msgs.msg import CommandVector, StateVector
    from mcem_ros.interfaces import msgs
    s = Step(episode_id=5, iteration=2, t=3, x=[1.0, -2.0], phi=[0.5], eps=[], u_raw=[1.5],
             u_applied=[1.0], run_id="abc")
    r = Reward(reward=0.25, native=-3.0, run_id="abc")
    x = StateVector(x=[1.0, 2.5], terminal=True, reason="crash", run_id="abc")
    x.header.frame_id = "w1"
    c = CommandVector(u=[0.5, -1.0], safe=True, run_id="abc")
    for m in (s, r, x, c):
        m.header.stamp.sec, m.header.stamp.nanosec = 7, 11
    for read, m, msgtype in ((msgs.step_from_bytes, s, "mcem_msgs/msg/Step"),
                             (msgs.reward_from_bytes, r, "mcem_msgs/msg/Reward"),
                             (msgs.state_from_bytes, x, "mcem_msgs/msg/StateVector"),
                             (msgs.command_from_bytes, c, "mcem_msgs/msg/CommandVector")):
        be = _big_endian(m, msgtype)
        assert be[:2] == b"\x00\x00" and decode_step(be) is None  # not the fast path
        fast, slow = read(serialize_message(m)), read(be)
        assert type(fast) is type(slow)
        names = fast._fields if hasattr(fast, "_fields") else [f.name for f in dataclasses.fields(fast)]
        assert len(names) >= 4
        for name in names:
            a, b = getattr(fast, name), getattr(slow, name)
            assert np.asarray(a).tolist() == np.asarray(b).tolist(), (msgtype, name, a, b)


@pytest.mark.parametrize("seed", range(5))
def test_encoders_round_trip_through_rclpy_and_the_decoders(seed):
    """The hot-path encoders write what rclpy reads back field for field, and so do the fast
    decoders (strings of any length, empty and non-empty sequences)."""
    from rclpy.serialization import deserialize_message

    from mcem_msgs.msg import CommandVector, Reward, StateVector, Step
    from mcem_ros.interfaces.cdr import (decode_command, decode_reward, decode_state, decode_step, encode_command,
                                         encode_reward, encode_state, encode_step)
    rng = np.random.default_rng(seed)
    text = lambda: "".join(rng.choice(list("abcxyz_é0")) for _ in range(int(rng.integers(0, 9))))  # noqa: E731
    vec = lambda: rng.standard_normal(int(rng.integers(0, 5)))  # noqa: E731
    stamp = int(rng.integers(0, 2**40))
    frame, run = text(), text()
    x, phi, eps, ur, ua = vec(), vec(), vec(), vec(), vec()
    b = encode_step(stamp, frame, run, 2**40 + 3, 7, 11, x, phi, eps, ur, ua)
    m = deserialize_message(b, Step)
    assert (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.header.frame_id, m.run_id) == (stamp, frame, run)
    assert (m.episode_id, m.iteration, m.t) == (2**40 + 3, 7, 11)
    for got, want in zip((m.x, m.phi, m.eps, m.u_raw, m.u_applied), (x, phi, eps, ur, ua)):
        assert np.array_equal(np.asarray(got), want)
    f = decode_step(b)
    assert f is not None and (f.stamp_ns, f.run_id, f.t) == (stamp, run, 11) and np.array_equal(f.u_applied, ua)
    r = deserialize_message(encode_reward(stamp, frame, run, 0.25, -3.5), Reward)
    assert (r.run_id, r.reward, r.native) == (run, 0.25, -3.5)
    assert decode_reward(encode_reward(stamp, frame, run, 0.25, -3.5))[1:] == (run, 0.25, -3.5)
    reason = text()
    s = deserialize_message(encode_state(stamp, frame, run, x, True, reason), StateVector)
    assert (s.header.frame_id, s.run_id, s.terminal, s.reason) == (frame, run, True, reason)
    assert np.array_equal(np.asarray(s.x), x)
    fs = decode_state(encode_state(stamp, frame, run, x, False, reason))
    assert fs is not None and (fs.frame_id, fs.terminal, fs.reason) == (frame, False, reason)
    c = deserialize_message(encode_command(stamp, "", run, ur, True), CommandVector)
    assert (c.run_id, c.safe) == (run, True) and np.array_equal(np.asarray(c.u), ur)
    fc = decode_command(encode_command(stamp, "", run, ur, False))
    assert fc is not None and not fc.safe and np.array_equal(np.asarray(fc.u), ur)
