"""CMA-ES checkpoints: plain .npz data, the pycma state rebuilt by replaying the told fitness.

A checkpoint holds the fitness values of every finished generation (read with
``allow_pickle=False``: no pickle of the pycma object is stored); loading starts a fresh
pycma from theta0 / sigma0 and replays them (ask, tell) from the start, then compares the
replayed mean and current candidates bit for bit with the stored ones, so a checkpoint from a
different pycma or numpy build gives a clear error instead of a silently different run.
Loading one therefore cannot run code (``es.pickle_dumps()`` would need ``pickle.loads`` on the
file's bytes, which trusts the file like a Python program).
"""
from __future__ import annotations

import json
import os
from typing import TYPE_CHECKING, Any, Dict, List, Optional, Tuple, Type, Union

import numpy as np

from .checkpoint import pack, unpack, write_npz
from .policy import LinearGaussianPolicy

if TYPE_CHECKING:
    from .cmaes import CmaLearner

CHECKPOINT_KIND = "cma-es"
CHECKPOINT_VERSION = 1


def state_dict(lr: "CmaLearner") -> Dict[str, Any]:
    """{'meta': JSON-able dict, 'arrays': dict of numpy arrays}: everything to resume."""
    history = lr._history
    told = np.array([h is not None for h in history], dtype=bool)
    fit = np.array([h if h is not None else [np.nan] * lr.popsize for h in history],
                   dtype=float).reshape(len(history), lr.popsize)
    meta = {
        "kind": CHECKPOINT_KIND, "version": CHECKPOINT_VERSION, "config": lr.config(),
        "cma_version": lr._cma_version, "iteration": lr.iteration, "next_id": lr._next_id,
        "free": list(lr._free),
        "outstanding": [[i, it, s] for i, (it, s) in sorted(lr._outstanding.items())],
        "current_slots": [lr._current[i][0] for i in sorted(lr._current)],
        "dropped": lr._dropped, "aborted": lr._aborted, "run_id": lr.run_id,
    }
    arrays = {"theta0": lr.theta0.copy(), "sigma0": np.array([lr.sigma0]),
              "history_fitness": fit, "history_told": told, "theta": lr.theta.copy(),
              "candidates": lr._cands.copy()}
    a, m = pack([lr._current[i][1] for i in sorted(lr._current)], "current", lr.policy)
    arrays.update(a)
    meta.update(m)
    return {"meta": meta, "arrays": arrays}


def replay(lr: "CmaLearner", fit: np.ndarray, told: np.ndarray) -> None:
    """A fresh pycma told generation g's fitness fit[g] where told[g] (asking every generation)."""
    lr._start_es()
    lr._history = []
    for g in range(len(told)):
        h: Optional[List[float]] = [float(v) for v in fit[g]] if told[g] else None
        if h is not None:
            lr._es.tell(lr._asked, h)
        lr._history.append(h)
        lr._asked = lr._es.ask()
    lr._set_generation_arrays()


def load_state_dict(lr: "CmaLearner", state: Dict[str, Any]) -> None:
    """Restore :func:`state_dict` (pycma state by replay, checked bit for bit); handed-out
    specs of the current generation are asked again."""
    meta, arrays = state["meta"], state["arrays"]
    check_kind(meta)
    if meta["config"]["policy"] != lr.policy.to_spec():
        raise ValueError("checkpoint policy spec differs from this learner's policy")
    fit = np.asarray(arrays["history_fitness"], dtype=float)
    told = np.asarray(arrays["history_told"], dtype=bool)
    if fit.shape != (len(told), lr.popsize) or len(told) != int(meta["iteration"]):
        raise ValueError(f"checkpoint: history_fitness has shape {fit.shape}, expected "
                         f"({meta['iteration']}, {lr.popsize})")
    replay(lr, fit, told)
    if not (np.array_equal(lr.theta, arrays["theta"])
            and np.array_equal(lr._cands, arrays["candidates"])):
        raise ValueError(
            f"checkpoint: replaying its {len(told)} generations with cma {lr._cma_version} does "
            f"not reproduce the stored mean and candidates (written with cma "
            f"{meta.get('cma_version')}); resume with that version")
    lr.iteration, lr._next_id = int(meta["iteration"]), int(meta["next_id"])
    lr._free = [int(s) for s in meta["free"]]
    lr._outstanding = {int(i): (int(it), int(s)) for i, it, s in meta["outstanding"]}
    lr._dropped, lr._aborted = int(meta["dropped"]), int(meta["aborted"])
    lr.run_id = str(meta.get("run_id", ""))
    eps = unpack(arrays, meta, "current")
    lr._current = {e.episode_id: (int(s), e) for s, e in zip(meta["current_slots"], eps)}
    lr._reissue = sorted(i for i, (it, _) in lr._outstanding.items() if it == lr.iteration)


def save_checkpoint(lr: "CmaLearner", path: Union[str, os.PathLike]) -> None:
    """Write an .npz checkpoint atomically (temporary file + rename); plain arrays only."""
    write_npz(path, state_dict(lr))


def load_checkpoint(cls: Type["CmaLearner"], path: Union[str, os.PathLike],
                    policy: Optional[LinearGaussianPolicy] = None) -> "CmaLearner":
    """``cls`` restored from :func:`save_checkpoint`; the policy is rebuilt from the file if omitted."""
    meta, arrays = read_npz(path)
    check_kind(meta)
    cfg = dict(meta["config"])
    spec = cfg.pop("policy")
    policy = policy or LinearGaussianPolicy.from_spec(spec)
    learner = cls(policy, arrays["theta0"], float(arrays["sigma0"][0]), **cfg)
    load_state_dict(learner, {"meta": meta, "arrays": arrays})
    return learner


def check_kind(meta: Dict[str, Any]) -> None:
    """ValueError unless ``meta`` is of a CMA-ES checkpoint of this version."""
    if meta.get("kind") != CHECKPOINT_KIND or meta.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"checkpoint is not a CMA-ES checkpoint of version {CHECKPOINT_VERSION} "
                         f"(kind {meta.get('kind')!r}, version {meta.get('version')!r})")


def read_npz(path: Union[str, os.PathLike]) -> Tuple[Dict[str, Any], Dict[str, np.ndarray]]:
    """(meta, arrays) of an .npz checkpoint, read without pickle."""
    with np.load(os.fspath(path), allow_pickle=False) as z:
        meta = json.loads(str(z["meta_json"]))
        arrays = {k: z[k] for k in z.files if k != "meta_json"}
    return meta, arrays


def checkpoint_kind(path: Union[str, os.PathLike]) -> str:
    """'cma-es' for a CmaLearner checkpoint, 'mcem' for a Learner one."""
    with np.load(os.fspath(path), allow_pickle=False) as z:
        meta = json.loads(str(z["meta_json"]))
    return CHECKPOINT_KIND if meta.get("kind") == CHECKPOINT_KIND else "mcem"
