"""`mcem check-driver CONFIG [--ns NS]`: a preflight of a running driver.

It talks to the driver exactly as the controller of a run of CONFIG would: the same names
(``mcem_run.remap`` in namespace NS), the same QoS, the same reset request, then the safe
command for a few steps (lockstep: one per state; realtime: at ``rate_hz``). What it sees goes
to :class:`mcem_ros.control.preflight.DriverCheck`, which decides; this module only gathers.
"""
from __future__ import annotations

import math
import sys
import time
from typing import Any, Callable, Dict, List, Optional, TextIO

from mcem_ros.control.preflight import CheckSpec, DriverCheck, Endpoint, Observed, StateSeen
from mcem_ros.core.config import RUN_SECTION, ConfigError, load_config, node_params
from mcem_ros.core.names import check_remap, driver_name, namespace
from mcem_ros.core.runscope import new_run_id
from mcem_ros.learning.robot import RobotSpec, robot_spec
from mcem_ros.learning.tasks import CUSTOM, task_of

#: after the last command, how long rewards may still come in [s]
REWARD_WAIT = 2.0
#: once the driver's endpoints are on the graph, how long they get to match ours [s]
MATCH_WAIT = 2.0


def check_driver(config: str, ns: Optional[str] = None, steps: int = 10, timeout: float = 10.0,
                 out: TextIO = sys.stdout) -> int:
    """Check the driver of a run of ``config`` in namespace ``ns``; print one line per contract
    item; 0 when all pass, 1 otherwise (ValueError for a bad config or argument)."""
    if isinstance(steps, bool) or not 1 <= steps <= 10000:
        raise ConfigError(f"--steps must be in 1..10000, got {steps}")
    if not (math.isfinite(timeout) and 0 < timeout <= 3600):
        raise ConfigError(f"--timeout must be in (0, 3600] s, got {timeout}")
    cfg = load_config(config)
    learner, ctrl, run = (node_params(cfg, s) for s in ("learner", "controller", RUN_SECTION))
    task = task_of(str(learner.get("task", cfg.get("_common", {}).get("task", CUSTOM))), learner)
    robot = robot_spec({"learner": learner, "controller": ctrl}, task)
    worker = namespace("--ns", ns or "")
    remap = check_remap("mcem_run.remap", run.get("remap") or {}, 1)
    names = {k: driver_name(k, worker, remap) for k in ("state", "command", "reset", "reward")}
    kind = ctrl.get("state_qos", "reliable")
    if kind not in ("reliable", "sensor_data"):
        raise ConfigError(f"controller.state_qos = {kind!r}: allowed 'reliable', 'sensor_data'")
    timeouts = {}
    for name, default in (("reset_timeout", 10.0), ("state_timeout", 1.0)):
        v = ctrl.get(name, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v <= 3600:
            raise ConfigError(f"controller.{name} = {v!r}: must be in (0, 3600] s")
        timeouts[name] = float(v)
    from mcem_ros.nodes.common import QOS_RELIABLE, QOS_STEPS, qos_values, state_qos
    reward_from_driver = not run.get("reward_node")
    spec = CheckSpec(mode=robot.mode, obs_dim=robot.obs_dim, rate_hz=robot.rate_hz,
                     reset_timeout=timeouts["reset_timeout"], state_timeout=timeouts["state_timeout"],
                     reward_from_driver=reward_from_driver,
                     negative_rewards_ok=learner.get("reward_transform", "none") != "none",
                     state_qos=qos_values(state_qos(kind)), command_qos=qos_values(QOS_RELIABLE),
                     reward_qos=qos_values(QOS_STEPS))
    print(f"checking the driver at {worker or '/'} ({spec.mode}, obs_dim {spec.obs_dim}, state "
          f"{names['state']}, command {names['command']}, reset {names['reset']}"
          + (f", reward {names['reward']})" if reward_from_driver else ", reward from the reward node)"),
          file=out, flush=True)
    try:
        obs = _observe(names, spec, robot, kind, steps, timeout, int(learner.get("run_seed", 0) or 0))
    except KeyboardInterrupt:
        return 130
    lines = DriverCheck(spec).lines(obs)
    for ln in lines:
        print(ln.text(), file=out)
    failed = [ln.item for ln in lines if ln.ok is False]
    print(f"{len(failed)} of {len(lines)} items FAIL ({', '.join(failed)}): fix them as the lines say "
          f"(docs/robot.md)" if failed else "the driver keeps every item checked", file=out, flush=True)
    return 1 if failed else 0


def _observe(names: Dict[str, str], spec: CheckSpec, robot: RobotSpec, kind: str, steps: int,
             timeout: float, run_seed: int) -> Observed:
    """Reset the driver and command it as the controller would; everything seen."""
    import rclpy
    from rclpy.context import Context
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from mcem_msgs.msg import CommandVector, Reward, StateVector
    from mcem_msgs.srv import ResetEpisode
    from mcem_ros.interfaces.msgs import command_to_bytes, reset_answer_from_msg, reward_from_bytes, state_from_bytes
    from mcem_ros.nodes.common import QOS_RELIABLE, QOS_STEPS, qos_values, state_qos

    ctx = Context()
    rclpy.init(context=ctx, args=[], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("mcem_check_driver", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    obs = Observed(dict(names))
    commands: List[float] = obs.commands
    recording = [False]

    def on_state(data: bytes) -> None:
        if not recording[0]:
            return
        s = state_from_bytes(data)
        obs.states.append(StateSeen(int(s.stamp), len(s.x), all(math.isfinite(v) for v in s.x),
                                    bool(s.terminal), s.reason, time.monotonic(), len(commands)))

    def on_reward(data: bytes) -> None:
        r = reward_from_bytes(data)
        obs.rewards[int(r.stamp_ns)] = float(r.reward)

    def spin_until(done: Callable[[], bool], seconds: float) -> bool:
        end = time.monotonic() + seconds
        while not done() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        return done()

    try:
        # an incompatible QoS is the checks' to report (not rclpy's default warning's)
        quiet = PublisherEventCallbacks(incompatible_qos=lambda _info: None)
        heard = SubscriptionEventCallbacks(incompatible_qos=lambda _info: None)
        cmd = node.create_publisher(CommandVector, names["command"], QOS_RELIABLE, event_callbacks=quiet)
        sub = node.create_subscription(StateVector, names["state"], on_state, state_qos(kind), raw=True,
                                       event_callbacks=heard)
        rew = (node.create_subscription(Reward, names["reward"], on_reward, QOS_STEPS, raw=True,
                                        event_callbacks=heard) if spec.reward_from_driver else None)
        client: Any = node.create_client(ResetEpisode, names["reset"])
        me = (node.get_namespace().rstrip("/"), node.get_name())

        def theirs(infos: Any) -> List[Endpoint]:
            return [Endpoint(f"{i.node_namespace.rstrip('/')}/{i.node_name}", qos_values(i.qos_profile))
                    for i in infos if (i.node_namespace.rstrip("/"), i.node_name) != me]

        def endpoints() -> Dict[str, List[Endpoint]]:
            out = {"state": theirs(node.get_publishers_info_by_topic(names["state"])),
                   "command": theirs(node.get_subscriptions_info_by_topic(names["command"]))}
            if spec.reward_from_driver:
                out["reward"] = theirs(node.get_publishers_info_by_topic(names["reward"]))
            return out
        # the driver on the graph, then matched with ours (an incompatible QoS never matches)
        spin_until(lambda: client.service_is_ready() and all(endpoints().values()), timeout)
        spin_until(lambda: cmd.get_subscription_count() >= len(endpoints()["command"]) and
                   sub.get_publisher_count() >= len(endpoints()["state"]) and
                   (rew is None or rew.get_publisher_count() >= len(endpoints()["reward"])), MATCH_WAIT)
        obs.endpoints = endpoints()
        obs.reset_found = client.service_is_ready()
        if not obs.reset_found:
            return obs
        recording[0] = True
        t0 = time.monotonic()
        future = client.call_async(ResetEpisode.Request(episode_id=0, run_seed=run_seed, run_id=new_run_id()))
        if not spin_until(future.done, spec.reset_timeout):
            return obs
        answer = reset_answer_from_msg(future.result())
        obs.reset_time = time.monotonic() - t0
        obs.reset_success, obs.reset_message = bool(answer and answer.success), answer.message if answer else ""
        obs.reset_stamp = max(1, answer.stamp) if answer else 0
        if not obs.reset_success:
            return obs
        started = spin_until(lambda: any(s.stamp >= obs.reset_stamp for s in obs.states), spec.state_timeout)
        if spec.mode == "lockstep":
            while started and len(commands) < steps and not obs.states[-1].terminal:
                seen = len(obs.states)
                cmd.publish(command_to_bytes(run_id="", u=robot.safe_command, safe=True,
                                             stamp=obs.states[-1].stamp))
                commands.append(time.monotonic())
                if not spin_until(lambda: len(obs.states) > seen, spec.state_timeout):
                    break
        elif started:
            period = 1.0 / spec.rate_hz
            end = time.monotonic() + max(steps, 10) * period
            while time.monotonic() < end and not obs.states[-1].terminal:
                cmd.publish(command_to_bytes(run_id="", u=robot.safe_command, safe=True,
                                             stamp=node.get_clock().now().nanoseconds))
                commands.append(time.monotonic())
                spin_until(lambda: False, period)
        recording[0] = False
        if spec.reward_from_driver:
            spin_until(lambda: all(s.stamp in obs.rewards for s in obs.states if s.stamp >= obs.reset_stamp),
                       REWARD_WAIT)
        return obs
    finally:
        executor.shutdown()
        node.destroy_node()
        ctx.try_shutdown()
