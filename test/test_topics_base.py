"""A Twist/Odometry base learned from a config file alone: test/robots/unicycle_base.py (plain
rclpy: /odom, /imu, /cmd_vel, a docking funnel at the start) and `mcem run
config/diff_drive_base.yaml` (mcem_run.driver: topics, drive-home reset). The robot must reach
its goal better than it starts: the mean return rises over the run."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from conftest import REPO

CONFIG = REPO / "config" / "diff_drive_base.yaml"
ROBOT = REPO / "test" / "robots" / "unicycle_base.py"
#: short: episodes of 40 ticks with 0.1 s of the base's own time each (it reaches the goal in
#: about 20), 6 episodes per iteration, 3 iterations
SHORT = ("topics_driver.max_steps=40", "learner.max_horizon=40", "learner.episodes_per_iteration=6")


def _returns(out: Path):
    return [r["mean_return"] for r in json.loads((out / "stats.json").read_text())["iterations"]]


def test_mcem_run_learns_to_drive_a_twist_odometry_base_to_its_goal(processes, tmp_path):
    robot = processes.python(str(ROBOT), "--home-assist", "--dt", "0.1")
    out = tmp_path / "run"
    env = dict(os.environ, PYTHONUNBUFFERED="1", MCEM_DEBUG="")
    args = [sys.executable, "-m", "mcem_ros.cli", "run", str(CONFIG), "--iterations", "3", "--out", str(out),
            "--no-bag", "--quiet"]
    for item in SHORT:
        args += ["--set", item]
    # `mcem run` waits for the base's topics itself (mcem_run.driver_timeout)
    run = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=240,
                         stdin=subprocess.DEVNULL)
    assert robot.poll() is None, "the base exited during the run"
    assert run.returncode == 0, run.stdout + run.stderr
    returns = _returns(out)
    assert len(returns) == 3
    print(f"mean return per iteration: {returns}")
    # the drive-home resets brought it back each time (no episode lost), and it learned to go
    assert returns[-1] > 1.5 * returns[0], returns
