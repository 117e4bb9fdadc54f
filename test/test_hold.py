"""The command a realtime driver applies between commands (mcem_ros.control.hold), on a given clock."""
from __future__ import annotations

import numpy as np

from mcem_ros.control.hold import CommandHold


def test_the_last_command_is_held_while_fresh_then_the_safe_one():
    hold = CommandHold(np.array([0.0]), timeout=0.5)
    assert hold.current(0.0).tolist() == [0.0]  # an episode starts on the safe command
    hold.take(np.array([2.0]), now=10.0)
    assert hold.current(10.4).tolist() == [2.0] and not hold.expired
    assert hold.current(10.6).tolist() == [0.0] and hold.expired  # the controller stopped sending
    hold.take(np.array([1.0]), now=10.7)
    assert hold.current(10.8).tolist() == [1.0] and not hold.expired
    hold.reset()
    assert hold.current(100.0).tolist() == [0.0] and not hold.expired


def test_timeout_zero_holds_for_ever():
    hold = CommandHold(np.array([0.0]), timeout=0.0)
    hold.take(np.array([3.0]), now=0.0)
    assert hold.current(1e6).tolist() == [3.0]
