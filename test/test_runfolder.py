"""The run folder: rows of a resumed run rebuilt from its checkpoint (the truth)."""
from __future__ import annotations

import numpy as np
import pytest

from mcem_ros.app.runfolder import checkpoint_best, checkpoint_results, deploy_line, resumed_rows, write_theta
from mcem_ros.core.episode import IterationResult
from mcem_ros.interfaces.msgs import result_row
from mcem_ros.learning.rollout import train
from mcem_ros.learning.opening import new_learner
from mcem_ros.learning.settings import learner_settings
from mcem_ros.learning.tasks import get_task, make_policy


def _result(k: int) -> IterationResult:
    return IterationResult(iteration=k, theta_old=np.array([k, 0.0]), theta=np.array([k + 1.0, 0.5]),
                           sigma=np.array([0.5, 0.5]), episodes=10, reused=0, dropped=0, ess=10.0,
                           mean_return=1.0, mean_discounted_return=0.5, updated=True,
                           episode_ids=tuple(range(10 * k, 10 * k + 10)))


def _row(k: int, value: float = 7.0) -> dict:
    return dict(result_row(_result(k)), value=value)


def test_rows_follow_the_checkpoint():
    results = [_result(k) for k in range(4)]
    values = []

    def value(theta):
        values.append(theta)
        return -1.0
    # a kill after the checkpoint of iteration 3, before its row; iteration 0 counted twice
    got = resumed_rows([_row(0), _row(0, 8.0), _row(1), _row(2)], 4, results, value)
    assert [r["iteration"] for r in got] == [0, 1, 2, 3]
    assert [r["value"] for r in got] == [7.0, 7.0, 7.0, -1.0] and values == [[4.0, 0.5]]
    assert got[3] == dict(result_row(results[3]), value=-1.0)
    # rows beyond the checkpoint are dropped; a row that differs from it is rebuilt
    bad = dict(_row(1), theta=[9.0, 9.0])
    got = resumed_rows([_row(0), bad, _row(2), _row(3), _row(4)], 2, results, value)
    assert [r["iteration"] for r in got] == [0, 1] and got[1]["theta"] == [2.0, 0.5]
    # no checkpoint: nothing was learned, no row stays; one that keeps no results keeps the rows
    assert resumed_rows([_row(0)], 0, [], value) == []
    assert resumed_rows([_row(0), _row(1)], 1, None, value) == [_row(0)]


def _checkpointed(folder, episodes_per_iteration: int, iterations: int):
    """The results of a learner of the 2-D MDP run for ``iterations``, checkpointed in ``folder``."""
    task = get_task("mdp2d")
    model, policy = task.make_model(), make_policy(task.blocks, 2)
    learner = new_learner(learner_settings({"episodes_per_iteration": episodes_per_iteration}, task),
                            policy, theta0=list(task.theta0))
    results = train(model, policy, learner, iterations)
    learner.save_checkpoint(folder / "checkpoint.npz")
    return results


def test_the_checkpoint_keeps_every_result(tmp_path):
    results = _checkpointed(tmp_path, 5, 3)
    done, kept = checkpoint_results(tmp_path)
    assert done == 3 and [result_row(r) for r in kept] == [result_row(r) for r in results]
    assert [r.episode_ids for r in kept] == [r.episode_ids for r in results]
    assert checkpoint_results(tmp_path / "none") == (0, [])
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "checkpoint.npz").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="checkpoint.npz is damaged"):
        checkpoint_results(tmp_path / "bad")


def test_the_deployed_theta_is_the_one_the_checkpoint_names(tmp_path):
    """theta_best.yaml holds the checkpoint's theta_best (the theta of the best importance-weighted
    value estimate), theta.yaml the last theta; the closing line names its iteration and value."""
    import yaml
    from mcem_ros.learning.learner import Learner
    results = _checkpointed(tmp_path, 10, 6)
    rows = [dict(result_row(r), value=float(i)) for i, r in enumerate(results)]
    write_theta(tmp_path, rows)
    back = Learner.load_checkpoint(tmp_path / "checkpoint.npz")
    k = back.iteration_best
    assert 0 <= k < 6 and checkpoint_best(tmp_path) == (back.theta_best.tolist(), k)
    # theta_best is theta_old of update k (the theta the update's episodes estimate)
    assert back.theta_best.tolist() == results[k].theta_old.tolist()
    deployed = yaml.safe_load((tmp_path / "theta_best.yaml").read_text())
    assert deployed["controller"]["ros__parameters"]["theta"] == back.theta_best.tolist()
    last = yaml.safe_load((tmp_path / "theta.yaml").read_text())
    assert last["controller"]["ros__parameters"]["theta"] == rows[-1]["theta"]
    line = deploy_line(checkpoint_best(tmp_path), rows, -1.0)
    # named as the iteration line that printed it: theta k is the theta of line "iteration k - 1"
    which = "theta0 (before iteration 0)" if k == 0 else f"the theta of iteration {k - 1}"
    assert f"best estimated, {which}, value {(-1.0 if k == 0 else float(k - 1)):.4g}" in line
    assert checkpoint_best(tmp_path / "none") is None


def test_a_run_folder_is_held_by_one_start(tmp_path):
    from mcem_ros.app.runfolder import LOCK_FILE, RunLock, StartRecord
    from mcem_ros.core.config import ConfigError

    out = tmp_path / "a" / "b" / "run"
    lock = RunLock.take(out, "--out")
    assert lock.made == tmp_path / "a" and lock.made_file and (out / LOCK_FILE).read_text() != ""
    with pytest.raises(ConfigError, match=r"--resume .*run: the run folder is in use by another "
                                          r"`mcem run` \(pid \d+\)"):
        RunLock.take(out, "--resume")  # flock: even from this process
    start = StartRecord(out, lock)
    (out / "run.json").write_text("{}")
    start.undo([])
    assert not (tmp_path / "a").exists()  # a failed new start leaves nothing
    lock.release()
    # an existing run: a failed start restores run.json, removes what it added, keeps the rest
    out.mkdir(parents=True)
    (out / "run.json").write_text("before")
    (out / "stats.json").write_text("rows")
    lock = RunLock.take(out, "--resume")
    start = StartRecord(out, lock)
    (out / "run.json").write_text("after")
    (out / "logs").mkdir()
    start.undo([])
    assert sorted(p.name for p in out.iterdir()) == ["run.json", "stats.json"]
    assert (out / "run.json").read_text() == "before"
    lock.release()
    again = RunLock.take(out, "--resume")  # free again
    again.release()


def test_theta_that_is_not_finite_is_never_written(tmp_path):
    from mcem_ros.bag.offline import theta_yaml, write_theta
    from mcem_ros.learning.checkpoint import write_npz

    for bad in ([float("nan"), 2.0], [1.0, float("inf")]):
        with pytest.raises(ValueError, match="theta must be finite"):
            theta_yaml(bad)
        with pytest.raises(ValueError, match="theta must be finite"):
            write_theta(tmp_path / "t.yaml", bad)
    task = get_task("mdp2d")
    learner = new_learner(learner_settings({"episodes_per_iteration": 5}, task),
                            make_policy(task.blocks, 2), theta0=list(task.theta0))
    state = learner.state_dict()
    state["arrays"]["theta"] = np.array([np.nan, 1.0])
    with pytest.raises(ValueError, match="theta is not finite; nothing is written"):
        write_npz(tmp_path / "c.npz", state)
    assert list(tmp_path.iterdir()) == []  # no file, no temporary one
    with pytest.raises(ValueError, match="checkpoint theta"):
        learner.load_state_dict(state)


def test_run_ids_are_checked_where_they_enter(tmp_path):
    from mcem_ros.app.runfolder import bag_root, read_run
    from mcem_ros.core.runscope import RunScope
    from mcem_ros.learning.learner import Learner

    task = get_task("mdp2d")
    learner = new_learner(learner_settings({"episodes_per_iteration": 5}, task),
                            make_policy(task.blocks, 2), theta0=list(task.theta0))
    state = learner.state_dict()
    state["meta"]["run_id"] = "../../etc/x"
    with pytest.raises(ValueError, match="checkpoint run_id = '../../etc/x': allowed"):
        Learner.from_state_dict(state)
    (tmp_path / "run.json").write_text('{"run_id": "a/b", "cfg": {}}')
    with pytest.raises(ValueError, match="run.json run_id = 'a/b'"):
        read_run(tmp_path)
    with pytest.raises(ValueError, match="run_id"):
        bag_root(tmp_path, tmp_path / "run", "x/../../y")
    said = []
    scope = RunScope("mine", warn=said.append)
    assert not scope.accepts("../x") and not scope.accepts("a b") and scope.accepts("mine")
    follower = RunScope("", adopt=True)
    assert not follower.accepts("x;y") and follower.own == "" and follower.accepts("ok")
    assert len(said) == 1 and "invalid run id" in said[0]


def test_a_moved_run_folder_resumes_into_its_own_bag_folder_and_keeps_every_segment(tmp_path):
    """run.json names the run's bag folder (absolute) and its segments; a run folder moved
    elsewhere resumes into that folder, run.json keeps every segment, and the relinked `bag`
    shows every episode; with the bag folder gone too, the run folder's old link still finds it."""
    import json
    from helpers import synthetic_episodes
    from mcem_ros.app import runfolder
    from mcem_ros.app.run import RunPlan
    from mcem_ros.bag.export import write_episodes
    from mcem_ros.bag.info import bag_info
    from helpers import run_args
    first = RunPlan.from_args(run_args(tmp_path / "a" / "run", bags=str(tmp_path / "bags")))
    root = first.bag_root
    write_episodes(root / "000", synthetic_episodes(4, seed=1), run_id=first.run_id)
    runfolder.write_run(first.out, {"run_id": first.run_id, "task": "mdp2d", "config": str(first.config),
                                    "cfg": first.cfg, "sets": [], "iterations": 3, "workers": [""],
                                    "bags": str(first.bags), "bag_folder": str(root.resolve()),
                                    "segments": [str((root / "000").resolve())]})
    runfolder.link_bags(first.out, root)
    moved = tmp_path / "b" / "moved"
    moved.parent.mkdir()
    first.out.rename(moved)
    resume = run_args(None, config=None, resume=str(moved), iterations=None, no_bag=False, bags=None)
    opts = RunPlan.from_args(resume)
    assert opts.bag_root.resolve() == root.resolve()
    assert runfolder.run_segments(opts.bag_root, opts.previous_segments) == [(root / "000").resolve()]
    write_episodes(runfolder.next_segment(opts.bag_root), synthetic_episodes(3, seed=2, first_id=4),
                   run_id=first.run_id)
    runfolder.link_bags(moved, opts.bag_root)
    assert bag_info(moved / "bag")["episodes"] == 7
    # run.json that names a bag folder which is not there: the run folder's link is followed
    doc = json.loads((moved / "run.json").read_text())
    doc["bag_folder"] = "nowhere/else"
    (moved / "run.json").write_text(json.dumps(doc))
    assert RunPlan.from_args(resume).bag_root.resolve() == root.resolve()


def test_messages_kept_from_ended_runs_are_ignored_without_blaming_a_run_that_shares_the_domain():
    from mcem_ros.core.runscope import RunScope
    said = []
    scope = RunScope("ours", warn=said.append, since_ns=5_000)
    assert not scope.accepts("older", "reward", 4_000)  # a transient-local message of an ended run
    assert said == [] and scope.earlier == 1
    assert not scope.accepts("other", "reward", 6_000)  # a live one: another run shares the domain
    assert len(said) == 1 and "another run shares this ROS domain" in said[0]
    assert scope.accepts("ours", "reward", 1)


def test_stats_csv_has_the_native_return_when_the_rows_have_it(tmp_path):
    from mcem_ros.app.runfolder import write_stats
    from mcem_ros.core.episode import IterationResult
    from mcem_ros.interfaces.msgs import result_row
    import dataclasses
    fields = {f.name: f for f in dataclasses.fields(IterationResult)}
    assert "mean_native_return" in fields
    row = {"iteration": 0, "episodes": 1, "reused": 0, "dropped": 0, "mean_return": 0.5,
           "mean_discounted_return": 0.4, "ess": 1.0, "updated": True, "clipped": False, "reason": "",
           "theta": [0.0], "sigma": [1.0]}
    write_stats(tmp_path, {}, [row])
    assert "mean_native_return" not in (tmp_path / "stats.csv").read_text().splitlines()[0]
    write_stats(tmp_path, {}, [dict(row, mean_native_return=-3.0)])
    header, line = (tmp_path / "stats.csv").read_text().splitlines()
    assert header.split(",")[6] == "mean_native_return" and line.split(",")[6] == "-3.0"

    class Res:  # an IterationResult's fields as result_row reads them
        def __getattr__(self, k):
            return {"theta_old": [0.0], "theta": [0.0], "sigma": [1.0], "reason": "",
                    "mean_native_return": -3.0}.get(k, 1)
    assert result_row(Res())["mean_native_return"] == -3.0


def test_a_run_whose_last_stats_never_arrived_gets_its_rows_from_the_checkpoint(tmp_path):
    """A --processes run that finished before its last `stats` reached mcem run: the checkpoint
    is the truth, so the run folder gets every iteration's row, not 0 of them."""
    from types import SimpleNamespace

    from mcem_ros.app.run import _rows_of_checkpoint
    results = _checkpointed(tmp_path, 5, 3)
    rows = [dict(result_row(results[0]), value=7.0)]  # only the first row arrived

    def value(theta):
        return -1.0
    plan = SimpleNamespace(out=tmp_path, iterations=3)
    assert _rows_of_checkpoint(plan, rows, "finished", value) == "finished"
    assert [r["iteration"] for r in rows] == [0, 1, 2] and [r["value"] for r in rows] == [7.0, -1.0, -1.0]
    assert rows[2]["theta"] == results[2].theta.tolist() and (tmp_path / "theta.yaml").exists()
    # a signal once the checkpoint held every iteration: the run is complete; before, it is not
    assert _rows_of_checkpoint(plan, rows, "interrupted", value) == "finished"
    assert _rows_of_checkpoint(SimpleNamespace(out=tmp_path, iterations=4), rows, "interrupted",
                               value) == "interrupted"
