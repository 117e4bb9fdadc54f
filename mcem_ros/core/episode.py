"""The episode record: what a worker is asked to run (EpisodeSpec), what it ran (Episode),
and a padded batch of episodes for the vectorized M-step."""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from enum import StrEnum
from typing import Any

import numpy as np


class Told(StrEnum):
    """What a learner did with a told episode (a str, so it also compares with "used")."""

    USED = "used"  #: an episode of the current iteration, used by the next update
    BUFFERED = "buffered"  #: of an earlier iteration, kept for reuse
    DROPPED = "dropped"  #: too late to be used
    ABORTED = "aborted"  #: stopped by safety; a replacement is handed out
    DUPLICATE = "duplicate"  #: told before


class AbortCause(StrEnum):
    """Why a controller aborted an episode: the first words of its ABORT event's reason (the
    `episode` topic carries text, so that any driver can say why in its own words)."""

    SUPERSEDED = "superseded"  #: a new assignment arrived mid-episode
    STALE_STATE = "stale state"  #: no state within state_timeout
    RESET_TIMEOUT = "reset not answered"  #: the reset service did not answer
    RESET_FAILED = "reset failed"  #: the reset service refused or failed
    NON_FINITE = "non-finite state"  #: a state with NaN or inf
    STATE_SIZE = "state has"  #: a state with the wrong number of values
    STAMPS = "state stamp not increasing"  #: only states with stamps not after the last one
    ESTOP = "estop"  #: the emergency stop was raised
    FOREIGN_RUN = "state of another run"  #: only states carrying another run's id arrived
    TERMINAL_AT_RESET = "terminal at the reset"  #: the start state is terminal: no command applied
    STATE_REUSED = "state reused"  #: realtime: most commands were computed on a state already used
    OTHER = ""  #: anything else (e.g. a driver's own reason)

    @property
    def retry(self) -> bool:
        """True if the cause says nothing about the episode's policy, so that running the same
        episode again (same exploration and noise) cannot change what a run learns."""
        return self in (AbortCause.SUPERSEDED, AbortCause.STALE_STATE, AbortCause.RESET_TIMEOUT,
                        AbortCause.RESET_FAILED, AbortCause.STAMPS, AbortCause.FOREIGN_RUN,
                        AbortCause.TERMINAL_AT_RESET, AbortCause.STATE_REUSED)

    @classmethod
    def of(cls, reason: str) -> AbortCause:
        """The cause an ABORT event's reason text starts with (OTHER if none)."""
        for c in cls:
            if c.value and reason.startswith(c.value):
                return c
        return cls.OTHER


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode handed to a worker (batch rollout or controller): which one, under which
    policy, for how long, with which exploration; its random streams come from
    (run_seed, episode_id)."""

    episode_id: int
    iteration: int
    theta: np.ndarray
    sigma: np.ndarray
    horizon: int  #: run steps t = 0..horizon
    run_seed: int
    exploration: str = "step"  #: 'step' (eps_t fresh each step, eq 17) or 'episode' (eps held)
    #: (n_theta, n_theta) lower-triangular L of a full exploration covariance Sigma = L L^T (eps
    #: held per episode; sigma = sqrt(diag Sigma)); None: diagonal, Sigma = diag(sigma^2)
    factor: np.ndarray | None = None


@dataclass
class Episode:
    """Steps t = 0..L-1 of one episode (L = |xi| + 1), and the policy it was sampled under.

    ``r[t]`` is the reward of state ``x[t]``; ``u_raw`` is ``(theta + eps)^T phi`` per output
    before saturation, ``u_applied`` what was sent.
    """

    episode_id: int
    iteration: int
    theta: np.ndarray  #: (n_theta,) parameters the episode was sampled under
    sigma: np.ndarray  #: (n_theta,) exploration std per parameter
    horizon: int  #: sampled T; the episode runs t = 0..T unless terminal first
    x: np.ndarray  #: (L, obs_dim)
    phi: np.ndarray  #: (L, n_theta)
    eps: np.ndarray  #: (L, n_theta)
    u_raw: np.ndarray  #: (L, action_dim)
    u_applied: np.ndarray  #: (L, action_dim)
    r: np.ndarray  #: (L,) rewards, >= 0 after any configured transform
    terminal: bool = False  #: ended on a terminal state before T
    aborted: bool = False  #: stopped by safety (watchdog / estop); never used for updates
    reason: str = ""
    worker: str = ""
    r_native: np.ndarray | None = None  #: (L,) task's own reward, when it differs from r
    exploration: str = "step"  #: 'step' or 'episode' (then every row of eps is the same eps_i)
    factor: np.ndarray | None = None  #: (n_theta, n_theta) L of Sigma = L L^T; None: diagonal

    def __post_init__(self) -> None:
        n = len(self.r)
        for name in ("x", "phi", "eps", "u_raw", "u_applied"):
            arr = getattr(self, name)
            if arr.ndim != 2 or arr.shape[0] != n:
                raise ValueError(f"Episode.{name}: expected shape ({n}, k), got {arr.shape}")
        if self.phi.shape != self.eps.shape or self.phi.shape[1] != len(self.theta):
            raise ValueError(
                f"Episode.phi/eps/theta: lengths disagree ({self.phi.shape}, {self.eps.shape}, "
                f"{len(self.theta)})"
            )

    @property
    def length(self) -> int:
        """Number of executed steps L = |xi| + 1."""
        return len(self.r)


@dataclass
class EpisodeBatch:
    """Episodes padded to a common length; ``mask[i, t]`` marks real steps."""

    phi: np.ndarray  #: (N, L, n_theta)
    eps: np.ndarray  #: (N, L, n_theta)
    u_raw: np.ndarray  #: (N, L, action_dim)
    r: np.ndarray  #: (N, L), zero where padded
    mask: np.ndarray  #: (N, L) bool
    theta: np.ndarray  #: (N, n_theta)
    sigma: np.ndarray  #: (N, n_theta)
    lengths: np.ndarray  #: (N,) L_i
    episode_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    horizons: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  #: (N,) sampled T_i
    terminal: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))  #: (N,) ended terminal
    #: (N, n_theta, n_theta) the episodes' covariance factors (diag(sigma_i) for one without);
    #: None when no episode has one
    factor: np.ndarray | None = None
    #: (N,) 1 + |xi_i| of eq 23: the executed length, or T_i + 1 for an episode that ended on an
    #: absorbing terminal state (zero reward up to T_i); None = the executed length
    norm_lengths: np.ndarray | None = None

    @classmethod
    def from_episodes(cls, episodes: Sequence[Episode], absorbing_terminal: bool = False) -> EpisodeBatch:
        """Pad ``episodes`` (in the given order) into one batch.

        ``absorbing_terminal``: a terminal state (a fall, a crash) is absorbing with zero reward,
        so an episode that ended there at t < T counts as the T + 1 steps it was sampled for.
        """
        if not episodes:
            raise ValueError("EpisodeBatch: no episodes")
        n, lmax = len(episodes), max(e.length for e in episodes)
        k, a = episodes[0].phi.shape[1], episodes[0].u_raw.shape[1]
        phi = np.zeros((n, lmax, k))
        eps = np.zeros((n, lmax, k))
        u_raw = np.zeros((n, lmax, a))
        r = np.zeros((n, lmax))
        mask = np.zeros((n, lmax), dtype=bool)
        for i, e in enumerate(episodes):
            m = e.length
            phi[i, :m], eps[i, :m], u_raw[i, :m], r[i, :m] = e.phi, e.eps, e.u_raw, e.r
            mask[i, :m] = True
        return cls(
            phi=phi, eps=eps, u_raw=u_raw, r=r, mask=mask,
            theta=np.stack([e.theta for e in episodes]),
            sigma=np.stack([e.sigma for e in episodes]),
            lengths=np.array([e.length for e in episodes]),
            episode_ids=np.array([e.episode_id for e in episodes], dtype=np.int64),
            horizons=np.array([e.horizon for e in episodes], dtype=np.int64),
            terminal=np.array([bool(e.terminal) for e in episodes], dtype=bool),
            norm_lengths=(np.array([max(e.horizon + 1, e.length) if e.terminal else e.length
                                    for e in episodes]) if absorbing_terminal else None),
            factor=(np.stack([np.diag(e.sigma) if e.factor is None else e.factor for e in episodes])
                    if any(e.factor is not None for e in episodes) else None),
        )


def discount_weights(length: int, gamma: float) -> np.ndarray:
    """gamma^t for t = 0..length-1."""
    return float(gamma) ** np.arange(int(length))


def discounted_return(r: np.ndarray, gamma: float) -> float:
    """sum_t gamma^t r_t of one reward sequence (the one discounted return of the package)."""
    r = np.asarray(r, dtype=float)
    return float(np.sum(r * discount_weights(len(r), gamma)))


def check_episode(e: Episode, n: int, A: int, T: int) -> None:
    """ValueError naming the episode if it does not fit n parameters, A outputs, horizon T, or
    is not finite."""
    eid = e.episode_id
    if e.phi.shape[1] != n or e.theta.shape != (n,) or e.sigma.shape != (n,):
        raise ValueError(f"episode {eid}: phi/theta/sigma must have {n} parameters")
    if e.factor is not None and (np.shape(e.factor) != (n, n) or not np.all(np.isfinite(e.factor))):
        raise ValueError(f"episode {eid}: factor must be {n} x {n} finite numbers")
    if e.u_raw.shape[1] != A:
        raise ValueError(f"episode {eid}: u_raw must have {A} columns, got {e.u_raw.shape[1]}")
    if e.length < 1 or e.length > T + 1:
        raise ValueError(f"episode {eid}: length {e.length} must be in [1, horizon + 1 = {T + 1}]")
    for name in ("theta", "sigma", "phi", "eps", "u_raw"):
        arr = getattr(e, name)
        if not np.all(np.isfinite(arr)):
            t = int(np.argwhere(~np.isfinite(np.atleast_2d(arr)))[0][0])
            raise ValueError(f"episode {eid}: {name} is not finite (row {t})")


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
    mean_native_return: float | None = None  #: mean sum_t r_native when every episode has it
    episode_ids: tuple[int, ...] = ()  #: ids of all episodes used, ascending
    clipped: bool = False  #: theta or sigma was clipped to theta_bounds / max_theta_step
    #: cond(Sigma) of the next iteration's exploration covariance (diagonal: (max/min sigma)^2)
    sigma_condition: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (arrays as lists; kept in checkpoints; a non-finite condition as None)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        c = float(d["sigma_condition"])
        d["sigma_condition"] = c if np.isfinite(c) else None
        for k in ("theta_old", "theta", "sigma"):
            d[k] = np.asarray(d[k], dtype=float).tolist()
        d["episode_ids"] = [int(i) for i in self.episode_ids]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> IterationResult:
        """The result of :meth:`to_dict`."""
        kw = dict(d)
        for k in ("theta_old", "theta", "sigma"):
            kw[k] = np.asarray(kw[k], dtype=float)
        kw["episode_ids"] = tuple(int(i) for i in kw.get("episode_ids", ()))
        if kw.get("sigma_condition", 0.0) is None:
            kw["sigma_condition"] = float("inf")
        return cls(**kw)

    def line(self) -> str:
        """The iteration in one log line."""
        theta = np.array2string(np.asarray(self.theta), precision=4)
        return (f"iteration {self.iteration}: mean return {self.mean_return:.4g}, discounted "
                f"{self.mean_discounted_return:.4g}, ESS {self.ess:.1f}, theta {theta}"
                + ("" if self.updated else f" (kept: {self.reason})")
                + (" (clipped to theta_bounds / max_theta_step)" if self.clipped else ""))
