"""SimNode: one simulated system (a batch model with one row) behind the driver kit.

The kit (:class:`mcem_ros.driver.Driver`) does the contract: `state` / `reward` / `command` /
`reset`, stamps, run identity, lockstep (one step per command, `/clock` published) and realtime
(a wall timer at ``rate_hz``, the latest command held). A SimNode only steps its model: reset
and process noise from the episode's dynamics stream, the task reward r(x) of each state (the
reset state's included) and, where the task has one, its native reward.
"""
from __future__ import annotations

import math

import numpy as np

from mcem_ros.core.seeding import episode_streams
from mcem_ros.driver import Driver
from mcem_ros.models.base import BatchModel


class SimNode(Driver):
    """Base class; subclasses build ``self.model`` from their declared parameters."""

    #: the task this simulator implements (the `task` parameter must name it)
    TASK = ""

    def __init__(self, node_name: str, **kwargs) -> None:
        self.s: np.ndarray | None = None  #: the model's internal state (one row)
        self._dyn: np.random.Generator | None = None  #: dynamics stream of the episode
        super().__init__(node_name, task=self.TASK, **kwargs)

    # -- hooks for subclasses ---------------------------------------------------------------
    def make_model(self) -> BatchModel:
        """The simulated system, built from the subclass's declared parameters."""
        raise NotImplementedError

    def native_reward(self, s: np.ndarray, x: np.ndarray, reason: str, t: int) -> float:
        """Task's own reward of state s (observation x) at step t, ended for ``reason`` ('' =
        running), when it differs from the learning reward."""
        return math.nan

    def publish_extra(self, s: np.ndarray) -> None:
        """Sensor topics beside `state` (e.g. imu, joint_states)."""

    # -- the kit's hooks --------------------------------------------------------------------
    def setup(self) -> None:
        """The model, and from it the system the kit serves."""
        self.model: BatchModel = self.make_model()
        m = self.model
        self.obs_dim, self.action_dim, self.dt, self.max_steps = m.obs_dim, m.action_dim, m.dt, m.max_steps
        self.u_low, self.u_high = m.u_low, m.u_high

    def start(self, run_seed: int, episode_id: int) -> tuple:
        """Episode ``episode_id`` from the reset noise of its dynamics stream."""
        streams = episode_streams(run_seed, episode_id)
        self._dyn = streams.dynamics
        self.s = self.model.reset(streams.dynamics.standard_normal((1, self.model.reset_noise_dim)))
        return self.observed(False, "", 0)

    def step(self, u: np.ndarray) -> tuple:
        """One model step with the next process noise of the episode."""
        assert self._dyn is not None and self.s is not None, "a running episode has its streams (set by reset)"
        w = self._dyn.standard_normal((1, self.model.noise_dim))
        self.s, term = self.model.step(self.s, u[None, :], w)
        terminal = bool(term[0])
        return self.observed(terminal, self.model.terminal_reason if terminal else "", self.t + 1)

    def observed(self, terminal: bool, reason: str, t: int) -> tuple:
        """(x, r(x), terminal, reason, native) of the current model state at step t."""
        assert self.s is not None, "observed() needs a model state"
        x = self.model.observe(self.s)
        return (x[0], float(self.model.reward(x)[0]), terminal, reason,
                self.native_reward(self.s, x, reason if terminal else "", t))

    def publish(self, fresh: bool = False):
        """The kit's state and reward, then the sensor topics."""
        out = super().publish(fresh)
        assert self.s is not None, "publish() needs a model state"
        self.publish_extra(self.s)
        return out
