"""The learner of a run: restored from its checkpoint, or new from its settings (a Learner for
MCEM and PoWER, a CmaLearner for CMA-ES)."""
from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy.typing as npt

from mcem_ros.core.runscope import check_run_id, new_run_id
from mcem_ros.learning.checkpoint import checkpoint_kind
from mcem_ros.learning.cmaes import CmaLearner, load_learner_checkpoint
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.settings import LearnerSettings, learner_settings


def new_learner(settings: LearnerSettings, policy: Any,
                theta0: npt.ArrayLike | None = None) -> Learner | CmaLearner:
    """The learner of ``settings`` for ``policy`` (``theta0`` when settings.theta0 is empty)."""
    cls = CmaLearner if settings.algorithm == "cma" else Learner
    return cls.from_settings(policy, settings, theta0)


def open_learner(params: Mapping[str, Any], task: Any, policy: Any, checkpoint: str = "",
                 run_id: str = "") -> Learner | CmaLearner:
    """The learner of a run: restored from ``checkpoint`` when that file exists (its kind must
    match ``params['algorithm']``, its run id ``run_id`` if given), else new from ``params``
    (the learner's parameter values) with the task's defaults; its run id is the checkpoint's,
    else ``run_id``, else a new random one. ValueError naming the problem."""
    check_run_id(run_id, "parameter run_id")
    core = _open(params, task, policy, checkpoint, run_id)
    core.run_id = core.run_id or run_id or new_run_id()
    return core


def _open(params: Mapping[str, Any], task: Any, policy: Any, checkpoint: str, run_id: str):
    algorithm = params.get("algorithm", "mcem")
    if checkpoint and os.path.exists(checkpoint):
        kind = checkpoint_kind(checkpoint)
        if (kind == "cma-es") != (algorithm == "cma"):
            raise ValueError(f"checkpoint {checkpoint} is of a {kind} run, parameter 'algorithm' "
                             f"is '{algorithm}'")
        core = load_learner_checkpoint(checkpoint, policy=policy)
        if run_id and core.run_id and run_id != core.run_id:
            raise ValueError(f"parameter 'run_id' = '{run_id}' differs from the run "
                             f"'{core.run_id}' of checkpoint {checkpoint}")
        return core
    return new_learner(learner_settings(params, task), policy, list(task.theta0))
