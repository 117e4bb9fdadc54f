"""Checkpoint files: a learner's state dict (``{'meta': JSON-able dict, 'arrays': numpy arrays}``,
built by the learner itself) in one atomically written .npz, and episodes packed into arrays.

This module knows files, dicts and arrays, not the learners: each learner owns its state
(``state_dict`` / ``load_state_dict``)."""
from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Sequence
from typing import Any

import numpy as np

from mcem_ros.core.episode import Episode
from mcem_ros.learning.policy import LinearGaussianPolicy

CHECKPOINT_VERSION = 2  #: of the MCEM / PoWER learner's state
CMA_KIND, CMA_VERSION = "cma-es", 1  #: the CMA-ES learner's state names its kind
_EP_ROWS = ("x", "phi", "eps", "u_raw", "u_applied", "r")


def write_npz(path: str | os.PathLike, st: dict[str, Any]) -> None:
    """{'meta', 'arrays'} as an .npz file (plain arrays only), atomically: temporary file,
    fsync, rename; a crash leaves the previous checkpoint."""
    path = os.fspath(path)
    for k, a in st["arrays"].items():  # nothing non-finite is ever written as theta
        named = k in ("theta", "theta0", "theta_best", "candidates") or k.endswith("_theta")
        if named and not np.all(np.isfinite(a)):
            raise ValueError(f"checkpoint {path}: {k} is not finite; nothing is written")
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


def read_npz(path: str | os.PathLike) -> dict[str, Any]:
    """{'meta', 'arrays'} of a file :func:`write_npz` wrote."""
    with np.load(os.fspath(path), allow_pickle=False) as z:
        meta = json.loads(str(z["meta_json"]))
        arrays = {k: z[k] for k in z.files if k != "meta_json"}
    return {"meta": meta, "arrays": arrays}


def read_meta(path: str | os.PathLike) -> dict[str, Any]:
    """The 'meta' dict of a file :func:`write_npz` wrote (without loading its arrays)."""
    with np.load(os.fspath(path), allow_pickle=False) as z:
        return json.loads(str(z["meta_json"]))


def checkpoint_kind(path: str | os.PathLike) -> str:
    """'cma-es' for a CMA-ES learner's checkpoint, 'mcem' for an MCEM / PoWER one."""
    return CMA_KIND if read_meta(path).get("kind") == CMA_KIND else "mcem"


def check_kind(meta: dict[str, Any], kind: str, version: int) -> None:
    """ValueError unless ``meta`` is of a checkpoint of this kind and version."""
    if meta.get("kind") != kind or meta.get("version") != version:
        label = "CMA-ES" if kind == CMA_KIND else kind
        raise ValueError(f"checkpoint is not a {label} checkpoint of version {version} "
                         f"(kind {meta.get('kind')!r}, version {meta.get('version')!r})")


def pack(episodes: Sequence[Episode], prefix: str,
         policy: LinearGaussianPolicy) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    n, A = policy.n_theta, policy.action_dim
    obs = episodes[0].x.shape[1] if episodes else policy.obs_dim
    dims = {"x": obs, "phi": n, "eps": n, "u_raw": A, "u_applied": A}
    a: dict[str, np.ndarray] = {}
    for name in _EP_ROWS:
        parts = [getattr(e, name) for e in episodes]
        empty = np.zeros(0) if name == "r" else np.zeros((0, dims[name]))
        a[f"{prefix}_{name}"] = np.concatenate(parts) if parts else empty
    a[f"{prefix}_r_native"] = (np.concatenate([e.r_native if e.r_native is not None else np.full(e.length, np.nan)
                                               for e in episodes]) if episodes else np.zeros(0))
    a[f"{prefix}_theta"] = np.stack([e.theta for e in episodes]) if episodes else np.zeros((0, n))
    a[f"{prefix}_sigma"] = np.stack([e.sigma for e in episodes]) if episodes else np.zeros((0, n))
    if any(e.factor is not None for e in episodes):  # full covariance: the factor of each
        a[f"{prefix}_factor"] = np.stack([np.diag(e.sigma) if e.factor is None else e.factor for e in episodes])
    meta = {f"{prefix}_episodes": [
        {"episode_id": int(e.episode_id), "iteration": int(e.iteration), "horizon": int(e.horizon),
         "length": e.length, "terminal": bool(e.terminal), "aborted": bool(e.aborted),
         "reason": e.reason, "worker": e.worker, "has_native": e.r_native is not None,
         "exploration": e.exploration, "has_factor": e.factor is not None}
        for e in episodes]}
    return a, meta


def unpack(arrays: dict[str, np.ndarray], meta: dict[str, Any], prefix: str) -> list[Episode]:
    out: list[Episode] = []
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
            worker=m["worker"], r_native=native, exploration=m.get("exploration", "step"),
            factor=np.array(arrays[f"{prefix}_factor"][j]) if m.get("has_factor") else None, **rows))
    return out
