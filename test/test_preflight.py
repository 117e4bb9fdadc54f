"""DriverCheck and DriverWait without DDS: each contract item on what was observed of a driver."""
from __future__ import annotations

import dataclasses
import math

import pytest

from mcem_ros.control.contract import Qos, incompatible_qos_line, qos_mismatch
from mcem_ros.control.preflight import CheckSpec, DriverCheck, DriverWait, Endpoint, Need, Observed, StateSeen

NAMES = {"state": "/state", "command": "/command", "reset": "/reset", "reward": "/reward"}
SPEC = CheckSpec(mode="lockstep", obs_dim=2, rate_hz=50.0, reset_timeout=2.0, state_timeout=1.0,
                 reward_from_driver=True)
T0 = 1_000_000_000
DT = 10_000_000


def good(steps: int = 5, **changes) -> Observed:
    """What a driver that keeps the contract shows: a reset, then a state per command."""
    states = [StateSeen(T0 + k * DT, 2, True, at=0.01 * k, after=k) for k in range(steps + 1)]
    obs = Observed(dict(NAMES), reset_time=0.004, reset_success=True, reset_stamp=T0, states=states,
                   commands=[0.01 * k for k in range(1, steps + 1)],
                   rewards={s.stamp: 0.5 for s in states},
                   endpoints={k: [Endpoint("/driver", Qos())] for k in ("state", "command", "reward")})
    return dataclasses.replace(obs, **changes)


def result(obs: Observed, spec: CheckSpec = SPEC):
    lines = DriverCheck(spec).lines(obs)
    return {ln.item: ln for ln in lines}, DriverCheck.passed(lines)


def failed(obs: Observed, spec: CheckSpec = SPEC):
    by, ok = result(obs, spec)
    assert not ok
    return {k: v for k, v in by.items() if v.ok is False}


def test_a_driver_that_keeps_the_contract_passes_every_item():
    by, ok = result(good())
    assert ok, [ln.text() for ln in by.values()]
    assert [k for k, v in by.items() if v.ok is True] == ["reset", "lockstep", "stamps", "state", "reward", "qos"]
    assert by["terminal"].ok is None and "--steps" in by["terminal"].detail
    assert by["lockstep"].text() == "pass  lockstep  a new state after each of 5 commands"


def test_no_reward_on_the_reset_state():
    obs = good()
    obs.rewards.pop(T0)
    bad = failed(obs)
    assert list(bad) == ["reward"]
    assert bad["reward"].detail.startswith("no reward for the reset state (t = 0); 1 of 6 states")
    assert "the reset state included" in bad["reward"].text()


def test_transient_local_command_subscription():
    obs = good(endpoints={"state": [Endpoint("/driver", Qos())], "reward": [Endpoint("/driver", Qos())],
                          "command": [Endpoint("/driver", Qos(durability="transient_local"))]},
               states=[StateSeen(T0, 2, True)], commands=[0.01])  # the command never arrives
    bad = failed(obs, SPEC)
    assert set(bad) == {"lockstep", "qos"}
    assert bad["qos"].detail == ("/command of /driver: durability: the subscription requests transient "
                                 "local, the publisher offers volatile")
    assert "volatile" in bad["qos"].fix
    assert bad["lockstep"].detail.startswith("no new state after command 1 of 1")


def test_repeated_stamps():
    obs = good()
    obs.states[3] = dataclasses.replace(obs.states[3], stamp=obs.states[2].stamp)
    bad = failed(obs)
    assert "stamps" in bad and bad["stamps"].detail.startswith("repeated stamp 1.020000000 s (1 of 6")
    backwards = good()
    backwards.states[3] = dataclasses.replace(backwards.states[3], stamp=T0 + DT // 2)
    assert failed(backwards)["stamps"].detail == "stamp went back: 1.005000000 s after 1.020000000 s"
    unset = good(states=[dataclasses.replace(s, stamp=0) for s in good().states], reset_stamp=0)
    assert "stamp 0 (header.stamp not set)" in failed(unset)["stamps"].detail


def test_nan_states():
    obs = good()
    obs.states[2] = dataclasses.replace(obs.states[2], finite=False)
    assert failed(obs)["state"].detail == "1 of 6 states have NaN or inf in x"


def test_wrong_dimension():
    obs = good(states=[dataclasses.replace(s, size=3) for s in good().states])
    assert failed(obs)["state"].detail == "6 of 6 states have 3 values, obs_dim is 2"


def test_a_reset_that_never_answers_or_refuses_or_is_missing():
    bad = failed(good(reset_time=None, states=[], commands=[], rewards={}))
    assert bad["reset"].detail == "/reset did not answer within reset_timeout = 2 s"
    by, _ = result(good(reset_time=None, states=[], commands=[], rewards={}))
    assert by["lockstep"].ok is None and by["reward"].ok is None  # nothing to judge without an episode
    refused = failed(good(reset_success=False, reset_message="arm not homed"))
    assert refused["reset"].detail == "/reset answered success: false (arm not homed)"
    assert failed(good(reset_found=False))["reset"].detail == "no service /reset"


def test_no_state_after_the_reset_answer():
    obs = good(reset_stamp=T0 + 100 * DT)
    assert "no state stamped 2.000000000 s (the answer's) or later followed" in failed(obs)["reset"].detail


def test_nothing_publishes_the_state_is_named():
    obs = good()
    obs.endpoints["state"] = []
    assert failed(obs)["qos"].detail.startswith("no publisher of /state (is the driver running")


def test_negative_and_missing_terminal_rewards_and_the_reward_node():
    neg = good(rewards={s.stamp: -1.0 for s in good().states})
    assert "< 0" in failed(neg)["reward"].detail
    assert result(neg, dataclasses.replace(SPEC, negative_rewards_ok=True))[1]
    states = good().states
    states[-1] = dataclasses.replace(states[-1], terminal=True, reason="fallen")
    obs = good(states=states)
    obs.rewards.pop(states[-1].stamp)
    assert failed(obs)["reward"].detail.startswith("no reward for the terminal state")
    by, ok = result(good(rewards={}), dataclasses.replace(SPEC, reward_from_driver=False))
    assert ok and by["reward"].ok is None


def test_terminal_flags_need_a_reason():
    states = good().states
    states[-1] = dataclasses.replace(states[-1], terminal=True)
    assert failed(good(states=states))["terminal"].detail == "a terminal state has no reason"
    states[-1] = dataclasses.replace(states[-1], reason="time limit")
    by, ok = result(good(states=states))
    assert ok and by["terminal"].detail == "terminal after 5 commands: time limit"


def test_realtime_rate():
    spec = dataclasses.replace(SPEC, mode="realtime", rate_hz=50.0)
    on_time = [StateSeen(T0 + k * 20_000_000, 2, True, at=0.02 * k) for k in range(50)]
    by, ok = result(good(states=on_time, rewards={s.stamp: 0.0 for s in on_time}), spec)
    assert ok and by["rate"].detail.startswith("states at 50.0 Hz (rate_hz 50)")
    slow = [StateSeen(T0 + k * 100_000_000, 2, True, at=0.1 * k) for k in range(10)]
    bad = failed(good(states=slow, rewards={s.stamp: 0.0 for s in slow}), spec)
    assert bad["rate"].detail.startswith("states at 10.0 Hz (rate_hz 50)")


def test_qos_rules():
    assert qos_mismatch(Qos(), Qos()) is None
    assert qos_mismatch(Qos(reliability="best_effort"), Qos()).startswith("reliability")
    assert qos_mismatch(Qos(), Qos(reliability="best_effort")) is None  # reliable serves best effort
    assert qos_mismatch(Qos(durability="transient_local"), Qos()) is None
    assert qos_mismatch(Qos(deadline=2.0), Qos(deadline=1.0)).startswith("deadline")
    assert qos_mismatch(Qos(liveliness="automatic"), Qos(liveliness="manual_by_topic")).startswith("liveliness")
    assert qos_mismatch(Qos(lease=5.0), Qos(lease=1.0)).startswith("liveliness lease")
    line = incompatible_qos_line("/command", True, Qos(),
                                 [("/ok", Qos()), ("/driver", Qos(durability="transient_local"))], "DURABILITY")
    assert line.startswith("incompatible QoS on /command with the subscription of /driver: durability: the "
                           "subscription requests transient local, the publisher offers volatile; no messages")
    gone = incompatible_qos_line("/steps", False, Qos(), [], "RELIABILITY")
    assert "with a publisher of another node: policy reliability" in gone and "QoS column" in gone


def test_driver_wait_says_what_it_waits_for_and_gives_up_after_the_timeout():
    state, reset = Need("publisher", "/robot1/obs"), Need("service", "/robot1/reset")
    w = DriverWait([state, reset], timeout=30.0, start=100.0, setting="mcem_run.driver_timeout")
    assert not w.update({state: True})
    assert w.line(112.4) == "waiting for the driver: the service /robot1/reset (12 s of 30 s, mcem_run.driver_timeout)"
    assert not w.expired(129.9) and w.expired(130.0)
    assert w.error().startswith("no driver within 30 s: nothing serves /robot1/reset — start the driver")
    assert w.update({state: True, reset: True}) and not w.expired(1000.0)
    with pytest.raises(ValueError, match="mcem_run.driver_timeout = nan"):
        DriverWait([state], math.nan, 0.0, "mcem_run.driver_timeout")
