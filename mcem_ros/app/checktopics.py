"""`mcem check-driver` for a robot behind the config-only driver (``mcem_run.driver: topics``):
the robot's own topics, before the contract.

The driver of the run (:class:`mcem_ros.driver.topics.TopicsDriver`, with the parameters `mcem
run` would give it) is started here, so its own checks of the config apply, and what it
receives is judged by its own rules (:class:`mcem_ros.control.topics.StateAssembler`, the
reward and end expressions): which source never arrived or carries another type, which field or
joint a message lacks, whether the reward and end evaluate on the first real state, and whether
the command topic has a subscriber of its type and the reset service is offered with its type.
"""
from __future__ import annotations

import sys
import time
from typing import Any, TextIO

import numpy as np

from mcem_ros.app.checkdriver import MIN_EPISODES
from mcem_ros.control.preflight import FAIL, PASS, SKIP, WARN, Line
from mcem_ros.core.config import ConfigError, load_config
from mcem_ros.core.expr import ExprError
from mcem_ros.core.names import namespace, resolve
from mcem_ros.interfaces.standard import type_name

#: how long each source gets to send its first message, at least [s]
FIRST_MESSAGE_WAIT = 3.0


def uses_topics(config: str) -> bool:
    """Whether ``config`` runs the config-only driver (mcem_run.driver: topics)."""
    from mcem_ros.core.config import RUN_SECTION, node_params
    return node_params(load_config(config), RUN_SECTION).get("driver") == "topics"


def check_topics(config: str, ns: str | None = None, timeout: float = 10.0, steps: int | None = None,
                 episodes: int = MIN_EPISODES, out: TextIO = sys.stdout) -> int:
    """One line per item of the robot's topics, then (when they all pass) the contract through
    the driver, as `mcem check-driver` checks any driver; 0 when all pass, 1 otherwise."""
    import rclpy
    from rclpy.context import Context

    from mcem_ros.app.checkdriver import check_driver
    from mcem_ros.app.launch import ExecutorThread, StartError, _make_node
    from mcem_ros.app.run import TOPICS_NODE, NodePlan, topics_params
    from mcem_ros.learning.robot import robot_spec
    from mcem_ros.learning.tasks import CUSTOM, task_of
    from mcem_ros.nodes.common import make_executor

    cfg = load_config(config)
    if TOPICS_NODE not in cfg:
        raise ConfigError(f"config {config}: mcem_run.driver is 'topics', but there is no '{TOPICS_NODE}' section")
    learner = cfg.get("learner", cfg.get("_common", {}))
    task = task_of(str(learner.get("task", cfg.get("_common", {}).get("task", CUSTOM))), learner)
    robot = robot_spec({s: cfg.get(s, cfg.get("_common", {})) for s in ("learner", "controller")}, task)
    worker = namespace("--ns", ns or "")
    plan = NodePlan(TOPICS_NODE, worker, topics_params(cfg, len(robot.blocks)))
    ctx = Context()
    rclpy.init(context=ctx, args=["--ros-args", "--log-level", "fatal"])
    try:
        try:
            driver: Any = _make_node(plan, ctx)
        except StartError as exc:
            raise ConfigError(str(exc)) from None
        executor = make_executor("events", ctx)
        executor.add_node(driver)
        wait = max(FIRST_MESSAGE_WAIT, min(timeout, 10 * max(s.max_age for s in driver.assembler.sources.values())))
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and driver.assembler.missing():
            executor.spin_once(timeout_sec=0.05)
        lines = _lines(driver, worker, wait)
        executor.shutdown()
        print(f"checking the robot's topics at {worker or '/'} (config-only driver)", file=out)
        for ln in lines:
            print(ln.text(), file=out)
        failed = [ln.item for ln in lines if ln.ok is False]
        if failed:
            print(f"{len(failed)} of {len(lines)} items FAIL ({', '.join(failed)}): fix them as the lines "
                  f"say (docs/robot.md); the contract is checked once they pass", file=out, flush=True)
            driver.destroy_node()
            return 1
        print("the robot's topics give every configured field; now the contract, through the driver:",
              file=out, flush=True)
        spinning = ExecutorThread(driver, "events", ctx, "topics_driver executor")
        try:
            return check_driver(config, ns=ns, steps=steps, timeout=timeout, episodes=episodes, out=out)
        finally:
            spinning.stop()
            driver.destroy_node()
    finally:
        ctx.try_shutdown()


def _types(infos: list[Any]) -> list[str]:
    return sorted({str(i.topic_type) for i in infos})


def _lines(driver: Any, worker: str, wait: float) -> list[Line]:
    """The items of the robot's topics, from what ``driver`` received and the graph."""
    lines: list[Line] = []
    a = driver.assembler
    for name, spec in a.sources.items():
        topic = driver.resolve_topic_name(spec.topic)
        want = type_name(spec.cls)
        pubs = driver.get_publishers_info_by_topic(topic)
        other = [t for t in _types(pubs) if t != want]
        if other:
            lines.append(Line(f"source {name}", FAIL, f"{topic} carries {', '.join(other)}; the config says "
                              f"{want}", f"set {name}.type (or {name}.topic)"))
        elif not pubs:
            lines.append(Line(f"source {name}", FAIL, f"nothing publishes {topic}",
                              f"start the robot, or set {name}.topic"))
        elif a.latest[name].count == 0:
            lines.append(Line(f"source {name}", FAIL, f"{topic} has {len(pubs)} publisher(s), but no message "
                              f"arrived within {wait:g} s", f"check its QoS ({name}.qos) and that it publishes"))
        else:
            lines.append(Line(f"source {name}", PASS, f"{topic} ({want}): {a.latest[name].count} message(s)"))
    x = _first_state(a, lines, driver.get_clock().now().nanoseconds)
    _expressions(driver, x, lines)
    _command(driver, lines)
    _reset(driver, lines)
    return lines


def _first_state(a: Any, lines: list[Line], now_ns: int) -> np.ndarray | None:
    if a.missing():
        lines.append(Line("state", SKIP, "not checked: a source sent nothing"))
        return None
    problems = []
    for e in a.elements:
        try:
            e.path.read(a.latest[e.source].msg)
        except ValueError as exc:
            problems.append(f"{e.text}: {exc}")
    if problems:
        lines.append(Line("state", FAIL, "; ".join(problems), "fix the field paths of topics_driver.state"))
        return None
    x = np.array([e.path.read(a.latest[e.source].msg) for e in a.elements])
    take = a.take(now_ns)  # the driver's own rule: ages (max_age), clocks
    if take.problem:
        lines.append(Line("state", FAIL, take.problem, "see docs/robot.md, timing of the sources"))
        return x
    lines.append(Line("state", PASS, f"x = {np.round(x, 4).tolist()} from the first messages"))
    return x


def _expressions(driver: Any, x: np.ndarray | None, lines: list[Line]) -> None:
    if x is None:
        lines.append(Line("reward", SKIP, "not checked: no state"))
        return
    u = driver.safe_u
    for item, fn in (("reward", lambda: driver.reward_fn(x, u)),
                     ("end", lambda: driver.end_fn(x) if driver.end_fn is not None else None)):
        try:
            v = fn()
        except (ExprError, ValueError, OverflowError) as exc:
            lines.append(Line(item, FAIL, f"on the first state: {exc}", f"fix topics_driver.{item}"))
            continue
        if item == "reward":
            ok = v is not None and (v >= 0 or driver.p["reward.kind"] != "expression")
            lines.append(Line(item, PASS if ok else WARN, f"r = {v:.6g} on the first state"
                              + ("" if ok else " (< 0: set learner.reward_transform)")))
        else:
            lines.append(Line(item, PASS, "no end condition" if v is None else
                              f"the end condition is {'true' if v else 'false'} on the first state"))


def _command(driver: Any, lines: list[Line]) -> None:
    topic = driver.resolve_topic_name(driver.command_topic)
    want = type_name(driver.command.cls)
    subs = [i for i in driver.get_subscriptions_info_by_topic(topic)]
    other = [t for t in _types(subs) if t != want]
    if other:
        lines.append(Line("command", FAIL, f"{topic} is subscribed as {', '.join(other)}; the config sends {want}",
                          "set command.type (or command.topic)"))
    elif not subs:
        lines.append(Line("command", FAIL, f"nothing subscribes {topic}", "start the robot's controller, or set "
                          "command.topic"))
    else:
        lines.append(Line("command", PASS, f"{topic} ({want}): {len(subs)} subscriber(s)"))


def _reset(driver: Any, lines: list[Line]) -> None:
    if driver.reset_kind != "service":
        lines.append(Line("reset", PASS, f"reset by {driver.reset_kind}"))
        return
    name = driver.resolve_service_name(driver.p["reset.service"]) if hasattr(driver, "resolve_service_name") \
        else resolve(driver.get_namespace(), driver.p["reset.service"])
    want = type_name(driver.reset_srv[0])
    offered: dict[str, list[str]] = dict(driver.get_service_names_and_types())  # clients' names too
    if driver.count_services(name) == 0:
        lines.append(Line("reset", FAIL, f"nothing serves {name}", "start the robot, or set reset.service"))
    elif want not in offered[name]:
        lines.append(Line("reset", FAIL, f"{name} is a {', '.join(offered[name])}; the config says {want}",
                          "set reset.type"))
    else:
        lines.append(Line("reset", PASS, f"{name} ({want})"))


__all__ = ["check_topics"]
