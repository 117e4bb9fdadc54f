"""Your own robot over DDS: `mcem check-driver` against drivers written from docs/robot.md alone
(test/own_driver.py, good and broken) and against the shipped sims; `mcem run --driver external`
with such a driver (stats, bag, resume, live view); the no-progress stop; incompatible QoS
reported by the node that sees it."""
from __future__ import annotations

import json
import subprocess
import uuid
from pathlib import Path

import pytest
import yaml

from conftest import REPO, wait_for
from helpers import OWN, LiveClient, free_port, mcem

def _ns(tag: str) -> str:
    """A namespace of its own per test: a driver of an earlier test that is still leaving the
    graph cannot answer for this one."""
    return f"/{tag}_{uuid.uuid4().hex[:6]}"


def _driver(processes, ns: str, broken: str = "", *extra: str):
    proc = processes.python("test/own_driver.py", "--ns", ns, *(["--broken", broken] if broken else []), *extra)
    wait_for(lambda: proc.stdout.readline().startswith("driver ready") or proc.poll() is not None, 60,
             "the driver to start")
    assert proc.poll() is None
    return proc


def _config(tmp_path: Path, base: Path = OWN, **controller) -> Path:
    """``base`` with some controller settings changed."""
    doc = yaml.safe_load(base.read_text())
    doc["controller"]["ros__parameters"].update(controller)
    out = tmp_path / base.name
    out.write_text(yaml.safe_dump(doc))
    return out


def _check(config: Path, ns: str) -> subprocess.CompletedProcess:
    return mcem("check-driver", str(config), "--ns", ns, "--timeout", "30")


def _lines(proc: subprocess.CompletedProcess, mark: str):
    return {ln.split()[1]: ln for ln in proc.stdout.splitlines() if ln.startswith(mark)}


def test_check_driver_passes_a_driver_that_keeps_the_contract(processes):
    ns = _ns("good")
    _driver(processes, ns)
    proc = _check(OWN, ns)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert set(_lines(proc, "pass")) == {"types", "drivers", "qos", "reset", "lockstep", "stamps", "state", "reward",
                                         "terminal", "episodes"}
    assert proc.stdout.splitlines()[-1] == "the driver keeps every item checked: a run with it works"


@pytest.mark.parametrize("broken,item,text", [
    ("no_reset_reward", "reward", "2 of 2 episodes unusable: missing rewards for 1 of 41 steps (first t=0)"),
    ("command_latched", "qos", "durability: the subscription requests transient local, the publisher offers volatile"),
    ("repeated_stamps", "stamps", "2 of 2 episodes unusable: aborted: state stamp not increasing: got "),
    ("nan", "state", "2 of 2 episodes unusable: aborted: non-finite state: x = [nan, nan]"),
    ("wrong_dim", "state", "2 of 2 episodes unusable: aborted: state has 3 values, expected obs_dim = 2"),
    ("reset_hangs", "reset", "2 of 2 episodes unusable: aborted: reset not answered within 1.0 s"),
])
def test_check_driver_flags_each_broken_driver(processes, tmp_path, broken, item, text):
    ns = _ns(broken)
    _driver(processes, ns, broken)
    proc = _check(_config(tmp_path, reset_timeout=1.0), ns)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    failed = _lines(proc, "FAIL")
    assert item in failed and text in failed[item], proc.stdout
    assert "— fix: " in failed[item]


@pytest.mark.parametrize("task,config", [("mdp2d", "mdp2d"), ("helicopter", "helicopter"), ("robba", "robba"),
                                         ("gym", "gym_inverted_pendulum")])
def test_check_driver_passes_the_shipped_sims(processes, task, config):
    config = REPO / "config" / f"{config}.yaml"
    ns = _ns(task)
    sim = processes.python("-m", f"sim_nodes.{task}_sim", "--ros-args", "--params-file", str(config),
                           "-r", f"__ns:={ns}")
    proc = _check(config, ns)
    assert sim.poll() is None
    assert proc.returncode == 0, proc.stdout + proc.stderr


def _rows(out: Path):
    return json.loads((out / "stats.json").read_text())["iterations"]


def test_mcem_run_drives_an_external_driver_with_stats_bag_live_view_and_resume(processes, tmp_path):
    pytest.importorskip("foxglove")
    from mcem_ros.bag.reconstruct import reconstruct

    ns, out, port = _ns("cart"), tmp_path / "run", free_port()
    log = tmp_path / "run.log"
    with open(log, "w") as f:
        run = processes.python("-m", "mcem_ros.cli", "run", str(OWN), "--ns", ns, "--out", str(out),
                               "--bags", str(tmp_path / "bags"), "--live", str(port), "--quiet",
                               stdout=f, stderr=subprocess.STDOUT)
        # the run says what it waits for until the driver is there
        wait_for(lambda: "waiting for the driver: a publisher of " + ns + "/state" in log.read_text()
                 or run.poll() is not None, 60, "the run to wait for the driver")
        client = LiveClient(port, proc=run)  # the live view is up while the run waits
        client.subscribe(set(client.topics))
        _driver(processes, ns)
        msgs = client.collect(run)
        wait_for(lambda: run.poll() is not None, 240, "the run to finish")
    text = log.read_text()
    assert run.returncode == 0, text
    assert f"driver found: {ns}/command, {ns}/reset, {ns}/reward, {ns}/state" in text
    assert f"live view on ws://127.0.0.1:{port} (Foxglove: docs/foxglove.md)" in text  # on the terminal
    rows = _rows(out)
    # the live view showed the run: its stats as in stats.json, the driver's states
    assert [m["theta"] for m in msgs.get("/stats", [])] == [r["theta"] for r in rows], sorted(msgs)
    assert msgs.get(f"{ns}/state") and len(msgs[f"{ns}/state"][0]["x"]) == 2, sorted(msgs)
    assert [r["iteration"] for r in rows] == [0, 1] and all("value" not in r for r in rows)
    header = (out / "stats.csv").read_text().splitlines()[0].split(",")
    assert "value" not in header and "mean_return" in header
    assert rows[-1]["theta"] != [0.0, 0.0]
    for f in ("curve.png", "theta.yaml", "checkpoint.npz", "run.json"):
        assert (out / f).stat().st_size > 0
    rec = reconstruct([out / "bag"])
    used = {e.episode_id for e in rec.episodes}
    assert len(used) >= 16 and not rec.skipped  # every episode of both iterations is in the bag
    # resume: one more iteration into a new bag segment
    resumed = mcem("run", "--resume", str(out), "--iterations", "3", "--quiet")
    assert resumed.returncode == 0, resumed.stderr
    assert [r["iteration"] for r in _rows(out)] == [0, 1, 2]
    assert sorted(p.name for p in (out / "bag").iterdir() if p.is_dir()) == ["000", "001"]


def _starts(bag: Path) -> int:
    """START events recorded in a run's bag."""
    from mcem_ros.bag.reader import decode, open_bag
    b = open_bag(bag)
    return sum(1 for m in b.messages([t for t in b.topics if t.endswith("/episode")]) if decode(m).event == 0)


@pytest.mark.parametrize("broken,reason,launch", [
    ("no_reset_reward", "missing reward for t = 0 — every state, the reset state included, needs a reward "
                        "with its stamp (docs/robot.md); run `mcem check-driver CONFIG`", "composed"),
    ("reset_fails", "reset failed: the cart is not on its rails — the driver's `reset` answered success: false",
     "--processes"),
    ("repeated_stamps", "state stamp not increasing: got ", "composed"),
    ("command_latched", "", "composed"),
])
def test_a_driver_that_never_gives_a_usable_episode_stops_the_run_and_resume_works_after_the_fix(
        processes, tmp_path, broken, reason, launch):
    ns, out = _ns(broken), tmp_path / "run"
    _driver(processes, ns, broken)
    limit = 5
    proc = mcem("run", str(OWN), "--ns", ns, "--out", str(out), "--bags", str(tmp_path / "bags"), "--quiet",
                 "--set", f"learner.max_unusable={limit}", "--set", "learner.reward_timeout=0.5",
                 "--set", "controller.reset_backoff_max=0.2", "--set", "controller.state_timeout=0.3",
                 *([launch] if launch != "composed" else []))
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 1, proc.stderr
    if broken == "command_latched":  # refused at the start, naming the topic, the driver and the policy
        reason = (f"incompatible QoS on {ns}/command with the subscription of {ns}/my_robot_driver: durability: "
                  f"the subscription requests transient local, the publisher offers volatile")
        limit = 0
        assert lines[-1].startswith(reason), lines[-1]
    else:
        assert lines[-1].startswith(f"{limit} episodes in a row unusable: {reason}"), lines[-1]
    assert lines[-1].endswith(f"0 iteration(s) (0 in this start) kept in {out}; after the fix, continue "
                              f"with `mcem run --resume {out}`")
    assert "Traceback" not in proc.stderr
    if limit:
        assert _starts(out / "bag" / "000") <= limit  # it stopped within max_unusable episodes
    if broken == "command_latched":  # named once (the run's line; the controller's own warning at most)
        named = [ln for ln in lines if f"incompatible QoS on {ns}/command with " in ln and "durability" in ln]
        assert 1 <= len(named) <= 2, lines
    if broken == "reset_fails":  # once per kind, with a count: not a line per attempt
        log = (out / "logs" / f"{ns.strip('/')}_controller.log").read_text().splitlines()
        assert sum("aborted: reset failed" in ln for ln in log) == 1, log
    if broken != "no_reset_reward":
        return
    # the run folder keeps everything: after the fix the same run goes on
    processes.stop(processes.procs[0])
    _driver(processes, ns)
    resumed = mcem("run", "--resume", str(out), "--quiet")
    assert resumed.returncode == 0, resumed.stderr
    assert [r["iteration"] for r in _rows(out)] == [0, 1]
    assert sorted(p.name for p in (out / "bag").iterdir() if p.is_dir()) == ["000", "001"]


def test_a_node_reports_an_incompatible_qos_once_naming_the_topic_the_other_node_and_the_policy(rclpy_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile
    from std_msgs.msg import Bool
    from mcem_ros.nodes.common import QOS_RELIABLE, qos_events

    ns = _ns("qos")
    ours = rclpy.create_node("controller", namespace=ns, context=rclpy_context)
    said, events = [], []

    class Log:
        def warning(self, text: str) -> None:
            said.append(text)
    ours.get_logger = lambda: Log()  # type: ignore[method-assign]
    callbacks = qos_events(ours, "command", QOS_RELIABLE, True, also=lambda info: events.append(info) and False)
    ours.create_publisher(Bool, "command", QOS_RELIABLE, event_callbacks=callbacks)
    latched = QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(ours)
    peers = []
    for k in range(2):  # a driver subscribes transient local; then a second one
        peers.append(rclpy.create_node(f"driver{k}", namespace=ns, context=rclpy_context))
        peers[-1].create_subscription(Bool, "command", lambda m: None, latched)
        wait_for(lambda: events and events[-1].total_count > k, 30, f"incompatible subscription {k + 1}",
                 lambda: ex.spin_once(timeout_sec=0.05))
    assert len(said) == 1, said
    assert said[0].startswith(f"incompatible QoS on {ns}/command with the subscription of {ns}/driver0")
    assert "durability: the subscription requests transient local, the publisher offers volatile" in said[0]
    ex.shutdown()
    for n in peers + [ours]:
        n.destroy_node()


def test_two_realtime_robots_with_their_own_names(processes, tmp_path):
    """Two drivers at 20 Hz in namespaces of their own, each under its own names (mcem_run.remap),
    one learner: each episode takes about a second, so one robot alone cannot take them all."""
    tag = _ns("fleet")
    robots = [f"{tag}/r{k}" for k in range(2)]
    for ns in robots:
        _driver(processes, ns, "", "--realtime", "20", "--ros-args", "-r", "state:=obs", "-r", "reset:=start_episode")
    out = tmp_path / "run"
    proc = mcem("run", str(OWN), "--workers", ",".join(robots), "--iterations", "1", "--out",
                 str(out), "--bags", str(tmp_path / "bags"), "--quiet",
                 "--set", "mcem_run.remap={state: obs, reset: start_episode}", "--set", "controller.mode=realtime",
                 "--set", "controller.rate_hz=20.0", "--set", "controller.state_timeout=0.5",
                 "--set", "learner.max_horizon=20")
    assert proc.returncode == 0, proc.stderr
    rows = _rows(out)
    assert len(rows) == 1 and rows[0]["episodes"] == 8
    from mcem_ros.bag.reconstruct import reconstruct
    workers = {e.worker for e in reconstruct([out / "bag"]).episodes}
    assert workers == set(robots)  # both robots ran episodes of the one learner
    from mcem_ros.bag.reader import open_bag
    topics = open_bag(out / "bag" / "000").topics
    assert topics[f"{robots[0]}/state"].count > 0  # the bag keeps the contract's names


def test_a_driver_that_never_appears_ends_the_wait_with_one_line(tmp_path):
    ns, out = _ns("nobody"), tmp_path / "run"
    proc = mcem("run", str(OWN), "--ns", ns, "--out", str(out), "--bags", str(tmp_path / "bags"), "--quiet",
                 "--set", "mcem_run.driver_timeout=1.0")
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 1, proc.stderr
    assert lines[0].startswith(f"waiting for the driver: a publisher of {ns}/state, the service {ns}/reset, "
                               f"a subscription of {ns}/command, a publisher of {ns}/reward (0 s of 1 s, "
                               f"mcem_run.driver_timeout)")
    assert lines[-1].startswith(f"no driver within 1 s: nothing publishes {ns}/state, nothing serves {ns}/reset, "
                                f"nothing subscribes {ns}/command, nothing publishes {ns}/reward — start the driver")
    assert lines[-1].endswith(f"after the fix, continue with `mcem run --resume {out}`")
