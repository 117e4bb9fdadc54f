"""The learner: hands out episode specs (ask), collects finished episodes (tell), runs the
Monte Carlo EM update (update), optionally reusing past episodes with importance weights (eq 16).
"""
from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from .episode import Episode, EpisodeBatch, EpisodeSpec, discounted_return
from .importance import importance_weights
from .mstep import exploration_update, mstep
from .policy import LinearGaussianPolicy, check_exploration
from .rewards import RewardTransform, make_transform
from .schedules import Schedule, schedule_from_spec
from .seeding import episode_streams

CHECKPOINT_VERSION = 1


@dataclass
class IterationResult:
    """Outcome of one update()."""

    iteration: int  #: the iteration whose episodes were used (theta_old's iteration)
    theta_old: np.ndarray
    theta: np.ndarray
    sigma: np.ndarray  #: sigma for the next iteration
    episodes: int  #: fresh episodes of this iteration used
    reused: int  #: episodes of earlier iterations used
    dropped: int  #: told since the last update and not usable (too late, duplicates, dropped specs)
    ess: float  #: effective sample size of the episode weights (= number used when unweighted)
    mean_return: float  #: mean sum_t r_t of the fresh episodes (learning reward)
    mean_discounted_return: float  #: mean sum_t gamma^t r_t of the fresh episodes
    updated: bool
    reason: str = ""
    aborted: int = 0  #: aborted episodes told since the last update
    mean_native_return: Optional[float] = None  #: mean sum_t r_native when every episode has it
    episode_ids: Tuple[int, ...] = ()  #: ids of all episodes used, ascending


class Learner:
    """Ask/tell MCEM (or PoWER, by the schedule) learner.

    ``episodes_per_iteration`` specs are handed out per iteration (ids sequential over the run),
    plus one replacement for every aborted or dropped episode of the current iteration.
    Options: ``reuse_iterations`` (episodes of that many past iterations are reused with
    self-normalized eq-16 weights; 0 = the paper's default), ``per_decision`` (prefix ratios),
    ``best_n`` (Kober's best-N rollouts by weighted return, unweighted; excludes reuse),
    ``adapt_sigma`` (PoWER's variance update; off by default), ``reward_transform``.
    """

    def __init__(self, policy: LinearGaussianPolicy, schedule: Schedule, theta0: np.ndarray,
                 sigma: Union[float, np.ndarray], episodes_per_iteration: int, run_seed: int = 0,
                 gamma: Optional[float] = None, reuse_iterations: int = 0, per_decision: bool = False,
                 best_n: int = 0, adapt_sigma: bool = False,
                 reward_transform: Union[None, str, Dict[str, Any], RewardTransform] = None,
                 sigma_min: float = 1e-6, buffer_capacity: Optional[int] = None,
                 rcond: float = 1e-10, exploration: str = "step") -> None:
        self.policy, self.schedule = policy, schedule
        n = policy.n_theta
        theta0 = np.asarray(theta0, dtype=float)
        if theta0.shape != (n,) or not np.all(np.isfinite(theta0)):
            raise ValueError(f"Learner.theta0 must be {n} finite numbers, got shape {theta0.shape}")
        sig = np.broadcast_to(np.asarray(sigma, dtype=float), (n,)).copy() if np.ndim(sigma) == 0 \
            else np.array(sigma, dtype=float)
        if sig.shape != (n,) or not np.all(np.isfinite(sig)) or np.any(sig < 0):
            raise ValueError(f"Learner.sigma must be a number or {n} numbers, finite and >= 0, got {sigma!r}")
        if isinstance(episodes_per_iteration, bool) or int(episodes_per_iteration) != episodes_per_iteration \
                or episodes_per_iteration < 1:
            raise ValueError(f"Learner.episodes_per_iteration must be an integer >= 1, got {episodes_per_iteration}")
        if int(run_seed) != run_seed or run_seed < 0:
            raise ValueError(f"Learner.run_seed must be an integer >= 0, got {run_seed}")
        if gamma is None:
            gamma = float(getattr(schedule, "gamma", 1.0))
        if not (np.isfinite(gamma) and 0.0 <= gamma <= 1.0):
            raise ValueError(f"Learner.gamma must be in [0, 1], got {gamma}")
        if int(reuse_iterations) != reuse_iterations or reuse_iterations < 0:
            raise ValueError(f"Learner.reuse_iterations must be an integer >= 0, got {reuse_iterations}")
        if int(best_n) != best_n or best_n < 0:
            raise ValueError(f"Learner.best_n must be an integer >= 0 (0 = off), got {best_n}")
        if best_n > 0 and reuse_iterations > 0:
            raise ValueError("Learner.best_n and Learner.reuse_iterations are exclusive: set one to 0")
        if not (np.isfinite(sigma_min) and sigma_min >= 0):
            raise ValueError(f"Learner.sigma_min must be >= 0, got {sigma_min}")
        if buffer_capacity is not None and (int(buffer_capacity) != buffer_capacity or buffer_capacity < 0):
            raise ValueError(f"Learner.buffer_capacity must be an integer >= 0 or None, got {buffer_capacity}")
        self.exploration = check_exploration(exploration, "Learner.exploration")
        self.episodes_per_iteration = int(episodes_per_iteration)
        self.run_seed = int(run_seed)
        self.gamma = float(gamma)
        self.reuse_iterations = int(reuse_iterations)
        self.per_decision = bool(per_decision)
        self.best_n = int(best_n)
        self.adapt_sigma = bool(adapt_sigma)
        self.reward_transform = make_transform(reward_transform)
        self.sigma_min = float(sigma_min)
        self.buffer_capacity = (int(buffer_capacity) if buffer_capacity is not None
                                else self.reuse_iterations * self.episodes_per_iteration)
        self.rcond = float(rcond)
        self.theta, self.sigma = theta0.copy(), sig
        self.iteration = 0
        self._next_id = 0
        self._quota = self.episodes_per_iteration
        self._issued = 0
        self._outstanding: Dict[int, Tuple[int, int]] = {}  # id -> (iteration, horizon)
        self._reissue: List[int] = []
        self._current: Dict[int, Episode] = {}
        self._buffer: List[Episode] = []
        self._dropped = 0
        self._aborted = 0

    # -- ask / tell ----------------------------------------------------------------------------
    def ask(self) -> Optional[EpisodeSpec]:
        """Next spec of the current iteration, or None when all of them are out."""
        if self._reissue:
            eid = self._reissue.pop(0)
            it, T = self._outstanding[eid]
            return EpisodeSpec(eid, it, self.theta.copy(), self.sigma.copy(), T, self.run_seed, self.exploration)
        if self._issued >= self._quota:
            return None
        eid = self._next_id
        T = int(self.schedule.sample_horizon(episode_streams(self.run_seed, eid).horizon))
        self._next_id += 1
        self._issued += 1
        self._outstanding[eid] = (self.iteration, T)
        return EpisodeSpec(eid, self.iteration, self.theta.copy(), self.sigma.copy(), T, self.run_seed,
                           self.exploration)

    def tell(self, episode: Episode) -> str:
        """Hand in a finished episode: returns 'used', 'buffered', 'dropped', 'aborted' or 'duplicate'.

        ValueError (nothing recorded) for an unknown id, mismatched shapes or invalid rewards;
        call :meth:`drop` afterwards to get a replacement spec.
        """
        if not isinstance(episode, Episode):
            raise ValueError(f"tell: expected an Episode, got {type(episode).__name__}")
        eid = int(episode.episode_id)
        if eid < 0 or eid >= self._next_id:
            raise ValueError(f"tell: episode_id {eid} was never handed out (valid: 0..{self._next_id - 1})")
        if eid not in self._outstanding:
            self._dropped += 1
            return "duplicate"
        it, T = self._outstanding[eid]
        if int(episode.iteration) != it:
            raise ValueError(f"tell: episode {eid} has iteration {episode.iteration}, it was issued for {it}")
        if episode.aborted:
            del self._outstanding[eid]
            self._aborted += 1
            if it == self.iteration:
                self._quota += 1
            return "aborted"
        episode = self._checked(episode, T)
        del self._outstanding[eid]
        if it == self.iteration:
            self._current[eid] = episode
            return "used"
        if (self.best_n > 0 or (self.reuse_iterations > 0 and it >= self.iteration - self.reuse_iterations)):
            self._buffer.append(episode)
            self._trim_buffer()
            return "buffered"
        self._dropped += 1
        return "dropped"

    def seed_buffer(self, episodes: Sequence[Episode]) -> int:
        """Put recorded episodes (e.g. from bags of earlier runs) into the reuse buffer (eq 16)."""
        if self.reuse_iterations == 0 and self.best_n == 0:
            raise ValueError("seed_buffer: set reuse_iterations (or best_n) > 0 to reuse episodes")
        added = 0
        for e in episodes:
            if e.aborted:
                continue
            e = self._checked(e, int(e.horizon))
            # recorded episodes get ids < 0 and iteration -1: they never collide with this
            # run's episodes, are eligible for reuse at every iteration, and are the first
            # to go when the buffer is full
            added += 1
            self._buffer.append(dataclasses.replace(e, episode_id=-added, iteration=-1))
        self._trim_buffer()
        return added

    def drop(self, episode_id: int, reason: str = "") -> bool:
        """Give up on a handed-out episode (lost worker, invalid data); the current iteration
        gets a replacement spec. False if it was already told or dropped."""
        eid = int(episode_id)
        if eid < 0 or eid >= self._next_id:
            raise ValueError(f"drop: episode_id {eid} was never handed out (valid: 0..{self._next_id - 1})")
        if eid not in self._outstanding:
            return False
        it, _ = self._outstanding.pop(eid)
        if eid in self._reissue:
            self._reissue.remove(eid)
        self._dropped += 1
        if it == self.iteration:
            self._quota += 1
        return True

    @property
    def ready(self) -> bool:
        """Enough episodes of the current iteration for an update."""
        return len(self._current) >= self.episodes_per_iteration

    @property
    def pending(self) -> int:
        """Specs of the current iteration handed out and not yet told."""
        return sum(1 for it, _ in self._outstanding.values() if it == self.iteration)

    @property
    def n_collected(self) -> int:
        return len(self._current)

    @property
    def buffer_size(self) -> int:
        return len(self._buffer)

    def _checked(self, e: Episode, T: int) -> Episode:
        n, A = self.policy.n_theta, self.policy.action_dim
        eid = e.episode_id
        if e.phi.shape[1] != n or e.theta.shape != (n,) or e.sigma.shape != (n,):
            raise ValueError(f"episode {eid}: phi/theta/sigma must have {n} parameters")
        if e.u_raw.shape[1] != A:
            raise ValueError(f"episode {eid}: u_raw must have {A} columns, got {e.u_raw.shape[1]}")
        if e.length < 1 or e.length > T + 1:
            raise ValueError(f"episode {eid}: length {e.length} must be in [1, horizon + 1 = {T + 1}]")
        for name in ("theta", "sigma", "phi", "eps", "u_raw"):
            arr = getattr(e, name)
            if not np.all(np.isfinite(arr)):
                t = int(np.argwhere(~np.isfinite(np.atleast_2d(arr)))[0][0])
                raise ValueError(f"episode {eid}: {name} is not finite (row {t})")
        r = self.reward_transform.apply(e.r, eid)
        if self.reward_transform.identity:
            return e
        native = e.r if e.r_native is None else e.r_native
        return dataclasses.replace(e, r=r, r_native=np.asarray(native, dtype=float))

    def _trim_buffer(self) -> None:
        if self.best_n > 0 or len(self._buffer) <= self.buffer_capacity:
            return
        self._buffer.sort(key=lambda e: e.episode_id)
        self._buffer = self._buffer[len(self._buffer) - self.buffer_capacity:]

    def _weighted_return(self, e: Episode) -> float:
        return float(np.sum(self.schedule.b(np.arange(e.length)) * e.r))

    # -- update ------------------------------------------------------------------------------
    def update(self, force: bool = False) -> IterationResult:
        """M-step (eq 23) on this iteration's episodes sorted by id (plus reused ones); advance.

        RuntimeError if not :attr:`ready` unless ``force``.
        """
        if not self.ready and not force:
            raise RuntimeError(
                f"update: {len(self._current)} of {self.episodes_per_iteration} episodes collected"
            )
        fresh = sorted(self._current.values(), key=lambda e: e.episode_id)
        fresh_ids = {e.episode_id for e in fresh}
        k, theta_old, sigma_old = self.iteration, self.theta.copy(), self.sigma.copy()
        ew = rw = None
        if self.best_n > 0:  # Kober: the best N rollouts seen so far, unweighted
            pool = fresh + self._buffer
            pool.sort(key=lambda e: (-self._weighted_return(e), e.episode_id))
            chosen = sorted(pool[: self.best_n], key=lambda e: e.episode_id)
            self._buffer = list(chosen)
        else:
            old = [e for e in self._buffer
                   if k - self.reuse_iterations <= e.iteration < k or e.iteration < 0]
            chosen = sorted(fresh + old, key=lambda e: e.episode_id)
        reused = sum(1 for e in chosen if e.episode_id not in fresh_ids)
        theta_new, sigma_new, updated = theta_old.copy(), sigma_old.copy(), False
        ess = float(len(chosen))
        if not chosen:
            reason = "no episodes"
        else:
            batch = EpisodeBatch.from_episodes(chosen)
            same = bool(np.all(batch.theta == theta_old[None, :]) and np.all(batch.sigma == sigma_old[None, :]))
            if self.best_n == 0 and not same:  # eq 16
                iw = importance_weights(batch, self.policy, theta_old, sigma_old, self.per_decision)
                ew, rw, ess = iw.episode, iw.reward, iw.ess
            res = mstep(batch, theta_old, self.schedule, self.policy, ew, rw, self.rcond)
            theta_new, updated, reason = res.theta, res.updated, res.reason
            if self.adapt_sigma and updated:
                sigma_new = exploration_update(batch, theta_old, self.schedule, sigma_old, ew, rw,
                                               self.sigma_min)
        if fresh:
            mean_ret = float(np.mean([np.sum(e.r) for e in fresh]))
            mean_disc = float(np.mean([discounted_return(e.r, self.gamma) for e in fresh]))
        else:
            mean_ret = mean_disc = float("nan")
        native = (float(np.mean([np.sum(e.r_native) for e in fresh]))
                  if fresh and all(e.r_native is not None for e in fresh) else None)
        result = IterationResult(
            iteration=k, theta_old=theta_old, theta=theta_new.copy(), sigma=sigma_new.copy(),
            episodes=len(fresh), reused=reused, dropped=self._dropped, ess=ess,
            mean_return=mean_ret, mean_discounted_return=mean_disc, updated=updated, reason=reason,
            aborted=self._aborted, mean_native_return=native,
            episode_ids=tuple(int(e.episode_id) for e in chosen),
        )
        # advance to the next iteration
        self.theta, self.sigma = theta_new, sigma_new
        self.iteration = k + 1
        self._quota, self._issued = self.episodes_per_iteration, 0
        self._current = {}
        self._dropped = self._aborted = 0
        self._reissue = []
        if self.best_n == 0:
            if self.reuse_iterations > 0:
                keep_from = self.iteration - self.reuse_iterations
                self._buffer = [e for e in self._buffer + fresh
                                if e.iteration >= keep_from or e.iteration < 0]
                self._trim_buffer()
            else:
                self._buffer = []
        horizon_it = self.iteration - self.reuse_iterations - 1
        self._outstanding = {i: v for i, v in self._outstanding.items() if v[0] >= horizon_it}
        return result

    # -- checkpoints ---------------------------------------------------------------------------
    def config(self) -> Dict[str, Any]:
        """Constructor arguments (JSON-able) except theta0/sigma."""
        return {
            "policy": self.policy.to_spec(), "schedule": self.schedule.to_spec(),
            "episodes_per_iteration": self.episodes_per_iteration, "run_seed": self.run_seed,
            "gamma": self.gamma, "reuse_iterations": self.reuse_iterations,
            "per_decision": self.per_decision, "best_n": self.best_n,
            "adapt_sigma": self.adapt_sigma, "reward_transform": self.reward_transform.to_spec(),
            "sigma_min": self.sigma_min, "buffer_capacity": self.buffer_capacity, "rcond": self.rcond,
            "exploration": self.exploration,
        }

    def state_dict(self) -> Dict[str, Any]:
        """{'meta': JSON-able dict, 'arrays': dict of numpy arrays}: everything to resume."""
        meta = {
            "version": CHECKPOINT_VERSION, "config": self.config(), "iteration": self.iteration,
            "next_id": self._next_id, "quota": self._quota, "issued": self._issued,
            "outstanding": [[i, it, T] for i, (it, T) in sorted(self._outstanding.items())],
            "dropped": self._dropped, "aborted": self._aborted,
        }
        arrays = {"theta": self.theta.copy(), "sigma": self.sigma.copy()}
        cur = sorted(self._current.values(), key=lambda e: e.episode_id)
        for prefix, eps in (("current", cur), ("buffer", self._buffer)):
            a, m = _pack(eps, prefix, self.policy)
            arrays.update(a)
            meta.update(m)
        return {"meta": meta, "arrays": arrays}

    def load_state_dict(self, state: Dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; handed-out specs of the current iteration are asked again."""
        meta, arrays = state["meta"], state["arrays"]
        if meta.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"checkpoint version must be {CHECKPOINT_VERSION}, got {meta.get('version')}")
        if meta["config"]["policy"] != self.policy.to_spec():
            raise ValueError("checkpoint policy spec differs from this learner's policy")
        self.theta = np.asarray(arrays["theta"], dtype=float).copy()
        self.sigma = np.asarray(arrays["sigma"], dtype=float).copy()
        self.iteration, self._next_id = int(meta["iteration"]), int(meta["next_id"])
        self._quota, self._issued = int(meta["quota"]), int(meta["issued"])
        self._outstanding = {int(i): (int(it), int(T)) for i, it, T in meta["outstanding"]}
        self._dropped, self._aborted = int(meta["dropped"]), int(meta["aborted"])
        self._current = {e.episode_id: e for e in _unpack(arrays, meta, "current")}
        self._buffer = _unpack(arrays, meta, "buffer")
        self._reissue = sorted(i for i, (it, _) in self._outstanding.items() if it == self.iteration)

    def save_checkpoint(self, path: Union[str, os.PathLike]) -> None:
        """Write an .npz checkpoint atomically (temporary file + rename)."""
        st = self.state_dict()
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

    @classmethod
    def load_checkpoint(cls, path: Union[str, os.PathLike], policy: Optional[LinearGaussianPolicy] = None,
                        schedule: Optional[Schedule] = None) -> "Learner":
        """Learner restored from :meth:`save_checkpoint`; policy/schedule rebuilt from the file if omitted."""
        with np.load(os.fspath(path), allow_pickle=False) as z:
            meta = json.loads(str(z["meta_json"]))
            arrays = {k: z[k] for k in z.files if k != "meta_json"}
        cfg = dict(meta["config"])
        policy = policy or LinearGaussianPolicy.from_spec(cfg.pop("policy"))
        cfg.pop("policy", None)
        schedule = schedule or schedule_from_spec(cfg.pop("schedule"))
        cfg.pop("schedule", None)
        learner = cls(policy, schedule, arrays["theta"], arrays["sigma"], **cfg)
        learner.load_state_dict({"meta": meta, "arrays": arrays})
        return learner


_EP_ROWS = ("x", "phi", "eps", "u_raw", "u_applied", "r")


def _pack(episodes: Sequence[Episode], prefix: str,
          policy: LinearGaussianPolicy) -> Tuple[Dict[str, np.ndarray], Dict[str, Any]]:
    n, A = policy.n_theta, policy.action_dim
    obs = episodes[0].x.shape[1] if episodes else policy.obs_dim
    dims = {"x": obs, "phi": n, "eps": n, "u_raw": A, "u_applied": A}
    a: Dict[str, np.ndarray] = {}
    for name in _EP_ROWS:
        parts = [getattr(e, name) for e in episodes]
        if name == "r":
            a[f"{prefix}_r"] = np.concatenate(parts) if parts else np.zeros(0)
        else:
            a[f"{prefix}_{name}"] = np.concatenate(parts) if parts else np.zeros((0, dims[name]))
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


def _unpack(arrays: Dict[str, np.ndarray], meta: Dict[str, Any], prefix: str) -> List[Episode]:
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
