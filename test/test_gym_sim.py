"""gym_sim against the real controller and learner: `mcem run` of the gym configs gives the
batch learner's theta bit for bit; bad envs are refused in one line."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from mcem_ros.app.run import RunPlan, run_stack
from mcem_ros.core.config import load_config
from mcem_ros.learning.rollout import evaluate, train
from mcem_ros.learning.opening import new_learner
from mcem_ros.learning.settings import learner_settings
from mcem_ros.learning.tasks import make_policy, task_of

PENDULUM = REPO / "config" / "gym_inverted_pendulum.yaml"
CAR = REPO / "config" / "gym_mountain_car.yaml"


def _run(config: Path, out: Path, iterations: int, sets, **kw) -> dict:
    args = argparse.Namespace(config=str(config), iterations=iterations, workers=1, processes=False,
                              out=str(out), algorithm=None, horizon=None, seed=None, set=list(sets),
                              no_bag=True, executor="events", quiet=True, resume=None,
                              bags=str(out.parent / "bags"))
    for k, v in kw.items():
        setattr(args, k, v)
    assert run_stack(RunPlan.from_args(args)) == 0
    return json.loads((out / "stats.json").read_text())


def _batch(config: Path, iterations: int, **overrides):
    """The run's learner without ROS, on the task's batch model: its theta sequence."""
    cfg = load_config(config)
    params = dict(cfg["learner"], **overrides)
    task = task_of(params["task"], params)
    model = task.make_model()
    policy = make_policy(task.blocks, model.obs_dim)
    learner = new_learner(learner_settings(params, task), policy, theta0=list(task.theta0))
    return [r.theta.tolist() for r in train(model, policy, learner, iterations)], model, policy


def test_inverted_pendulum_through_the_stack_is_the_batch_learner(tmp_path):
    """gym_sim, controller and learner over DDS: the same episodes (env seeds from (run_seed,
    episode_id), rewards of each transition on the state it reached, the reset state's 0) as
    the batch model, so the same theta, bit for bit; the value column is the deterministic
    theta's survival over 1000 steps on 5 env seeds."""
    stats = _run(PENDULUM, tmp_path / "run", 2, ["learner.episodes_per_iteration=6"])
    rows = stats["iterations"]
    thetas, model, policy = _batch(PENDULUM, 2, episodes_per_iteration=6)
    assert [r["theta"] for r in rows] == thetas
    assert all(r["episodes"] == 6 and r["dropped"] == 0 for r in rows)
    survival = evaluate(model, policy, np.asarray(rows[-1]["theta"]), 5, 1000, 1.0, seed=12345)
    assert rows[-1]["value"] == pytest.approx(survival.mean_return)
    assert stats["value_theta0"] == pytest.approx(
        evaluate(model, policy, np.zeros(5), 5, 1000, 1.0, seed=12345).mean_return)


def test_a_classic_control_env_in_node_processes(tmp_path):
    """MountainCarContinuous-v0 (no MuJoCo), every node its own process, recorded: the batch
    learner's theta again, and the bag holds the run."""
    stats = _run(CAR, tmp_path / "run", 1, ["learner.episodes_per_iteration=4"], processes=True,
                 no_bag=False)
    thetas, _, _ = _batch(CAR, 1, episodes_per_iteration=4)
    assert [r["theta"] for r in stats["iterations"]] == thetas
    assert (tmp_path / "run" / "bag" / "000" / "metadata.yaml").exists()


@pytest.mark.parametrize("env, words", [
    ("CartPole-v1", "action space Discrete(2) is not a 1-D Box"),
    ("InvertedPendulm-v5", "Did you mean"),
])
def test_gym_sim_refuses_a_bad_env_in_one_line(env, words):
    out = subprocess.run([sys.executable, "-m", "sim_nodes.gym_sim", "--ros-args", "-p", f"env:={env}"],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode == 2, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: gym_sim: parameter env") and words in lines[0]
    assert "Traceback" not in out.stderr


def test_the_reward_node_refuses_a_task_without_state_rewards():
    out = subprocess.run([sys.executable, "-m", "mcem_ros.nodes.reward", "--ros-args", "-p", "task:=gym"],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode == 2 and "gym_sim: publish_reward true" in out.stderr, out.stderr


def test_the_nodes_take_the_env_of_a_shared_section(tmp_path):
    """The learner and the controller build the env of the config's `/**` section, so their
    dimensions are the env's; the recorder accepts the shared parameter."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from mcem_ros.nodes.common import check_overrides
    from mcem_ros.nodes.controller import Controller
    from mcem_ros.nodes.recorder import Recorder
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        over = [Parameter("task", value="gym"), Parameter("env", value="Swimmer-v5")]
        ctrl = Controller(context=ctx, parameter_overrides=over)
        assert ctrl.policy.obs_dim == 8 and ctrl.policy.action_dim == 2
        assert ctrl.runner.u_high.tolist() == [1.0, 1.0]
        rec = Recorder(context=ctx, parameter_overrides=over + [Parameter("bag_dir", value=str(tmp_path / "b"))])
        check_overrides(rec)
        for n in (ctrl, rec):
            close = getattr(n, "close", None)
            if close:
                close()
            n.destroy_node()
    finally:
        ctx.try_shutdown()


@pytest.mark.parametrize("config", sorted((REPO / "config").glob("gym_*.yaml")), ids=lambda p: p.stem)
def test_every_gym_config_builds_its_env_and_learner(config, tmp_path):
    """Each shipped gym config: its env, a learner from theta0 = 0 that explores (sigma > 0),
    and the evaluation of `mcem run` over the env's episode length."""
    from mcem_ros.app.run import Evaluator
    args = argparse.Namespace(config=str(config), iterations=None, workers=1, processes=False,
                              out=str(tmp_path / "run"), algorithm=None, horizon=None, seed=None, set=[],
                              no_bag=True, executor="events", quiet=True, resume=None, bags=None)
    opts = RunPlan.from_args(args)
    ev = Evaluator(opts)
    assert ev.model.env_id == load_config(config)["_common"]["env"]
    assert not ev.theta0.any() and ev.runs == 5 and ev.gamma == 1.0
    _, model, policy = _batch(config, 0)
    params = load_config(config)["learner"]
    task = task_of("gym", params)
    learner = new_learner(learner_settings(params, task), policy, theta0=list(task.theta0))
    assert learner.sigma.min() >= 1.0 and policy.n_theta == (model.obs_dim + 1) * model.action_dim


def test_mcem_run_refuses_a_config_of_a_discrete_env_in_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(PENDULUM.read_text().replace("env: InvertedPendulum-v5", "env: CartPole-v1"))
    out = subprocess.run([sys.executable, "-m", "mcem_ros.cli", "run", str(bad), "--out", str(tmp_path / "run")],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode == 2
    assert out.stderr.strip() == ("mcem run: error: env 'CartPole-v1': action space Discrete(2) is not a 1-D "
                                  "Box; the stack runs envs with Box observation and action spaces")
    assert not (tmp_path / "run").exists()
