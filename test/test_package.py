"""The core library stays free of ROS: it imports without rclpy."""
from __future__ import annotations

import subprocess
import sys

CORE = ["mcem_ros.schedules", "mcem_ros.policy", "mcem_ros.rewards", "mcem_ros.mstep",
        "mcem_ros.importance", "mcem_ros.learner", "mcem_ros.rollout", "mcem_ros.episode",
        "mcem_ros.seeding", "mcem_ros.assembly", "mcem_ros.control", "mcem_ros.tasks",
        "mcem_ros.config", "mcem_ros.models.mdp2d", "mcem_ros.models.helicopter",
        "mcem_ros.models.robba", "mcem_ros.models.robba_sensors", "mcem_ros.models.estimation"]


def test_core_modules_do_not_import_rclpy():
    code = ("import importlib, sys\n"
            f"for m in {CORE!r}: importlib.import_module(m)\n"
            "import mcem_ros.tasks as t\n"
            "[t.get_task(n).make_model() for n in t.TASKS]\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py')]\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True)
