"""Gymnasium environments with Box observation and action spaces: one env as a driver
(:class:`GymEnv`: ``reset(seed) -> x0``, ``step(u) -> (x, r, terminal, reason)``) and a vector of
them as a :class:`~mcem_ros.models.base.BatchModel` (:class:`GymModel`, stepped row by row).

An env's reward belongs to its transition (x_t, u_t) -> x_{t+1}; it is stored with the state it
arrived at (0 on the reset state), the convention of the driver kit (docs/robot.md), and read by
:func:`mcem_ros.models.base.state_reward`. ``terminated`` ends an episode with reason
'terminated', the episode limit (``max_steps``, by default the env's registered one) with 'time
limit'. Episodes are seeded by an integer (:func:`mcem_ros.core.seeding.seed_of` of the reset
draw), so the batch model and ``gym_sim`` give the same episode for the same (run_seed,
episode_id).
"""
from __future__ import annotations

from typing import Any

import numpy as np
import yaml

from mcem_ros.core.seeding import seed_of
from mcem_ros.models.base import TIME_LIMIT, check_batch, check_step

#: the env of task `gym` when none is given
DEFAULT_ENV = "InvertedPendulum-v5"
#: the end reason of gymnasium's ``terminated``
TERMINATED = "terminated"
#: columns of GymModel's internal state before the observation: reset count, row, reward
_BATCH, _ROW, _REWARD, _OBS = 0, 1, 2, 3


def parse_env_kwargs(value: Any) -> dict[str, Any]:
    """Keyword arguments of ``gymnasium.make`` from a mapping or its YAML text ('' = none)."""
    if isinstance(value, dict):
        return dict(value)
    text = "" if value is None else str(value)
    if not text.strip():
        return {}
    from mcem_ros.core.config import read_yaml  # the models' own install copy holds only checks and seeding
    try:
        out = read_yaml(text)
    except yaml.YAMLError:
        out = None
    if not isinstance(out, dict):
        raise ValueError(f"env_kwargs = {text!r}: expected a YAML mapping of gymnasium.make "
                         f"arguments, e.g. '{{reset_noise_scale: 0.05}}'")
    return check_env_kwargs(out)


def check_env_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    """``kwargs``, or the ValueError naming the argument the stack cannot run an env with:
    ``render_mode`` (nothing is rendered: 'human' needs a display and aborts without one) and a
    ``frame_skip`` that is not an integer >= 1 (0 divides by zero, -1 never moves the physics)."""
    mode = kwargs.get("render_mode")
    if mode is not None:
        raise ValueError(f"env_kwargs.render_mode = {mode!r}: the stack renders nothing (watch a run "
                         f"with --live); leave render_mode out")
    if "frame_skip" in kwargs:
        fs = kwargs["frame_skip"]
        if isinstance(fs, bool) or not isinstance(fs, int) or fs < 1:
            raise ValueError(f"env_kwargs.frame_skip = {fs!r}: allowed: an integer >= 1")
    return kwargs


def _box(space: Any, what: str, env_id: str) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of a 1-D Box space as float64, or the ValueError naming the space."""
    from gymnasium.spaces import Box  # gymnasium: only when an env is made
    if not isinstance(space, Box) or len(space.shape) != 1:
        raise ValueError(f"env {env_id!r}: {what} space {space} is not a 1-D Box; the stack runs "
                         f"envs with Box observation and action spaces")
    return np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64)


class GymEnv:
    """One gymnasium env behind the driver interface, without gymnasium's TimeLimit wrapper
    (``max_steps`` is the episode limit: None = the env's registered one, 0 = none)."""

    def __init__(self, env: str = DEFAULT_ENV, env_kwargs: Any = "", max_steps: Any = None) -> None:
        import gymnasium  # gymnasium/mujoco: only when an env is made
        kwargs = parse_env_kwargs(env_kwargs)
        if not isinstance(env, str) or not env.strip():
            raise ValueError(f"env = {env!r}: expected a gymnasium env id, e.g. {DEFAULT_ENV!r}")
        try:
            spec = gymnasium.spec(str(env))
            self.env = gymnasium.make(spec, max_episode_steps=-1, disable_env_checker=True, **kwargs)
        except gymnasium.error.Error as exc:
            raise ValueError(f"env {env!r}: {' '.join(str(exc).split())}") from None
        except TypeError as exc:
            raise ValueError(f"env_kwargs {kwargs} of env {env!r}: {exc}") from None
        except Exception as exc:  # the env's own code: a package it needs, a value it cannot use
            raise ValueError(f"env {env!r} with env_kwargs {kwargs}: cannot be made "
                             f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None
        try:  # a value the env takes at make but not at reset (e.g. reset_noise_scale: abc)
            self.env.reset(seed=0)
        except Exception as exc:
            self.env.close()
            raise ValueError(f"env {env!r} with env_kwargs {kwargs}: its reset fails "
                             f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None
        self.env_id = str(env)
        self.kwargs = kwargs
        try:
            self.x_low, self.x_high = _box(self.env.observation_space, "observation", self.env_id)
            self.u_low, self.u_high = _box(self.env.action_space, "action", self.env_id)
        except ValueError:
            self.env.close()
            raise
        self.obs_dim, self.action_dim = self.x_low.size, self.u_low.size
        self.limit = int(spec.max_episode_steps or 0)  #: the env's registered episode limit
        self.max_steps = self.limit if max_steps is None else int(max_steps)
        if self.max_steps < 0:
            raise ValueError(f"max_steps = {max_steps!r}: must be >= 0 (0 = no limit)")
        unwrapped = self.env.unwrapped
        fps = self.env.metadata.get("render_fps")
        self.dt = float(getattr(unwrapped, "dt", None) or (1.0 / fps if fps else 0.02))
        self.t = 0
        self.done = True

    def reset(self, seed: int) -> np.ndarray:
        """Start an episode from ``seed``; its first observation (float64)."""
        x, _ = self.env.reset(seed=int(seed))
        self.t, self.done = 0, False
        return np.asarray(x, dtype=np.float64).ravel()

    def step(self, u: Any) -> tuple[np.ndarray, float, bool, str]:
        """Apply ``u`` clipped to the action Box: (x', r, terminal, reason)."""
        if self.done:
            raise RuntimeError(f"env {self.env_id}: step after the end of the episode; reset first")
        u = np.clip(np.asarray(u, dtype=np.float64).ravel(), self.u_low, self.u_high)
        x, r, terminated, truncated, _ = self.env.step(u)
        self.t += 1
        limit = bool(truncated) or (self.max_steps > 0 and self.t >= self.max_steps)
        self.done = bool(terminated) or limit
        reason = TERMINATED if terminated else (TIME_LIMIT if limit else "")
        return np.asarray(x, dtype=np.float64).ravel(), float(r), self.done, reason

    def close(self) -> None:
        self.env.close()


class GymModel:
    """N gymnasium envs of one id as a BatchModel, stepped row by row.

    The internal state s holds per row the reset count that made it, the env's row, the reward
    that arrived with the state and the observation. A reset starts a new batch: states of an
    earlier reset are refused by :meth:`step` (the envs have moved on). There is no process
    noise (``noise_dim`` 0): the env draws its own from the seed of ``reset``.
    """

    name = "gym"
    noise_dim = 0
    reset_noise_dim = 1  #: one standard normal per row, turned into the env's seed
    terminal_reason = TERMINATED

    def __init__(self, env: str = DEFAULT_ENV, env_kwargs: Any = "", max_steps: Any = None) -> None:
        first = GymEnv(env, env_kwargs, max_steps)
        self.envs: list[GymEnv] = [first]
        self.env_id, self.env_kwargs, self._max_steps_arg = first.env_id, first.kwargs, max_steps
        self.obs_dim, self.action_dim = first.obs_dim, first.action_dim
        self.u_low, self.u_high = first.u_low, first.u_high
        self.dt, self.max_steps = first.dt, first.max_steps
        self.state_dim = _OBS + self.obs_dim
        self._resets = 0

    def reset(self, w0: np.ndarray) -> np.ndarray:
        """Reset one env per row, seeded by :func:`seed_of` its draw w0 (N, 1)."""
        w0 = check_batch("w0", w0, self.reset_noise_dim)
        n = w0.shape[0]
        while len(self.envs) < n:
            self.envs.append(GymEnv(self.env_id, self.env_kwargs, self._max_steps_arg))
        self._resets += 1
        s = np.zeros((n, self.state_dim))
        s[:, _BATCH], s[:, _ROW] = self._resets, np.arange(n)
        for i in range(n):
            s[i, _OBS:] = self.envs[i].reset(seed_of(w0[i, 0]))
        return s

    def step(self, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Step each row's env with its (saturated) action: (s', terminal)."""
        s, u, _ = check_step(s, u, w, self.state_dim, self.action_dim, self.noise_dim)
        if s.shape[0] and not np.all(s[:, _BATCH] == self._resets):
            raise ValueError("gym step: states of an earlier reset (the envs were reset since)")
        out = s.copy()
        terminal = np.zeros(s.shape[0], dtype=bool)
        for k in range(s.shape[0]):
            x, r, terminal[k], _ = self.envs[int(s[k, _ROW])].step(u[k])
            out[k, _REWARD], out[k, _OBS:] = r, x
        return out, terminal

    def observe(self, s: np.ndarray) -> np.ndarray:
        """The envs' observations (N, obs_dim)."""
        return np.array(check_batch("s", s, self.state_dim)[:, _OBS:])

    def transition_reward(self, s: np.ndarray) -> np.ndarray:
        """The reward that arrived with each state (N,): 0 on a reset state."""
        return np.array(check_batch("s", s, self.state_dim)[:, _REWARD])

    def reward(self, x: np.ndarray) -> np.ndarray:
        """Not defined: a gymnasium reward belongs to a transition, not to an observation."""
        raise ValueError(f"env {self.env_id}: its reward belongs to each transition, not to an "
                         f"observation; read it with the state (state_reward) or from gym_sim's "
                         f"`reward` topic")
