"""CMA-ES (pycma) as an ask/tell learner with the interface of :class:`mcem_ros.learning.learner.Learner`.

Generation k has ``popsize`` candidates theta_i (pycma's ``ask``), each run in
``episodes_per_candidate`` = m episodes, so ``episodes_per_iteration`` = popsize * m. The episodes
are deterministic in the policy (``sigma`` = 0 in the spec, so the controller adds no eps; the
dynamics noise still comes from ``episode_streams(run_seed, episode_id)``) and all run the same
fixed horizon T (steps t = 0..T): equal horizons keep the candidates' fitness comparable and
free of horizon noise. The default T is the mean MCEM horizon E[T] = delta / (1 - delta)
= 1/(1-delta) - 1, rounded.

Fitness of a candidate = mean over its m episodes (ascending ids) of sum_t gamma^t r_t of the
learning reward; pycma minimizes, so it is told -fitness. theta_k is the CMA mean; the reported
``sigma`` is pycma's ``stds`` = step size * sqrt(diag(C)) (per parameter).

Determinism. The candidates of a generation are drawn when the generation begins (at
construction and at every update), so they do not depend on who asks first; episode slot
i = 0..popsize*m-1 of the generation runs candidate i // m, and a replacement for a dropped or
aborted episode gets a new id for the same slot. pycma draws its normal numbers from a private
``numpy.random.RandomState(run_seed + 1)`` (never the global numpy stream, so other code in the
process cannot disturb it); these are the draws the batch baseline ``run_cma`` gets from the
global stream seeded with seed + 1, so both propose the same candidates for the same fitness.

Checkpoints are plain .npz data (:mod:`mcem_ros.learning.checkpoint`): the fitness values of
every finished generation, replayed into a fresh pycma on loading and checked bit for bit. The
settings of a run are checked by :mod:`mcem_ros.learning.cma_settings`.

CMA-ES cannot reweight episodes of other policies (there is no importance weight for a
ranking): :attr:`CmaLearner.reweightable` is False and :meth:`CmaLearner.seed_buffer` raises.
"""
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from numpy.typing import ArrayLike

from mcem_ros.core.checks import check_int
from mcem_ros.core.episode import Episode, EpisodeSpec, IterationResult, Told, check_episode, discounted_return
from mcem_ros.learning import checkpoint
from mcem_ros.learning.bounds import ThetaBounds, bounds_from_spec
from mcem_ros.learning.checkpoint import CMA_KIND, CMA_VERSION
from mcem_ros.learning.cma_settings import cma_arguments, default_popsize, mean_horizon  # noqa: F401 (re-export)
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.ledger import EpisodeLedger
from mcem_ros.learning.policy import LinearGaussianPolicy
from mcem_ros.learning.settings import LearnerSettings

#: pycma options of every generation (besides popsize and randn): never stop on its own criteria
CMA_OPTIONS: dict[str, Any] = {"verbose": -9, "tolfun": 0, "tolx": 0, "tolfunhist": 0,
                               "tolstagnation": 10 ** 9, "seed": float("nan")}


class SeededRandn:
    """``randn(*shape)`` for pycma's option 'randn', from a private RandomState(seed)."""

    def __init__(self, seed: int) -> None:
        self.rs = np.random.RandomState(int(seed))

    def __call__(self, *shape: int) -> np.ndarray:
        return self.rs.randn(*shape)


class _AskTell(Protocol):
    """The part of pycma's CMAEvolutionStrategy this learner uses (pycma has no type hints)."""

    mean: Any  #: current mean of the search distribution
    stds: Any  #: per-parameter standard deviations

    def ask(self) -> list[Any]: ...

    def tell(self, solutions: list[Any], function_values: Sequence[float]) -> None: ...


class CmaLearner(EpisodeLedger):
    """Ask/tell CMA-ES over theta; same interface as :class:`mcem_ros.learning.learner.Learner`."""

    reweightable = False  #: episodes of other policies cannot be reused (no bags, no reuse)

    def __init__(self, policy: LinearGaussianPolicy, theta0: np.ndarray,
                 sigma0: ArrayLike, popsize: int | None = None,
                 episodes_per_candidate: int = 1, horizon: int = 99, run_seed: int = 0,
                 gamma: float = 0.95, bounds: None | ThetaBounds | dict[str, Any] = None) -> None:
        import cma  # cma: only when a CMA-ES learner is built

        self.policy = policy
        n = policy.n_theta
        theta0 = np.asarray(theta0, dtype=float)
        if theta0.shape != (n,) or not np.all(np.isfinite(theta0)):
            raise ValueError(f"CmaLearner.theta0 must be {n} finite numbers, got shape {theta0.shape}")
        s0 = np.atleast_1d(np.asarray(sigma0, dtype=float))
        if s0.ndim != 1 or s0.size not in (1, n) or not np.all(np.isfinite(s0)) or np.any(s0 <= 0):
            raise ValueError(f"CmaLearner.sigma0 must be a number or {n} numbers, finite and > 0, "
                             f"got {sigma0!r}")
        if popsize is None:
            popsize = default_popsize(n)
        self.popsize = check_int("CmaLearner.popsize", popsize, 2)
        self.episodes_per_candidate = check_int("CmaLearner.episodes_per_candidate",
                                                    episodes_per_candidate, 1)
        self.horizon = check_int("CmaLearner.horizon", horizon, 0)
        self.run_seed = check_int("CmaLearner.run_seed", run_seed, 0)
        if isinstance(gamma, bool) or not (np.isfinite(gamma) and 0.0 <= gamma <= 1.0):
            raise ValueError(f"CmaLearner.gamma must be in [0, 1], got {gamma!r}")
        self.gamma = float(gamma)
        #: theta_bounds (None: unbounded): the mean and every candidate are clipped to them
        self.bounds = bounds_from_spec(bounds)
        if self.bounds is not None:
            if self.bounds.max_step is not None:
                raise ValueError("CmaLearner: max_theta_step is not supported (candidates differ "
                                 "by more than one step)")
            bad = self.bounds.check_start(theta0, np.zeros(n))
            if bad:
                raise ValueError(f"CmaLearner: {bad}")
        self.clipped = False  #: the current generation's mean or a candidate was clipped
        self.theta0 = theta0.copy()
        self.sigma0 = float(np.max(s0))  #: pycma's initial step size (the largest given sigma)
        self.episodes_per_iteration = self.popsize * self.episodes_per_candidate
        self.run_id = ""  #: identity of the run (set by the caller; kept in the checkpoint)
        self.results = []
        self._cma_version = str(cma.__version__)
        self._es: _AskTell
        self._start_es()
        self.iteration = 0
        self._next_id = 0
        self._history: list[list[float] | None] = []  # per finished generation: told -fitness
        self._reset_generation()
        self._outstanding: dict[int, tuple[int, int]] = {}  # id -> (iteration, slot)
        self._dropped = self._aborted = 0

    @classmethod
    def from_settings(cls, policy: LinearGaussianPolicy, settings: LearnerSettings,
                      theta0: npt.ArrayLike | None = None) -> CmaLearner:
        """The CMA-ES learner of ``settings`` (algorithm cma) for ``policy``, from settings.theta0
        (else ``theta0``), its sigma0 and its box of theta."""
        v = settings.values
        th = settings.start_theta(policy.n_theta, theta0)
        return cls(policy, **cma_arguments({
            "popsize": v["popsize"] or None, "episodes_per_candidate": v["episodes_per_candidate"],
            "episodes_per_iteration": v["episodes_per_iteration"], "horizon": v["cma_horizon"] or None,
            "delta": v["delta"], "sigma0": settings.initial_sigma(th).tolist(), "theta0": th.tolist(),
            "run_seed": v["run_seed"], "gamma": v["gamma"]}, policy, None), bounds=settings.bounds(th.size, th))

    # -- pycma -----------------------------------------------------------------------------
    def cma_options(self) -> dict[str, Any]:
        """The options the CMAEvolutionStrategy is built with."""
        opts = dict(CMA_OPTIONS)
        opts.update(popsize=self.popsize, randn=SeededRandn(self.run_seed + 1))
        return opts

    def _start_es(self) -> None:
        import cma  # cma: only when a CMA-ES learner is built

        self._es = cma.CMAEvolutionStrategy(self.theta0.tolist(), self.sigma0, self.cma_options())
        self._asked = self._es.ask()
        self._set_generation_arrays()

    def _set_generation_arrays(self) -> None:
        self.theta = np.array(self._es.mean, dtype=float)
        self.sigma = np.array(self._es.stds, dtype=float)
        self._cands = np.array([np.asarray(c, dtype=float) for c in self._asked])
        if self.bounds is not None:  # what runs and what is reported stays within theta_bounds
            zero = np.zeros_like(self.theta)
            self.theta, _, clip_mean = self.bounds.clip(self.theta, zero)
            clipped = [self.bounds.clip(c, zero) for c in self._cands]
            self._cands = np.array([c for c, _, _ in clipped])
            self.clipped = clip_mean or any(k for _, _, k in clipped)

    def _reset_generation(self) -> None:
        self._free = list(range(self.episodes_per_iteration))  # slots not handed out, ascending
        self._reissue: list[int] = []
        self._current: dict[int, tuple[int, Episode]] = {}  # id -> (slot, episode)

    @property
    def candidates(self) -> np.ndarray:
        """(popsize, n_theta) candidates of the current generation."""
        return self._cands.copy()

    # -- ask / tell ----------------------------------------------------------------------------
    def _spec(self, eid: int, it: int, slot: int) -> EpisodeSpec:
        return EpisodeSpec(eid, it, self._cands[slot // self.episodes_per_candidate].copy(),
                           np.zeros(self.policy.n_theta), self.horizon, self.run_seed)

    def ask(self) -> EpisodeSpec | None:
        """Next spec of the current generation (lowest open slot), or None when all are out."""
        if self._reissue:
            eid = self._reissue.pop(0)
            it, slot = self._outstanding[eid]
            return self._spec(eid, it, slot)
        if not self._free:
            return None
        slot = self._free.pop(0)
        eid = self._next_id
        self._next_id += 1
        self._outstanding[eid] = (self.iteration, slot)
        return self._spec(eid, self.iteration, slot)

    def tell(self, episode: Episode) -> Told:
        """Hand in a finished episode: 'used', 'dropped' (of a past generation), 'aborted' or
        'duplicate'. ValueError (nothing recorded) for an unknown id or invalid data; call
        :meth:`drop` afterwards to get a replacement spec."""
        told = self._triage(episode)
        if told is not None:
            return told
        eid = int(episode.episode_id)
        it, slot = self._outstanding[eid]
        if it != self.iteration:
            del self._outstanding[eid]
            self._dropped += 1
            return Told.DROPPED
        self._check(episode, self._cands[slot // self.episodes_per_candidate])
        del self._outstanding[eid]
        self._current[eid] = (slot, episode)
        return Told.USED

    def _check(self, e: Episode, theta: np.ndarray) -> None:
        """ValueError naming the episode unless it fits the policy and the horizon, ran its
        candidate ``theta`` deterministically and has finite data."""
        check_episode(e, self.policy.n_theta, self.policy.action_dim, self.horizon)
        eid = e.episode_id
        if not np.array_equal(e.theta, theta):
            raise ValueError(f"episode {eid}: theta {e.theta.tolist()} is not its candidate "
                             f"{theta.tolist()}")
        if np.any(e.sigma != 0):
            raise ValueError(f"episode {eid}: sigma must be 0 (CMA-ES runs the deterministic "
                             f"policy), got {e.sigma.tolist()}")
        if not np.all(np.isfinite(e.r)):
            raise ValueError(f"episode {eid}: r is not finite (row {int(np.argwhere(~np.isfinite(e.r))[0][0])})")

    def _reopen(self, slot: int) -> None:
        self._free.append(slot)
        self._free.sort()

    def seed_buffer(self, episodes: Sequence[Episode]) -> int:
        """Always ValueError: CMA-ES ranks its own candidates and cannot reuse recorded episodes."""
        raise ValueError("CMA-ES episodes cannot be reweighted: recorded episodes (reuse_bags) can "
                         "only seed the MCEM/PoWER learner; leave reuse_bags empty for CMA-ES")

    def _replace(self, second: int) -> None:
        self._reopen(second)  # the slot (same candidate) gets a new id on the next ask

    @property
    def buffer_size(self) -> int:
        """Always 0: CMA-ES keeps no episodes of earlier generations."""
        return 0

    # -- update ------------------------------------------------------------------------------
    def fitness(self) -> np.ndarray:
        """(popsize,) mean discounted return of each candidate's told episodes (nan if none)."""
        per: list[list[float]] = [[] for _ in range(self.popsize)]
        for eid in sorted(self._current):
            slot, e = self._current[eid]
            per[slot // self.episodes_per_candidate].append(discounted_return(e.r, self.gamma))
        return np.array([np.mean(v) if v else np.nan for v in per])

    def update(self, force: bool = False) -> IterationResult:
        """Tell pycma the generation (fitness = mean discounted return), start the next one.

        RuntimeError if not :attr:`ready` unless ``force``. A forced update ranks a candidate
        short of episodes by the mean of those it has; with a candidate lacking all of them it
        tells pycma nothing (theta unchanged, updated False) and draws new candidates.
        """
        if not self.ready and not force:
            raise RuntimeError(
                f"update: {len(self._current)} of {self.episodes_per_iteration} episodes collected")
        k, theta_old = self.iteration, self.theta.copy()
        fresh = [self._current[i][1] for i in sorted(self._current)]
        fit = self.fitness()
        told: list[float] | None
        if np.all(np.isfinite(fit)):
            told = [float(-f) for f in fit]  # pycma minimizes
            self._es.tell(self._asked, told)
            updated, reason = True, ""
        else:
            told = None
            missing = [i for i in range(self.popsize) if not np.isfinite(fit[i])]
            updated, reason = False, f"candidates {missing} have no episodes"
        self._history.append(told)
        self._asked = self._es.ask()
        self._set_generation_arrays()
        result = self._result(k, theta_old, self.theta, self.sigma, fresh, fresh, 0,
                              float(len(fresh)), updated, reason, self.clipped)
        self.iteration = k + 1
        self._reset_generation()
        self._dropped = self._aborted = 0
        # specs of the generation just closed stay known for one generation: told late -> 'dropped'
        self._outstanding = {i: v for i, v in self._outstanding.items() if v[0] >= k}
        return result

    # -- checkpoints ---------------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        """Constructor arguments (JSON-able) except theta0/sigma0 (stored as arrays)."""
        return {"policy": self.policy.to_spec(), "popsize": self.popsize,
                "episodes_per_candidate": self.episodes_per_candidate, "horizon": self.horizon,
                "run_seed": self.run_seed, "gamma": self.gamma,
                "bounds": None if self.bounds is None else self.bounds.to_spec()}

    def state_dict(self) -> dict[str, Any]:
        """{'meta': JSON-able dict, 'arrays': dict of numpy arrays}: everything to resume.

        pycma's own state is not stored: the fitness told to every finished generation is, and
        :meth:`load_state_dict` replays it into a fresh pycma."""
        told = np.array([h is not None for h in self._history], dtype=bool)
        fit = np.array([h if h is not None else [np.nan] * self.popsize for h in self._history],
                       dtype=float).reshape(len(self._history), self.popsize)
        meta = {
            "kind": CMA_KIND, "version": CMA_VERSION, "config": self.config(),
            "cma_version": self._cma_version, "iteration": self.iteration, "next_id": self._next_id,
            "free": list(self._free),
            "outstanding": [[i, it, s] for i, (it, s) in sorted(self._outstanding.items())],
            "current_slots": [self._current[i][0] for i in sorted(self._current)],
            "dropped": self._dropped, "aborted": self._aborted,
            **self._ledger_state(),
        }
        arrays = {"theta0": self.theta0.copy(), "sigma0": np.array([self.sigma0]),
                  "history_fitness": fit, "history_told": told, "theta": self.theta.copy(),
                  "candidates": self._cands.copy()}
        a, m = checkpoint.pack([self._current[i][1] for i in sorted(self._current)], "current", self.policy)
        arrays.update(a)
        meta.update(m)
        return {"meta": meta, "arrays": arrays}

    def _replay(self, fit: np.ndarray, told: np.ndarray) -> None:
        """A fresh pycma told generation g's fitness fit[g] where told[g] (asking every generation)."""
        self._start_es()
        self._history = []
        for g in range(len(told)):
            h: list[float] | None = [float(v) for v in fit[g]] if told[g] else None
            if h is not None:
                self._es.tell(self._asked, h)
            self._history.append(h)
            self._asked = self._es.ask()
        self._set_generation_arrays()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`: pycma's state by replaying the told fitness, then the
        replayed mean and candidates compared bit for bit with the stored ones (a checkpoint of
        another pycma or numpy build gives a clear error, not a silently different run; loading
        runs no code from the file, as unpickling pycma's object would). Handed-out specs of
        the current generation are asked again."""
        meta, arrays = state["meta"], state["arrays"]
        checkpoint.check_kind(meta, CMA_KIND, CMA_VERSION)
        if meta["config"]["policy"] != self.policy.to_spec():
            raise ValueError("checkpoint policy spec differs from this learner's policy")
        fit = np.asarray(arrays["history_fitness"], dtype=float)
        told = np.asarray(arrays["history_told"], dtype=bool)
        if fit.shape != (len(told), self.popsize) or len(told) != int(meta["iteration"]):
            raise ValueError(f"checkpoint: history_fitness has shape {fit.shape}, expected "
                             f"({meta['iteration']}, {self.popsize})")
        self._replay(fit, told)
        if not (np.array_equal(self.theta, arrays["theta"])
                and np.array_equal(self._cands, arrays["candidates"])):
            raise ValueError(
                f"checkpoint: replaying its {len(told)} generations with cma {self._cma_version} does "
                f"not reproduce the stored mean and candidates (written with cma "
                f"{meta.get('cma_version')}); resume with that version")
        self.iteration, self._next_id = int(meta["iteration"]), int(meta["next_id"])
        self._free = [int(s) for s in meta["free"]]
        self._outstanding = {int(i): (int(it), int(s)) for i, it, s in meta["outstanding"]}
        self._dropped, self._aborted = int(meta["dropped"]), int(meta["aborted"])
        self._load_ledger(meta)
        eps = checkpoint.unpack(arrays, meta, "current")
        self._current = {e.episode_id: (int(s), e) for s, e in zip(meta["current_slots"], eps)}
        self._reissue = sorted(i for i, (it, _) in self._outstanding.items() if it == self.iteration)

    @classmethod
    def from_state_dict(cls, state: dict[str, Any],
                        policy: LinearGaussianPolicy | None = None) -> CmaLearner:
        """A CmaLearner built from a state dict's config and restored from it."""
        meta, arrays = state["meta"], state["arrays"]
        checkpoint.check_kind(meta, CMA_KIND, CMA_VERSION)
        cfg = dict(meta["config"])
        spec = cfg.pop("policy")
        policy = policy or LinearGaussianPolicy.from_spec(spec)
        learner = cls(policy, arrays["theta0"], float(arrays["sigma0"][0]), **cfg)
        learner.load_state_dict(state)
        return learner

    def save_checkpoint(self, path: str | os.PathLike) -> None:
        """Write an .npz checkpoint atomically (temporary file + rename); plain arrays only."""
        checkpoint.write_npz(path, self.state_dict())

    @classmethod
    def load_checkpoint(cls, path: str | os.PathLike,
                        policy: LinearGaussianPolicy | None = None) -> CmaLearner:
        """CmaLearner restored from :meth:`save_checkpoint`; the policy is rebuilt from the file
        if omitted."""
        return cls.from_state_dict(checkpoint.read_npz(path), policy)


def load_learner_checkpoint(path: str | os.PathLike,
                            policy: LinearGaussianPolicy | None = None) -> Learner | CmaLearner:
    """The Learner or CmaLearner a checkpoint file was written by, restored."""
    if checkpoint.checkpoint_kind(path) == CMA_KIND:
        return CmaLearner.load_checkpoint(path, policy=policy)
    return Learner.load_checkpoint(path, policy=policy)


def build_cma_learner(settings: Mapping[str, Any], policy: LinearGaussianPolicy, task) -> CmaLearner:
    """A CmaLearner from settings (see :func:`mcem_ros.learning.cma_settings.cma_arguments`)."""
    return CmaLearner(policy, **cma_arguments(settings, policy, task))
