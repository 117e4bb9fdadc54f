"""The driver kit's rules (mcem_ros.control.driving.DriverRules), without ROS, on a given clock:
stamps, other runs' resets and commands, rejected commands, the realtime command timeout and
max_steps."""
from __future__ import annotations

import numpy as np
import pytest

from mcem_ros.control.driving import FIRST_STAMP, DriverRules
from mcem_ros.core.runscope import RunScope


def _rules(mode="lockstep", run_id="", max_steps=0, timeout=1.0, warned=None):
    scope = RunScope(run_id, warn=(warned.append if warned is not None else None))
    return DriverRules(obs_dim=2, action_dim=1, mode=mode, dt=0.01, max_steps=max_steps,
                       safe_u=np.array([0.0]), saturate=lambda u: np.clip(u, -1.0, 1.0),
                       command_timeout=timeout, scope=scope)


def _state(x0=0.0, terminal=False, reason=""):
    return [x0, 0.0], 1.0, terminal, reason


def test_lockstep_stamps_are_sim_time_dt_apart():
    rules = _rules()
    assert rules.now_ns == FIRST_STAMP
    assert [rules.next_stamp(wall_ns=5) for _ in range(3)] == [FIRST_STAMP + k * 10_000_000 for k in (1, 2, 3)]


def test_realtime_stamps_are_the_wall_clock_and_never_the_same_twice():
    rules = _rules("realtime")
    assert rules.next_stamp(wall_ns=7_000_000_000) == 7_000_000_000
    assert rules.next_stamp(wall_ns=7_000_000_000) == 7_000_000_001  # the clock did not move
    assert rules.next_stamp(wall_ns=6_000_000_000) == 7_000_000_002  # nor does it go back
    assert rules.next_stamp(wall_ns=8_000_000_000) == 8_000_000_000


def test_a_driver_with_a_run_id_refuses_other_runs_resets_and_ignores_their_commands():
    warned: list[str] = []
    rules = _rules(run_id="run-a", warned=warned)
    assert rules.reset("run-b") == "this system serves run 'run-a', not 'run-b'"
    assert rules.reset("run-a") == "" and rules.serving == "run-a"
    rules.set_state(_state())
    assert rules.command("run-b", [0.5], now=0.0) == (None, "")
    assert len(warned) == 1 and "run 'run-b'" in warned[0]  # once per foreign run
    u, problem = rules.command("run-a", [0.5], now=0.0)
    assert u.tolist() == [0.5] and problem == ""
    u, _ = rules.command("", [0.25], now=0.0)  # not scoped to a run: accepted
    assert u.tolist() == [0.25]


def test_without_a_run_id_whoever_resets_owns_the_episode():
    rules = _rules()
    assert rules.reset("run-a") == "" and rules.serving == "run-a"
    assert rules.command("run-b", [0.5], now=0.0) == (None, "")  # not the episode's run
    assert rules.reset("run-b") == "" and rules.serving == "run-b"
    assert rules.command("run-b", [0.5], now=0.0)[0].tolist() == [0.5]


@pytest.mark.parametrize("u", [[0.1, 0.2], [float("nan")], []])
def test_a_command_of_the_wrong_length_or_not_finite_is_rejected_and_counted(u):
    rules = _rules()
    rules.reset("")
    got, problem = rules.command("", u, now=0.0)
    assert got is None and problem.startswith("command rejected: u must be 1 finite values, got")
    assert rules.rejected == 1


def test_commands_are_clipped_to_the_limits():
    rules = _rules()
    assert rules.command("", [5.0], now=0.0)[0].tolist() == [1.0]


def test_realtime_holds_the_command_then_the_safe_one_after_command_timeout():
    rules = _rules("realtime", timeout=0.5)
    rules.reset("")
    rules.set_state(_state())
    assert rules.held(now=0.0) == (rules.safe_u, False)  # an episode starts on the safe command
    assert rules.command("", [0.7], now=10.0) == (None, "")  # held, not stepped at once
    u, expired = rules.held(now=10.4)
    assert u.tolist() == [0.7] and not expired
    u, expired = rules.held(now=10.6)
    assert u.tolist() == [0.0] and expired  # said once ...
    assert rules.held(now=10.7)[1] is False  # ... not at every tick
    rules.command("", [0.3], now=11.0)
    assert rules.reset("") == "" and rules.u.tolist() == [0.0]  # a new episode: the safe command again


def test_max_steps_ends_an_episode_with_reason_time_limit():
    rules = _rules(max_steps=3)
    rules.reset("")
    assert rules.set_state(_state()) == "" and rules.running
    for _ in range(2):
        rules.stepped(_state())
    assert rules.running and rules.t == 2
    rules.stepped(_state())
    assert rules.terminal and rules.reason == "time limit" and not rules.running
    rules.reset("")
    assert rules.t == 0


def test_a_terminal_state_keeps_its_reason_and_a_wrong_length_is_said():
    rules = _rules(max_steps=1)
    rules.stepped(_state(terminal=True, reason="crash"))
    assert rules.reason == "crash"  # the system's own end, not the time limit
    assert rules.set_state(([1.0, 2.0, 3.0], 0.0, False, "")) == "the driver gave a state of 3 values, obs_dim is 2"
    rules.failed()
    assert rules.x is None and not rules.running
