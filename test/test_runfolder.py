"""The run folder: rows of a resumed run rebuilt from its checkpoint (the truth)."""
from __future__ import annotations

import numpy as np
import pytest

from mcem_ros.app.runfolder import checkpoint_results, resumed_rows
from mcem_ros.core.episode import IterationResult
from mcem_ros.interfaces.msgs import result_row
from mcem_ros.learning.rollout import train
from mcem_ros.learning.settings import build_learner, learner_settings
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


def test_the_checkpoint_keeps_every_result(tmp_path):
    task = get_task("mdp2d")
    model, policy = task.make_model(), make_policy(task.blocks, 2)
    learner = build_learner(learner_settings({"episodes_per_iteration": 5}, task), policy,
                            theta0=list(task.theta0))
    results = train(model, policy, learner, 3)
    learner.save_checkpoint(tmp_path / "checkpoint.npz")
    done, kept = checkpoint_results(tmp_path)
    assert done == 3 and [result_row(r) for r in kept] == [result_row(r) for r in results]
    assert [r.episode_ids for r in kept] == [r.episode_ids for r in results]
    assert checkpoint_results(tmp_path / "none") == (0, [])
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "checkpoint.npz").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="checkpoint.npz is damaged"):
        checkpoint_results(tmp_path / "bad")
