"""The preflight without DDS: what the graph must show of a driver (graph_problems), the verdict
of check-driver on what it observed (DriverCheck), the probe that runs episodes with the run's own
objects (Probe) and DriverWait."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mcem_ros.control.contract import Qos, incompatible_qos_line, qos_mismatch
from mcem_ros.control.preflight import (CheckSpec, DriverCheck, DriverGraph, DriverWait, Endpoint, EpisodeSeen,
                                        Need, Observed, graph_problems)

NAMES = {"state": "/state", "command": "/command", "reset": "/reset", "reward": "/reward"}
SPEC = CheckSpec(mode="lockstep", obs_dim=2, rate_hz=50.0, reset_timeout=2.0, state_timeout=1.0,
                 reward_from_driver=True)
TYPES = {"state": ["mcem_msgs/msg/StateVector"], "command": ["mcem_msgs/msg/CommandVector"],
         "reward": ["mcem_msgs/msg/Reward"], "reset": ["mcem_msgs/srv/ResetEpisode"]}


def graph(**changes) -> DriverGraph:
    g = DriverGraph(dict(NAMES), {k: [Endpoint("/driver", Qos())] for k in ("state", "command", "reward")},
                    dict(TYPES), ["/driver"])
    for k, v in changes.items():
        setattr(g, k, v)
    return g


def verdict(episodes, spec: CheckSpec = SPEC, **changes):
    obs = Observed(graph(), episodes=list(episodes), reset_times=[0.01] * len(episodes))
    for k, v in changes.items():
        setattr(obs, k, v)
    lines = DriverCheck(spec).lines(obs)
    return {ln.item: ln for ln in lines}, DriverCheck.passed(lines)


def test_a_driver_whose_episodes_are_usable_passes():
    by, ok = verdict([EpisodeSeen(0, steps=41), EpisodeSeen(1, steps=8, terminal=True, reason="fell")])
    assert ok, [ln.text() for ln in by.values()]
    assert all(ln.mark == "pass" for ln in by.values()), [ln.text() for ln in by.values()]
    assert by["terminal"].detail == "terminal after 7 commands: fell"
    assert by["episodes"].detail.startswith("2 of 2 probed episodes usable")


def test_an_item_fails_only_when_no_probed_episode_is_usable():
    stale = EpisodeSeen(0, "stale state", "aborted: stale state: none for 1.0 s")
    by, ok = verdict([stale, EpisodeSeen(1, "stale state", "aborted: stale state: none for 1.0 s")])
    assert not ok and by["lockstep"].mark == "FAIL" and by["episodes"].mark == "FAIL"
    assert by["lockstep"].detail.startswith("2 of 2 episodes unusable: aborted: stale state")
    by, ok = verdict([stale, EpisodeSeen(1, steps=41)])  # one in two: the run works
    assert ok and by["lockstep"].mark == "WARN" and "the run works" in by["lockstep"].detail


@pytest.mark.parametrize("cause,item", [
    ("rejected", "reward"), ("missing reward for t = 0", "reward"), ("reset failed", "reset"),
    ("non-finite state", "state"), ("state of another run", "state"), ("terminal at the reset", "terminal"),
    ("state stamp not increasing", "stamps"), ("reset not answered", "reset")])
def test_each_cause_of_the_run_fails_its_item(cause, item):
    by, ok = verdict([EpisodeSeen(k, cause, f"{cause}: detail") for k in range(2)])
    assert not ok and by[item].mark == "FAIL" and by[item].detail.endswith(f"{cause}: detail"), by[item].text()
    assert "— fix: " in by[item].text()


def test_odd_but_working_drivers_warn():
    eps = [EpisodeSeen(0, steps=9, terminal=True, reason=""), EpisodeSeen(1, steps=41)]
    by, ok = verdict(eps, reset_times=[1.5, 0.1], logs=["state stamp not increasing: got 1 s (repeated)"])
    assert ok
    assert {k for k, v in by.items() if v.mark == "WARN"} == {"reset", "stamps", "terminal"}
    rt = CheckSpec(mode="realtime", obs_dim=2, rate_hz=20.0, reset_timeout=2.0, state_timeout=1.0,
                   reward_from_driver=True)
    by, ok = verdict([EpisodeSeen(0, steps=20)] * 2, rt, state_times=[list(np.arange(10) * 0.07)])
    assert ok and by["rate"].mark == "WARN" and by["rate"].detail.startswith("states at 14.3 Hz")


def test_the_graph_refuses_another_type_two_drivers_and_an_incompatible_qos():
    assert graph_problems(graph(), SPEC.qos()) == {}
    bad = graph_problems(graph(types=dict(TYPES, state=["sensor_msgs/msg/JointState", "mcem_msgs/msg/StateVector"]),
                               remap={"state": "/joint_states"}), SPEC.qos())
    assert bad["types"].startswith("/state has type sensor_msgs/msg/JointState, but the run's state is "
                                   "mcem_msgs/msg/StateVector (mcem_run.remap.state: /joint_states)")
    two = graph_problems(graph(endpoints={"state": [Endpoint("/a", Qos()), Endpoint("/b", Qos())],
                                          "command": [Endpoint("/a", Qos())], "reward": [Endpoint("/a", Qos())]}),
                         SPEC.qos())
    assert two["drivers"].startswith("/state has 2 publishers: /a and /b — one driver per worker: stop /b")
    servers = graph_problems(graph(servers=["/a", "/b"]), SPEC.qos())
    assert servers["drivers"].startswith("/reset has 2 servers: /a and /b")
    qos = graph_problems(graph(endpoints={"state": [Endpoint("/d", Qos())], "command": [Endpoint("/d", Qos())],
                                          "reward": [Endpoint("/d", Qos(reliability="best_effort"))]}), SPEC.qos())
    assert qos["qos"].startswith("incompatible QoS on /reward with the publisher of /d: reliability")
    by, ok = verdict([], reset_found=True)
    assert ok is True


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
    unnamed = incompatible_qos_line("/command", True, Qos(), [("_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_",
                                                               Qos(durability="transient_local"))], "DURABILITY")
    assert unnamed.startswith("incompatible QoS on /command with a subscription (reliable, transient local) of a "
                              "node the graph does not name yet: durability: the subscription requests"), unnamed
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
