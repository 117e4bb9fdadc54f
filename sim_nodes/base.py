"""SimNode: one simulated system behind `state` / `reward` / `command` / `reset`.

lockstep: the system advances one control step per `command` and publishes `/clock`
(sim time advances dt per step); realtime: it advances on a wall timer at ``rate_hz`` with the
latest command held (zero-order hold).
"""
from __future__ import annotations

import math
import time
from typing import Optional

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock

from mcem_msgs.msg import CommandVector, Reward, StateVector
from mcem_msgs.srv import ResetEpisode
from mcem_ros.control.repeats import shown
from mcem_ros.models.base import BatchModel
from mcem_ros.interfaces.msgs import CommandFields, command_from_bytes, reward_to_bytes, state_to_bytes, state_to_msg
from mcem_ros.nodes.common import (QOS_RELIABLE, QOS_STATE, QOS_STEPS_OUT, declare, declare_run_scope,
                                   publisher, subscription)
from mcem_ros.learning.policy import saturation
from mcem_ros.core.seeding import episode_streams

#: seconds between counts of /clock subscribers (a node that subscribes later gets /clock after
#: at most this long)
CLOCK_RECOUNT = 0.5


class SimNode(Node):
    """Base class; subclasses build ``self.model`` from their declared parameters."""

    #: the task this simulator implements (the `task` parameter must name it)
    TASK = ""

    def __init__(self, node_name: str, **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        task = declare(self, "task", self.TASK, "task of the run; must be this simulator's",
                       choices=(self.TASK,))
        self.scope = declare_run_scope(self, "serve only this run's resets and commands ('' = "
                         "any run: whoever resets the system owns it)")
        self.serving = self.scope.own  #: run of the current episode
        del task
        self.model: BatchModel = self.make_model()
        self.mode = declare(self, "mode", "lockstep", "lockstep: one step per command, /clock "
                            "published; realtime: steps on a wall timer", choices=("lockstep", "realtime"))
        self.rate_hz = declare(self, "rate_hz", float(1.0 / self.model.dt),
                               "realtime step rate [Hz]", lo=0.1, hi=2000.0)
        self.publish_reward = declare(self, "publish_reward", True,
                                      "publish the task reward of each state on `reward`")
        self.publish_state = declare(self, "publish_state", True,
                                     "publish the observation on `state` (false when an estimator "
                                     "builds it from sensor topics)")
        self.max_steps = declare(self, "max_steps", int(self.model.max_steps),
                                 "terminal after this many steps (0 = none)", lo=0, hi=10**9)
        self.dt_ns = int(round(self.model.dt * 1e9))
        self.now_ns = 1_000_000_000  # sim time starts at 1 s
        self.s: Optional[np.ndarray] = None
        self.t = 0
        self.terminal = False
        self.reason = ""
        self.u = np.zeros(self.model.action_dim)
        self._dyn: Optional[np.random.Generator] = None  #: dynamics stream of the episode
        self.frame_id = self.get_namespace().strip("/") or "base_link"
        self._clock_msg = Clock()
        self._saturate = saturation(self.model.u_low, self.model.u_high)
        self._clock_subs, self._clock_checked = 0, -math.inf  #: /clock subscribers, and when counted
        self.state_pub = publisher(self, StateVector, "state", QOS_STATE)
        self.reward_pub = publisher(self, Reward, "reward", QOS_STEPS_OUT)
        self.clock_pub = (self.create_publisher(Clock, "/clock", QoSProfile(depth=10))
                          if self.mode == "lockstep" else None)
        subscription(self, CommandVector, "command",
                     lambda data: self.on_command(command_from_bytes(data)), QOS_RELIABLE,
                     raw=True)
        self.create_service(ResetEpisode, "reset", self.on_reset)
        self.rejected = 0
        if self.mode == "realtime":
            self.create_timer(1.0 / self.rate_hz, self.on_timer)

    # -- hooks for subclasses ---------------------------------------------------------------
    def make_model(self) -> BatchModel:
        """The simulated system, built from the subclass's declared parameters."""
        raise NotImplementedError

    def native_reward(self, s: np.ndarray, x: np.ndarray, terminal: bool) -> float:
        """Task's own reward of this state, when it differs from the learning reward."""
        return math.nan

    def publish_extra(self, s: np.ndarray) -> None:
        """Sensor topics beside `state` (e.g. imu, joint_states)."""

    # -- ROS callbacks ----------------------------------------------------------------------
    def on_reset(self, req: ResetEpisode.Request, resp: ResetEpisode.Response) -> ResetEpisode.Response:
        """Start episode ``req.episode_id`` from its seeded reset noise; the reply holds its state."""
        resp.run_id = self.scope.own
        if not self.scope.accepts(req.run_id, "reset"):
            resp.success = False
            resp.message = f"this system serves run '{self.scope.own}', not '{req.run_id}'"
            return resp
        self.serving = req.run_id
        streams = episode_streams(req.run_seed, req.episode_id)
        self._dyn = streams.dynamics
        self.s = self.model.reset(streams.dynamics.standard_normal((1, self.model.reset_noise_dim)))
        self.t, self.terminal, self.reason = 0, False, ""
        self.u = np.zeros(self.model.action_dim)
        self._tick_clock()
        resp.state = self.publish(fresh=True)
        resp.success = True
        resp.message = f"episode {req.episode_id} started"
        return resp

    def on_command(self, msg: CommandFields) -> None:
        """Saturate and apply (lockstep) or hold (realtime) a command of the served run."""
        if not self.scope.accepts(msg.run_id, "command") or (msg.run_id and self.serving
                                                             and msg.run_id != self.serving):
            return
        u = np.asarray(msg.u, dtype=float)
        if u.shape != (self.model.action_dim,) or not np.isfinite(u).all():
            self.rejected += 1
            self.get_logger().error(
                f"command rejected: u must be {self.model.action_dim} finite values, got {shown(msg.u)}")
            return
        u = self._saturate(u)
        if self.mode == "lockstep":
            self.advance(u)
        else:
            self.u = u

    def on_timer(self) -> None:
        """Realtime mode: advance with the held command (or republish a terminal state)."""
        self._tick_clock()
        if self.s is not None and not self.terminal:
            self.advance(self.u, tick=False)
        elif self.s is not None:
            self.publish()

    # -- simulation -------------------------------------------------------------------------
    def advance(self, u: np.ndarray, tick: bool = True) -> None:
        """One control step with saturated action u."""
        if self.s is None or self.terminal:
            self.get_logger().warning("command ignored: no episode running (call reset)",
                                      throttle_duration_sec=5.0)
            return
        assert self._dyn is not None, "a running episode has its dynamics stream (set by reset)"
        w = self._dyn.standard_normal((1, self.model.noise_dim))
        self.s, term = self.model.step(self.s, u[None, :], w)
        self.t += 1
        if term[0]:
            self.terminal, self.reason = True, self.model.terminal_reason
        elif self.max_steps and self.t >= self.max_steps:
            self.terminal, self.reason = True, "time limit"
        if tick:
            self._tick_clock()
        self.publish()

    def _tick_clock(self) -> None:
        if self.mode == "lockstep":
            self.now_ns += self.dt_ns
            assert self.clock_pub is not None, "lockstep mode creates the /clock publisher"
            now = time.monotonic()
            if now - self._clock_checked > CLOCK_RECOUNT:  # a graph query: not on every step
                self._clock_subs, self._clock_checked = self.clock_pub.get_subscription_count(), now
            if self._clock_subs:
                clock = self._clock_msg
                clock.clock.sec, clock.clock.nanosec = divmod(self.now_ns, 1_000_000_000)
                self.clock_pub.publish(clock)
        else:
            self.now_ns = self.get_clock().now().nanoseconds

    def publish(self, fresh: bool = False) -> Optional[StateVector]:
        """Publish state (and reward, sensors) of the current system; with ``fresh`` returns the
        state message (for the reset answer), else None."""
        assert self.s is not None, "publish() needs a running episode (set by reset)"
        x = self.model.observe(self.s)
        state = dict(run_id=self.serving, x=x[0], terminal=self.terminal, reason=self.reason,
                     stamp=self.now_ns, frame_id=self.frame_id)
        if self.publish_state:
            self.state_pub.publish(state_to_bytes(**state))
        if self.publish_reward:
            self.reward_pub.publish(reward_to_bytes(
                run_id=self.serving, reward=float(self.model.reward(x)[0]),
                native=self.native_reward(self.s, x, self.terminal), stamp=self.now_ns,
                frame_id=self.frame_id))
        self.publish_extra(self.s)
        return state_to_msg(**state) if fresh else None
