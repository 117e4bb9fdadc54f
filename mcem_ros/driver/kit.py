"""The driver kit: a robot or simulator behind the stack's contract (docs/robot.md), from two
methods the author writes, ``reset(seed) -> x0`` and ``step(u) -> (x, reward, terminal, reason)``.

The kit does the rest, as the shipped simulators do (they are built on it):

- `state` (StateVector) and `reward` (Reward) out, `command` (CommandVector) in, the `reset`
  service (ResetEpisode), with the QoS the controller, the reward node and the recorder expect;
  `/clock` in lockstep;
- stamps unique and increasing: sim time in lockstep (1 s, then ``dt`` more per state), wall
  time in realtime;
- run identity: the reset request's run id goes on the episode's states and rewards; with the
  `run_id` parameter set, resets and commands of other runs are refused;
- seeds: ``reset`` gets :func:`mcem_ros.core.seeding.reset_seed` of (run_seed, episode_id), so
  an episode is the same wherever and whenever it runs;
- ``mode`` lockstep (one ``step`` per command) or realtime (a timer at ``rate_hz`` steps with
  the latest command, the ``safe_command`` before the first); ``max_steps`` ends an episode
  with reason 'time limit'.

Those rules are :class:`mcem_ros.control.driving.DriverRules` (no ROS); this node wires them to
the topics, the service and the timer.

Reward convention (the one place it is defined): every state carries a reward with its stamp.
The reset state x_0 carries r_0 = 0 (what :meth:`Driver.start` returns with it); the state
x_{t+1} that a step arrives at carries that step's r, the reward of the transition
(x_t, u_t) -> x_{t+1}, the terminal state included. So the learner's r_t is the reward of the
transition into x_t, and Q_t = sum_{tau >= t} b(tau) r_tau (eq 21) holds every reward u_t
influences (those of tau >= t + 1).
"""
from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from mcem_msgs.msg import CommandVector, Reward, StateVector
from mcem_msgs.srv import ResetEpisode
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock

from mcem_ros.control.driving import DriverRules, Result
from mcem_ros.control.supervisor import MODES
from mcem_ros.core.params import Field, Table
from mcem_ros.core.seeding import reset_seed
from mcem_ros.interfaces.msgs import CommandFields, command_from_bytes, reward_to_bytes, state_to_bytes, state_to_msg
from mcem_ros.learning.policy import saturation
from mcem_ros.nodes.common import (
    QOS_RELIABLE,
    QOS_STATE,
    QOS_STEPS_OUT,
    BaseNode,
    ParameterError,
    declare_fields,
    publisher,
    run_node,
    run_scope,
    subscription,
)

#: seconds between counts of /clock subscribers (a node that subscribes later gets /clock after
#: at most this long)
CLOCK_RECOUNT = 0.5

#: the run a driver serves: declared before :meth:`Driver.setup` (`task`'s default and choice
#: are the driver's own task)
SCOPE_PARAMETERS: Table = (
    Field("task", "str", "", "task of the run"),
    Field("run_id", "str", "", "serve only this run's resets and commands ('' = any run: whoever "
          "resets the system owns it)"),
)
#: the kit's parameters, declared after :meth:`Driver.setup` (the defaults from its attributes)
PARAMETERS: Table = (
    Field("mode", "str", lambda c: c["driver"].default_mode, "lockstep: one step per command, /clock "
          "published; realtime: steps on a wall timer", choices=MODES, doc_default="the driver's (lockstep)"),
    Field("rate_hz", "float", lambda c: float(1.0 / c["driver"].dt), "realtime step rate [Hz]",
          0.1, 2000.0, doc_default="1 / the driver's dt"),
    Field("publish_reward", "bool", True, "publish the reward of each state on `reward`"),
    Field("publish_state", "bool", True, "publish the observation on `state` (false when an "
          "estimator builds it from sensor topics)"),
    Field("max_steps", "int", lambda c: int(c["driver"].max_steps), "terminal after this many steps "
          "(0 = none)", 0, 10**9, doc_default="the driver's"),
    Field("safe_command", "float_list", lambda c: [0.0] * c["driver"].action_dim,
          "command held in realtime before an episode's first command", doc_default="0 per output"),
    Field("command_timeout", "float", 1.0, "realtime: no command for this long [s] -> the safe "
          "command (a controller that stopped, a link that went down; 0 = hold the last for ever)",
          0.0, 3600.0),
)


class _Rule:
    """An attribute of the driver that its rules keep (:class:`DriverRules`): read and set there."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        return self if obj is None else getattr(obj.rules, self.name)

    def __set__(self, obj: Any, value: Any) -> None:
        setattr(obj.rules, self.name, value)


class Driver(BaseNode):
    """A driver of the stack: subclass it and implement :meth:`reset` and :meth:`step` (or pass
    them as the callables ``reset`` and ``step``), then ``raise SystemExit(MyDriver.main())``.

    ``obs_dim`` / ``action_dim``: lengths of x and u; ``u_low`` / ``u_high``: the command limits
    (commands are clipped to them; None = unbounded); ``dt``: seconds per step (sim time in
    lockstep, the default ``rate_hz`` = 1 / dt); ``max_steps``: the default episode limit
    (0 = none); ``task``: the only task this driver serves ('' = any). A subclass that needs
    parameters to know these declares them in :meth:`setup` and sets the attributes there.
    """

    #: the default of the `mode` parameter
    default_mode = "lockstep"
    #: the episode as the rules keep it: the latest observation (None: no episode), the rewards
    #: that arrived with it, its steps, end and reason, the command held (realtime), the
    #: commands refused, the run served and the latest stamp [ns]
    x, r, native, t, terminal, reason, u, rejected, serving, now_ns, hold = (_Rule() for _ in range(11))

    def __init__(self, node_name: str = "driver", *, obs_dim: int = 0, action_dim: int = 0,
                 u_low: Sequence[float] | None = None, u_high: Sequence[float] | None = None,
                 dt: float = 0.01, max_steps: int = 0, task: str = "",
                 reset: Callable[[int], Any] | None = None,
                 step: Callable[[np.ndarray], Result] | None = None, **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        self._reset_fn, self._step_fn = reset, step
        self.obs_dim, self.action_dim, self.dt, self.max_steps = obs_dim, action_dim, dt, max_steps
        self.u_low: Any = u_low
        self.u_high: Any = u_high
        row = SCOPE_PARAMETERS[0]
        ours = dataclasses.replace(row, default=task, choices=(task,) if task else (),
                                   description=row.description + (" (must be this driver's)" if task else ""))
        self.scope = run_scope(self, declare_fields(self, (ours,) + SCOPE_PARAMETERS[1:]).run_id)
        self.setup()
        self.u_low, self.u_high = self._check_system()
        p = declare_fields(self, PARAMETERS, context={"driver": self})
        self.mode, self.rate_hz, self.max_steps = p.mode, p.rate_hz, p.max_steps
        self.publish_reward, self.publish_state, safe = p.publish_reward, p.publish_state, p.safe_command
        if len(safe) != self.action_dim or not all(math.isfinite(v) for v in safe):
            raise ParameterError(f"{self.get_name()}: parameter 'safe_command' = {list(safe)}: "
                                 f"expected {self.action_dim} finite values")
        saturate = saturation(self.u_low, self.u_high)
        self.safe_u = saturate(np.asarray(safe, dtype=float))
        self.rules = DriverRules(obs_dim=self.obs_dim, action_dim=self.action_dim, mode=self.mode, dt=self.dt,
                                 max_steps=self.max_steps, safe_u=self.safe_u, saturate=saturate,
                                 command_timeout=p.command_timeout, scope=self.scope)
        self.frame_id = self.get_namespace().strip("/") or "base_link"
        self._clock_msg = Clock()
        self._clock_subs, self._clock_checked = 0, -math.inf  #: /clock subscribers, and when counted
        self.state_pub = publisher(self, StateVector, "state", QOS_STATE)
        self.reward_pub = publisher(self, Reward, "reward", QOS_STEPS_OUT)
        self.clock_pub = (self.create_publisher(Clock, "/clock", QoSProfile(depth=10))
                          if self.mode == "lockstep" else None)
        subscription(self, CommandVector, "command",
                     lambda data: self.on_command(command_from_bytes(data)), QOS_RELIABLE, raw=True)
        self.create_service(ResetEpisode, "reset", self.on_reset)
        if self.mode == "realtime":
            self.create_timer(1.0 / self.rate_hz, self.on_timer)

    # -- what a driver implements --------------------------------------------------------------
    def setup(self) -> None:
        """Declare the driver's own parameters and set what depends on them (``obs_dim``,
        ``action_dim``, ``u_low``, ``u_high``, ``dt``, ``max_steps``); runs before the kit's."""

    def reset(self, seed: int) -> Any:
        """Bring the system to its start state, using ``seed`` for anything random: x0."""
        if self._reset_fn is None:
            raise NotImplementedError("a driver implements reset(seed) -> x0 (or passes reset=)")
        return self._reset_fn(seed)

    def step(self, u: np.ndarray) -> Result | None:
        """Apply the (clipped) command u for one step: (x, reward, terminal, reason), the reward
        of this transition; optionally a fifth value, the native reward. In realtime, None:
        the system has no new observation yet at this tick (nothing is published)."""
        if self._step_fn is None:
            raise NotImplementedError("a driver implements step(u) -> (x, reward, terminal, reason) "
                                      "(or passes step=)")
        return self._step_fn(u)

    def start(self, run_seed: int, episode_id: int) -> Result:
        """The start of episode ``episode_id`` as (x0, r0, terminal, reason): :meth:`reset` with
        the episode's seed and r0 = 0. A simulator that draws from the episode's streams itself
        overrides this."""
        return self.reset(reset_seed(run_seed, episode_id)), 0.0, False, ""

    @classmethod
    def main(cls, args: list[str] | None = None, **kwargs: Any) -> int:
        """Run this driver until shutdown (what ``ros2 run`` calls); the exit status."""
        return run_node(lambda: cls(**kwargs), cls.__name__, cls.__doc__, args)

    # -- the contract --------------------------------------------------------------------------
    def _check_system(self) -> tuple[np.ndarray, np.ndarray]:
        """The system's description checked (one line naming what is wrong); the limits."""
        name = self.get_name()
        for what in ("obs_dim", "action_dim"):
            v = getattr(self, what)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ParameterError(f"{name}: {what} = {v!r}: must be an integer >= 1")
        self.obs_dim, self.action_dim = int(self.obs_dim), int(self.action_dim)
        lo, hi = self._limit("u_low", self.u_low, -np.inf), self._limit("u_high", self.u_high, np.inf)
        if np.any(lo > hi):
            raise ParameterError(f"{name}: u_low {lo.tolist()} must be <= u_high {hi.tolist()}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ParameterError(f"{name}: dt = {self.dt!r}: must be a finite number > 0 [s]")
        return lo, hi

    def _limit(self, what: str, value: Any, default: float) -> np.ndarray:
        v = np.full(self.action_dim, default) if value is None else np.asarray(value, dtype=float).ravel()
        if v.shape != (self.action_dim,) or np.any(np.isnan(v)):
            raise ParameterError(f"{self.get_name()}: {what} = {value!r}: expected {self.action_dim} "
                                 f"numbers (action_dim)")
        return v

    def set_state(self, result: Result) -> None:
        """The system is now in the state of ``result`` (x, reward, terminal, reason[, native])."""
        self._state_problem(self.rules.set_state(result))

    def _state_problem(self, problem: str) -> None:
        if problem:
            self.get_logger().error(problem, throttle_duration_sec=5.0)

    def on_reset(self, req: ResetEpisode.Request, resp: ResetEpisode.Response) -> ResetEpisode.Response:
        """Start episode ``req.episode_id``; the answer holds its first state."""
        resp.run_id = self.scope.own
        refused = self.rules.reset(req.run_id)
        if refused:
            resp.success = False
            resp.message = refused
            return resp
        try:
            first = self.start(req.run_seed, req.episode_id)
        except Exception as exc:  # the driver's own code: the controller aborts the episode
            self.rules.failed()
            resp.success = False
            resp.message = f"reset failed: {type(exc).__name__}: {exc}"
            self.get_logger().error(f"episode {req.episode_id}: {resp.message}")
            return resp
        self._tick_clock()
        self.set_state(first)
        resp.state = self.publish(fresh=True)
        resp.success = True
        resp.message = f"episode {req.episode_id} started"
        return resp

    def on_command(self, msg: CommandFields) -> None:
        """Clip and apply (lockstep) or hold (realtime) a command of the served run."""
        u, rejected = self.rules.command(msg.run_id, msg.u, time.monotonic())
        if rejected:
            self.get_logger().error(rejected)
        elif u is not None:
            self.advance(u)

    def on_timer(self) -> None:
        """Realtime: advance with the held command (or publish the terminal state again)."""
        self._tick_clock()
        if self.rules.running:
            u, expired = self.rules.held(time.monotonic())
            if expired:
                self.get_logger().warning(f"no command for {self.hold.timeout:g} s (command_timeout): "
                                          f"the safe command is applied")
            self.advance(u, tick=False)
        elif self.x is not None:
            self.publish()

    def advance(self, u: np.ndarray, tick: bool = True) -> None:
        """One step with the clipped command u, then its state and reward published."""
        if not self.rules.running:
            self.get_logger().warning("command ignored: no episode running (call reset)",
                                      throttle_duration_sec=5.0)
            return
        try:
            result = self.step(u)
        except Exception as exc:  # the driver's own code: the episode ends (the controller's
            self.rules.failed()   # watchdog aborts it as stale)
            self.get_logger().error(f"step failed: {type(exc).__name__}: {exc}; the episode stops")
            return
        if result is None:  # realtime: no new observation at this tick
            return
        self._state_problem(self.rules.stepped(result))
        if tick:
            self._tick_clock()
        self.publish()

    def _tick_clock(self) -> None:
        """The stamp of the next state: dt later in lockstep (and /clock), now in realtime."""
        self.rules.next_stamp(self.get_clock().now().nanoseconds if self.mode != "lockstep" else 0)
        if self.mode == "lockstep":
            assert self.clock_pub is not None, "lockstep mode creates the /clock publisher"
            now = time.monotonic()
            if now - self._clock_checked > CLOCK_RECOUNT:  # a graph query: not on every step
                self._clock_subs, self._clock_checked = self.clock_pub.get_subscription_count(), now
            if self._clock_subs:
                clock = self._clock_msg
                clock.clock.sec, clock.clock.nanosec = divmod(self.now_ns, 1_000_000_000)
                self.clock_pub.publish(clock)

    def publish(self, fresh: bool = False) -> StateVector | None:
        """Publish the current state and its reward with one stamp; with ``fresh`` return the
        state message (the reset answer), else None."""
        assert self.x is not None, "publish() needs a running episode (set by reset)"
        state = dict(run_id=self.serving, x=self.x, terminal=self.terminal, reason=self.reason,
                     stamp=self.now_ns, frame_id=self.frame_id)
        if self.publish_state:
            self.state_pub.publish(state_to_bytes(**state))
        if self.publish_reward:
            self.reward_pub.publish(reward_to_bytes(run_id=self.serving, reward=self.r, native=self.native,
                                                    stamp=self.now_ns, frame_id=self.frame_id))
        return state_to_msg(**state) if fresh else None


__all__ = ["Driver", "Result"]
