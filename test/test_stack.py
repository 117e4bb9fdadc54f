"""`mcem run` end to end over DDS on the 2-D MDP: learning, reproducibility, fleets, restarts."""
from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, wait_for
from helpers import batch_thetas, run_args, run_settings
from mcem_ros.bag.offline import load_theta
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.rollout import evaluate, train
from mcem_ros.app.run import RunPlan, params_file, run_stack
from mcem_ros.learning.tasks import get_task, make_policy

CONFIG = REPO / "config" / "mdp2d.yaml"


def _run(out: Path, **kw):
    assert run_stack(RunPlan.from_args(run_args(out, **kw))) == 0
    return json.loads((out / "stats.json").read_text())


def _value(theta) -> float:
    task = get_task("mdp2d")
    return evaluate(task.make_model(), make_policy(task.blocks, 2), np.asarray(theta), 500, 300,
                    0.95, seed=12345).mean_discounted_return


@pytest.fixture(scope="module")
def mcem_single(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("single") / "run")


def test_composed_mcem_learns_and_reproduces_batch(mcem_single):
    rows = mcem_single["iterations"]
    assert len(rows) == 15 and all(r["episodes"] == 50 for r in rows)
    v0, v15 = _value([5.0, -1.0]), _value(rows[-1]["theta"])
    assert mcem_single["value_theta0"] == pytest.approx(v0)
    assert v15 >= 1.15 * v0, (v0, v15)
    # same seeds, same answer: the ROS run is the batch learner, bit for bit
    assert [r["theta"] for r in rows] == batch_thetas(15)


#: a short run: the same learner as the batch one needs no 15 x 50 episodes to show
SHORT = dict(iterations=3, set=["learner.episodes_per_iteration=10", "mcem_run.evaluation={runs: 0}"])


def test_processes_give_the_same_run(tmp_path):
    stats = _run(tmp_path / "run", processes=True, no_bag=False, **SHORT)
    assert [r["theta"] for r in stats["iterations"]] == batch_thetas(3, n=10)  # = the composed run's
    assert (tmp_path / "run" / "bag" / "000" / "metadata.yaml").exists()
    for f in ("stats.csv", "curve.png", "theta.yaml", "theta_best.yaml", "checkpoint.npz"):
        assert (tmp_path / "run" / f).stat().st_size > 0
    # what the run deploys is the theta_best its checkpoint names
    best = Learner.load_checkpoint(tmp_path / "run" / "checkpoint.npz").theta_best.tolist()
    assert load_theta(tmp_path / "run" / "theta_best.yaml") == best


def test_power_runs_through_the_stack(tmp_path):
    stats = _run(tmp_path / "run", algorithm="power", horizon=80, **SHORT)
    thetas = [r["theta"] for r in stats["iterations"]]
    assert thetas == batch_thetas(3, n=10, algorithm="power", horizon=80)


def test_fleet_of_three_matches_one_worker(tmp_path):
    stats = _run(tmp_path / "run", workers=3, **SHORT)
    assert stats["workers"] == ["/w0", "/w1", "/w2"]
    # every episode's streams depend on (run seed, episode id) only, so the fleet collects the
    # same episodes as a single worker (the batch learner, as the composed run) and reaches the
    # same theta
    assert [r["theta"] for r in stats["iterations"]] == batch_thetas(3, n=10)


def test_one_theta_bounds_value_for_the_learner_and_every_controller(tmp_path):
    """The default box from the learner's theta0 and sigma0, or the config's value, reaches the
    learner and each worker's controller unchanged."""
    opts = RunPlan.from_args(run_args(tmp_path / "run", workers=3, set=["learner.theta0=[10, -2]"]))
    plans = opts.nodes
    want = [-90.0, 110.0, -22.0, 18.0]  # (10, -2) ± 10 max(|theta0|, 0.5 |theta0|)
    got = {(p.namespace, p.name): p.params.get("theta_bounds") for p in plans}
    assert got[("", "learner")] == want
    assert [got[(f"/w{i}", "controller")] for i in range(3)] == [want] * 3
    assert all("theta_bounds" not in p.params for p in plans if p.name not in ("learner", "controller"))
    assert all("max_theta_step" not in p.params for p in plans)
    opts = RunPlan.from_args(run_args(tmp_path / "run2", set=[
        "controller.theta_bounds=[0, 60, -8, 0]", "controller.max_theta_step=[2.0, 0.5]"]))
    for p in opts.nodes:
        if p.name in ("learner", "controller"):
            assert p.params["theta_bounds"] == [0.0, 60.0, -8.0, 0.0], p.name
            assert p.params["max_theta_step"] == [2.0, 0.5], p.name


def test_learner_killed_mid_iteration_resumes(tmp_path, processes, rclpy_context):
    import rclpy
    from mcem_msgs.msg import Step
    from mcem_ros.nodes.common import QOS_STEPS

    opts = RunPlan.from_args(run_args(tmp_path / "run", iterations=3, set=[
        "learner.episodes_per_iteration=20"]))
    opts.out.mkdir(parents=True)
    plans = opts.nodes
    pfile = params_file(plans, opts.out / "params.yaml")
    modules = {"learner": "mcem_ros.nodes.learner", "mdp2d_sim": "sim_nodes.mdp2d_sim",
               "controller": "mcem_ros.nodes.controller"}
    start = lambda name: processes.python("-m", modules[name], "--ros-args", "--params-file", str(pfile))  # noqa: E731
    sim, ctrl, learner = start("mdp2d_sim"), start("controller"), start("learner")
    node = rclpy.create_node("kill_probe", context=rclpy_context)
    seen = []
    node.create_subscription(Step, "steps", lambda m: seen.append((m.iteration, m.episode_id)), QOS_STEPS)
    ex = rclpy.executors.SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    spin = lambda: ex.spin_once(timeout_sec=0.05)  # noqa: E731
    # kill -9 once iteration 1 is under way (iteration 0 is checkpointed)
    wait_for(lambda: any(it == 1 for it, _ in seen), 60, "steps of iteration 1", spin)
    learner.send_signal(signal.SIGKILL)
    learner.wait(10)
    # iteration 1 (or, on a loaded machine where the probe lags, 2) was under way: not the last
    assert Learner.load_checkpoint(opts.out / "checkpoint.npz").iteration in (1, 2)
    learner2 = start("learner")
    wait_for(lambda: learner2.poll() is not None, 120, "the restarted learner to finish", spin)
    assert learner2.returncode == 0, learner2.stdout.read()
    final = Learner.load_checkpoint(opts.out / "checkpoint.npz")
    assert final.iteration == 3
    # no episode counted twice: the result is the uninterrupted batch run's
    assert final.theta.tolist() == batch_thetas(3, n=20)[-1]
    for p in (sim, ctrl):
        assert p.poll() is None
    node.destroy_node()


@pytest.mark.parametrize("task", ["helicopter", "robba"])
def test_other_tasks_run_through_the_stack_like_the_batch_learner(tmp_path, task):
    from mcem_ros.core.config import load_config
    cfg = load_config(REPO / "config" / f"{task}.yaml")["learner"]
    out = tmp_path / "run"
    args = run_args(out, config=str(REPO / "config" / f"{task}.yaml"), iterations=2, set=[
        "learner.episodes_per_iteration=3", "learner.max_horizon=40",
        "mcem_run.evaluation={runs: 0}"])
    assert run_stack(RunPlan.from_args(args)) == 0
    rows = json.loads((out / "stats.json").read_text())["iterations"]
    want = batch_thetas(2, seed=cfg["run_seed"], n=3, config=REPO / "config" / f"{task}.yaml",
                         max_horizon=40)
    assert [r["theta"] for r in rows] == want


def test_ctrl_c_writes_the_run_folder_and_loses_nothing(tmp_path, processes):
    import time
    from mcem_ros.bag.reconstruct import reconstruct

    out = tmp_path / "run"
    proc = processes.python("-m", "mcem_ros.cli", "run", str(CONFIG), "--iterations", "15",
                            "--out", str(out), "--bags", str(tmp_path / "bags"), "--quiet")
    wait_for(lambda: (out / "checkpoint.npz").exists() or proc.poll() is not None, 60,
             "the first iteration")
    time.sleep(0.5)  # interrupt in the middle of the next iteration
    assert processes.stop(proc, signal.SIGINT, timeout=20) == 130, proc.stdout.read()
    stats = json.loads((out / "stats.json").read_text())
    done = len(stats["iterations"])
    assert 1 <= done < 15
    assert (out / "bag" / "000" / "metadata.yaml").exists()
    rec = reconstruct([out / "bag"])
    per_iteration = {}
    for e in rec.episodes:
        per_iteration[e.iteration] = per_iteration.get(e.iteration, 0) + 1
    # every episode of every finished iteration is in the bag
    assert all(per_iteration.get(i, 0) == 50 for i in range(done)), per_iteration


def test_learner_warm_starts_its_reuse_buffer_from_a_bag(tmp_path):
    first = _run(tmp_path / "first", iterations=1, no_bag=False, set=["learner.episodes_per_iteration=10"])
    assert first["iterations"][0]["episodes"] == 10
    bag = tmp_path / "first" / "bag"
    second = _run(tmp_path / "second", iterations=1, seed=7, set=[
        "learner.episodes_per_iteration=10", "learner.reuse_iterations=1",
        f"learner.reuse_bags=['{bag}']"])
    row = second["iterations"][0]
    assert row["episodes"] == 10 and row["reused"] == 10
    assert 1.0 <= row["ess"] <= 20.0


def test_cma_through_the_stack_equals_the_batch_cma_run(tmp_path):
    from mcem_ros.learning.cmaes import build_cma_learner
    task = get_task("mdp2d")
    model, policy = task.make_model(), make_policy(task.blocks, 2)
    settings, _ = run_settings()  # sigma0 of the config: sigma_relative x |theta0|
    sigma0 = settings.initial_sigma(np.array([5.0, -1.0])).tolist()
    batch = build_cma_learner({"episodes_per_iteration": 20, "episodes_per_candidate": 5,
                               "delta": 0.99, "sigma0": sigma0, "theta0": [5.0, -1.0],
                               "run_seed": 1, "gamma": 0.95}, policy, task)
    want = [r.theta.tolist() for r in train(model, policy, batch, 3)]
    stats = _run(tmp_path / "run", iterations=3, algorithm="cma", workers=2, set=[
        "learner.episodes_per_iteration=20", "learner.episodes_per_candidate=5"])
    assert [r["theta"] for r in stats["iterations"]] == want
