"""The person at the terminal of `mcem run`, for a config-only driver whose reset is an operator's
(``topics_driver.reset.kind: operator``): each worker's request on `operator_request` is printed
("[/robot1] put the robot back ..., then press Enter"), and each Enter publishes true on that
worker's `ready` (the oldest request first). Publishing true on `ready` from anywhere else (a
Foxglove button, `ros2 topic pub`) answers the request the same way.
"""
from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from typing import Any, TextIO

from std_msgs.msg import Bool, String

from mcem_ros.app.plan import RunPlan
from mcem_ros.core.config import flatten, node_params
from mcem_ros.core.names import resolve
from mcem_ros.driver.topics import OPERATOR_TOPIC, READY_TOPIC
from mcem_ros.nodes.common import QOS_LATCHED, QOS_RELIABLE

#: the node of the console (composed runs create it; a --processes run uses its monitor)
NODE = "mcem_run_operator"


def needs_operator(plan: RunPlan) -> bool:
    """Whether the run's driver asks a person to reset the robot."""
    if plan.driver != "topics":
        return False
    return flatten(node_params(plan.cfg, "topics_driver")).get("reset.kind") == "operator"


class OperatorConsole:
    """Requests of the workers' drivers shown on ``out``; lines of ``stdin`` answer them."""

    def __init__(self, node: Any, workers: list[str], stdin: TextIO | None = None,
                 out: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True)) -> None:
        self.node, self.out = node, out
        self.pending: list[str] = []  #: workers waiting for a person, oldest first
        self.lock = threading.Lock()
        self.ready = {ns: node.create_publisher(Bool, resolve(ns, READY_TOPIC), QOS_RELIABLE) for ns in workers}
        for ns in workers:
            node.create_subscription(String, resolve(ns, OPERATOR_TOPIC),
                                     lambda m, ns=ns: self.on_request(ns, m.data), QOS_LATCHED)
        self.stdin = sys.stdin if stdin is None else stdin
        threading.Thread(target=self._read, name="operator console", daemon=True).start()

    def on_request(self, ns: str, text: str) -> None:
        with self.lock:
            if ns in self.pending:
                self.pending.remove(ns)
            if text:
                self.pending.append(ns)
        if text:
            self.out(f"[{ns or '/'}] {text} (or publish true on {resolve(ns, READY_TOPIC)})")

    def _read(self) -> None:
        try:
            for _line in self.stdin:
                with self.lock:
                    ns = self.pending.pop(0) if self.pending else None
                if ns is not None:
                    self.ready[ns].publish(Bool(data=True))
        except (OSError, ValueError):  # the terminal went away: the ready topic still answers
            pass


def operator_console(plan: RunPlan, node_factory: Callable[[], Any]) -> OperatorConsole | None:
    """The console of a run whose driver needs a person (None otherwise), on the node made by
    ``node_factory``."""
    if not needs_operator(plan):
        return None
    return OperatorConsole(node_factory(), list(plan.workers))


__all__ = ["NODE", "OperatorConsole", "needs_operator", "operator_console"]
