"""A ROS 2 robot as it is, learned from a config file alone (mcem_run.driver: topics): a plain
rclpy MuJoCo cart-pole (test/robots/joint_robot.py) behind /joint_states, a forward effort
controller's Float64MultiArray and a std_srvs reset; check-driver on its topics; operator resets."""
from __future__ import annotations

import ast
import csv
import os
import pty
import select
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
import yaml

from conftest import REPO, wait_for
from helpers import mcem

CONFIG = REPO / "config" / "ros2_control_cartpole.yaml"
ROBOT = REPO / "test" / "robots" / "joint_robot.py"


def _ns() -> str:
    return f"/cartpole_{uuid.uuid4().hex[:8]}"


def _robot(processes, ns: str, *args: str):
    return processes.python(str(ROBOT), *args, "--ros-args", "-r", f"__ns:={ns}")


def _config(tmp_path: Path, **changes) -> Path:
    """The example config with the robot's names relative (so that --ns places them) and
    ``changes`` ({'section.key.sub': value}) applied."""
    doc = yaml.safe_load(CONFIG.read_text())
    td = doc["topics_driver"]["ros__parameters"]
    td["joints"]["topic"] = "joint_states"
    td["command"]["topic"] = "effort_controller/commands"
    td["reset"]["service"] = "reset_simulation"
    for key, value in changes.items():
        section, *path = key.split(".")
        d = doc[section]["ros__parameters"]
        for p in path[:-1]:
            d = d.setdefault(p, {})
        d[path[-1]] = value
    out = tmp_path / f"cartpole_{len(list(tmp_path.iterdir()))}.yaml"
    out.write_text(yaml.safe_dump(doc))
    return out


def _returns(run: Path):
    with open(run / "stats.csv") as f:
        return [float(r["mean_return"]) for r in csv.DictReader(f)]


def test_the_robot_is_plain_rclpy_on_the_common_interfaces():
    tree = ast.parse(ROBOT.read_text())
    mods = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    mods |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert not [m for m in mods if m.startswith("mcem")], mods
    assert {"sensor_msgs.msg", "std_msgs.msg", "std_srvs.srv"} <= mods


def test_mcem_run_learns_on_a_ros2_control_robot_from_its_config_alone(processes, tmp_path):
    ns = _ns()
    _robot(processes, ns)
    run = tmp_path / "run"
    proc = mcem("run", str(_config(tmp_path)), "--ns", ns, "--iterations", "3", "--out", str(run), "--no-bag",
                 "--quiet")
    assert proc.returncode == 0, proc.stderr[-3000:]
    returns = _returns(run)
    assert len(returns) == 3
    # from theta0 = 0 the pole falls in about 20 steps; three iterations later it stays up longer
    assert returns[-1] > 1.2 * returns[0], returns


def test_check_driver_names_each_fault_of_the_robots_topics(processes, tmp_path):
    ns = _ns()
    _robot(processes, ns)
    good = mcem("check-driver", str(_config(tmp_path)), "--ns", ns, "--timeout", "30")
    assert good.returncode == 0, good.stdout + good.stderr
    assert "pass  state" in good.stdout and "pass  command" in good.stdout
    # then the contract, through the driver, as for any driver
    assert "now the contract, through the driver" in good.stdout and "pass  episodes  2 of 2 probed episodes usable" in good.stdout
    cases = [  # (config changes, the line's item, what it says)
        ({"topics_driver.joints.topic": "joint_states_nobody"}, "source joints",
         f"nothing publishes {ns}/joint_states_nobody"),
        ({"topics_driver.state": ["joints.position[slider]", "joints.position[elbow]",
                                  "joints.velocity[slider]", "joints.velocity[hinge]"]}, "state",
         "no joint 'elbow' in name[]"),
        ({"topics_driver.joints.type": "sensor_msgs/msg/Imu",
          "topics_driver.state": ["joints.angular_velocity.x"] * 4}, "source joints",
         "carries sensor_msgs/msg/JointState; the config says sensor_msgs/msg/Imu"),
        ({"topics_driver.reward": {"kind": "expression", "expression": "sqrt(x[0] - 100)"}}, "reward",
         "math domain error"),
        ({"topics_driver.command.topic": "effort_controller/nobody"}, "command",
         f"nothing subscribes {ns}/effort_controller/nobody"),
    ]
    for changes, item, text in cases:
        proc = mcem("check-driver", str(_config(tmp_path, **changes)), "--ns", ns, "--timeout", "30")
        fails = [ln for ln in proc.stdout.splitlines() if ln.startswith("FAIL")]
        assert proc.returncode == 1, (changes, proc.stdout, proc.stderr)
        assert any(ln.startswith(f"FAIL  {item}") and text in ln for ln in fails), (changes, proc.stdout)
        assert "Traceback" not in proc.stderr


def _operator_config(tmp_path: Path) -> Path:
    return _config(tmp_path, **{"topics_driver.reset": {"kind": "operator", "prompt": "put the pole up",
                                                         "timeout": 0.5},
                                "learner.episodes_per_iteration": 2, "topics_driver.max_steps": 20})


def test_an_operator_reset_waits_for_a_person_typing_enter(processes, tmp_path):
    ns = _ns()
    _robot(processes, ns)
    run = tmp_path / "run"
    master, slave = pty.openpty()
    proc = processes.start([sys.executable, "-m", "mcem_ros.cli", "run", str(_operator_config(tmp_path)), "--ns", ns,
                            "--iterations", "1", "--out", str(run), "--no-bag"], stdin=slave)
    os.close(slave)
    seen, prompts, asked_at = "", 0, []
    deadline = time.monotonic() + 240
    while proc.poll() is None and time.monotonic() < deadline:
        if select.select([proc.stdout], [], [], 0.2)[0]:
            line = proc.stdout.readline()
            seen += line
            if "put the pole up" in line:
                prompts += 1
                asked_at.append(time.monotonic())
        # the person answers each request after a while: longer than reset.timeout (0.5 s), which
        # an operator's wait never counts against
        if len(asked_at) > 0 and time.monotonic() - asked_at[0] > 1.5:
            os.write(master, b"\n")
            asked_at.pop(0)
    os.close(master)
    assert proc.wait(30) == 0, seen[-3000:]
    assert prompts >= 2, seen[-3000:]  # one per episode
    assert f"[{ns}] put the pole up (or publish true on {ns}/ready)" in seen
    assert len(_returns(run)) == 1


def test_an_operator_reset_is_answered_by_true_on_ready(processes, tmp_path, ros):
    from std_msgs.msg import Bool, String
    from mcem_ros.nodes.common import QOS_LATCHED, QOS_RELIABLE
    node, spin = ros
    ns = _ns()
    _robot(processes, ns)
    asked = []
    node.create_subscription(String, f"{ns}/operator_request", lambda m: asked.append(m.data), QOS_LATCHED)
    ready = node.create_publisher(Bool, f"{ns}/ready", QOS_RELIABLE)
    run = tmp_path / "run"
    proc = processes.start([sys.executable, "-m", "mcem_ros.cli", "run", str(_operator_config(tmp_path)), "--ns", ns,
                            "--iterations", "1", "--out", str(run), "--no-bag", "--quiet"],
                           stdin=subprocess.DEVNULL)
    answered = 0
    while proc.poll() is None:
        wait_for(lambda: asked or proc.poll() is not None, 240, "an operator request", spin)
        if asked and asked.pop(0):  # a request ('' = withdrawn)
            ready.publish(Bool(data=True))
            answered += 1
    assert proc.returncode == 0, proc.stdout.read()[-3000:]
    assert answered >= 2 and len(_returns(run)) == 1


@pytest.mark.parametrize("change, line", [
    ({"end.condition": "abs(x[1] > 0.2"}, "topics_driver: end.condition = 'abs(x[1] > 0.2': not an expression "
                                          "('(' was never closed), at column 4"),
    ({"joints.type": "sensor_msgs/msg/LaserScan"}, "topics_driver: parameter 'joints.type' = "
                                                   "'sensor_msgs/msg/LaserScan' (allowed: sensor_msgs/msg/JointState"),
    ({"state": ["joints.position.slider"]}, "topics_driver: state[0] = 'joints.position.slider': 'position' is an "
                                            "array: give an index"),
    ({"state": ["arm.position[0]"]}, "topics_driver: state[0] = 'arm.position[0]': no source 'arm' (sources: joints)"),
    ({"reset.kind": "teleport"}, "parameter 'reset.kind' = 'teleport' (allowed: service, home, operator, none)"),
    ({"joints.max_age": -1.0}, "parameter 'joints.max_age' = -1.0 is outside the allowed range"),
    ({"command.type": "geometry_msgs/msg/Twist"}, "topics_driver: command.fields = []: geometry_msgs/msg/Twist needs "
                                                  "one field per output (1)"),
    ({"reward.kind": "goal", "reward.goal": [1.0]}, "topics_driver: reward.goal = [1.0]: expected 4 values"),
    ({"reward.expression": "x[4]", "reward.kind": "expression"}, "x[4] is out of range (x has 4 values)"),
    ({"reset.service": ""}, "topics_driver: reset.service is not set (reset.kind service)"),
    ({"reset.kind": "home"}, "topics_driver: reset.kind home needs reset.box"),
    ({"reset.settle": "box"}, "topics_driver: reset.settle is box, but reset.box is empty"),
    ({"mode": "lockstep"}, "topics_driver: parameter 'mode' = 'lockstep': a robot's topics run on their own clock"),
])
def test_every_field_of_the_driver_is_checked_in_one_line(rclpy_context, change, line):
    from rclpy.parameter import Parameter
    from mcem_ros.app.run import topics_params
    from mcem_ros.core.config import coerce, load_config
    from mcem_ros.driver.topics import TopicsDriver
    from mcem_ros.nodes.common import ParameterError
    params = dict(topics_params(load_config(CONFIG), 1), **coerce(change))
    with pytest.raises(ParameterError) as err:
        node = TopicsDriver(context=rclpy_context, parameter_overrides=[Parameter(k, value=v)
                                                                        for k, v in params.items() if v != ""])
        node.destroy_node()
    assert line in str(err.value) and "\n" not in str(err.value)
