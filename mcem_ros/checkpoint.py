"""Learner checkpoints: everything to resume a run (theta, sigma and its adaptation state,
ask/tell bookkeeping, collected and buffered episodes) in one atomically written .npz."""
from __future__ import annotations

import json
import os
import tempfile
from typing import TYPE_CHECKING, Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from .episode import Episode
from .policy import LinearGaussianPolicy
from .schedules import Schedule, schedule_from_spec

if TYPE_CHECKING:
    from .learner import Learner

CHECKPOINT_VERSION = 2
_EP_ROWS = ("x", "phi", "eps", "u_raw", "u_applied", "r")


def learner_config(lr: "Learner") -> Dict[str, Any]:
    """The learner's constructor arguments (JSON-able) except theta0/sigma."""
    return {
        "policy": lr.policy.to_spec(), "schedule": lr.schedule.to_spec(),
        "episodes_per_iteration": lr.episodes_per_iteration, "run_seed": lr.run_seed,
        "gamma": lr.gamma, "reuse_iterations": lr.reuse_iterations,
        "per_decision": lr.per_decision, "best_n": lr.best_n,
        "reward_transform": lr.reward_transform.to_spec(),
        "sigma_min": lr.sigma_min, "buffer_capacity": lr.buffer_capacity, "rcond": lr.rcond,
        "exploration": lr.exploration, "sigma_adaptation": lr.sigma_rule.scheme,
        "sigma_bounds": list(lr.sigma_rule.bounds), "sigma_pool": lr.sigma_rule.pool,
        "importance": lr.importance, "absorbing_terminal": lr.absorbing_terminal,
        "metric": lr.metric, "shared_horizon": lr.shared_horizon,
    }


def state_dict(lr: "Learner") -> Dict[str, Any]:
    """{'meta': JSON-able dict, 'arrays': dict of numpy arrays}: everything to resume."""
    meta = {
        "version": CHECKPOINT_VERSION, "config": lr.config(), "iteration": lr.iteration,
        "next_id": lr._next_id, "quota": lr._quota, "issued": lr._issued,
        "outstanding": [[i, it, T] for i, (it, T) in sorted(lr._outstanding.items())],
        "dropped": lr._dropped, "aborted": lr._aborted, "sigma_state": lr.sigma_rule.state(),
        "first_id": lr._first_id, "run_id": lr.run_id,
    }
    arrays = {"theta": lr.theta.copy(), "sigma": lr.sigma.copy(), "sigma0": lr.sigma_rule.sigma0.copy()}
    cur = sorted(lr._current.values(), key=lambda e: e.episode_id)
    for prefix, eps in (("current", cur), ("buffer", lr._buffer)):
        a, m = pack(eps, prefix, lr.policy)
        arrays.update(a)
        meta.update(m)
    return {"meta": meta, "arrays": arrays}


def load_state_dict(lr: "Learner", state: Dict[str, Any]) -> None:
    """Restore :func:`state_dict`; handed-out specs of the current iteration are asked again."""
    meta, arrays = state["meta"], state["arrays"]
    if meta.get("version") not in (1, CHECKPOINT_VERSION):
        raise ValueError(f"checkpoint version must be 1 or {CHECKPOINT_VERSION}, got {meta.get('version')}")
    if meta["config"]["policy"] != lr.policy.to_spec():
        raise ValueError("checkpoint policy spec differs from this learner's policy")
    lr.theta = np.asarray(arrays["theta"], dtype=float).copy()
    lr.sigma = np.asarray(arrays["sigma"], dtype=float).copy()
    if "sigma_state" in meta:
        lr.sigma_rule.load(meta["sigma_state"])
    lr.iteration, lr._next_id = int(meta["iteration"]), int(meta["next_id"])
    lr._quota, lr._issued = int(meta["quota"]), int(meta["issued"])
    lr._first_id = int(meta.get("first_id", lr._next_id - lr._issued))
    lr._outstanding = {int(i): (int(it), int(T)) for i, it, T in meta["outstanding"]}
    lr._dropped, lr._aborted = int(meta["dropped"]), int(meta["aborted"])
    lr.run_id = str(meta.get("run_id", ""))
    lr._current = {e.episode_id: e for e in unpack(arrays, meta, "current")}
    lr._buffer = unpack(arrays, meta, "buffer")
    lr._reissue = sorted(i for i, (it, _) in lr._outstanding.items() if it == lr.iteration)


def save_checkpoint(lr: "Learner", path: Union[str, os.PathLike]) -> None:
    """Write an .npz checkpoint atomically (temporary file + rename)."""
    write_npz(path, state_dict(lr))


def write_npz(path: Union[str, os.PathLike], st: Dict[str, Any]) -> None:
    """{'meta', 'arrays'} as an .npz file (plain arrays only), atomically: temporary file,
    fsync, rename; a crash leaves the previous checkpoint."""
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".ckpt-", suffix=".npz", dir=d)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, meta_json=np.array(json.dumps(st["meta"])), **st["arrays"])
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_checkpoint(cls, path: Union[str, os.PathLike], policy: Optional[LinearGaussianPolicy] = None,
                    schedule: Optional[Schedule] = None) -> "Learner":
    """Learner restored from :func:`save_checkpoint`; policy/schedule rebuilt from the file if omitted."""
    with np.load(os.fspath(path), allow_pickle=False) as z:
        meta = json.loads(str(z["meta_json"]))
        arrays = {k: z[k] for k in z.files if k != "meta_json"}
    cfg = dict(meta["config"])
    spec_policy, spec_schedule = cfg.pop("policy"), cfg.pop("schedule")
    policy = policy or LinearGaussianPolicy.from_spec(spec_policy)
    schedule = schedule or schedule_from_spec(spec_schedule)
    sigma0 = arrays.get("sigma0", arrays["sigma"])
    learner = cls(policy, schedule, arrays["theta"], sigma0, **cfg)
    learner.load_state_dict({"meta": meta, "arrays": arrays})
    return learner


def pack(episodes: Sequence[Episode], prefix: str,
         policy: LinearGaussianPolicy) -> Tuple[Dict[str, np.ndarray], Dict[str, Any]]:
    n, A = policy.n_theta, policy.action_dim
    obs = episodes[0].x.shape[1] if episodes else policy.obs_dim
    dims = {"x": obs, "phi": n, "eps": n, "u_raw": A, "u_applied": A}
    a: Dict[str, np.ndarray] = {}
    for name in _EP_ROWS:
        parts = [getattr(e, name) for e in episodes]
        empty = np.zeros(0) if name == "r" else np.zeros((0, dims[name]))
        a[f"{prefix}_{name}"] = np.concatenate(parts) if parts else empty
    a[f"{prefix}_r_native"] = (np.concatenate([e.r_native if e.r_native is not None else np.full(e.length, np.nan)
                                               for e in episodes]) if episodes else np.zeros(0))
    a[f"{prefix}_theta"] = np.stack([e.theta for e in episodes]) if episodes else np.zeros((0, n))
    a[f"{prefix}_sigma"] = np.stack([e.sigma for e in episodes]) if episodes else np.zeros((0, n))
    meta = {f"{prefix}_episodes": [
        {"episode_id": int(e.episode_id), "iteration": int(e.iteration), "horizon": int(e.horizon),
         "length": e.length, "terminal": bool(e.terminal), "aborted": bool(e.aborted),
         "reason": e.reason, "worker": e.worker, "has_native": e.r_native is not None,
         "exploration": e.exploration}
        for e in episodes]}
    return a, meta


def unpack(arrays: Dict[str, np.ndarray], meta: Dict[str, Any], prefix: str) -> List[Episode]:
    out: List[Episode] = []
    start = 0
    for j, m in enumerate(meta[f"{prefix}_episodes"]):
        sl = slice(start, start + m["length"])
        start += m["length"]
        rows = {name: np.array(arrays[f"{prefix}_{name}"][sl]) for name in _EP_ROWS}
        native = np.array(arrays[f"{prefix}_r_native"][sl]) if m["has_native"] else None
        out.append(Episode(
            episode_id=m["episode_id"], iteration=m["iteration"],
            theta=np.array(arrays[f"{prefix}_theta"][j]), sigma=np.array(arrays[f"{prefix}_sigma"][j]),
            horizon=m["horizon"], terminal=m["terminal"], aborted=m["aborted"], reason=m["reason"],
            worker=m["worker"], r_native=native, exploration=m.get("exploration", "step"), **rows))
    return out
