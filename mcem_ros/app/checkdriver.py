"""`mcem check-driver CONFIG [--ns NS]`: a preflight of a running driver.

It acts as a run of CONFIG would: the same names (``mcem_run.remap`` in namespace NS), the same
QoS, the node parameters `mcem run` would give the learner and the controller, and with them
the run's own objects (:class:`mcem_ros.control.probe.Probe`): whole episodes (to terminal or
the horizon; ``--episodes``, at least 2) with the controller's episode commands (``safe:
false``), the same timeouts, each episode judged by the learner's intake. What the ROS graph
shows of the driver is judged by :func:`mcem_ros.control.preflight.graph_problems`, which
`mcem run` refuses a driver by. The verdict is
:class:`mcem_ros.control.preflight.DriverCheck`'s; this module only gathers.
"""
from __future__ import annotations

import heapq
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from mcem_ros.control.preflight import CheckSpec, DriverCheck, DriverGraph, Observed
from mcem_ros.core.config import ConfigError, load_config, node_params
from mcem_ros.core.names import namespace

#: once the driver's endpoints are on the graph, how long they get to match ours [s]
MATCH_WAIT = 2.0
#: once the driver is found, the graph gets this long to show every other participant [s]
DISCOVERY = 3.0
#: the probe's episodes: how many at the least
MIN_EPISODES = 2
#: the horizon of a probed episode when the config caps none (MCEM's geometric T) [steps]
LONGEST = 10000


def check_driver(config: str, ns: str | None = None, steps: int | None = None, timeout: float = 10.0,
                 episodes: int = MIN_EPISODES, out: TextIO = sys.stdout) -> int:
    """Check the driver of a run of ``config`` in namespace ``ns``: ``episodes`` whole episodes
    (``steps`` caps their horizon); print one line per contract item; 0 when none FAILs (the
    run would work), 1 otherwise (ConfigError for a bad config or argument)."""
    if steps is not None and (isinstance(steps, bool) or not 1 <= steps <= 100000):
        raise ConfigError(f"--steps must be in 1..100000, got {steps}")
    if isinstance(episodes, bool) or not MIN_EPISODES <= episodes <= 1000:
        raise ConfigError(f"--episodes must be in {MIN_EPISODES}..1000, got {episodes}")
    if not (math.isfinite(timeout) and 0 < timeout <= 3600):
        raise ConfigError(f"--timeout must be in (0, 3600] s, got {timeout}")
    setup = _Setup(config, namespace("--ns", ns or ""), steps, episodes)
    spec, names = setup.spec, setup.names
    print(f"checking the driver at {setup.worker or '/'} ({spec.mode}, obs_dim {spec.obs_dim}, state "
          f"{names['state']}, command {names['command']}, reset {names['reset']}"
          + (f", reward {names['reward']})" if spec.reward_from_driver else ", reward from the reward node)")
          + f": {episodes} episodes of up to {setup.horizon} steps, as the run would run them",
          file=out, flush=True)
    try:
        obs = _observe(setup, timeout)
    except KeyboardInterrupt:
        return 130
    lines = DriverCheck(spec).lines(obs)
    for ln in lines:
        print(ln.text(), file=out)
    failed = [ln.item for ln in lines if ln.mark == "FAIL"]
    warned = [ln.item for ln in lines if ln.mark == "WARN"]
    if failed:
        print(f"{len(failed)} of {len(lines)} items FAIL ({', '.join(failed)}): a run with this driver would "
              f"not work; fix them as the lines say (docs/robot.md)", file=out, flush=True)
    else:
        print("the driver keeps every item checked: a run with it works"
              + (f" (WARN: {', '.join(warned)})" if warned else ""), file=out, flush=True)
    return 1 if failed else 0


class _Setup:
    """The run's view of the config: its options, the nodes' parameters, names and QoS."""

    def __init__(self, config: str, worker: str, steps: int | None, episodes: int) -> None:
        from mcem_ros.app.run import RunPlan
        from mcem_ros.core.config import RUN_SECTION
        from mcem_ros.core.names import driver_name
        from mcem_ros.core.runscope import new_run_id
        from mcem_ros.learning.tasks import task_of
        cfg = load_config(config)
        cfg.setdefault("learner", dict(cfg.get("_common", {})))
        run = node_params(cfg, RUN_SECTION)
        task = str(cfg["learner"].get("task", cfg.get("_common", {}).get("task", "custom")))
        try:
            self.opts = RunPlan.checked(config=Path(config), task=task, iterations=1, workers=[worker],
                                        processes=False, out=Path("."), cfg=cfg, record=False,
                                        run=dict(run, driver="external"), run_id=new_run_id())
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        plans = {p.name: p for p in self.opts.nodes}
        self.learner, self.ctrl = plans["learner"].params, plans["controller"].params
        self.task = task_of(task, self.learner)
        self.worker, self.episodes = worker, episodes
        self.names = {k: driver_name(k, worker, self.opts.remap) for k in ("state", "command", "reset", "reward")}
        self.kind = str(self.ctrl.get("state_qos", "reliable"))
        from mcem_ros.nodes.common import QOS_RELIABLE, QOS_STEPS, qos_values, state_qos
        robot = self.opts.robot
        assert robot is not None  # RunPlan.checked validated it
        self.robot = robot
        self.spec = CheckSpec(mode=robot.mode, obs_dim=robot.obs_dim, rate_hz=robot.rate_hz,
                              reset_timeout=float(self.ctrl.get("reset_timeout", 10.0)),
                              state_timeout=float(self.ctrl.get("state_timeout", 1.0)),
                              reward_from_driver=not run.get("reward_node"),
                              state_qos=qos_values(state_qos(self.kind)), command_qos=qos_values(QOS_RELIABLE),
                              reward_qos=qos_values(QOS_STEPS))
        self.settings = self._settings(steps)
        self.horizon = int(self.settings.values["horizon"])

    def _settings(self, steps: int | None) -> Any:
        """The run's learner settings, its episodes at their full horizon (the longest the run
        gives: to terminal or max_horizon), at least ``episodes`` per iteration."""
        from mcem_ros.learning.settings import learner_settings
        st = learner_settings(self.learner, self.task)
        v = st.values
        if v["algorithm"] == "power":
            h = int(v["horizon"])
        elif v["algorithm"] == "cma" and v["cma_horizon"]:
            h = int(v["cma_horizon"])
        else:
            h = int(v["max_horizon"]) or min(LONGEST, int(round(3 * v["delta"] / (1.0 - v["delta"]))))
        h = min(h, steps) if steps else h
        return st.replace(algorithm="power", horizon=max(1, h), reuse_iterations=0, best_n=0,
                          episodes_per_iteration=max(int(v["episodes_per_iteration"]), self.episodes))

    def probe(self, reset_ready: Any) -> Any:
        """The probe: the controller's supervisor and the learner's intake, with the run's
        parameters."""
        from mcem_ros.control import intake
        from mcem_ros.control.probe import Probe
        from mcem_ros.control.runner import EpisodeRunner
        from mcem_ros.control.supervisor import EpisodeSupervisor
        from mcem_ros.core.params import by_name
        from mcem_ros.learning.opening import new_learner
        from mcem_ros.learning.tasks import make_policy
        r = self.robot
        policy = make_policy(r.blocks, r.obs_dim)
        learner = new_learner(self.settings, policy, theta0=r.theta0)
        learner.run_id = self.opts.run_id
        c = self.ctrl
        sup = EpisodeSupervisor(
            EpisodeRunner(policy, r.u_low, r.u_high), mode=r.mode, state_timeout=self.spec.state_timeout,
            reset_timeout=self.spec.reset_timeout, run_id=self.opts.run_id, reset_ready=reset_ready,
            bounds=self.opts.box, reset_backoff=float(c.get("reset_backoff", 0.1)),
            reset_backoff_max=float(c.get("reset_backoff_max", 2.0)),
            rate_hz=r.rate_hz if r.mode == "realtime" else 0.0)
        timeout = float(self.learner.get("reward_timeout", by_name(intake.PARAMETERS)["reward_timeout"].default))
        return Probe(sup, learner, self.episodes, timeout, policy.block_sizes), timeout


class _Session:
    """The check's own node: the driver's graph as the run would see it, the command publisher,
    the reset client and the state and reward subscriptions, carrying the probe's actions."""

    def __init__(self, setup: _Setup) -> None:
        import rclpy  # rclpy: only when the check runs
        from mcem_msgs.srv import ResetEpisode
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.setup, self.names, self.spec = setup, setup.names, setup.spec
        self.ctx = Context()
        rclpy.init(context=self.ctx, args=[], signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("mcem_check_driver", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.me = {(self.node.get_namespace().rstrip("/"), self.node.get_name())}
        self.probe: Any = None
        self.later: list[tuple[float, int, Any]] = []
        self.answers: list[tuple[int, Any]] = []
        self.client: Any = self.node.create_client(ResetEpisode, self.names["reset"])
        self.cmd: Any = None

    def spin_until(self, done: Callable[[], bool], seconds: float) -> bool:
        end = time.monotonic() + seconds
        while not done() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)
        return bool(done())

    def graph(self) -> DriverGraph:
        from mcem_ros.nodes.common import driver_graph
        names = {k: v for k, v in self.names.items() if k != "reward" or self.spec.reward_from_driver}
        return driver_graph(self.node, names, self.me, self.setup.opts.remap)

    def present(self) -> bool:
        g = self.graph()
        return self.client.service_is_ready() and all(g.endpoints.values()) and not g.undiscovered

    def connect(self, graph: DriverGraph) -> None:
        """The command publisher and the subscriptions, given time to match the driver's
        endpoints that ``graph`` shows."""
        from mcem_msgs.msg import CommandVector, Reward, StateVector
        from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks

        from mcem_ros.interfaces.msgs import reward_from_bytes, state_from_bytes
        from mcem_ros.nodes.common import QOS_RELIABLE, QOS_STEPS, state_qos
        # an incompatible QoS is the checks' to report (not rclpy's default warning's)
        quiet = PublisherEventCallbacks(incompatible_qos=lambda _info: None)
        heard = SubscriptionEventCallbacks(incompatible_qos=lambda _info: None)
        node, names = self.node, self.names
        self.cmd = node.create_publisher(CommandVector, names["command"], QOS_RELIABLE, event_callbacks=quiet)

        def on_state(data: bytes) -> None:
            if self.probe is not None:
                self.carry(self.probe.state(state_from_bytes(data), time.monotonic()))

        def on_reward(data: bytes) -> None:
            if self.probe is not None:
                r = reward_from_bytes(data)
                self.probe.reward(int(r.stamp_ns), float(r.reward), float(r.native), r.run_id)

        sub = node.create_subscription(StateVector, names["state"], on_state, state_qos(self.setup.kind),
                                       raw=True, event_callbacks=heard)
        rew = (node.create_subscription(Reward, names["reward"], on_reward, QOS_STEPS, raw=True,
                                        event_callbacks=heard) if self.spec.reward_from_driver else None)
        ends = graph.endpoints
        self.spin_until(lambda: self.cmd.get_subscription_count() >= len(ends.get("command", [])) and
                        sub.get_publisher_count() >= len(ends.get("state", [])) and
                        (rew is None or rew.get_publisher_count() >= len(ends.get("reward", []))), MATCH_WAIT)

    def carry(self, actions: list[Any]) -> None:
        """The probe's actions, done: commands published, resets called, retries scheduled."""
        from mcem_msgs.srv import ResetEpisode

        from mcem_ros.control.supervisor import Command, Later, SafeCommand, SendReset
        from mcem_ros.interfaces.msgs import command_to_bytes
        run_id = self.setup.opts.run_id
        for a in actions:
            if isinstance(a, Command):
                self.cmd.publish(command_to_bytes(run_id=run_id, u=a.u, safe=False, stamp=a.stamp))
            elif isinstance(a, SafeCommand):
                self.cmd.publish(command_to_bytes(run_id=run_id, u=self.setup.robot.safe_command,
                                                  safe=True, stamp=self.node.get_clock().now().nanoseconds))
            elif isinstance(a, SendReset):
                req = ResetEpisode.Request(episode_id=a.episode_id, run_seed=a.run_seed, run_id=a.run_id)
                self.client.call_async(req).add_done_callback(
                    lambda fut, eid=a.episode_id: self.answers.append((eid, fut.result())))
            elif isinstance(a, Later):
                heapq.heappush(self.later, (time.monotonic() + a.delay, id(a), a.what))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.ctx.try_shutdown()


def _observe(setup: _Setup, timeout: float) -> Observed:
    """The graph, then the probe's episodes: everything seen."""
    from mcem_ros.control.preflight import graph_problems
    s = _Session(setup)
    try:
        s.spin_until(s.present, timeout)
        found = time.monotonic()
        obs = Observed(s.graph(), reset_found=s.client.service_is_ready())
        if not obs.reset_found or graph_problems(obs.graph, setup.spec.qos()):
            return obs  # the run would refuse to start: nothing to probe
        s.connect(obs.graph)
        _probe(s, obs)
        # what the graph shows now (a second driver may have come meanwhile; discovery of every
        # participant may take a moment longer than the first driver's), every node named
        s.spin_until(lambda: False, max(0.0, found + DISCOVERY - time.monotonic()))
        s.spin_until(lambda: not s.graph().undiscovered, MATCH_WAIT)
        obs.graph = s.graph()
        return obs
    finally:
        s.close()


def _probe(s: _Session, obs: Observed) -> None:
    """The probe's episodes on the driver (at most three times as long as they should take),
    what they showed kept in ``obs``."""
    from mcem_ros.interfaces.msgs import reset_answer_from_msg
    setup, spec = s.setup, s.spec
    probe, reward_timeout = setup.probe(s.client.service_is_ready)
    s.probe = probe
    period = 1.0 / spec.rate_hz if spec.mode == "realtime" else min(0.05, spec.state_timeout / 4)
    per_episode = (spec.reset_timeout + float(setup.ctrl.get("reset_backoff_max", 2.0)) + reward_timeout
                   + setup.horizon * (period if spec.mode == "realtime" else spec.state_timeout))
    deadline = time.monotonic() + 3 * setup.episodes * per_episode + 10.0
    now = time.monotonic()
    s.carry(probe.start(now))
    next_tick = now + period
    while not probe.done and time.monotonic() < deadline:
        s.executor.spin_once(timeout_sec=min(0.01, max(0.0, next_tick - time.monotonic())))
        now = time.monotonic()
        while s.answers:
            eid, resp = s.answers.pop(0)
            s.carry(probe.reset_answer(eid, reset_answer_from_msg(resp), now))
        while s.later and s.later[0][0] <= now:
            s.carry(probe.retry(heapq.heappop(s.later)[2], now))
        if now >= next_tick:
            next_tick = max(next_tick + period, now)
            s.carry(probe.tick(now))
    obs.episodes, obs.finished = list(probe.seen), probe.done
    obs.reset_times, obs.state_times, obs.logs = probe.reset_times, probe.state_times, probe.logs
