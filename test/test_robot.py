"""A robot's own config (task: custom, config/robot_template.yaml): every field validated with one
line naming it and its allowed range; a zero start explores only with a sigma."""
from __future__ import annotations

import copy
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

from conftest import REPO
from mcem_ros.core.config import load_config
from mcem_ros.learning.robot import robot_spec
from mcem_ros.learning.settings import LearnerSettings
from mcem_ros.learning.tasks import CUSTOM, get_task

TEMPLATE = REPO / "config" / "robot_template.yaml"


def _cfg(learner=None, controller=None, drop=()):
    """The template's learner and controller sections with changes (``drop``: section.key)."""
    cfg = copy.deepcopy(load_config(TEMPLATE))
    cfg["learner"].update(learner or {})
    cfg["controller"].update(controller or {})
    for item in drop:
        section, key = item.split(".")
        for s in ([section] if section != "/**" else ["learner", "controller"]):
            cfg[s].pop(key, None)
    return cfg


def test_the_template_is_a_valid_robot_and_every_field_has_a_comment():
    spec = robot_spec(load_config(TEMPLATE), get_task(CUSTOM))
    assert spec.obs_dim == 4 and spec.action_dim == 1 and spec.mode == "realtime"
    assert spec.theta0.tolist() == [0.0] * 4 and spec.sigma0.tolist() == [1.0] * 4
    assert spec.u_low.tolist() == [-1.0] and spec.safe_command.tolist() == [0.0] and spec.rate_hz == 50.0
    lines = TEMPLATE.read_text().splitlines()
    for before, line in zip([""] + lines, lines):
        if ":" in line and not line.strip().startswith("#") and not line.rstrip().endswith(":"):
            assert "#" in line or before.strip().startswith("#"), f"no comment on: {line}"


@pytest.mark.parametrize("change,drop,message", [
    ({}, ["/**.obs_dim"], "obs_dim (under '/**', for learner and controller) is required for task 'custom': "
                          "the length of state.x"),
    ({"learner": {"obs_dim": 0}, "controller": {"obs_dim": 0}}, [], "obs_dim = 0: must be an integer in [1, 10000]"),
    ({"learner": {"obs_dim": 3}}, [], "learner.obs_dim = 3 and controller.obs_dim = 4 differ"),
    ({}, ["/**.features"], "features (under '/**', for learner and controller) is required for task 'custom'"),
    ({"learner": {"features": ["0 9"]}, "controller": {"features": ["0 9"]}}, [], "observation index 9"),
    ({"learner": {"features": "0 1"}, "controller": {"features": "0 1"}}, [], "must be a list of strings"),
    ({}, ["learner.theta0"], "learner.theta0 is required for task 'custom'"),
    ({"learner": {"theta0": [1.0, 2.0]}}, [], "learner.theta0: expected 4 finite values (one per feature of "
                                              "['0 1 2 3']), got [1.0, 2.0]"),
    ({"learner": {"theta0": ["a", 1, 2, 3]}}, [], "learner.theta0: expected 4 finite values"),
    ({"learner": {"sigma_relative": 0.5}}, ["learner.sigma"], "learner.sigma: theta0 is all zero, so "
                                                              "sigma_relative = 0.5"),
    ({"learner": {"sigma": [-1.0]}}, [], "sigma: expected 4 values >= 0"),
    ({"learner": {"sigma_relative": -1.0, "theta0": [1.0, 1.0, 1.0, 1.0]}}, ["learner.sigma"],
     "sigma_relative = -1.0: must be in (0.0, inf]"),
    ({}, ["controller.u_low"], "controller.u_low is required for task 'custom': the lowest command per output"),
    ({"controller": {"u_high": [1.0, 2.0]}}, [], "controller.u_high: expected 1 finite values (one per output)"),
    ({"controller": {"u_low": [2.0]}}, [], "controller.u_low = [2.0] must be <= controller.u_high = [1.0]"),
    ({"controller": {"safe_command": [5.0]}}, [], "controller.safe_command = [5.0]: must lie within [u_low, "
                                                  "u_high]"),
    ({}, ["controller.rate_hz"], "controller.rate_hz is required for task 'custom': the control rate"),
    ({"controller": {"rate_hz": 0.0}}, [], "controller.rate_hz = 0.0: must be a number in [0.1, 2000.0] Hz"),
    ({"controller": {"mode": "fast"}}, [], "controller.mode = 'fast': allowed 'lockstep', 'realtime'"),
])
def test_each_field_is_validated_with_one_line_naming_it(change, drop, message):
    with pytest.raises(ValueError) as err:
        robot_spec(_cfg(change.get("learner"), change.get("controller"), drop), get_task(CUSTOM))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_zero_start_explores_with_sigma_and_is_refused_without():
    zero = np.zeros(3)
    with pytest.raises(ValueError, match="theta0 is all zero, so sigma_relative = 0.5 .* set sigma"):
        LearnerSettings.from_params({}, section=None).initial_sigma(zero)
    assert LearnerSettings.from_params({"sigma": [1.5]}, section=None).initial_sigma(zero).tolist() == [1.5] * 3
    # a start with some gains set explores the zero ones on the others' scale, as before
    assert LearnerSettings.from_params({}, section=None).initial_sigma(np.array([2.0, 0.0])).tolist() == [1.0, 0.5]


def test_shipped_tasks_fill_in_what_their_config_leaves_out():
    spec = robot_spec(load_config(REPO / "config" / "mdp2d.yaml"), get_task("mdp2d"))
    assert spec.obs_dim == 2 and spec.theta0.tolist() == [5.0, -1.0] and spec.u_high.tolist() == [np.inf]


def test_mcem_run_refuses_a_bad_robot_config_with_one_line_and_exit_2(tmp_path):
    doc = yaml.safe_load(TEMPLATE.read_text())
    doc["controller"]["ros__parameters"]["safe_command"] = [3.0]
    bad = tmp_path / "robot.yaml"
    bad.write_text(yaml.safe_dump(doc))
    no_sim = tmp_path / "no_sim.yaml"
    doc["controller"]["ros__parameters"]["safe_command"] = [0.0]
    doc["mcem_run"]["ros__parameters"]["driver"] = "sim"
    no_sim.write_text(yaml.safe_dump(doc))
    env = dict(os.environ, MCEM_DEBUG="")
    for config, expect in ((bad, "controller.safe_command = [3.0]: must lie within [u_low, u_high]"),
                           (no_sim, "task 'custom' has no simulator: start your robot's driver and run "
                                    "`mcem run CONFIG --driver external`")):
        proc = subprocess.run([sys.executable, "-m", "mcem_ros.cli", "run", str(config), "--out",
                               str(tmp_path / "run")], cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=120, stdin=subprocess.DEVNULL)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == 2 and len(lines) == 1 and expect in lines[0], proc.stderr
        assert sorted(p.name for p in tmp_path.iterdir()) == ["no_sim.yaml", "robot.yaml"]  # nothing created
