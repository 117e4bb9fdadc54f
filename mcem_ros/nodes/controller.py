"""controller: applies u = (theta + eps)^T phi(x) for the episode the learner assigned.

Subscribes `policy` (assignments, latched), `state`, `estop` (latched Bool); calls `reset` at
each episode start; publishes `command`, `steps` and `episode` events. θ changes only at
episode boundaries. Safety: saturation, non-finite θ/state rejected, watchdog on stale state,
estop, all of which command ``safe_command``. The rules are
:class:`mcem_ros.control.supervisor.EpisodeSupervisor`'s; this node translates messages and carries out
its actions. In realtime mode the thread spinning it asks for SCHED_FIFO (``rt_priority``), the
garbage collector runs only at episode boundaries (``gc``), and a summary of the timer's period
errors is logged at shutdown.
"""
from __future__ import annotations

import gc
import os
import time
from typing import Any, Callable, Dict, List, Optional

import numpy as np
from rclpy.client import Client
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.timer import Timer
from std_msgs.msg import Bool

from mcem_msgs.msg import CommandVector, EpisodeEvent, PolicyParams, StateVector, Step
from mcem_msgs.srv import ResetEpisode
from mcem_ros.control.runner import EpisodeRunner
from mcem_ros.interfaces.msgs import (command_to_bytes, event_to_msg, policy_from_msg, reset_answer_from_msg,
                                      stamp_ns, state_from_bytes, step_to_bytes)
from mcem_ros.nodes.common import (QOS_ASSIGNMENTS, QOS_LATCHED, QOS_RELIABLE, QOS_STEPS_OUT, ParameterError,
                                   declare, declare_settings, declare_task, publisher, settings_values,
                                   state_qos, subscription)
from mcem_ros.core.runscope import check_run_id
from mcem_ros.control.supervisor import (IDLE, Command, EpisodeSupervisor, Event, Later, Log, PublishStep,
                                         SafeCommand, SendReset)
from mcem_ros.learning.settings import box_settings
from mcem_ros.learning.tasks import as_vector, format_blocks, make_policy, parse_blocks

#: timer ticks kept for timing measurements
TICKS_KEPT = 1 << 16
#: with gc 'episodes': a full collection at every this many episode boundaries
GC_FULL_EVERY = 10


class Controller(Node):
    """ROS wiring of :class:`mcem_ros.control.supervisor.EpisodeSupervisor`: parameters, topics, timer."""

    def __init__(self, **kwargs) -> None:
        super().__init__("controller", **kwargs)
        task = declare_task(self, "task whose defaults apply")
        # a task without a model (custom: a robot of your own) takes all of these from parameters
        model = task.make_model() if task.has_model else None
        obs_dim = declare(self, "obs_dim", int(model.obs_dim) if model else 0, "length of state.x",
                          lo=1, hi=10000)
        blocks = parse_blocks(declare(self, "features", format_blocks(task.blocks) or Parameter.Type.STRING_ARRAY,
                                      "one string per output: observation indices, 'const' "
                                      "appends a constant feature") or [])
        self.policy = make_policy(blocks, obs_dim)
        a = self.policy.action_dim
        try:
            u_low = as_vector("u_low", declare(self, "u_low", _finite_list(model.u_low) if model else
                                               Parameter.Type.DOUBLE_ARRAY, "lower saturation per output"), a)
            u_high = as_vector("u_high", declare(self, "u_high", _finite_list(model.u_high) if model else
                                                 Parameter.Type.DOUBLE_ARRAY, "upper saturation per output"), a)
            self.safe_u = as_vector("safe_command", declare(
                self, "safe_command", [0.0] * a, "command held while stale/estopped/idle"), a)
            self.runner = EpisodeRunner(self.policy, u_low, u_high)
        except ValueError as exc:
            raise ParameterError(f"controller: {exc}") from exc
        self.safe_u = np.clip(self.safe_u, u_low, u_high)
        self.mode = declare(self, "mode", "lockstep", "lockstep: one command per state; realtime: "
                            "wall timer at rate_hz", choices=("lockstep", "realtime"))
        self.rate_hz = declare(self, "rate_hz", float(1.0 / model.dt) if model else 0.0,
                               "realtime control rate [Hz]", lo=0.1, hi=2000.0)
        self.state_timeout = declare(self, "state_timeout", 1.0, "no new state for this long [s] "
                                     "-> safe command and episode aborted", lo=0.001, hi=3600.0)
        self.reset_timeout = declare(self, "reset_timeout", 10.0, "reset service deadline [s]",
                                     lo=0.01, hi=3600.0)
        backoff = declare(self, "reset_backoff", 0.1, "wait before the reset after a failed or "
                          "unanswered one, doubled per further failure [s]", lo=0.001, hi=3600.0)
        backoff_max = declare(self, "reset_backoff_max", 2.0, "longest wait between failed "
                              "resets [s]", lo=0.001, hi=3600.0)
        qos = declare(self, "state_qos", "reliable", "QoS of the state subscription",
                      choices=("reliable", "sensor_data"))
        self.worker = self.get_namespace()
        run_id = declare(self, "run_id", "", "act only on this run's policy and states ('' = "
                         "follow the first learner heard)")
        try:
            check_run_id(run_id)
        except ValueError as exc:
            raise ParameterError(f"controller: parameter {exc}") from exc
        deploy = declare(self, "deploy", False, "run the fixed `theta` (sigma 0) without a "
                         "learner; false = wait for `policy` assignments")
        theta = declare(self, "theta", [0.0] * self.policy.n_theta, "theta for deploy mode")
        self.deploy_horizon = declare(self, "deploy_horizon", 2**31 - 1, "horizon of each "
                                      "deployment episode (steps)", lo=0, hi=2**31 - 1)

        realtime = self.mode == "realtime"
        self.gc_mode = declare(self, "gc", "episodes" if realtime else "default",
                               "garbage collection: default (Python's automatic), freeze (start-up "
                               "objects frozen at the first episode, automatic otherwise), "
                               "episodes (frozen, and no automatic collection during an episode: "
                               "young generations collected at its end)",
                               choices=("default", "freeze", "episodes"))
        #: the executor of its own process: in realtime the single-threaded one, which runs the
        #: timer in the spinning thread (measured at 100 Hz beside a learning run: p99 period
        #: error 0.58-0.68 ms vs 0.60-2.09 ms with the events executor, whose timers pass through
        #: a queue)
        self.executor_kind = "single" if realtime else "events"
        self.rt_priority = declare(self, "rt_priority", 20 if realtime else 0,
                                   "SCHED_FIFO priority of the thread spinning this controller "
                                   "(realtime timer; 0 = normal scheduling)", lo=0, hi=99)
        declare(self, "isolation", "process", "how `mcem run` hosts a realtime controller when "
                "it composes the nodes: process (its own; no interpreter lock shared with the "
                "learner, recorder and sim) or thread (an executor and thread of its own)",
                choices=("process", "thread"))
        self._gc_frozen = False
        self._gc_boundaries = 0
        self.gc_seconds = 0.0  #: longest collection at an episode boundary [s]
        # theta_bounds / max_theta_step: the learner's settings rows, the default box from the
        # task's theta0 and sigma0 (`mcem run` gives both nodes the same explicit value; other
        # features than the task's need an explicit box)
        declare_settings(self, task, only=("theta_bounds", "max_theta_step"), read_only=True)
        n = self.policy.n_theta
        try:
            self.bounds = box_settings(settings_values(self, ("theta_bounds", "max_theta_step")),
                                       task).bounds(n, task.theta0 if len(task.theta0) == n else None)
            self.sup = EpisodeSupervisor(
                self.runner, mode=self.mode, state_timeout=self.state_timeout,
                reset_timeout=self.reset_timeout, run_id=run_id,
                deploy_theta=np.asarray(theta, dtype=float) if deploy else None,
                deploy_horizon=self.deploy_horizon, bounds=self.bounds,
                reset_ready=lambda: self.reset_client.service_is_ready(),
                reset_backoff=backoff, reset_backoff_max=backoff_max,
                rate_hz=self.rate_hz if self.mode == "realtime" else 0.0)
        except ValueError as exc:
            raise ParameterError(f"controller: {exc}") from exc
        self.get_logger().info(self.bounds.describe())
        self.scope = self.sup.scope

        self.cmd_pub = publisher(self, CommandVector, "command", QOS_RELIABLE)
        self.step_pub = publisher(self, Step, "steps", QOS_STEPS_OUT)
        self.event_pub = publisher(self, EpisodeEvent, "episode", QOS_STEPS_OUT)
        subscription(self, PolicyParams, "policy", self.on_policy, QOS_ASSIGNMENTS)
        # states arrive as bytes, read by the fast CDR path of mcem_ros.interfaces.msgs
        subscription(self, StateVector, "state", self.on_state, state_qos(qos), raw=True)
        subscription(self, Bool, "estop", self.on_estop, QOS_LATCHED)
        self.reset_client: Client[Any, Any] = self.create_client(ResetEpisode, "reset")
        self._do: Dict[type, Callable[[Any], None]] = {
            Command: self._command, SafeCommand: self.publish_safe, SendReset: self._send_reset,
            PublishStep: self._step, Event: self._event, Later: self._later, Log: self._log}
        period = 1.0 / self.rate_hz if self.mode == "realtime" else min(0.05, self.state_timeout / 4)
        #: wall times [s, perf_counter] of the last timer ticks (a ring of TICKS_KEPT)
        self.ticks = np.zeros(TICKS_KEPT)
        self.n_ticks = 0
        self.first_episode_tick: Optional[int] = None
        self.create_timer(period, self.on_timer)
        self.apply(self.sup.on_start(time.monotonic()))

    # -- what tests and tools read ------------------------------------------------------------
    @property
    def phase(self) -> str:
        return self.sup.phase

    @property
    def rejected_policies(self) -> int:
        return self.sup.rejected_policies

    @property
    def last_theta(self) -> Optional[np.ndarray]:
        return self.sup.last_theta

    # -- inputs -----------------------------------------------------------------------------
    def on_policy(self, msg: PolicyParams) -> None:
        self.apply(self.sup.on_assignment(policy_from_msg(msg), stamp_ns(msg.header.stamp),
                                          time.monotonic(), run_id=msg.run_id,
                                          block_sizes=msg.block_sizes))

    def on_state(self, data: bytes) -> None:
        self.apply(self.sup.on_state(state_from_bytes(data), time.monotonic()))

    def on_estop(self, msg: Bool) -> None:
        self.apply(self.sup.on_estop(bool(msg.data), time.monotonic()))

    def on_timer(self) -> None:
        self.ticks[self.n_ticks % TICKS_KEPT] = time.perf_counter()
        self.n_ticks += 1
        self.apply(self.sup.on_tick(time.monotonic()))

    # -- actions ----------------------------------------------------------------------------
    def apply(self, actions: List[Any]) -> None:
        """Carry out the supervisor's actions in order."""
        do = self._do
        for a in actions:
            do[type(a)](a)

    # commands and steps are published as CDR bytes (no message objects on the hot path)
    def _command(self, a: Command) -> None:
        self.cmd_pub.publish(command_to_bytes(run_id=self.scope.own, u=a.u, safe=False, stamp=a.stamp))

    def publish_safe(self, _a: Any = None) -> None:
        self.cmd_pub.publish(command_to_bytes(run_id=self.scope.own, u=self.safe_u, safe=True,
                                              stamp=self.get_clock().now().nanoseconds))

    def _step(self, a: PublishStep) -> None:
        o, s = a.out, a.state
        self.step_pub.publish(step_to_bytes(
            run_id=a.run_id, episode_id=a.episode.episode_id, iteration=a.episode.iteration, t=o.t,
            x=s.x, phi=o.phi, eps=o.eps, u_raw=o.u_raw, u_applied=o.u_applied, stamp=s.stamp,
            frame_id=s.frame_id))

    def _event(self, a: Event) -> None:
        self.event_pub.publish(event_to_msg(
            a.kind, a.episode, run_id=a.run_id, steps=a.steps, terminal=a.terminal,
            worker=self.worker, reason=a.reason, stamp=self.get_clock().now().nanoseconds))
        if self.first_episode_tick is None:
            self.first_episode_tick = self.n_ticks
        if self.gc_mode != "default":
            self._gc_at_boundary(a.kind)

    def _send_reset(self, a: SendReset) -> None:
        req = ResetEpisode.Request(episode_id=a.episode_id, run_seed=a.run_seed, run_id=a.run_id)
        eid = a.episode_id

        def done(fut) -> None:
            self.apply(self.sup.on_reset_answer(eid, reset_answer_from_msg(fut.result()),
                                                time.monotonic()))
        self.reset_client.call_async(req).add_done_callback(done)

    def _later(self, a: Later) -> None:
        holder: Dict[str, Timer] = {}

        def fire() -> None:
            holder["t"].cancel()
            self.destroy_timer(holder["t"])
            self.apply(self.sup.on_retry(a.what, time.monotonic()))
        holder["t"] = self.create_timer(a.delay, fire)

    def _log(self, a: Log) -> None:
        log = self.get_logger()
        if a.level == "error":
            if a.throttle:
                log.error(a.text, throttle_duration_sec=a.throttle)
            else:
                log.error(a.text)
        elif a.level == "warning":
            log.warning(a.text)
        elif a.throttle:
            log.info(a.text, throttle_duration_sec=a.throttle)
        else:
            log.info(a.text)

    def _gc_at_boundary(self, kind: int) -> None:
        """Start-up objects frozen at the first episode; with gc 'episodes' no automatic
        collection during an episode and the young generations at its end (a full collection
        every GC_FULL_EVERY boundaries)."""
        if kind == EpisodeEvent.START:
            if not self._gc_frozen:
                gc.freeze()
                self._gc_frozen = True
            if self.gc_mode == "episodes":
                gc.disable()
            return
        if self.gc_mode != "episodes":
            return
        self._gc_boundaries += 1
        t0 = time.perf_counter()
        gc.collect(2 if self._gc_boundaries % GC_FULL_EVERY == 0 else 1)
        self.gc_seconds = max(self.gc_seconds, time.perf_counter() - t0)
        if self.sup.phase == IDLE:
            gc.enable()

    def use_rt_priority(self, whole_process: bool = False) -> None:
        """Give the calling thread (the one that spins this node; threads it starts inherit it)
        SCHED_FIFO at ``rt_priority``; with ``whole_process`` every thread of this process (the
        middleware's, which the timer's publications wait on, too). A warning when the system
        does not allow it."""
        if not self.rt_priority:
            return
        try:
            tids = [int(t) for t in os.listdir("/proc/self/task")] if whole_process else [0]
            for tid in tids:
                try:
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(self.rt_priority))
                except ProcessLookupError:
                    pass  # a thread that ended meanwhile
        except (OSError, AttributeError) as exc:
            self.get_logger().warning(f"rt_priority {self.rt_priority}: SCHED_FIFO not allowed "
                                      f"({exc}); the timer runs with normal scheduling")

    def tick_times(self) -> np.ndarray:
        """Wall times [s] of the timer ticks since the first episode started (start-up and
        discovery excluded; the last TICKS_KEPT at most), oldest first."""
        n, first = getattr(self, "n_ticks", 0), getattr(self, "first_episode_tick", None)
        if first is None:
            return np.zeros(0)
        first = max(first, n - TICKS_KEPT)
        idx = np.arange(first, n) % TICKS_KEPT
        return self.ticks[idx]

    def destroy_node(self) -> None:
        if not hasattr(self, "sup"):  # construction failed (e.g. a bad parameter)
            super().destroy_node()
            return
        if self.gc_mode == "episodes":
            gc.enable()
        if self.sup.rejections:
            self.get_logger().warning("policies rejected: " + ", ".join(
                f"{n} {kind}" for kind, n in sorted(self.sup.rejections.items())))
        ticks = self.tick_times()
        if self.mode == "realtime" and len(ticks) > 2:
            periods = np.diff(ticks)
            err = np.abs(periods - 1.0 / self.rate_hz) * 1e3
            self.get_logger().info(
                f"timer: {len(ticks)} ticks since the first episode at {self.rate_hz:g} Hz; period "
                f"error p50 {np.percentile(err, 50):.3f} ms p99 {np.percentile(err, 99):.3f} ms max "
                f"{err.max():.3f} ms; periods over 1.5/rate_hz: "
                f"{int(np.sum(periods > 1.5 / self.rate_hz))}; longest collection at an episode "
                f"boundary {self.gc_seconds * 1e3:.3f} ms")
        super().destroy_node()


def _finite_list(v) -> list:
    """Saturation defaults as parameters (infinite limits become +-1e300)."""
    return [float(np.clip(x, -1e300, 1e300)) for x in np.asarray(v, dtype=float)]


def main(args=None) -> int:
    from mcem_ros.nodes.common import run_node
    def make() -> Controller:
        node = Controller()
        node.use_rt_priority(whole_process=True)  # this process serves the controller only
        return node
    return run_node(make, "controller", __doc__, args)


if __name__ == "__main__":
    raise SystemExit(main())
