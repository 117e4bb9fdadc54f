"""Runs one episode of the linear-Gaussian controller, step by step (no ROS)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mcem_ros.core.episode import EpisodeSpec
from mcem_ros.learning.bounds import ThetaBounds
from mcem_ros.learning.policy import EXPLORATION_MODES, HELD_MODES, Exploration, saturation


class Assignment(EpisodeSpec):
    """An :class:`~mcem_ros.core.episode.EpisodeSpec` built from the controller's positional order
    (episode_id, iteration, horizon, run_seed, theta, sigma[, exploration, factor])."""

    def __init__(self, episode_id: int, iteration: int, horizon: int, run_seed: int,
                 theta: np.ndarray, sigma: np.ndarray, exploration: str = "step",
                 factor: np.ndarray | None = None) -> None:
        super().__init__(episode_id, iteration, theta, sigma, horizon, run_seed, exploration, factor)


@dataclass(frozen=True)
class StepOut:
    """What the controller did at step t."""

    t: int
    phi: np.ndarray
    eps: np.ndarray
    u_raw: np.ndarray
    u_applied: np.ndarray
    last: bool  #: t == horizon: no command follows this step


@dataclass(frozen=True)
class Rejection:
    """Why an assignment is rejected: a kind (for counting and logging once per kind) and a text."""

    kind: str
    text: str

    def __str__(self) -> str:
        return self.text


def check_assignment(a: EpisodeSpec, n_theta: int, bounds: ThetaBounds | None = None,
                     last_theta: np.ndarray | None = None) -> Rejection | None:
    """Why an assignment must be rejected, or None when it is usable: sizes, finite values,
    exploration mode, and with ``bounds`` theta_bounds, max_theta_step from ``last_theta`` (the
    last accepted theta) and sigma within half the box (:mod:`mcem_ros.learning.bounds`)."""
    if a.theta.shape != (n_theta,):
        return Rejection("size", f"theta has {a.theta.size} values, the controller's features need {n_theta}")
    if a.sigma.shape != (n_theta,):
        return Rejection("size", f"sigma has {a.sigma.size} values, expected {n_theta}")
    if not np.all(np.isfinite(a.theta)):
        return Rejection("non-finite", "theta is not finite")
    if not np.all(np.isfinite(a.sigma)) or np.any(a.sigma < 0):
        return Rejection("sigma", "sigma must be finite and >= 0")
    if a.exploration not in EXPLORATION_MODES:
        return Rejection("exploration", f"exploration must be one of {list(EXPLORATION_MODES)}, "
                                        f"got {a.exploration!r}")
    if a.factor is not None:
        f = np.asarray(a.factor)
        if f.shape != (n_theta, n_theta) or not np.all(np.isfinite(f)):
            return Rejection("size", f"sigma_factor must be {n_theta} x {n_theta} finite numbers")
        if a.exploration not in HELD_MODES:
            return Rejection("exploration", f"sigma_factor needs exploration held per episode "
                                            f"({list(HELD_MODES)}), got {a.exploration!r}")
    if bounds is not None:
        bad = bounds.violation(a.theta, a.sigma, last_theta)
        if bad is not None:
            return Rejection(*bad)
    return None


class EpisodeRunner:
    """u_t = (theta + eps_t)^T phi(x_t) per output block (eq 17), saturated to [u_low, u_high].

    eps_t comes from the episode's :class:`~mcem_ros.learning.policy.Exploration` on its own policy
    stream (fresh each step or held per episode), exactly as in the batch rollout, so the same
    (run_seed, episode_id) gives the same exploration wherever the episode runs.
    """

    def __init__(self, policy, u_low: np.ndarray, u_high: np.ndarray) -> None:
        self.policy = policy
        self.u_low = np.asarray(u_low, dtype=float)
        self.u_high = np.asarray(u_high, dtype=float)
        if self.u_low.shape != (policy.action_dim,) or self.u_high.shape != (policy.action_dim,):
            raise ValueError(f"u_low/u_high must have {policy.action_dim} values, got "
                             f"{self.u_low.size}/{self.u_high.size}")
        if np.any(self.u_low > self.u_high):
            raise ValueError(f"u_low {self.u_low.tolist()} must be <= u_high {self.u_high.tolist()}")
        self.saturate = saturation(self.u_low, self.u_high)
        self.assignment: EpisodeSpec | None = None
        self.t = 0
        self._explore: Exploration | None = None

    def start(self, a: EpisodeSpec) -> None:
        """Begin episode ``a`` at t = 0."""
        problem = check_assignment(a, self.policy.n_theta)
        if problem:
            raise ValueError(f"episode {a.episode_id}: {problem}")
        self.assignment, self.t = a, 0
        self._explore = self.policy.episode_exploration(a.run_seed, a.episode_id, a.sigma, a.exploration,
                                                        a.factor)

    def step(self, x: np.ndarray) -> StepOut:
        """Act on observation x_t and advance t."""
        a = self.assignment
        if a is None:
            raise RuntimeError("no episode started")
        assert self._explore is not None  # set together with the assignment in start()
        x = np.asarray(x, dtype=float).reshape(1, -1)
        eps = self._explore.next()
        phi = self.policy.features(x)
        u_raw = self.policy.action(a.theta, eps[None, :], phi)[0]
        u = self.saturate(u_raw)
        out = StepOut(self.t, phi[0], eps, u_raw, u, self.t >= a.horizon)
        self.t += 1
        return out

    def stop(self) -> None:
        """End the episode."""
        self.assignment = None
