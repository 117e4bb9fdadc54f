"""controller: applies u = (theta + eps)^T phi(x) for the episode the learner assigned.

Subscribes `policy` (assignments, latched), `state`, `estop` (latched Bool); calls `reset` at
each episode start; publishes `command`, `steps` and `episode` events. θ changes only at
episode boundaries. Safety: saturation, non-finite θ/state rejected, watchdog on stale state,
estop, all of which command ``safe_command``.
"""
from __future__ import annotations

import time
from typing import Optional

import numpy as np
from rclpy.node import Node
from std_msgs.msg import Bool

from mcem_msgs.msg import CommandVector, EpisodeEvent, PolicyParams, StateVector, Step
from mcem_msgs.srv import ResetEpisode
from mcem_ros.control import Assignment, EpisodeRunner, check_assignment
from mcem_ros.msgs import (event_to_msg, policy_from_msg, set_stamp, stamp_ns, step_to_msg)
from mcem_ros.nodes.common import (QOS_ASSIGNMENTS, QOS_LATCHED, QOS_RELIABLE, QOS_STEPS, ParameterError, declare,
                                   finite, state_qos, warn_once)
from mcem_ros.runscope import RunScope
from mcem_ros.tasks import TASKS, as_vector, format_blocks, get_task, make_policy, parse_blocks

IDLE, RESETTING, RUNNING = "idle", "resetting", "running"


class Controller(Node):
    """Thin wiring around :class:`mcem_ros.control.EpisodeRunner`."""

    def __init__(self, **kwargs) -> None:
        super().__init__("controller", **kwargs)
        task_name = declare(self, "task", "mdp2d", "task whose defaults apply", choices=TASKS)
        task = get_task(task_name)
        model = task.make_model()
        obs_dim = declare(self, "obs_dim", int(model.obs_dim), "length of state.x", lo=1, hi=10000)
        blocks = parse_blocks(declare(self, "features", format_blocks(task.blocks),
                                      "one string per output: observation indices, 'const' "
                                      "appends a constant feature"))
        self.policy = make_policy(blocks, obs_dim)
        a = self.policy.action_dim
        try:
            u_low = as_vector("u_low", declare(self, "u_low", _finite_list(model.u_low),
                                               "lower saturation per output"), a)
            u_high = as_vector("u_high", declare(self, "u_high", _finite_list(model.u_high),
                                                 "upper saturation per output"), a)
            self.safe_u = as_vector("safe_command", declare(
                self, "safe_command", [0.0] * a, "command held while stale/estopped/idle"), a)
            self.runner = EpisodeRunner(self.policy, u_low, u_high)
        except ValueError as exc:
            raise ParameterError(f"controller: {exc}") from exc
        self.safe_u = np.clip(self.safe_u, u_low, u_high)
        self.mode = declare(self, "mode", "lockstep", "lockstep: one command per state; realtime: "
                            "wall timer at rate_hz", choices=("lockstep", "realtime"))
        self.rate_hz = declare(self, "rate_hz", float(1.0 / model.dt), "realtime control rate [Hz]",
                               lo=0.1, hi=2000.0)
        self.state_timeout = declare(self, "state_timeout", 1.0, "no new state for this long [s] "
                                     "-> safe command and episode aborted", lo=0.001, hi=3600.0)
        self.reset_timeout = declare(self, "reset_timeout", 10.0, "reset service deadline [s]",
                                     lo=0.01, hi=3600.0)
        qos = declare(self, "state_qos", "reliable", "QoS of the state subscription",
                      choices=("reliable", "sensor_data"))
        self.worker = self.get_namespace()
        run_id = declare(self, "run_id", "", "act only on this run's policy and states ('' = "
                         "follow the first learner heard)")
        try:
            self.scope = RunScope(run_id, adopt=True, warn=warn_once(self))
        except ValueError as exc:
            raise ParameterError(f"controller: parameter {exc}") from exc
        deploy = declare(self, "deploy", False, "run the fixed `theta` (sigma 0) without a "
                         "learner; false = wait for `policy` assignments")
        theta = declare(self, "theta", [0.0] * self.policy.n_theta, "theta for deploy mode")
        self.deploy_horizon = declare(self, "deploy_horizon", 2**31 - 1, "horizon of each "
                                      "deployment episode (steps)", lo=0, hi=2**31 - 1)

        self.cmd_pub = self.create_publisher(CommandVector, "command", QOS_RELIABLE)
        self.step_pub = self.create_publisher(Step, "steps", QOS_STEPS)
        self.event_pub = self.create_publisher(EpisodeEvent, "episode", QOS_STEPS)
        self.create_subscription(PolicyParams, "policy", self.on_policy, QOS_ASSIGNMENTS)
        self.create_subscription(StateVector, "state", self.on_state, state_qos(qos))
        self.create_subscription(Bool, "estop", self.on_estop, QOS_LATCHED)
        self.reset_client = self.create_client(ResetEpisode, "reset")

        self.phase = IDLE
        self.estop = False
        self.pending: Optional[Assignment] = None
        #: (episode id, assignment stamp) of the pending, running and last ended assignment; the
        #: latched `policy` topic can deliver only its latest message again
        self.pending_key = self.current_key = self.ended_key = None
        self.current: Optional[Assignment] = None
        self.last_theta: Optional[np.ndarray] = None  #: θ of the last accepted assignment
        self.latest: Optional[StateVector] = None
        self.latest_time = 0.0
        self.reset_stamp = 0
        self.reset_sent = 0.0
        self.used_stamp = -1
        self.rejected_policies = 0
        self.deploy_theta: Optional[np.ndarray] = None  #: set in deploy mode
        self.deploy_next = 0
        if deploy:
            t = np.asarray(theta, dtype=float)
            if check_assignment(Assignment(0, 0, 0, 0, t, np.zeros_like(t)), self.policy.n_theta):
                raise ParameterError(f"controller: parameter 'theta' must be {self.policy.n_theta} "
                                     f"finite values, got {list(theta)}")
            self.deploy_theta = t
        period = 1.0 / self.rate_hz if self.mode == "realtime" else min(0.05, self.state_timeout / 4)
        self.create_timer(period, self.on_timer)
        if self.deploy_theta is not None:
            self.try_start()

    # -- inputs -----------------------------------------------------------------------------
    def on_policy(self, msg: PolicyParams) -> None:
        if not self.scope.accepts(msg.run_id, "policy"):
            return
        key = (int(msg.episode_id), stamp_ns(msg.header.stamp))
        a = policy_from_msg(msg)
        problem = check_assignment(a, self.policy.n_theta)
        if problem is None and len(msg.block_sizes) and \
                tuple(int(b) for b in msg.block_sizes) != tuple(self.policy.block_sizes):
            problem = (f"block_sizes {list(msg.block_sizes)} differ from this controller's "
                       f"features {list(self.policy.block_sizes)}")
        if problem:
            self.rejected_policies += 1
            self.get_logger().error(f"policy for episode {a.episode_id} rejected ({problem}); "
                                    f"keeping the last good theta")
            return
        if key in (self.ended_key, self.current_key, self.pending_key):
            return  # the same assignment delivered again
        self.pending, self.pending_key = a, key
        if self.phase == RUNNING:
            self.abort("superseded by a new assignment")
        self.try_start()

    def on_state(self, msg: StateVector) -> None:
        if not self.scope.accepts(msg.run_id, "state"):
            return
        if not finite(msg.x):
            self.get_logger().error(f"state rejected: non-finite x {list(msg.x)}",
                                    throttle_duration_sec=1.0)
            if self.phase == RUNNING:
                self.abort("non-finite state")
            return
        self.latest, self.latest_time = msg, time.monotonic()
        if self.phase == RESETTING and stamp_ns(msg.header.stamp) >= self.reset_stamp > 0:
            self.begin_running()
        if self.phase == RUNNING and self.mode == "lockstep":
            self.act()

    def on_estop(self, msg: Bool) -> None:
        was, self.estop = self.estop, bool(msg.data)
        if self.estop and not was:
            self.get_logger().warning("estop: holding the safe command")
            self.publish_safe()
            if self.phase != IDLE:
                self.abort("estop")
        elif was and not self.estop:
            self.get_logger().info("estop cleared")
            self.try_start()

    def on_timer(self) -> None:
        now = time.monotonic()
        if self.estop:
            self.publish_safe()
            return
        if self.phase == RESETTING and now - self.reset_sent > self.reset_timeout:
            self.abort(f"reset not answered within {self.reset_timeout} s")
        elif self.phase == RUNNING:
            if now - self.latest_time > self.state_timeout:
                self.publish_safe()
                self.abort(f"stale state: none for {self.state_timeout} s")
            elif self.mode == "realtime":
                self.act()
        elif self.mode == "realtime":
            self.publish_safe()

    # -- episode life cycle -----------------------------------------------------------------
    def try_start(self) -> None:
        if self.pending is None and self.deploy_theta is not None and self.phase == IDLE:
            a = Assignment(self.deploy_next, 0, self.deploy_horizon, 0, self.deploy_theta,
                           np.zeros_like(self.deploy_theta))
            self.deploy_next += 1
            self.pending, self.pending_key = a, ("deploy", a.episode_id)
        if self.phase != IDLE or self.estop or self.pending is None:
            return
        if not self.reset_client.service_is_ready():
            self.get_logger().info("waiting for the reset service", throttle_duration_sec=5.0)
            self.create_timer_once(0.1, self.try_start)
            return
        self.current, self.pending = self.pending, None
        self.current_key, self.pending_key = self.pending_key, None
        self.phase, self.reset_sent, self.reset_stamp = RESETTING, time.monotonic(), 0
        self.event(EpisodeEvent.START, 0, False, "")
        self.send_reset()

    def send_reset(self) -> None:
        """Ask the system for the current episode's start state."""
        c = self.current
        req = ResetEpisode.Request(episode_id=c.episode_id, run_seed=c.run_seed, run_id=self.scope.own)
        eid = c.episode_id
        self.reset_client.call_async(req).add_done_callback(lambda f: self.on_reset_done(f, eid))

    def create_timer_once(self, period: float, fn) -> None:
        holder = {}

        def fire():
            holder["t"].cancel()
            self.destroy_timer(holder["t"])
            fn()
        holder["t"] = self.create_timer(period, fire)

    def retry_reset(self, eid: int):
        def again() -> None:
            if self.phase == RESETTING and self.current is not None and self.current.episode_id == eid:
                self.send_reset()
        return again

    def on_reset_done(self, fut, eid: int) -> None:
        if self.phase != RESETTING or self.current is None or self.current.episode_id != eid:
            return
        resp = fut.result()
        if resp is not None and not resp.success and resp.run_id and resp.run_id != self.scope.own:
            # a system of another run on the same service name answered first: ask again
            # (resetting an episode twice gives the same start state)
            self.create_timer_once(0.01, self.retry_reset(eid))
            return
        if resp is None or not resp.success:
            self.abort(f"reset failed: {getattr(resp, 'message', 'no response')}")
            return
        self.reset_stamp = max(1, stamp_ns(resp.state.header.stamp))
        if self.latest is not None and stamp_ns(self.latest.header.stamp) >= self.reset_stamp:
            self.begin_running()
            if self.mode == "lockstep":
                self.act()

    def begin_running(self) -> None:
        self.runner.start(self.current)
        self.last_theta = self.current.theta
        self.phase, self.used_stamp = RUNNING, -1
        self.latest_time = time.monotonic()

    def act(self) -> None:
        """One control step on the latest state."""
        msg = self.latest
        stamp = stamp_ns(msg.header.stamp)
        if self.mode == "lockstep" and stamp <= self.used_stamp:
            return  # each state is used once in lockstep
        if len(msg.x) != self.policy.obs_dim:
            self.abort(f"state has {len(msg.x)} values, expected obs_dim = {self.policy.obs_dim}")
            return
        self.used_stamp = stamp
        out = self.runner.step(np.asarray(msg.x, dtype=float))
        self.step_pub.publish(step_to_msg(
            run_id=self.scope.own, episode_id=self.current.episode_id,
            iteration=self.current.iteration, t=out.t, x=msg.x, phi=out.phi, eps=out.eps,
            u_raw=out.u_raw, u_applied=out.u_applied, header=msg.header))
        if msg.terminal or out.last:
            self.finish(msg.terminal, msg.reason if msg.terminal else "")
            return
        cmd = CommandVector(run_id=self.scope.own, u=out.u_applied.tolist(), safe=False)
        set_stamp(cmd.header, stamp)
        self.cmd_pub.publish(cmd)

    def finish(self, terminal: bool, reason: str) -> None:
        self.event(EpisodeEvent.END, self.runner.t, terminal, reason)
        self.end_episode()

    def abort(self, reason: str) -> None:
        self.get_logger().warning(f"episode {self.current.episode_id if self.current else '-'} "
                               f"aborted: {reason}")
        if self.current is not None:
            self.event(EpisodeEvent.ABORT, self.runner.t if self.phase == RUNNING else 0, False, reason)
        self.publish_safe()
        self.end_episode()

    def end_episode(self) -> None:
        if self.current is not None:
            self.ended_key = self.current_key
        self.runner.stop()
        self.phase, self.current = IDLE, None
        self.try_start()

    def event(self, kind: int, steps: int, terminal: bool, reason: str) -> None:
        self.event_pub.publish(event_to_msg(
            kind, self.current, run_id=self.scope.own, steps=steps, terminal=terminal,
            worker=self.worker, reason=reason, stamp=self.get_clock().now().nanoseconds))

    def publish_safe(self) -> None:
        cmd = CommandVector(run_id=self.scope.own, u=self.safe_u.tolist(), safe=True)
        cmd.header.stamp = self.get_clock().now().to_msg()
        self.cmd_pub.publish(cmd)


def _finite_list(v) -> list:
    """Saturation defaults as parameters (infinite limits become +-1e300)."""
    return [float(np.clip(x, -1e300, 1e300)) for x in np.asarray(v, dtype=float)]


def main(args=None) -> int:
    from mcem_ros.nodes.common import run_node
    return run_node(lambda: Controller(), "controller", __doc__, args)


if __name__ == "__main__":
    raise SystemExit(main())
