"""The learner: hands out episode specs (ask), collects finished episodes (tell), runs the
Monte Carlo EM update (update), optionally reusing past episodes with importance weights (eq 16).
"""
from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from mcem_ros.core.checks import check_theta
from mcem_ros.core.episode import Episode, EpisodeBatch, EpisodeSpec, IterationResult, Told, check_episode  # noqa: F401 (re-export)
from mcem_ros.core.seeding import episode_streams
from mcem_ros.learning import checkpoint
from mcem_ros.learning.bounds import ThetaBounds, bounds_from_spec
from mcem_ros.learning.checkpoint import CHECKPOINT_VERSION  # noqa: F401 (re-export)
from mcem_ros.learning.covariance import covariance_step, factor_sigma, pack_factor, unpack_factor
from mcem_ros.learning.importance import episode_importance
from mcem_ros.learning.ledger import EpisodeLedger
from mcem_ros.learning.mstep import (
    MStepResult,
    episode_coverage,
    episode_returns,
    episode_scores,
    exploration_update,
    mstep,
    weighted_q,
)
from mcem_ros.learning.policy import LinearGaussianPolicy
from mcem_ros.learning.rewards import make_transform
from mcem_ros.learning.schedules import Schedule, schedule_from_spec
from mcem_ros.learning.selection import BestNSelector, ReuseSelector
from mcem_ros.learning.settings import SETTING_NAMES, LearnerSettings, checkpoint_settings, schedule_settings
from mcem_ros.learning.shaping import utilities
from mcem_ros.learning.sigma import SigmaAdaptation
from mcem_ros.learning.trust import bounded_step


class Learner(EpisodeLedger):
    """Ask/tell MCEM (or PoWER, by the schedule) learner.

    ``episodes_per_iteration`` specs are handed out per iteration (ids sequential over the run),
    plus one replacement for every aborted or dropped episode of the current iteration.
    Options: ``reuse_iterations`` (episodes of that many past iterations are reused with
    self-normalized eq-16 weights; 0 = the paper's default), ``per_decision`` (prefix ratios),
    ``best_n`` (Kober's best-N rollouts by weighted return, unweighted; excludes reuse),
    ``exploration`` ('step' = eq 17, 'episode' = eps held per episode), ``sigma_adaptation``
    ('none' = paper, 'em', 'power', 'csa'; see :mod:`mcem_ros.learning.sigma`; ``adapt_sigma`` = 'em'),
    ``importance`` ('standard' or 'balance' for parameter-space weights), ``reward_transform``,
    ``absorbing_terminal`` (an episode ended on a terminal state counts as T + 1 steps in eq 23),
    ``bounds`` (:class:`~mcem_ros.learning.bounds.ThetaBounds`: every update is clipped to them),
    ``weighting`` (the E-step's return shaping, :mod:`mcem_ros.learning.shaping`, with
    ``elite_fraction`` and ``weight_ess``), ``trust_region`` (the bounded step,
    :mod:`mcem_ros.learning.trust`, with ``trust_ess`` / ``trust_kl``).

    :attr:`theta_best` is the theta_k with the highest importance-weighted estimate of its value
    (:attr:`value_best`: the update's episodes' sum_t b(t) r_t over the b-weight their horizons
    cover, importance-weighted by eq 16, at iteration :attr:`iteration_best`); it is checkpointed.
    """

    def __init__(self, policy: LinearGaussianPolicy, schedule: Schedule, theta0: np.ndarray,
                 sigma0: float | np.ndarray, settings: LearnerSettings, *,
                 bounds: None | ThetaBounds | dict[str, Any] = None,
                 buffer_capacity: int | None = None, rcond: float = 1e-10) -> None:
        n = policy.n_theta
        theta0 = np.asarray(theta0, dtype=float)
        if theta0.shape != (n,) or not np.all(np.isfinite(theta0)):
            raise ValueError(f"Learner.theta0 must be {n} finite numbers, got shape {theta0.shape}")
        sig = np.array(np.broadcast_to(np.asarray(sigma0, dtype=float), (n,)) if np.ndim(sigma0) == 0
                       else sigma0, dtype=float)
        if sig.shape != (n,) or not np.all(np.isfinite(sig)) or np.any(sig < 0):
            raise ValueError(f"Learner.sigma0 must be a number or {n} numbers, finite and >= 0, got {sigma0!r}")
        if buffer_capacity is not None and (int(buffer_capacity) != buffer_capacity or buffer_capacity < 0):
            raise ValueError(f"Learner.buffer_capacity must be an integer >= 0 or None, got {buffer_capacity}")
        #: theta_bounds / max_theta_step (None: unbounded): every update is clipped to them
        self.bounds = bounds_from_spec(bounds)
        if self.bounds is not None and (bad := self.bounds.check_start(theta0, sig)):
            raise ValueError(f"Learner: {bad}")
        self.policy, self.schedule, self.settings = policy, schedule, settings
        self.sigma_rule = SigmaAdaptation(settings.sigma_adaptation, sig, settings.sigma_bounds,
                                          settings.sigma_pool, settings.sigma_min)
        self.reward_transform = make_transform(settings.reward_transform_spec())
        self.rcond = float(rcond)
        self.buffer_capacity = (int(buffer_capacity) if buffer_capacity is not None
                                else self.reuse_iterations * self.episodes_per_iteration)
        self.run_id = ""  #: identity of the run (set by the caller; kept in the checkpoint)
        self.results = []
        self.selector = (BestNSelector(self.best_n, self.sigma_rule.pool) if self.best_n > 0
                         else ReuseSelector(self.reuse_iterations, self.buffer_capacity))
        self.theta, self.sigma = theta0.copy(), sig
        self.factor = np.diag(sig) if settings.covariance == "full" else None  #: L of Sigma = L L^T
        self.iteration = 0
        self.theta_best = theta0.copy()  #: theta_k with the best estimated value so far
        self.value_best = -np.inf  #: its estimate (-inf: none yet)
        self.iteration_best = -1  #: its k (-1: none yet)
        self.step_fraction = 1.0  #: the fraction of the last M-step taken (the bounded step)
        self.value_estimate = float("nan")  #: the last update's estimate of theta_old's value
        self._next_id = self._first_id = 0  #: _first_id: the first episode of the current iteration
        self._quota, self._issued = self.episodes_per_iteration, 0
        self._outstanding: dict[int, tuple[int, int]] = {}  # id -> (iteration, horizon)
        self._reissue: list[int] = []
        self._current: dict[int, Episode] = {}
        self._buffer: list[Episode] = []
        self._dropped = self._aborted = 0

    def __getattr__(self, name: str) -> Any:
        """The settings as attributes (``episodes_per_iteration``, ``exploration``, ...)."""
        if name != "settings" and name in SETTING_NAMES and "settings" in self.__dict__:
            return getattr(self.settings, name)
        raise AttributeError(name)

    @classmethod
    def from_settings(cls, policy: LinearGaussianPolicy, settings: LearnerSettings,
                      theta0: npt.ArrayLike | None = None) -> Learner:
        """The learner of ``settings`` (MCEM or PoWER by its algorithm) for ``policy``, from
        settings.theta0 (else ``theta0``), its sigma0 and its box of theta."""
        th = settings.start_theta(policy.n_theta, theta0)
        return cls(policy, settings.schedule(), th, settings.initial_sigma(th), settings,
                   bounds=settings.bounds(th.size, th))

    @classmethod
    def paper(cls, policy: LinearGaussianPolicy, schedule: Schedule, theta0: np.ndarray,
              sigma0: float | np.ndarray, episodes_per_iteration: int = 20, *,
              bounds: None | ThetaBounds | dict[str, Any] = None,
              buffer_capacity: int | None = None, rcond: float = 1e-10, **settings: Any) -> Learner:
        """The paper's learner on ``schedule`` (:meth:`LearnerSettings.paper`: eps fresh each
        step, fixed sigma, no reuse; the schedule's algorithm, gamma and delta) with
        ``settings`` changed (``sigma0`` is the start; the setting ``sigma`` is not taken here)."""
        if "sigma" in settings:
            raise TypeError("Learner.paper: give the start sigma as sigma0")
        st = LearnerSettings.paper(**{**schedule_settings(schedule.to_spec()),
                                      "episodes_per_iteration": episodes_per_iteration, **settings})
        return cls(policy, schedule, theta0, sigma0, st, bounds=bounds,
                   buffer_capacity=buffer_capacity, rcond=rcond)

    # -- ask / tell ----------------------------------------------------------------------------
    def ask(self) -> EpisodeSpec | None:
        """Next spec of the current iteration, or None when all of them are out."""
        if self._reissue:
            eid = self._reissue.pop(0)
            it, T = self._outstanding[eid]
            return EpisodeSpec(eid, it, self.theta.copy(), self.sigma.copy(), T, self.run_seed,
                               self.exploration, self._factor_copy())
        if self._issued >= self._quota:
            return None
        eid = self._next_id
        src = self._first_id if self.shared_horizon else eid  # one T per iteration, or per episode
        T = int(self.schedule.sample_horizon(episode_streams(self.run_seed, src).horizon))
        self._next_id += 1
        self._issued += 1
        self._outstanding[eid] = (self.iteration, T)
        return EpisodeSpec(eid, self.iteration, self.theta.copy(), self.sigma.copy(), T, self.run_seed,
                           self.exploration, self._factor_copy())

    def _factor_copy(self) -> np.ndarray | None:
        return None if self.factor is None else self.factor.copy()

    def tell(self, episode: Episode) -> Told:
        """Hand in a finished episode: returns 'used', 'buffered', 'dropped', 'aborted' or 'duplicate'.

        ValueError (nothing recorded) for an unknown id, mismatched shapes or invalid rewards;
        call :meth:`drop` afterwards to get a replacement spec.
        """
        told = self._triage(episode)
        if told is not None:
            return told
        eid = int(episode.episode_id)
        it, T = self._outstanding[eid]
        episode = self._checked(episode, T)
        del self._outstanding[eid]
        if it == self.iteration:
            self._current[eid] = episode
            return Told.USED
        if self.selector.accepts(it, self.iteration):
            self._buffer = self.selector.trim(self._buffer + [episode])
            return Told.BUFFERED
        self._dropped += 1
        return Told.DROPPED

    def seed_buffer(self, episodes: Sequence[Episode]) -> int:
        """Put recorded episodes (e.g. from bags of earlier runs) into the reuse buffer (eq 16)."""
        if not self.selector.reuses:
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
        self._buffer = self.selector.trim(self._buffer)
        return added

    def _replace(self, second: int) -> None:
        self._quota += 1  # one more spec for the current iteration

    @property
    def buffer_size(self) -> int:
        return len(self._buffer)

    def _checked(self, e: Episode, T: int) -> Episode:
        eid = e.episode_id
        check_episode(e, self.policy.n_theta, self.policy.action_dim, T)
        r = self.reward_transform.apply(e.r, eid)
        if self.reward_transform.identity:
            return e
        native = e.r if e.r_native is None else e.r_native
        return dataclasses.replace(e, r=r, r_native=np.asarray(native, dtype=float))

    def _weighted_return(self, e: Episode) -> float:
        return float(np.sum(self.schedule.b(np.arange(e.length)) * e.r))

    @staticmethod
    def _sampled_at(episodes: Sequence[Episode], theta: np.ndarray, sigma: np.ndarray,
                    factor: np.ndarray | None = None) -> bool:
        """All episodes were sampled under (theta, sigma[, factor]): every weight is 1."""
        return all(np.array_equal(e.theta, theta) and np.array_equal(e.sigma, sigma)
                   and ((e.factor is None) == (factor is None))
                   and (factor is None or np.array_equal(np.asarray(e.factor), factor)) for e in episodes)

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
        k, theta_old, sigma_old, factor_old = self.iteration, self.theta.copy(), self.sigma.copy(), self.factor
        ew = rw = None
        chosen = self.selector.choose(fresh, self._buffer, k, self._weighted_return)
        reused = sum(1 for e in chosen if e.episode_id not in fresh_ids)
        theta_new, sigma_new, updated, factor_new = theta_old.copy(), sigma_old.copy(), False, factor_old
        ess = float(len(chosen))
        self.step_fraction, self.value_estimate = 1.0, float("nan")
        if not chosen:
            reason = "no episodes"
        else:
            batch = EpisodeBatch.from_episodes(chosen, self.absorbing_terminal)
            if self.selector.weighted and not self._sampled_at(chosen, theta_old, sigma_old, factor_old):
                iw = episode_importance(chosen, self.policy, theta_old, sigma_old, self.importance,
                                        self.per_decision, factor_old)  # eq 16
                ew, rw, ess = iw.episode, iw.reward, iw.ess
            self.track_value(chosen if self.selector.weighted else fresh,
                              ew if self.selector.weighted else None, theta_old, k)
            res, sigma_new, factor_new = self.em_step(batch, chosen, fresh, theta_old, sigma_old, ew, rw,
                                                      factor_old=factor_old)
            theta_new, updated, reason = res.theta, res.updated, res.reason
        theta_new, sigma_b, clipped = self.within_bounds(theta_new, sigma_new, theta_old)
        result = self._result(k, theta_old, theta_new, sigma_b, fresh, chosen, reused, ess,
                              updated, reason, clipped, factor_new)
        # advance to the next iteration
        self.theta, self.sigma, self.factor = theta_new, sigma_b, _rescaled(factor_new, sigma_new, sigma_b)
        self.iteration = k + 1
        self._quota, self._issued = self.episodes_per_iteration, 0
        if self.exploration == "mirrored":  # an iteration starts a pair (2k, 2k + 1)
            self._next_id += self._next_id % 2
        self._first_id = self._next_id
        self._current = {}
        self._dropped = self._aborted = 0
        self._reissue = []
        self._buffer = self.selector.after_update(self._buffer, fresh, chosen, self.iteration)
        horizon_it = self.iteration - self.reuse_iterations - 1
        self._outstanding = {i: v for i, v in self._outstanding.items() if v[0] >= horizon_it}
        return result

    def within_bounds(self, theta: np.ndarray, sigma: np.ndarray,
                      last: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """(theta, sigma, clipped): an update never leaves theta_bounds, nor moves more than
        max_theta_step from ``last`` when ``last`` lies in them (the learner's theta always does;
        `mcem offline` may start from one that does not)."""
        if self.bounds is None:
            return theta, sigma, False
        b = self.bounds
        inside = bool(np.all((last >= b.low) & (last <= b.high)))
        return b.clip(theta, sigma, last=last if inside else None)

    def em_step(self, batch: EpisodeBatch, chosen: list[Episode], fresh: Sequence[Episode],
                theta_old: np.ndarray, sigma_old: np.ndarray, ew: np.ndarray | None,
                rw: np.ndarray | None, adapt_sigma: bool = True, factor_old: np.ndarray | None = None
                ) -> tuple[MStepResult, np.ndarray, np.ndarray | None]:
        """The E-step's shaping, the M-step (eq 23), sigma (``adapt_sigma``; with a covariance
        ``factor_old`` also Sigma's shape, :func:`mcem_ros.learning.covariance.covariance_step`, from
        the same weights) and the bounded step (on ``fresh``) from importance weights
        ``ew`` / ``rw`` of ``chosen``: (result with the new theta, new sigma, new factor or None).
        The one update of the learner and of `mcem offline`."""
        uw = self.shaped_weights(batch, ew)
        res = mstep(batch, theta_old, self.schedule, self.policy, uw, rw, self.rcond, self.metric)
        sigma_new = np.asarray(sigma_old, dtype=float).copy()
        factor_new = factor_old
        if res.updated and adapt_sigma and factor_old is not None:
            factor_new, sigma_new = self._next_factor(batch, theta_old, sigma_old, factor_old, uw, rw)
        elif res.updated and adapt_sigma and self.sigma_rule.scheme != "none":
            sigma_new = self._next_sigma(batch, chosen, theta_old, res.theta, sigma_old, uw, rw)
        if res.updated and self.trust_region != "none":
            step = bounded_step(self.trust_region, self.trust_ess if self.trust_region == "ess"
                                else self.trust_kl, fresh, self.policy, theta_old, sigma_old,
                                res.theta, sigma_new, self.importance, factor_old,
                                None if factor_old is None else factor_new)
            res = dataclasses.replace(res, theta=step.theta)
            sigma_new, self.step_fraction, factor_new = step.sigma, step.fraction, step.factor
        return res, sigma_new, factor_new

    def shaped_weights(self, batch: EpisodeBatch, ew: np.ndarray | None) -> np.ndarray | None:
        """Episode weights for eq 23 that make episode i carry the utility u_i of
        :func:`mcem_ros.learning.shaping.utilities` (its importance weight ``ew`` included);
        'return' leaves ``ew`` as it is (the paper's E-step)."""
        if self.weighting == "return":
            return ew
        s = episode_scores(batch, self.schedule)
        u = utilities(episode_returns(batch, self.schedule), episode_coverage(batch, self.schedule), s,
                      ew, self.weighting, self.elite_fraction, self.weight_ess)
        return np.divide(u, s, out=np.zeros_like(u), where=s > 0.0)

    def track_value(self, episodes: Sequence[Episode], ew: np.ndarray | None, theta_old: np.ndarray,
                     k: int) -> None:
        """The estimate of theta_old's value, sum_i w_i R_i / sum_i w_i c_i with R_i = sum_t b(t)
        r_it and c_i the b-weight episode i's horizon covers (a ratio estimate: episodes with long
        T do not make an iteration look better); theta_best."""
        if not episodes:
            return
        batch = EpisodeBatch.from_episodes(list(episodes), self.absorbing_terminal)
        R, c = episode_returns(batch, self.schedule), episode_coverage(batch, self.schedule)
        w = np.ones(len(episodes)) if ew is None or len(ew) != len(episodes) else np.asarray(ew)
        tot = float(w @ c)
        if not tot > 0.0:
            return
        self.value_estimate = float(w @ R / tot)
        if self.value_estimate > self.value_best:
            self.theta_best, self.value_best, self.iteration_best = theta_old.copy(), self.value_estimate, k

    def _next_factor(self, batch: EpisodeBatch, theta_old: np.ndarray, sigma_old: np.ndarray,
                     factor_old: np.ndarray, ew: np.ndarray | None,
                     rw: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(factor, sigma) of the full covariance for the next iteration: Sigma blended with the
        weighted second moment of eps~ under the mean's episode weights
        (:func:`mcem_ros.learning.covariance.covariance_step`), sqrt(diag Sigma) clipped to
        sigma_bounds; sigma_adaptation 'none' keeps sigma and learns the correlations only."""
        G = weighted_q(batch, self.schedule, ew, rw).sum(axis=1)
        et = batch.eps[:, 0, :] + batch.theta - theta_old  # eps~ of each episode (held eps)
        fixed = self.sigma_rule.scheme == "none"
        L = covariance_step(factor_old, et, G, sigma_old if fixed else None, self.covariance_rate,
                            self.covariance_condition)
        if fixed:
            return L, np.asarray(sigma_old, dtype=float).copy()
        s = factor_sigma(L)
        sigma = self.sigma_rule.clip(s)
        return _scaled_rows(L, s, sigma), sigma

    def _next_sigma(self, batch: EpisodeBatch, chosen: list[Episode], theta_old: np.ndarray,
                    theta_new: np.ndarray, sigma_old: np.ndarray, ew: np.ndarray | None,
                    rw: np.ndarray | None) -> np.ndarray:
        """sigma for the next iteration by the configured scheme (:mod:`mcem_ros.learning.sigma`)."""
        rule = self.sigma_rule
        if rule.scheme == "csa":
            G = weighted_q(batch, self.schedule, ew, rw)
            return rule.update(sigma_old, theta_old, theta_new, G.sum(axis=1))
        pool = chosen
        if rule.scheme == "power":
            pool = self.selector.variance_pool(chosen, self._buffer)
            if rule.pool and len(pool) > rule.pool:
                best = sorted(pool, key=lambda e: (-self._weighted_return(e), e.episode_id))[: rule.pool]
                pool = sorted(best, key=lambda e: e.episode_id)
        if pool is not chosen:
            pb = EpisodeBatch.from_episodes(pool, self.absorbing_terminal)
            pw = None
            if self.selector.weighted and not self._sampled_at(pool, theta_old, sigma_old, self.factor):
                pw = episode_importance(pool, self.policy, theta_old, sigma_old, self.importance,
                                        factor=self.factor).episode
            pw = self.shaped_weights(pb, pw)  # the E-step's utilities over the pool
            sig = exploration_update(pb, theta_old, self.schedule, sigma_old, pw, None, rule.sigma_min)
        else:
            sig = exploration_update(batch, theta_old, self.schedule, sigma_old, ew, rw, rule.sigma_min)
        return sig if rule.scheme == "em" else rule.clip(sig)

    # -- state and checkpoints ---------------------------------------------------------------
    def _config(self) -> dict[str, Any]:
        """What rebuilds this learner (JSON-able) except theta0/sigma0: the policy, schedule,
        settings, box and the constructor's numerical options."""
        return {"policy": self.policy.to_spec(), "schedule": self.schedule.to_spec(),
                "settings": dict(self.settings.values),
                "bounds": None if self.bounds is None else self.bounds.to_spec(),
                "buffer_capacity": self.buffer_capacity, "rcond": self.rcond}

    def state_dict(self) -> dict[str, Any]:
        """{'meta': JSON-able dict, 'arrays': dict of numpy arrays}: everything to resume."""
        meta = {
            "version": checkpoint.CHECKPOINT_VERSION, "config": self._config(), "iteration": self.iteration,
            "next_id": self._next_id, "quota": self._quota, "issued": self._issued,
            "outstanding": [[i, it, T] for i, (it, T) in sorted(self._outstanding.items())],
            "dropped": self._dropped, "aborted": self._aborted, "sigma_state": self.sigma_rule.state(),
            "first_id": self._first_id,
            "value_best": self.value_best if np.isfinite(self.value_best) else None,
            "iteration_best": self.iteration_best,
            **self._ledger_state(),
        }
        arrays = {"theta": self.theta.copy(), "sigma": self.sigma.copy(),
                  "sigma0": self.sigma_rule.sigma0.copy(), "theta_best": self.theta_best.copy()}
        if self.factor is not None:
            arrays["sigma_factor"] = pack_factor(self.factor)
        cur = sorted(self._current.values(), key=lambda e: e.episode_id)
        for prefix, eps in (("current", cur), ("buffer", self._buffer)):
            a, m = checkpoint.pack(eps, prefix, self.policy)
            arrays.update(a)
            meta.update(m)
        return {"meta": meta, "arrays": arrays}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; handed-out specs of the current iteration are asked again."""
        meta, arrays = state["meta"], state["arrays"]
        if meta.get("version") not in (1, checkpoint.CHECKPOINT_VERSION):
            raise ValueError(f"checkpoint version must be 1 or {checkpoint.CHECKPOINT_VERSION}, "
                             f"got {meta.get('version')}")
        if meta["config"]["policy"] != self.policy.to_spec():
            raise ValueError("checkpoint policy spec differs from this learner's policy")
        self.theta = np.array(check_theta("checkpoint theta", arrays["theta"]), dtype=float)
        self.sigma = np.asarray(arrays["sigma"], dtype=float).copy()
        if self.factor is not None:  # a checkpoint without one (diagonal until then): diag(sigma)
            self.factor = (unpack_factor(arrays["sigma_factor"], self.policy.n_theta, "checkpoint sigma_factor")
                           if "sigma_factor" in arrays else np.diag(self.sigma))
        if "sigma_state" in meta:
            self.sigma_rule.load(meta["sigma_state"])
        self.iteration, self._next_id = int(meta["iteration"]), int(meta["next_id"])
        self._quota, self._issued = int(meta["quota"]), int(meta["issued"])
        self._first_id = int(meta.get("first_id", self._next_id - self._issued))
        self._outstanding = {int(i): (int(it), int(T)) for i, it, T in meta["outstanding"]}
        self._dropped, self._aborted = int(meta["dropped"]), int(meta["aborted"])
        self._load_ledger(meta)
        if "theta_best" in arrays:  # checkpoints before theta_best: none yet (theta0's place)
            self.theta_best = np.asarray(arrays["theta_best"], dtype=float).copy()
            vb = meta.get("value_best")
            self.value_best = -np.inf if vb is None else float(vb)
            self.iteration_best = int(meta.get("iteration_best", -1))
        self._current = {e.episode_id: e for e in checkpoint.unpack(arrays, meta, "current")}
        self._buffer = checkpoint.unpack(arrays, meta, "buffer")
        self._reissue = sorted(i for i, (it, _) in self._outstanding.items() if it == self.iteration)

    @classmethod
    def from_state_dict(cls, state: dict[str, Any], policy: LinearGaussianPolicy | None = None,
                        schedule: Schedule | None = None) -> Learner:
        """A learner built from a state dict's config and restored from it; policy and schedule
        rebuilt from it if omitted."""
        cfg = dict(state["meta"]["config"])
        spec_policy, spec_schedule = cfg.pop("policy"), cfg.pop("schedule")
        policy = policy or LinearGaussianPolicy.from_spec(spec_policy)
        schedule = schedule or schedule_from_spec(spec_schedule)
        arrays = state["arrays"]
        settings, options = checkpoint_settings(cfg, spec_schedule)
        learner = cls(policy, schedule, arrays["theta"], arrays.get("sigma0", arrays["sigma"]), settings,
                      **options)
        learner.load_state_dict(state)
        return learner

    def save_checkpoint(self, path: str | os.PathLike) -> None:
        """Write an .npz checkpoint atomically (temporary file + rename)."""
        checkpoint.write_npz(path, self.state_dict())

    @classmethod
    def load_checkpoint(cls, path: str | os.PathLike, policy: LinearGaussianPolicy | None = None,
                        schedule: Schedule | None = None) -> Learner:
        """Learner restored from :meth:`save_checkpoint`; policy/schedule rebuilt from the file if omitted."""
        return cls.from_state_dict(checkpoint.read_npz(path), policy, schedule)


def _rescaled(factor: np.ndarray | None, sigma: np.ndarray, sigma_to: np.ndarray) -> np.ndarray | None:
    """The factor with its rows scaled from std ``sigma`` to ``sigma_to`` (after a clip)."""
    if factor is None or np.array_equal(sigma, sigma_to):
        return factor
    return _scaled_rows(factor, sigma, sigma_to)


def _scaled_rows(factor: np.ndarray, sigma: np.ndarray, sigma_to: np.ndarray) -> np.ndarray:
    scale = np.divide(sigma_to, sigma, out=np.zeros_like(sigma_to), where=sigma > 0)
    return factor * scale[:, None]
