"""The example driver of docs/robot.md ("Write your own driver"), run against the stack as the
docs say: every episode it gives the learner is usable."""
from __future__ import annotations

import re

from conftest import REPO, wait_for
from mcem_ros.learning.learner import Learner

DOCS = REPO / "docs" / "robot.md"
DIMS = ["obs_dim:=2", "features:=['0 1 const']", "theta_bounds:=[-10.0, 10.0, -10.0, 10.0, -10.0, 10.0]"]


def example_driver() -> str:
    """The python block of the section "Write your own driver"."""
    text = DOCS.read_text()
    section = text.split("## Write your own driver", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the section holds one complete driver"
    return blocks[0]


def _ros(*params: str):
    return ["--ros-args", *[a for p in params for a in ("-p", p)]]


def test_the_documented_driver_learns_through_the_stack(tmp_path, processes):
    path = tmp_path / "rail_driver.py"
    path.write_text(example_driver())
    ckpt = tmp_path / "ckpt.npz"
    driver = processes.python(str(path), *_ros("mode:=lockstep"))
    ctrl = processes.python("-m", "mcem_ros.nodes.controller",
                            *_ros(*DIMS, "u_low:=[-1.0]", "u_high:=[1.0]"))
    learner = processes.python("-m", "mcem_ros.nodes.learner", *_ros(
        *DIMS, "theta0:=[0.0, 0.0, 0.0]", "sigma:=[1.0]", "max_horizon:=200", "iterations:=2",
        "episodes_per_iteration:=6", "reward_timeout:=2.0", f"checkpoint:={ckpt}"))
    wait_for(lambda: learner.poll() is not None, 180, "the learner to finish 2 iterations")
    log = learner.stdout.read()
    assert learner.returncode == 0, log
    assert driver.poll() is None and ctrl.poll() is None
    assert "not usable" not in log and "dropped" not in log and "missing" not in log, log
    got = Learner.load_checkpoint(ckpt)
    assert got.iteration == 2 and any(got.theta != 0.0)
