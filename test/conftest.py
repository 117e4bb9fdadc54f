"""Shared fixtures: discovery stays on this machine, and node processes are ended by pid."""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator, List

import pytest

REPO = Path(__file__).resolve().parents[1]

# Every test session talks DDS on loopback only, on a domain of its own.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 100)))
# with tests spread over worker processes (pytest-xdist), worker k uses the next k-th domain
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
if _WORKER.startswith("gw"):
    os.environ["ROS_DOMAIN_ID"] = str((int(os.environ["ROS_DOMAIN_ID"]) - 1 + int(_WORKER[2:])) % 100 + 1)


#: fixtures that start DDS participants or processes: a test using one is marked `ros`
ROS_FIXTURES = {"processes", "rclpy_context", "ros"}
#: modules whose tests start DDS participants or processes through helpers of their own (marked
#: `ros` as a whole); `make test-unit` runs the rest, and fails a test there that starts either
ROS_MODULES = {
    "test_bag_offline", "test_bag_validate", "test_bag_without_ros", "test_bootstrap",
    "test_cli_errors", "test_colcon", "test_experiments", "test_external_driver", "test_gym_sim",
    "test_live", "test_model_gym", "test_model_kernels", "test_netns_fleet", "test_package",
    "test_params", "test_reliability", "test_robot", "test_security", "test_stack", "test_driver_variants",
    "test_inputs",
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if ROS_FIXTURES & set(getattr(item, "fixturenames", ())) or item.module.__name__ in ROS_MODULES:
            item.add_marker(pytest.mark.ros)


@pytest.fixture(autouse=True)
def _unit_guard(request, monkeypatch):
    """With MCEM_UNIT_TESTS=1 (`make test-unit`): a test not marked `ros` that starts a process
    or DDS fails, naming what to mark."""
    if os.environ.get("MCEM_UNIT_TESTS") != "1" or request.node.get_closest_marker("ros"):
        yield
        return
    import rclpy

    def refuse(what):
        def refused(*_a, **_k):
            raise AssertionError(f"a unit test started {what}: add {request.module.__name__} to "
                                 f"conftest.ROS_MODULES (or use the processes / rclpy_context fixture)")
        return refused
    monkeypatch.setattr(subprocess.Popen, "__init__", refuse("a process"))
    monkeypatch.setattr(rclpy, "init", refuse("DDS (rclpy.init)"))
    yield


class Processes:
    """Starts child processes in their own process groups and ends them (and their children)."""

    def __init__(self) -> None:
        self.procs: List[subprocess.Popen] = []

    def start(self, args: List[str], **kw) -> subprocess.Popen:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.update(kw.pop("env", {}))
        proc = subprocess.Popen(
            args, env=env, cwd=kw.pop("cwd", REPO), start_new_session=True,
            stdout=kw.pop("stdout", subprocess.PIPE), stderr=kw.pop("stderr", subprocess.STDOUT),
            text=True, **kw,
        )
        self.procs.append(proc)
        return proc

    def python(self, *args: str, **kw) -> subprocess.Popen:
        return self.start([sys.executable, *args], **kw)

    def stop(self, proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Send ``sig`` to the process group of ``proc``; escalate to SIGKILL after ``timeout``."""
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        return proc.returncode

    def stop_all(self) -> None:
        for proc in reversed(self.procs):
            self.stop(proc)
            # children left behind in the group (e.g. after the leader exited)
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


@pytest.fixture
def processes() -> Iterator[Processes]:
    procs = Processes()
    try:
        yield procs
    finally:
        procs.stop_all()


@pytest.fixture
def rclpy_context():
    """An initialized rclpy context of this test process, shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture
def ros(rclpy_context):
    """A peer node of the test with its own executor; yields (node, spin)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    node = rclpy.create_node("test_peer", context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    try:
        yield node, lambda: ex.spin_once(timeout_sec=0.02)
    finally:
        ex.remove_node(node)
        ex.shutdown()
        node.destroy_node()


def wait_for(predicate, timeout: float, what: str, spin=None) -> None:
    """Wait until ``predicate()`` is true (spinning ``spin()`` meanwhile), else fail naming ``what``."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:.0f} s waiting for {what}")
        if spin is not None:
            spin()
        else:
            time.sleep(0.02)
