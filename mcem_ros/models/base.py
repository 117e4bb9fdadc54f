"""The protocol every batch dynamics model implements (2-D MDP, helicopter, Robba)."""
from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

#: the end reason of an episode stopped by its step limit (max_steps)
TIME_LIMIT = "time limit"


@runtime_checkable
class BatchModel(Protocol):
    """N independent systems stepped at once; all arrays have a leading batch axis N.

    Noise comes in as arguments (standard normal draws) so that the caller owns the random
    streams: ``reset(w0)`` with ``w0`` of shape (N, reset_noise_dim), ``step(s, u, w)`` with
    ``w`` of shape (N, noise_dim). Operations are elementwise per row (no BLAS reductions across
    the batch), so a batch of one gives bit-identical results to a row of a larger batch.
    ``terminal_reason`` names why ``step`` says terminal (e.g. "crash"); a simulator node
    reports it as the episode's end reason. A model whose reward belongs to each transition
    rather than to an observation (a gymnasium env) has ``transition_reward(s)`` instead of a
    usable ``reward``; :func:`state_reward` reads either.
    """

    name: str
    obs_dim: int  #: length of observe(s) per system
    action_dim: int
    noise_dim: int  #: standard normals consumed per step per system
    reset_noise_dim: int  #: standard normals consumed by reset per system
    u_low: np.ndarray  #: (action_dim,) saturation limits
    u_high: np.ndarray
    dt: float  #: seconds per control step
    max_steps: int  #: task's own episode limit (steps); 0 = none
    terminal_reason: str  #: why step() says terminal, e.g. "crash", "fallen", "goal"

    def reset(self, w0: np.ndarray) -> np.ndarray:
        """Initial internal states s (N, state_dim) from reset noise w0 (N, reset_noise_dim)."""

    def step(self, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance one control step with saturated actions u (N, action_dim): (s', terminal (N,))."""

    def observe(self, s: np.ndarray) -> np.ndarray:
        """Observation x (N, obs_dim) the controller sees."""

    def reward(self, x: np.ndarray) -> np.ndarray:
        """Learning reward r(x) >= 0 of observations x (N, obs_dim): (N,)."""


def state_reward(model: Any, s: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The learning reward (N,) stamped with internal states s whose observations are x: the
    reward that arrived with each state (``model.transition_reward(s)``, 0 on a reset state) for a
    model that has one, else ``model.reward(x)``."""
    transition = getattr(model, "transition_reward", None)
    return model.reward(x) if transition is None else transition(s)


def check_batch(name: str, a: np.ndarray, width: int) -> np.ndarray:
    """``a`` as writable float64 (N, width), or a ValueError naming ``name`` and the shape."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{name} must have shape (N, {width}), got {a.shape}")
    return a if a.flags.writeable else a.copy()


def check_step(s: np.ndarray, u: np.ndarray, w: np.ndarray, state_dim: int, action_dim: int,
               noise_dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s, u, w) of step() as float64 (N, width) arrays sharing N, or one clear ValueError."""
    s = check_batch("s", s, state_dim)
    u = check_batch("u", u, action_dim)
    w = check_batch("w", w, noise_dim)
    if not (u.shape[0] == w.shape[0] == s.shape[0]):
        raise ValueError(f"s, u, w must share N, got {s.shape[0]}, {u.shape[0]}, {w.shape[0]}")
    return s, u, w


def run_step(step_rows: Any, consts: np.ndarray, s: np.ndarray, u: np.ndarray, w: np.ndarray,
             state_dim: int, action_dim: int, noise_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(s', terminal) of a step kernel ``step_rows(s, u, w, consts, out, terminal)``.

    The inputs go to the kernel as they are; those its signature does not take (other dtypes
    or layouts, lists) or of wrong shapes are converted or refused by :func:`check_step`.
    """
    try:
        n = s.shape[0]
        out, terminal = np.empty((n, state_dim)), np.empty(n, dtype=np.bool_)
        step_rows(s, u, w, consts, out, terminal)
    except (AttributeError, IndexError, TypeError, ValueError):
        s, u, w = check_step(s, u, w, state_dim, action_dim, noise_dim)  # the clear error, or converted
        n = s.shape[0]
        out, terminal = np.empty((n, state_dim)), np.empty(n, dtype=np.bool_)
        step_rows(s, u, w, consts, out, terminal)
    return out, terminal


def exp_reward(x: np.ndarray, obs_dim: int, terms: int, exponents: Any, combine: Any) -> np.ndarray:
    """Reward (N,) of observations x (N, obs_dim) made of exponentials: the kernel
    ``exponents(x, e)`` fills e (N, terms), ``combine(exp(e), r)`` adds them up into r. The
    exponential is numpy's, as before the kernels (it may differ from libm's in the last bit)."""
    x = check_batch("x", x, obs_dim)
    e = np.empty((x.shape[0], terms))
    exponents(x, e)
    np.exp(e, out=e)
    r = np.empty(x.shape[0])
    combine(e, r)
    return r
