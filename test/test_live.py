"""The live view (mcem_ros.nodes.live): channels over foxglove-sdk, a real `mcem run --live`, the layout."""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Dict, List

import numpy as np
import pytest

from conftest import REPO, Processes, wait_for
from helpers import LiveClient as Client
from helpers import free_port

pytest.importorskip("foxglove")
from websockets.exceptions import ConnectionClosed  # noqa: E402

from mcem_ros.interfaces.cdr import StepFields  # noqa: E402
from mcem_ros.nodes.live import (COMMON_TOPICS, TASK_TOPICS, LiveView, helicopter_pose,  # noqa: E402
                                 parse_address, theta_names)
from mcem_ros.learning.tasks import get_task  # noqa: E402

LAYOUT = REPO / "docs" / "foxglove" / "mcem_ros.json"
ITERATIONS = 2


# -- pure parts -----------------------------------------------------------------------------------
@pytest.mark.parametrize("text,expected", [("8765", ("127.0.0.1", 8765)),
                                           ("0.0.0.0:9000", ("0.0.0.0", 9000)),
                                           ("localhost:0", ("localhost", 0))])
def test_parse_address(text, expected):
    assert parse_address(text) == expected


@pytest.mark.parametrize("text", ["", "abc", "host:", "70000", "h:-1"])
def test_parse_address_rejects(text):
    with pytest.raises(ValueError, match=r"parameter 'live' .* 0\.\.65535"):
        parse_address(text)


def test_theta_names_follow_the_feature_blocks():
    heli = get_task("helicopter")
    names = theta_names("helicopter", heli.blocks, 12)
    assert len(names) == len(heli.theta0) == 12
    assert names[:4] == ["aileron_y_err", "aileron_v", "aileron_qx", "aileron_const"]
    assert names[8] == "rudder_qz"
    assert theta_names("mdp2d", get_task("mdp2d").blocks, 2) == ["u_x1", "u_x2"]
    assert theta_names("mdp2d", (((0,), True), ((1,), False)), 2) == ["0_x1", "0_const", "1_x2"]


def test_helicopter_pose_inverts_the_observation():
    from mcem_ros.models.helicopter import Helicopter
    model = Helicopter()
    rng = np.random.default_rng(3)
    for _ in range(20):
        s = np.zeros((1, 19))
        s[0, 3:6] = rng.uniform(-5, 5, 3)
        q = rng.normal(size=4) * [0.1, 0.1, 0.1, 1.0]
        q[3] = abs(q[3]) + 1.0
        s[0, 9:13] = q / np.linalg.norm(q)
        (x, y, z), (qx, qy, qz, qw) = helicopter_pose(model.observe(s)[0])
        n, e, d = s[0, 3:6]
        assert np.allclose([x, y, z], [n, -e, -d], atol=1e-9)
        assert np.allclose([qx, qy, qz, qw], s[0, 9:13] * [1, -1, -1, 1], atol=1e-9)


# -- the server in this process -------------------------------------------------------------------
def _step(t: int, x: np.ndarray, u: np.ndarray) -> StepFields:
    return StepFields(t, "", 7, 0, t, x, x, x, u, u)


def test_slow_client_never_stalls_logging():
    """A client that subscribes and stops reading: logging goes on (no wait), others still get data."""
    n = 1000
    live = LiveView("127.0.0.1:0", task="mdp2d", blocks=(((0, 1), False),), obs_dim=n,
                    step_rate_hz=0.0, backlog=16)
    try:
        stalled = Client(live.port)
        stalled.subscribe({"/state"})
        wait_for(lambda: live.state[""].has_sinks(), 10, "the subscription of the stalled client")
        x = np.linspace(0.0, 1.0, n)
        # ~20 KB per message, 40 MB in all: far beyond socket buffers and the backlog; if a log
        # call waited for the stalled client this loop would never end (pytest-timeout fails it)
        for t in range(2000):
            live.on_step("", _step(t, x, np.zeros(1)))
        fresh = Client(live.port)
        fresh.subscribe({"/state"})
        got: List[Any] = []

        def receive() -> bool:
            live.on_step("", _step(99999, x, np.zeros(1)))
            try:
                m = fresh.read(timeout=0.2)
            except TimeoutError:
                return False
            if m is not None and m[0] == "/state":
                got.append(m[1])
            return bool(got)

        wait_for(receive, 30, "a message for a second client after the stalled one")
        assert got[0]["t"] == 99999 and len(got[0]["x"]) == n
        # what the stalled client still receives is at most what the queues held: far fewer
        # messages than were logged (the oldest are dropped, or the client is disconnected)
        kept = 0
        try:
            while stalled.read(timeout=1.0) is not None:
                kept += 1
        except (TimeoutError, ConnectionClosed):
            pass
        assert kept < 2000
        print(f"stalled client: {kept} of 2000 messages kept")
        stalled.close()
        fresh.close()
    finally:
        live.close()


@pytest.mark.parametrize("task,obs_dim,actions", [("mdp2d", 2, 1), ("helicopter", 12, 4),
                                                  ("robba", 4, 1)])
def test_state_and_command_keep_the_bag_fields(task, obs_dim, actions):
    """x and u stay arrays (the bag's paths /state.x[i], /command.u[j]) beside the named fields."""
    live = LiveView("0", task=task, blocks=get_task(task).blocks, obs_dim=obs_dim, step_rate_hz=0.0)
    try:
        c = Client(live.port)
        c.subscribe({"/state", "/command"})
        wait_for(lambda: live.state[""].has_sinks() and live.command[""].has_sinks(), 10,
                 "the subscriptions")
        x, u = np.arange(obs_dim) + 0.5, -np.arange(actions) - 0.25
        live.on_step("", _step(4, x, u))
        got: Dict[str, Any] = {}
        while len(got) < 2:
            m = c.read(timeout=10)
            if m is not None:
                got[m[0]] = m[1]
        assert got["/state"]["x"] == x.tolist() and got["/state"]["t"] == 4
        assert got["/command"]["u"] == u.tolist()
        named = {k: v for k, v in got["/state"].items() if k not in ("x", "t", "episode_id", "iteration")}
        assert sorted(named.values()) == sorted(x.tolist())
        c.close()
    finally:
        live.close()


def test_task_channels_are_typed():
    """Every channel carries a schema: JSON schemas, the helicopter's scene a well-known one."""
    for task, obs_dim in (("helicopter", 12), ("robba", 4)):
        t = get_task(task)
        live = LiveView("0", task=task, blocks=t.blocks, obs_dim=obs_dim)
        try:
            c = Client(live.port)
            topics = c.topics
            for name in COMMON_TOPICS + TASK_TOPICS[task]:
                assert name.replace("<ns>", "") in topics, name
            for ch in topics.values():
                assert ch["schema"] and ch["schemaName"], ch["topic"]
                if ch["encoding"] == "json":
                    assert ch["schemaEncoding"] == "jsonschema"
            if task == "helicopter":
                assert topics["/live/helicopter"]["schemaName"] == "foxglove.SceneUpdate"
                c.subscribe({"/live/helicopter"})
                wait_for(lambda: live.scene.has_sinks(), 10, "the scene subscription")
                x = np.zeros(12)
                live.on_step("", _step(0, x, np.zeros(4)))
                m = None
                while m is None or m[0] != "/live/helicopter":
                    m = c.read(timeout=10)
                assert len(m[1]) > 0
                state = json.loads(topics["/state"]["schema"])["properties"]
                assert state["x"]["type"] == "array" and "x_err" in state
            else:
                assert "theta_voltage_tilt" in json.loads(topics["/stats"]["schema"])["properties"]
            c.close()
        finally:
            live.close()


# -- a real run -----------------------------------------------------------------------------------
def _mcem(procs: Processes, tmp: Path, name: str, *extra: str):
    return procs.python("-m", "mcem_ros.cli", "run", "config/mdp2d.yaml", "--iterations",
                        str(ITERATIONS), "--out", str(tmp / name), "--bags", str(tmp / "bags"),
                        "--quiet", *extra)


def _thetas(out: Path) -> List[List[float]]:
    return [r["theta"] for r in json.loads((out / "stats.json").read_text())["iterations"]]


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """`mcem run --live` with a subscribed client: what it advertised and sent, and its folders."""
    tmp = tmp_path_factory.mktemp("live")
    procs = Processes()
    try:
        port = free_port()
        proc = _mcem(procs, tmp, "on", "--live", f"127.0.0.1:{port}")
        client = Client(port, timeout=120, proc=proc)
        advertised = dict(client.topics)
        client.subscribe(set(advertised))
        msgs = client.collect(proc)
        out_text = proc.communicate(timeout=120)[0]
        assert proc.returncode == 0, out_text
        yield {"out": tmp / "on", "bags": tmp / "bags", "tmp": tmp, "procs": procs,
               "advertised": advertised, "msgs": msgs}
    finally:
        procs.stop_all()


def test_live_run_advertises_the_channels(live_run):
    adv = live_run["advertised"]
    for name in COMMON_TOPICS:
        assert name.replace("<ns>", "") in adv, name
    props = json.loads(adv["/stats"]["schema"])["properties"]
    for k in ("mean_return", "mean_discounted_return", "ess", "episodes", "reused", "dropped",
              "theta", "sigma", "theta_u_x1", "theta_u_x2", "sigma_u_x1", "clipped"):
        assert k in props, k


def test_live_stats_equal_stats_json(live_run):
    stats = live_run["msgs"].get("/stats", [])
    assert stats, f"no /stats message received; got {sorted(live_run['msgs'])}"
    rows = {r["iteration"]: r for r in json.loads((live_run["out"] / "stats.json").read_text())["iterations"]}
    for m in stats:
        row = rows[m["iteration"]]
        assert m["theta"] == row["theta"]
        assert [m["theta_u_x1"], m["theta_u_x2"]] == row["theta"]
        assert m["sigma"] == row["sigma"] and m["ess"] == row["ess"]
        assert m["episodes"] == row["episodes"]
        assert m["clipped"] is row["clipped"]  # clipped to theta_bounds, as stats.json says
    assert live_run["msgs"].get("/state") and live_run["msgs"].get("/command")
    s = live_run["msgs"]["/state"][0]
    assert len(s["x"]) == 2 and s["x1"] == s["x"][0]
    assert len(live_run["msgs"]["/command"][0]["u"]) == 1  # the array, as CommandVector.u
    eps = live_run["msgs"].get("/live/episodes", [])
    assert eps and all(e["length"] >= 1 and e["aborted"] is False for e in eps)


def test_learning_is_the_same_with_live_off(live_run):
    procs: Processes = live_run["procs"]
    proc = _mcem(procs, live_run["tmp"], "off")
    out_text = proc.communicate(timeout=300)[0]
    assert proc.returncode == 0, out_text
    on, off = _thetas(live_run["out"]), _thetas(live_run["tmp"] / "off")
    assert len(on) == len(off) == ITERATIONS
    assert on == off  # bit for bit: JSON floats round-trip exactly


def _layout_topics(doc: Dict[str, Any]) -> Dict[str, str]:
    """Every topic a layout's panels use -> the panel id."""
    used: Dict[str, str] = {}
    for pid, cfg in doc["configById"].items():
        for p in cfg.get("paths", []):
            used[re.match(r"(/[A-Za-z0-9_/]+)", p["value"]).group(1)] = pid
        for t in cfg.get("topics", {}):
            used[t] = pid
        if cfg.get("topicPath"):
            used[re.match(r"(/[A-Za-z0-9_/]+)", cfg["topicPath"]).group(1)] = pid
    return used


def test_layout_topics_exist_in_the_bag_or_live(live_run):
    from mcap.reader import make_reader
    doc = json.loads(LAYOUT.read_text())
    panels = set(doc["configById"])
    assert set(re.findall(r'"([A-Za-z0-9]+![A-Za-z0-9_]+)"', json.dumps(doc["layout"]))) == panels
    bag_topics = set()
    for f in live_run["bags"].glob("*/000/*.mcap"):
        with open(f, "rb") as fh:
            bag_topics |= {c.topic for c in make_reader(fh).get_summary().channels.values()}
    assert bag_topics, "the run recorded no bag"
    live_only = {t for ts in TASK_TOPICS.values() for t in ts} | {"/live/episodes"}
    for topic, pid in _layout_topics(doc).items():
        if topic.startswith("/live/"):
            assert topic in live_only, (pid, topic)  # documented as live only
        else:
            assert topic in bag_topics, (pid, topic)
            assert topic in live_run["advertised"], (pid, topic)  # the same name live
    assert "/live/helicopter" in _layout_topics(doc)


def test_learner_node_parameter(rclpy_context):
    """`-p live:=0` (an integer on the command line) starts the view; a bad value names the field."""
    from rclpy.parameter import Parameter

    from mcem_ros.nodes.common import ParameterError
    from mcem_ros.nodes.learner import LearnerNode
    node = LearnerNode(context=rclpy_context, parameter_overrides=[Parameter("live", value=0)])
    try:
        assert node.live is not None and node.live.port > 0
        c = Client(node.live.port)
        assert "/stats" in c.topics and "/state" in c.topics
        c.close()
    finally:
        node.destroy_node()
    assert node.live.server is None  # stopped with the node
    with pytest.raises(ParameterError, match=r"learner: parameter 'live' = 'nope'"):
        LearnerNode(context=rclpy_context, parameter_overrides=[Parameter("live", value="nope")])
    off = LearnerNode(context=rclpy_context)
    try:
        assert off.live is None
    finally:
        off.destroy_node()


def test_foxglove_not_imported_with_live_off():
    import subprocess
    import sys
    code = ("import sys, rclpy\n"
            "from rclpy.context import Context\n"
            "from mcem_ros.nodes.learner import LearnerNode\n"
            "import mcem_ros.cli, mcem_ros.app.run\n"
            "ctx = Context(); rclpy.init(context=ctx)\n"
            "node = LearnerNode(context=ctx)\n"
            "assert node.live is None\n"
            "node.destroy_node(); ctx.try_shutdown()\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'foxglove'))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
