"""Bounded harm on a shared ROS domain: an injected policy is not run; the SROS2 policy covers
each node's endpoints exactly; security switched on without DDS Security is one clear line."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest
import rclpy
from rcl_interfaces.msg import Log
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy

from conftest import REPO, wait_for
from mcem_msgs.msg import EpisodeEvent, PolicyParams, Step
from mcem_ros.nodes.common import QOS_LATCHED, QOS_STEPS

RUN_ID = "runa1"


@pytest.mark.parametrize("theta", [("500", "500"), ("55", "9")], ids=["outside", "inside"])
@pytest.mark.parametrize("run_id", ["copy", "empty"])
def test_a_second_process_cannot_make_the_controller_run_its_theta(processes, ros, run_id, theta):
    """The learner's assignment runs; a second process that publishes `policy` (the run id
    copied from the learner's message, or none; theta outside theta_bounds or inside them) is
    refused by the controller, which follows only the run's learner node: the assigned episode
    goes on and the injected one never starts."""
    node, spin = ros
    processes.python("-m", "sim_nodes.mdp2d_sim")
    processes.python("-m", "mcem_ros.nodes.controller", "--ros-args", "-p", f"run_id:={RUN_ID}",
                     "-p", "state_timeout:=30.0", "-p", "learner:=/test_peer")
    steps, events, logs = [], [], []
    node.create_subscription(Step, "steps", steps.append, QOS_STEPS)
    node.create_subscription(EpisodeEvent, "episode", events.append, QOS_STEPS)
    node.create_subscription(Log, "/rosout", logs.append, QoSProfile(
        depth=1000, reliability=QoSReliabilityPolicy.RELIABLE, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL))
    learner = node.create_publisher(PolicyParams, "policy", QOS_LATCHED)
    wait_for(lambda: learner.get_subscription_count() >= 1, 60, "the controller's policy subscription", spin)
    m = PolicyParams(run_id=RUN_ID, iteration=0, episode_id=0, horizon=10**6, run_seed=3, theta=[5.0, -1.0],
                     sigma=[0.5, 0.5], block_sizes=[2], algorithm="mcem", exploration="episode")
    m.header.stamp = node.get_clock().now().to_msg()
    learner.publish(m)
    wait_for(lambda: len(steps) > 20, 60, "steps of the assigned episode", spin)
    injector = processes.python("test/policy_injector.py", run_id, *theta)
    refused = "policy refused: published by /policy_injector, not by the run's learner /test_peer"
    wait_for(lambda: any(lg.name == "controller" and refused in lg.msg for lg in logs)
             or any(e.episode_id == 900 for e in events) or injector.poll() is not None, 60,
             "the controller to refuse the injected policy", spin)
    assert injector.poll() is None, injector.stdout.read()
    assert not any(e.episode_id == 900 for e in events), "the injected policy was run"
    n = len(steps)
    wait_for(lambda: len(steps) > n + 20, 60, "the assigned episode to go on", spin)
    assert {s.episode_id for s in steps} == {0}
    assert [(e.event, e.episode_id) for e in events] == [(EpisodeEvent.START, 0)]
    assert max(abs(s.u_raw[0]) for s in steps) < 50.0  # theta (5, -1) on states near (1, 0)
    # nor can it widen the box through the controller's parameter service
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(node, "controller")
    wait_for(client.services_are_ready, 60, "the controller's parameter services", spin)
    fut = client.set_parameters([Parameter("theta_bounds", value=[-1e3, 1e3, -1e3, 1e3])])
    wait_for(fut.done, 60, "the answer to set_parameters", spin)
    assert not fut.result().results[0].successful and "read-only" in fut.result().results[0].reason


def _keystore(tmp_path):
    """A keystore whose root enclave holds placeholder files (enough for rcl to ask the middleware
    for a secured participant)."""
    from mcem_ros.nodes.security import ENCLAVE_FILES
    enclaves = tmp_path / "keystore" / "enclaves"
    enclaves.mkdir(parents=True)
    for name in ENCLAVE_FILES:
        (enclaves / name).write_text("placeholder\n")
    return tmp_path / "keystore"


@pytest.mark.parametrize("with_keystore", [False, True])
@pytest.mark.parametrize("what", ["mcem run", "controller node"])
def test_security_enabled_without_dds_security_is_one_line_and_exit_2(tmp_path, what, with_keystore):
    """ROS_SECURITY_ENABLE=true on the PyPI Fast DDS: without a keystore rcl would run the node
    unsecured without a word, with one Fast DDS raises a traceback; both are one line and exit 2,
    and `mcem run` creates nothing."""
    env = dict(os.environ, ROS_SECURITY_ENABLE="true", PYTHONUNBUFFERED="1")
    if with_keystore:
        env.update(ROS_SECURITY_KEYSTORE=str(_keystore(tmp_path)), ROS_SECURITY_STRATEGY="Enforce")
    out = tmp_path / "run"
    argv = (["-m", "mcem_ros.cli", "run", str(REPO / "config" / "mdp2d.yaml"), "--out", str(out),
             "--bags", str(tmp_path / "bags"), "--iterations", "1"] if what == "mcem run"
            else ["-m", "mcem_ros.nodes.controller"])
    proc = subprocess.run([sys.executable, *argv], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)
    lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1, lines
    assert "ROS_SECURITY_ENABLE=true, but the middleware (rmw_fastrtps_cpp) has no DDS Security" in lines[0]
    assert "unset ROS_SECURITY_ENABLE" in lines[0] and "docs/security.md" in lines[0]
    assert not out.exists() and not (tmp_path / "bags").exists()


def test_the_middleware_check_leaves_the_environment_as_it_was(monkeypatch):
    from mcem_ros.nodes.security import SecurityError, check_security, security_error
    monkeypatch.delenv("ROS_SECURITY_ENABLE", raising=False)
    check_security()  # security off: nothing to check
    assert security_error(RuntimeError("failed to initialize rcl")) is None
    monkeypatch.setenv("ROS_SECURITY_ENABLE", "true")
    monkeypatch.setenv("ROS_SECURITY_STRATEGY", "Permissive")
    monkeypatch.delenv("ROS_SECURITY_KEYSTORE", raising=False)
    before = dict(os.environ)
    with pytest.raises(SecurityError, match="has no DDS Security"):
        check_security()
    assert dict(os.environ) == before
    # rcl's own refusal (e.g. a missing enclave under Enforce on a ROS 2 install) is one line too
    err = security_error(RuntimeError("failed to initialize rcl: SECURITY ERROR: directory '/ks/enclaves' "
                                      "does not exist., at /project/src/rcl/security.c:202"))
    assert "\n" not in str(err) and "directory '/ks/enclaves' does not exist." in str(err)
    assert "ROS_SECURITY_KEYSTORE=(unset), ROS_SECURITY_STRATEGY=Permissive" in str(err)
    assert "create_enclave" in str(err) and "security.c" not in str(err)


#: what every ROS 2 node has besides its own endpoints (rclpy's logging, parameter events,
#: parameter and type description services; ~ = the node's own name): ignored when comparing a
#: node's endpoints with its policy, required in the policy (SROS2 would refuse them otherwise)
BUILTIN = {"publish": {"/rosout", "/parameter_events"}, "subscribe": set(), "request": set(),
           "reply": {"~/describe_parameters", "~/get_parameter_types", "~/get_parameters",
                     "~/get_type_description", "~/list_parameters", "~/set_parameters",
                     "~/set_parameters_atomically"}}


def _builtin(kind, ns, name):
    own = f"{ns.rstrip('/')}/{name}"
    return {own + n[1:] if n.startswith("~") else n for n in BUILTIN[kind]}


def _graph_differences(probe, profiles):
    """What differs between the ROS graph (every node but ``probe``: enclave, publishers,
    subscriptions, services, clients) and the policy's profiles; [] when they agree."""
    graph = {(ns, name): enclave for name, ns, enclave in probe.get_node_names_and_namespaces_with_enclaves()
             if name != probe.get_name()}
    want = {(p.namespace, p.node): p for p in profiles}
    diff = [f"node {k} is not in the policy" for k in sorted(set(graph) - set(want))]
    diff += [f"node {k} of the policy is not running" for k in sorted(set(want) - set(graph))]
    for (ns, name) in sorted(set(graph) & set(want)):
        prof = want[(ns, name)]
        if graph[(ns, name)] != prof.enclave:
            diff.append(f"{ns} {name}: enclave {graph[(ns, name)]}, policy {prof.enclave}")
        try:
            got = {"publish": probe.get_publisher_names_and_types_by_node(name, ns),
                   "subscribe": probe.get_subscriber_names_and_types_by_node(name, ns),
                   "reply": probe.get_service_names_and_types_by_node(name, ns),
                   "request": probe.get_client_names_and_types_by_node(name, ns)}
        except Exception as exc:  # the node left the graph meanwhile
            diff.append(f"{ns} {name}: {exc}")
            continue
        for kind, pairs in got.items():
            builtin = _builtin(kind, ns, name)
            names = {t for t, _ in pairs}
            if not builtin <= prof.names[kind]:
                diff.append(f"{ns} {name} {kind}: the policy lacks {sorted(builtin - prof.names[kind])}")
            if names - builtin != prof.names[kind] - builtin:
                diff.append(f"{ns} {name} {kind}: graph {sorted(names - builtin)}, policy "
                            f"{sorted(prof.names[kind] - builtin)}")
    return diff


@pytest.mark.parametrize("how", [["--workers", "2"], ["--workers", "2", "--processes"],
                                 ["--set", "controller.mode=realtime", "--set", "mdp2d_sim.mode=realtime"]],
                         ids=["composed", "processes", "realtime controller in its own process"])
def test_the_policy_gives_each_node_exactly_its_topics_and_services(tmp_path, processes, rclpy_context, how):
    """`mcem security policy` for a run, compared with that run's ROS graph: each node runs in its
    policy's enclave, and has exactly the publishers, subscriptions, services and clients of its
    profile (besides the built-in ones, which the profile must hold too)."""
    from mcem_ros.app.security import read_policy
    config = str(REPO / "config" / "mdp2d.yaml")
    policy = tmp_path / "policy.xml"
    made = subprocess.run([sys.executable, "-m", "mcem_ros.cli", "security", "policy", config, *how, "--out",
                           str(policy)], capture_output=True, text=True, timeout=120)
    assert made.returncode == 0, made.stderr
    profiles = read_policy(policy.read_text())
    run = processes.python("-m", "mcem_ros.cli", "run", config, *how, "--iterations", "100000", "--quiet",
                           "--out", str(tmp_path / "run"), "--bags", str(tmp_path / "bags"))
    probe = rclpy.create_node("policy_probe", context=rclpy_context)
    ex = rclpy.executors.SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(probe)
    diff = ["the run has not started"]
    deadline = time.monotonic() + 120
    while diff and time.monotonic() < deadline and run.poll() is None:
        ex.spin_once(timeout_sec=0.2)
        diff = _graph_differences(probe, profiles)
    assert run.poll() is None, run.stdout.read()
    assert diff == []
    assert len(profiles) == (7 if "--processes" in how else 6 if "2" in how else 4)
    ex.shutdown()
    probe.destroy_node()


@pytest.mark.parametrize("task", ["mdp2d", "helicopter", "robba"])
def test_the_shipped_policies_are_those_of_the_shipped_configs(monkeypatch, tmp_path, task):
    """docs/security/<task>.policy.xml is what `mcem security policy config/<task>.yaml
    --processes` writes now, in sros2's policy format (version 0.2.0: enclaves of profiles of
    topics / services lists, each ALLOW for one access)."""
    import xml.etree.ElementTree as ET
    from mcem_ros.cli import main
    monkeypatch.chdir(REPO)
    out = tmp_path / "policy.xml"
    assert main(["security", "policy", f"config/{task}.yaml", "--processes", "--out", str(out)]) == 0
    shipped = REPO / "docs" / "security" / f"{task}.policy.xml"
    assert out.read_text() == shipped.read_text(), f"rewrite {shipped} with the command above"
    root = ET.fromstring(shipped.read_text())
    assert root.tag == "policy" and root.attrib == {"version": "0.2.0"}
    assert [e.tag for e in root] == ["enclaves"]
    for enclave in root[0]:
        assert enclave.tag == "enclave" and enclave.get("path", "").startswith("/mcem_ros/")
        assert [e.tag for e in enclave] == ["profiles"]
        for profile in enclave[0]:
            assert profile.tag == "profile" and set(profile.attrib) == {"ns", "node"}
            for group in profile:
                allowed = {"topics": {"publish", "subscribe"}, "services": {"reply", "request"}}[group.tag]
                assert len(group.attrib) == 1 and set(group.attrib) <= allowed
                assert set(group.attrib.values()) == {"ALLOW"} and len(group)
                assert {e.tag for e in group} == {group.tag[:-1]}


@pytest.mark.parametrize("run_id", ["copy", "empty"])
def test_an_injected_assignment_inside_the_bounds_is_in_no_bag_and_no_update(tmp_path, processes, run_id):
    """`mcem run` with a bag while a second process publishes `policy` (theta [55, 9], inside
    the default theta_bounds; the run id copied or empty): the controller never runs it, the
    bag holds none of its assignments, and the run learns what the batch learner learns."""
    from mcem_ros.bag.reader import decode, open_bag
    from helpers import batch_thetas
    injector = processes.python("test/policy_injector.py", run_id, "55", "9")
    out = tmp_path / "run"
    run = processes.python("-m", "mcem_ros.cli", "run", str(REPO / "config" / "mdp2d.yaml"), "--iterations", "3",
                           "--out", str(out), "--bags", str(tmp_path / "bags"), "--quiet",
                           "--set", "learner.episodes_per_iteration=10", "--set", "mcem_run.evaluation={runs: 0}")
    wait_for(lambda: run.poll() is not None, 240, "the run to finish")
    log = run.stdout.read()
    assert run.returncode == 0, log
    processes.stop(injector)
    assert "injected theta [55.0, 9.0]" in injector.stdout.read(), "the injector never saw the learner"
    assert "policy refused: published by /policy_injector" in log, log
    bag = open_bag(out / "bag" / "000")
    assigned = [decode(m) for m in bag.messages([t for t in bag.topics if t.endswith(("policy", "assignments"))])]
    assert assigned and all(m.episode_id != 900 for m in assigned)
    events = [decode(m) for m in bag.messages(["/episode"])]
    assert events and all(e.episode_id != 900 for e in events)
    stats = json.loads((out / "stats.json").read_text())
    assert [r["theta"] for r in stats["iterations"]] == batch_thetas(3, n=10)
