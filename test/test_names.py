"""Worker namespaces and the remaps of a driver's names, as `mcem run` takes them (no ROS)."""
from __future__ import annotations

import argparse

import pytest

from conftest import REPO
from mcem_ros.app.run import RunPlan
from mcem_ros.core.names import check_remap, driver_name, namespace, namespaces, remap_rules

OWN = REPO / "test" / "configs" / "own_robot.yaml"


def test_namespaces():
    assert namespace("--ns", "robot1") == "/robot1" and namespace("--ns", "/a/b/") == "/a/b"
    assert namespace("--ns", "") == "" and namespace("--ns", "/") == ""
    for bad in ("/1robot", "/a//b", "/a-b", 5):
        with pytest.raises(ValueError, match="--ns = "):
            namespace("--ns", bad)
    assert namespaces("w", ["/r1", "r2"]) == ["/r1", "/r2"]
    with pytest.raises(ValueError, match="each namespace once"):
        namespaces("w", ["/r1", "/r1/"])
    with pytest.raises(ValueError, match="each needs a namespace of its own"):
        namespaces("w", ["", "/r1"])
    with pytest.raises(ValueError, match="expected a list of 1..64 namespaces"):
        namespaces("w", "/r1")


def test_remaps_resolve_in_each_workers_namespace():
    remap = check_remap("mcem_run.remap", {"state": "odom/obs", "reset": "/start"}, 1)
    assert remap_rules(remap, [""]) == ["/state:=/odom/obs", "/reset:=/start"]
    assert remap_rules({"state": "obs"}, ["/r1", "/r2"]) == ["/r1/state:=/r1/obs", "/r2/state:=/r2/obs"]
    assert driver_name("state", "/r1", {"state": "obs"}) == "/r1/obs"
    assert driver_name("reward", "/r1", {"state": "obs"}) == "/r1/reward"
    with pytest.raises(ValueError, match="'steps' cannot be remapped"):
        check_remap("mcem_run.remap", {"steps": "s"}, 1)
    with pytest.raises(ValueError, match="mcem_run.remap.state = 'a b': expected a topic or service name"):
        check_remap("mcem_run.remap", {"state": "a b"}, 1)
    with pytest.raises(ValueError, match="is absolute: with several workers use a name relative"):
        check_remap("mcem_run.remap", {"state": "/obs"}, 2)


def _opts(tmp_path, **kw):
    base = dict(config=str(OWN), iterations=None, workers=None, processes=False, out=str(tmp_path / "run"),
                algorithm=None, horizon=None, seed=None, set=[], no_bag=False, executor="events", quiet=True,
                resume=None, bags=str(tmp_path / "bags"), driver=None, ns=None, live=None)
    base.update(kw)
    return RunPlan.from_args(argparse.Namespace(**base))


def test_the_plan_of_an_external_driver_run(tmp_path):
    opts = _opts(tmp_path, workers="/r1,/r2", set=["mcem_run.remap={state: obs, reset: start_episode}"])
    plans = opts.nodes
    assert [(p.name, p.namespace) for p in plans] == [("learner", ""), ("controller", "/r1"), ("controller", "/r2"),
                                                    ("recorder", "")]  # no simulator
    assert plans[0].params["workers"] == ["/r1", "/r2"]
    assert plans[0].params["obs_dim"] == 2 and plans[1].params["features"] == ["0 1"]
    assert "obs_dim" not in plans[-1].params  # the recorder takes no shape
    assert all(p.remaps == ["/r1/state:=/r1/obs", "/r1/reset:=/r1/start_episode", "/r2/state:=/r2/obs",
                            "/r2/reset:=/r2/start_episode"] for p in plans)
    assert [(n.kind, n.name) for n in opts.driver_needs()][:4] == [
        ("publisher", "/r1/obs"), ("service", "/r1/start_episode"), ("subscription", "/r1/command"),
        ("publisher", "/r1/reward")]
    assert _opts(tmp_path, ns="/cart").workers == ["/cart"]
    assert _opts(tmp_path, set=["mcem_run.workers=[/a, /b]"]).workers == ["/a", "/b"]
    assert _opts(tmp_path, workers=3).workers == ["/w0", "/w1", "/w2"]
    with pytest.raises(ValueError, match="--workers two: expected a count in 1..64 or namespaces"):
        _opts(tmp_path, workers="two")
    with pytest.raises(ValueError, match="--workers must be in 1..64, got 0"):
        _opts(tmp_path, workers="0")
    with pytest.raises(ValueError, match="--ns /cart names one worker's namespace"):
        _opts(tmp_path, ns="/cart", workers="2")
    with pytest.raises(ValueError, match="mcem_run.driver_timeout = -1"):
        _opts(tmp_path, set=["mcem_run.driver_timeout=-1"])
    with pytest.raises(ValueError, match="mcem_run.reward_node: task 'custom' has no reward function"):
        _opts(tmp_path, set=["mcem_run.reward_node=true"])
    sim = _opts(tmp_path, config=str(REPO / "config" / "mdp2d.yaml"), driver="external")
    assert [p.name for p in sim.nodes] == ["learner", "controller", "recorder"]
    assert sim.cfg["mcem_run"]["driver"] == "external"  # kept in run.json for --resume


def test_the_security_policy_of_an_external_driver_run_has_the_drivers_names(tmp_path):
    from mcem_ros.app.security import run_profiles
    opts = _opts(tmp_path, ns="/cart", set=["mcem_run.remap={state: obs, reset: start_episode}"])
    prof = {p.node: p for p in run_profiles(opts)}
    subscribed = prof["controller"].names["subscribe"]
    assert "/cart/obs" in subscribed and "/cart/state" not in subscribed
    assert prof["controller"].names["request"] == {"/cart/start_episode"}
    assert "/cart/obs" in prof["recorder"].names["subscribe"]  # recorded under the contract's name, read from yours
    assert prof["mcem_run_monitor"].names["request"] == {"/cart/start_episode"}  # the wait for the driver
