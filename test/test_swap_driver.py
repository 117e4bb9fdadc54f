"""A real driver takes the sim's place by remapping alone; the reward node fills in rewards."""
from __future__ import annotations

import numpy as np

from mcem_ros.learning.opening import new_learner
from mcem_ros.learning.settings import learner_settings

from conftest import wait_for
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.rollout import train
from mcem_ros.learning.tasks import get_task, make_policy

REMAP = ["-r", "state:=odom_state", "-r", "command:=cmd_in", "-r", "reset:=start_episode"]


def test_learns_from_a_driver_without_reward(tmp_path, processes):
    ckpt = tmp_path / "ckpt.npz"
    ros = lambda *p: ["--ros-args", *[a for kv in p for a in ("-p", kv)]]  # noqa: E731
    driver = processes.python("test/driver_peer.py")
    reward = processes.python("-m", "mcem_ros.nodes.reward", *ros("task:=mdp2d"), *REMAP)
    ctrl = processes.python("-m", "mcem_ros.nodes.controller", *ros("task:=mdp2d"), *REMAP)
    learner = processes.python("-m", "mcem_ros.nodes.learner", *ros(
        "task:=mdp2d", "iterations:=3", "episodes_per_iteration:=20", "run_seed:=4",
        "theta0:=[5.0, -1.0]", f"checkpoint:={ckpt}"))
    wait_for(lambda: learner.poll() is not None, 120, "the learner to finish 3 iterations")
    assert learner.returncode == 0, learner.stdout.read()
    for p in (driver, reward, ctrl):
        assert p.poll() is None
    got = Learner.load_checkpoint(ckpt)
    task = get_task("mdp2d")
    model, policy = task.make_model(), make_policy(task.blocks, 2)
    # the learner node's defaults (the settings table) with the parameters given above
    ref = new_learner(learner_settings({"episodes_per_iteration": 20, "run_seed": 4,
                                          "theta0": [5.0, -1.0]}, task), policy)
    thetas = [r.theta for r in train(model, policy, ref, 3)]
    log = learner.stdout.read()
    assert "dropped" not in log, log
    assert got.iteration == 3
    assert got.theta.tolist() == thetas[-1].tolist()
    assert not np.allclose(got.theta, [5.0, -1.0])
