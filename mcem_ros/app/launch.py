"""Starting the nodes of a run: composed on one executor in this process, or one OS process each.

Both stop on SIGINT and SIGTERM alike (the nodes close cleanly: the recorder writes everything it
received). Node processes die with this process on every signal, SIGKILL included: each child
asks the kernel for SIGTERM when its parent dies (PR_SET_PDEATHSIG). With an external driver,
both first wait until the driver of every worker is on the ROS graph (:func:`wait_for_driver`).
"""
from __future__ import annotations

import ctypes
import importlib
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from mcem_ros.app.plan import NodePlan, RunPlan, fq_name
from mcem_ros.control.preflight import DriverWait, graph_problems
from mcem_ros.core.runscope import RunScope
from mcem_ros.interfaces.msgs import result_row

if TYPE_CHECKING:  # the nodes import rclpy: only where a launcher starts them
    from mcem_ros.nodes.common import BaseNode  # type only: the nodes import rclpy

#: node name -> (python module, class) of every node `mcem run` can start
NODE_CLASSES = {
    "learner": ("mcem_ros.nodes.learner", "LearnerNode"),
    "controller": ("mcem_ros.nodes.controller", "Controller"),
    "reward": ("mcem_ros.nodes.reward", "RewardNode"),
    "recorder": ("mcem_ros.nodes.recorder", "Recorder"),
    "tilt_estimator": ("mcem_ros.nodes.tilt_estimator", "TiltEstimatorNode"),
    "mdp2d_sim": ("sim_nodes.mdp2d_sim", "MDP2DSim"),
    "helicopter_sim": ("sim_nodes.helicopter_sim", "HelicopterSim"),
    "robba_sim": ("sim_nodes.robba_sim", "RobbaSim"),
    "gym_sim": ("sim_nodes.gym_sim", "GymSim"),
    "topics_driver": ("mcem_ros.driver.topics", "TopicsDriver"),
}

#: a run that went through judges the graph a last time no sooner than this after the driver was
#: found [s] (participants already up are discovered by then; check-driver waits as long)
GRAPH_SETTLE = 3.0
#: the drivers a run waits for before it begins (the robot's own, or its topics)
WAITS_FOR_DRIVER = ("external", "topics")

Progress = Callable[[dict[str, Any]], None]

#: the SROS2 enclave of the `mcem run` process (its composed nodes, or the monitor of a
#: --processes run); a node in a process of its own has :func:`enclave_of` (docs/security.md)
RUN_ENCLAVE = "/mcem_ros/mcem_run"
#: the node a --processes run reads `stats` with
MONITOR = "mcem_run_monitor"


def enclave_of(name: str, namespace: str) -> str:
    """The enclave of node ``name`` of ``namespace`` in a process of its own:
    /mcem_ros/<namespace>/<name>."""
    parts = [p for p in namespace.split("/") if p]
    return "/" + "/".join(["mcem_ros", *parts, name])


class StartError(ValueError):
    """A node refused its parameters at start; the message is the node's one line."""


class Stopper:
    """SIGINT / SIGTERM handlers that record the signal instead of raising (restored on exit)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.on_stop: Callable[[], None] | None = None
        self.on_started: Callable[[], None] | None = None  #: called once all nodes are up
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> Stopper:
        for s in (signal.SIGINT, signal.SIGTERM):
            self._previous[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum: int, _frame: Any) -> None:
        if self.signum is None:
            self.signum = signum
        if self.on_stop is not None:
            self.on_stop()

    def __exit__(self, *exc: Any) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)

    @property
    def stopped(self) -> bool:
        return self.signum is not None


# -- composed: every node on one executor in this process --------------------------------------
def _make_node(plan: NodePlan, context: Any) -> BaseNode:

    from rclpy.parameter import Parameter  # rclpy: only when a run starts

    from mcem_ros.nodes.common import ParameterError, check_overrides  # rclpy: only when a run starts
    module, cls = NODE_CLASSES[plan.name]
    klass = getattr(importlib.import_module(module), cls)
    overrides = [Parameter(k, value=v) for k, v in plan.params.items()]
    remaps = ["--ros-args", *[a for r in plan.remaps for a in ("-r", r)]] if plan.remaps else None
    try:
        node = klass(namespace=plan.namespace or "/", parameter_overrides=overrides, context=context,
                     cli_args=remaps)
    except (ParameterError, ValueError) as exc:
        raise StartError(str(exc)) from None
    except RuntimeError as exc:  # rcl refused the node: with security on, one line
        _raise_security_error(exc)
        if (line := type_clash(str(exc), plan)):
            raise StartError(line) from None
        raise
    try:
        check_overrides(node)
    except ParameterError as exc:
        node.destroy_node()
        raise StartError(str(exc)) from None
    return node


def type_clash(error: str, plan: NodePlan) -> str:
    """One line for rcl's refusal of a topic that another node of this process uses with
    another type (e.g. a remap onto it), '' for any other error."""
    m = re.search(r"existing topic name rt(/\S+) with incompatible type (\w+)::msg::dds_::(\w+?)_?,", error)
    if not m:
        return ""
    topic, ours = m.group(1), f"{m.group(2)}/msg/{m.group(3)}"
    rules = [r for r in plan.remaps if r.endswith(f":={topic}")]
    how = f" (remapped: {rules[0]})" if rules else ""
    return (f"{plan.name}: {topic} carries another type in this run than the {ours} of {plan.name}"
            f"{how}: map it to a name of its own (mcem_run.remap)")


def _raise_security_error(exc: BaseException) -> None:
    """StartError with the one line of an rcl error while ROS_SECURITY_ENABLE=true."""
    from mcem_ros.nodes.security import security_error  # rclpy: only when a run starts
    if (err := security_error(exc)) is not None:
        raise StartError(str(err)) from None


def _init(context: Any, args: list[str]) -> None:
    """rclpy.init of this process's context (signals are handled here; its SROS2 enclave is
    RUN_ENCLAVE); an rcl refusal while security is on is one line (StartError)."""
    import rclpy  # rclpy: only when a run starts
    from rclpy.signals import SignalHandlerOptions  # rclpy: only when a run starts
    try:
        rclpy.init(context=context, args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RuntimeError as exc:
        _raise_security_error(exc)
        raise


def realtime_isolation(plan: NodePlan) -> str:
    """How a composed run hosts this node: '' (on the shared executor), or for a controller on
    a wall timer its `isolation` parameter: 'process' (default: an OS process of its own, its
    timer shares no interpreter lock with the other nodes) or 'thread' (an executor and a thread
    of its own in this process)."""
    if plan.name == "controller" and plan.params.get("mode") == "realtime":
        return str(plan.params.get("isolation", "process"))
    return ""


class ExecutorThread:
    """A node on an executor of its own, spun by a thread of its own (a realtime controller's
    timer must not wait behind the callbacks of the other nodes, e.g. the learner's M-step).
    The thread takes the node's realtime priority first (``use_rt_priority``), so that the
    executor's own threads, created in it, inherit it."""

    def __init__(self, node: BaseNode, kind: str, context: Any, name: str) -> None:
        self.node, self.kind, self.context = node, kind, context
        self.executor: Any = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self.thread = threading.Thread(target=self._spin, name=name, daemon=True)
        self.thread.start()
        self._ready.wait(10.0)

    def _spin(self) -> None:
        from mcem_ros.nodes.common import make_executor  # rclpy: only when a run starts
        self.node.use_rt_priority()
        self.executor = make_executor(self.kind, self.context)
        self.executor.add_node(self.node)
        self._ready.set()
        while self.context.ok() and not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.1)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(5.0)
        if self.executor is not None:
            self.executor.shutdown()


def _ours(plans: Sequence[NodePlan], node: Any) -> set[tuple[str, str]]:
    """(namespace, name) of the run's own nodes and of ``node``."""
    out = {(p.namespace.rstrip("/"), p.name) for p in plans}
    out.add((node.get_namespace().rstrip("/"), node.get_name()))
    return out


def wait_for_driver(plan: RunPlan, node: Any, spin: Callable[[], None], stopper: Stopper,
                    alive: Callable[[], str] = lambda: "", out: Any = None) -> str:
    """Spin until the external driver of every worker is on the ROS graph (its publishers,
    subscription and service, not the run's own nodes'), showing one status line (refreshed in
    place on a terminal). Returns '' when it is there, 'interrupted' on a signal, what
    ``alive()`` says when a node of the run died, or the error line after
    ``mcem_run.driver_timeout``."""
    from mcem_ros.nodes.common import needs_present  # rclpy: only when a run starts
    out = out or sys.stderr
    needs = plan.driver_needs()
    ours = _ours(plan.nodes, node)
    wait = DriverWait(needs, plan.driver_timeout, time.monotonic(), "mcem_run.driver_timeout")
    tty = hasattr(out, "isatty") and out.isatty()
    shown: tuple[Any, ...] = ()
    shown_at = -1e9
    status = ""
    try:
        while True:
            present = needs_present(node, needs, ours)
            now = time.monotonic()
            if wait.update(present):
                status = _graph_refusal(plan, node, ours)
                break
            if wait.expired(now):
                status = wait.error()
                break
            if stopper.stopped:
                status = "interrupted"
                break
            status = alive()
            if status:
                break
            line = wait.line(now)
            if tty:
                out.write("\r" + line + "\x1b[K")
                out.flush()
                shown = (True,)
            elif tuple(wait.missing) != shown or now - shown_at >= 10.0:
                print(line, file=out, flush=True)
                shown, shown_at = tuple(wait.missing), now
            spin()
    finally:
        if tty and shown:
            out.write("\n")
    if not status and shown:
        print(f"driver found: {', '.join(sorted({n.name for n in needs}))}", file=out, flush=True)
    return status


def _console_node(ctx: Any, executor: Any, nodes: list[Any]) -> Any:
    """The operator console's node, spun with the run's nodes (and destroyed with them)."""
    from mcem_ros.app.operator import NODE as OPERATOR_NODE  # rclpy: only when a run starts
    from mcem_ros.nodes.common import BaseNode  # rclpy: only when a run starts
    node = BaseNode(OPERATOR_NODE, context=ctx)
    executor.add_node(node)
    nodes.append(node)
    return node


def _graph_refusal(plan: RunPlan, node: Any, ours: set[tuple[str, str]]) -> str:
    """The line that refuses to start the run when the graph shows a driver it cannot work
    with (:func:`mcem_ros.control.preflight.graph_problems`: another type on a name, two
    drivers on a worker's names, an incompatible QoS), '' when there is none."""
    from mcem_ros.nodes.common import driver_graph  # rclpy: only when a run starts
    extra = plan.run.get("extra_nodes", []) or []
    for ns in plan.workers:
        names = plan.driver_names(ns)
        if "tilt_estimator" in extra:
            names.pop("state", None)  # the estimator publishes it
        problems = graph_problems(driver_graph(node, names, ours, plan.remap), plan.stack_qos())
        for item in ("types", "drivers", "qos"):
            if item in problems:
                return problems[item]
    return ""


class DriverWatch:
    """During a run, the graph checked again about every ``every`` seconds: a second driver
    that appears on a worker's names (or an endpoint with an incompatible QoS) stops the run
    with :func:`_graph_refusal`'s line instead of mixing two robots' data."""

    def __init__(self, plan: RunPlan, node: Any, ours: set[tuple[str, str]], every: float = 1.0) -> None:
        self.plan, self.node, self.ours, self.every = plan, node, ours, float(every)
        self.began = time.monotonic()
        self.next = self.began + self.every

    def last(self, spin: Callable[[], None]) -> str:
        """The check once more at the end of a run that went through (after discovery has had
        :data:`GRAPH_SETTLE` s): a second driver seen only late still fails the run, its data kept."""
        while time.monotonic() - self.began < GRAPH_SETTLE:
            spin()
        return _graph_refusal(self.plan, self.node, self.ours)

    def __call__(self) -> str:
        now = time.monotonic()
        if now < self.next:
            return ""
        self.next = now + self.every
        return _graph_refusal(self.plan, self.node, self.ours)


class RunWatch:
    """What a run is watched for while it goes on, composed and --processes alike: the driver
    of every worker before it begins (:func:`wait_for_driver`, when it waits for one), then at
    each look the run's own node processes (``gone``: what went wrong when one exited, '' else;
    ``during``, when given, instead once the run has begun) and, with an external driver, the
    graph (:class:`DriverWatch`), which is judged once more at the end of a run that went through."""

    def __init__(self, plan: RunPlan, spin: Callable[[], None], stopper: Stopper,
                 gone: Callable[[], str], during: Callable[[], str] | None = None) -> None:
        self.plan, self.spin, self.stopper, self.gone = plan, spin, stopper, gone
        self.during = during or gone
        self.graph: DriverWatch | None = None

    def begin(self, node: Callable[[], Any]) -> str:
        """'' when the run can begin (its driver is there, or it waits for none), else the
        run's status; ``node()``: the node that looks at the graph (made only when needed)."""
        if self.plan.driver not in WAITS_FOR_DRIVER:
            return ""
        monitor = node()
        status = wait_for_driver(self.plan, monitor, self.spin, self.stopper, self.gone)
        if self.plan.driver == "external":  # (the config-only driver's robot has topics of its own)
            self.graph = DriverWatch(self.plan, monitor, _ours(self.plan.nodes, monitor))
        return status

    def __call__(self) -> str:
        """What went wrong since the last look ('' when nothing did)."""
        return self.during() or (self.graph() if self.graph is not None else "")

    def end(self, spin: Callable[[], None]) -> str:
        """The graph's last judgement of a run that went through, spinning with ``spin`` while
        discovery settles ('' when it has no driver to judge)."""
        return self.graph.last(spin) if self.graph is not None else ""


def _host(plan: RunPlan, nodes: list[Any], executor: Any, ctx: Any) -> list[ExecutorThread]:
    """Each composed node on the run's executor, or on a thread of its own (a realtime
    controller with isolation 'thread'; the config-only driver under --executor single, whose
    resets are coroutines that it runs on the events executor): those threads."""
    threads = []
    for p, n in zip([p for p in plan.nodes if realtime_isolation(p) != "process"], nodes):
        if realtime_isolation(p) == "thread":
            threads.append(ExecutorThread(n, plan.executor, ctx, f"{_tag(p)} executor"))
        elif p.name == "topics_driver" and plan.executor != "events":
            threads.append(ExecutorThread(n, "events", ctx, f"{_tag(p)} executor"))
        else:
            executor.add_node(n)
    return threads


def _start_composed(plan: RunPlan, ctx: Any, nodes: list[Any],
                    procs: list[tuple[NodePlan, subprocess.Popen]]) -> None:
    """The composed nodes made (in ``nodes``), a realtime controller with isolation 'process'
    started (in ``procs``)."""
    for p in plan.nodes:
        if realtime_isolation(p) == "process":
            logs = plan.out / "logs"
            logs.mkdir(exist_ok=True)
            procs.append((p, _spawn(p, params_file([p], logs / f"{_tag(p)}.params.yaml"), logs)))
        else:
            nodes.append(_make_node(p, ctx))


def run_composed(plan: RunPlan, progress: Progress, stopper: Stopper) -> str:
    """All nodes on one executor, but a realtime controller in its own process (or thread, see
    :func:`realtime_isolation`); returns 'finished', 'interrupted' or what went wrong."""
    from rclpy.context import Context  # rclpy: only when a run starts

    from mcem_ros.app.operator import operator_console  # rclpy: only when a run starts
    from mcem_ros.nodes.common import BaseNode, make_executor  # rclpy: only when a run starts

    ctx = Context()
    # signals are handled here (between spin slices), so the run folder is always written
    # the progress display says what INFO logs would; warnings and errors still show
    _init(ctx, ["--ros-args", "--log-level", "warn", "--enclave", RUN_ENCLAVE])
    nodes: list[BaseNode] = []
    threads: list[ExecutorThread] = []
    procs: list[tuple[NodePlan, subprocess.Popen]] = []
    try:
        _start_composed(plan, ctx, nodes, procs)
        learner: Any = nodes[0]  # the LearnerNode
        executor = make_executor(plan.executor, ctx)
        threads = _host(plan, nodes, executor, ctx)
        learner.on_result = lambda res: progress(result_row(res))
        operator_console(plan, lambda: _console_node(ctx, executor, nodes))
        if getattr(learner, "live", None) is not None:  # its address, on the terminal (port 0: the one it got)
            print(f"live view on ws://{learner.live.host}:{learner.live.port} (Foxglove: docs/foxglove.md)",
                  file=sys.stderr, flush=True)
        watch = RunWatch(plan, lambda: executor.spin_once(timeout_sec=0.1), stopper,
                         lambda: _gone_status(procs, plan.out / "logs"))

        def monitor() -> Any:
            nodes.append(BaseNode(MONITOR, context=ctx))  # destroyed with the others
            return nodes[-1]
        status = watch.begin(monitor) or "finished"
        if status == "finished" and stopper.on_started is not None:
            stopper.on_started()

        def wake() -> None:
            if not learner.finished.done():
                learner.finished.set_result(False)  # a busy executor returns only then
        stopper.on_stop = wake
        # short slices, so that a signal is seen between them
        while status == "finished" and ctx.ok() and not learner.done and not stopper.stopped:
            executor.spin_until_future_complete(learner.finished, timeout_sec=0.25)
            status = watch() or status
        if status == "finished" and learner.done:
            status = watch.end(lambda: executor.spin_once(timeout_sec=0.05)) or status
        if learner.failure:
            status = learner.failure  # the run could not make progress
        elif not learner.done and status == "finished":
            status = "interrupted"
        _stop([pr for _, pr in procs])  # its last messages still reach the recorder below
        _drain(executor, nodes, ctx)
        for t in threads:
            t.stop()
        threads = []
        executor.shutdown()
    finally:
        stopper.on_stop = None
        for t in threads:
            t.stop()
        _stop([pr for _, pr in procs])
        for n in reversed(nodes):
            n.close()
            n.destroy_node()
        ctx.try_shutdown()
    return status


# -- one OS process per node ---------------------------------------------------------------------
class _Quoted(str):
    """A string parameter value, written double-quoted: ROS 2's parameter-file parser infers a
    type for plain scalars, so that e.g. the run id 95201016e33 would arrive as a double."""


class _ParamsDumper(yaml.SafeDumper):
    """SafeDumper that writes :class:`_Quoted` values double-quoted."""


_ParamsDumper.add_representer(
    _Quoted, lambda dumper, value: dumper.represent_scalar("tag:yaml.org,2002:str", str(value), style='"'))


def _quote_strings(value: Any) -> Any:
    """``value`` with every string in it (lists included) marked :class:`_Quoted`."""
    if isinstance(value, str):
        return _Quoted(value)
    if isinstance(value, list):
        return [_quote_strings(v) for v in value]
    if isinstance(value, dict):
        return {k: _quote_strings(v) for k, v in value.items()}
    return value


def params_file(plans: Sequence[NodePlan], path: Path) -> Path:
    """A ROS 2 parameter file with each node under its fully qualified name."""
    doc = {}
    for p in plans:  # (RunPlan.checked refused a non-finite theta)
        doc[fq_name(p)] = {"ros__parameters": _quote_strings(dict(p.params))}
    path.write_text(yaml.dump(doc, Dumper=_ParamsDumper, sort_keys=False))
    return path


def _die_with_parent() -> None:
    """preexec_fn of a node process: SIGTERM when the parent dies; default signal handling."""
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_DFL)  # a parent started with SIGINT ignored passes that on
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass


def _tag(p: NodePlan) -> str:
    """A file name for a node of the plan: namespace (nested ones too) and name."""
    return (p.namespace.strip("/").replace("/", "_") + "_" if p.namespace else "") + p.name


def _last_error(log: Path) -> str:
    """The node's own one-line error from its log, else its last line."""
    try:
        lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    errors = [ln for ln in lines if ln.startswith("error:")]
    return (errors[-1][len("error:"):].strip() if errors else (lines[-1] if lines else ""))


def node_command(p: NodePlan, pfile: Path) -> list[str]:
    """The command line of the node of plan ``p`` in a process of its own, its parameters from
    ``pfile`` (what --processes starts; on another computer, the same with that file)."""
    module = NODE_CLASSES[p.name][0]
    args = [sys.executable, "-m", module, "--ros-args", "--params-file", str(pfile),
            "--enclave", enclave_of(p.name, p.namespace)]  # its SROS2 identity (docs/security.md)
    if p.namespace:
        args += ["-r", f"__ns:={p.namespace}"]
    return args + [a for r in p.remaps for a in ("-r", r)]


def _spawn(p: NodePlan, pfile: Path, logs: Path) -> subprocess.Popen:
    """Start the node of plan ``p`` as its own process, its output in ``logs``."""
    with open(logs / f"{_tag(p)}.log", "w") as log:
        return subprocess.Popen(node_command(p, pfile), stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True, preexec_fn=_die_with_parent)


def _gone_status(procs: list[tuple[NodePlan, subprocess.Popen]], logs: Path) -> str:
    """What went wrong when a node process of the run exited ('' when none did); StartError
    with its last error line when it refused its parameters (exit code 2)."""
    for p, pr in procs:
        if pr.poll() is not None:
            if pr.returncode == 2:
                raise StartError(_last_error(logs / f"{_tag(p)}.log"))
            return f"{p.name} exited with code {pr.returncode}; see {logs}/{_tag(p)}.log"
    return ""


def _drain(executor: Any, nodes: list[Any], ctx: Any) -> None:
    """Let the last events and steps in flight reach the recorder before it closes: spin until
    every publisher's data is acknowledged (at least 0.5 s, at most 10 s)."""
    from mcem_ros.nodes.common import all_acked  # rclpy: only when a run starts
    quiet_until = time.monotonic() + 0.5
    deadline = time.monotonic() + 10.0
    while ctx.ok() and (time.monotonic() < quiet_until or
                        (time.monotonic() < deadline and not all_acked(nodes))):
        executor.spin_once(timeout_sec=0.05)


class LiveAddress:
    """--processes: the live view's address, printed on the terminal once the learner's log
    names it."""

    def __init__(self, log: Path) -> None:
        self.log, self.shown = log, False

    def show(self) -> None:
        if self.shown:
            return
        try:
            text = self.log.read_text(errors="replace")
        except OSError:
            return
        for line in text.splitlines():
            if "live view on ws://" in line:
                self.shown = True
                addr = line[line.index("ws://"):].split()[0]
                print(f"live view on {addr} (Foxglove: docs/foxglove.md)", file=sys.stderr, flush=True)
                return


def _monitor(ctx: Any, plan: RunPlan, progress: Progress, stopper: Stopper) -> Any:
    """The monitor node of --processes: it relays the run's `stats` to ``progress`` (the
    iterations seen once each) and tells ``stopper`` when the first policy is out."""
    import rclpy  # rclpy: only when a run starts
    from mcem_msgs.msg import IterationStats, PolicyParams  # rclpy: only when a run starts

    from mcem_ros.nodes.common import QOS_ASSIGNMENTS, QOS_HISTORY  # rclpy: only when a run starts
    node = rclpy.create_node(MONITOR, context=ctx)
    scope = RunScope(plan.run_id)
    seen: set = set()

    def on_stats(m: Any) -> None:
        if scope.accepts(m.run_id) and int(m.iteration) not in seen:
            seen.add(int(m.iteration))
            progress(result_row(m))

    node.create_subscription(IterationStats, "stats", on_stats, QOS_HISTORY)
    first = plan.workers[0].rstrip("/")

    def on_policy(m: Any) -> None:
        if scope.accepts(m.run_id) and stopper.on_started is not None:
            stopper.on_started()
    node.create_subscription(PolicyParams, f"{first}/policy" if first else "policy", on_policy,
                             QOS_ASSIGNMENTS)
    return node


def _lost_workers(procs: list[tuple[NodePlan, subprocess.Popen]], lost: set[str], workers: set[str],
                  logs: Path, say: Callable[[str], None]) -> str:
    """The worker nodes of --processes that exited since the last call (their tags added to
    ``lost``, their namespaces taken from ``workers``, each said): the run's status when it
    cannot go on (the recorder exited, or every worker is lost), else ''."""
    for p, pr in procs:
        code = pr.poll()
        if code is None or _tag(p) in lost:
            continue
        lost.add(_tag(p))
        if code == 2:
            raise StartError(_last_error(logs / f"{_tag(p)}.log"))
        if p.name == "recorder":
            return (f"the recorder exited with code {code}; stopped so that nothing goes "
                    f"unrecorded; see {logs}/{_tag(p)}.log")
        workers.discard(p.namespace)
        say(f"worker {p.namespace or '/'} lost: {p.name} exited with code {code} (see "
            f"{logs}/{_tag(p)}.log); the learner hands its episodes to the other workers")
        if not workers:
            return "every worker is lost; see the logs in " + str(logs)
    return ""


def run_processes(plan: RunPlan, progress: Progress, stopper: Stopper,
                  say: Callable[[str], None] = lambda s: print(s, file=sys.stderr)) -> str:
    """Every node its own process; the monitor relays `stats`. Returns the run's status."""
    from rclpy.context import Context  # rclpy: only when a run starts

    from mcem_ros.app.operator import operator_console  # rclpy's messages: only when a run starts
    from mcem_ros.nodes.common import make_executor  # rclpy: only when a run starts

    pfile = params_file(plan.nodes, plan.out / "params.yaml")
    procs: list[tuple[NodePlan, subprocess.Popen]] = []
    logs = plan.out / "logs"
    logs.mkdir(exist_ok=True)
    ctx = Context()
    _init(ctx, ["--ros-args", "--enclave", RUN_ENCLAVE])
    node = _monitor(ctx, plan, progress, stopper)
    executor = make_executor(plan.executor, ctx)
    executor.add_node(node)
    lost: set = set()
    try:
        for p in plan.nodes:
            procs.append((p, _spawn(p, pfile, logs)))
        learner = procs[0][1]
        workers = set(plan.workers)
        live = LiveAddress(logs / "learner.log") if plan.live else None

        def spin() -> None:
            executor.spin_once(timeout_sec=0.1)
            if live is not None:
                live.show()
        operator_console(plan, lambda: node)
        watch = RunWatch(plan, spin, stopper, lambda: _gone_status(procs, logs),  # a lost worker, once
                         during=lambda: _lost_workers(procs[1:], lost, workers, logs, say))  # begun: the others go on
        status = watch.begin(lambda: node) or "finished"
        while status == "finished" and learner.poll() is None and not stopper.stopped:
            spin()
            status = watch() or status
        if status == "finished" and learner.poll() == 0:
            status = watch.end(spin) or status
        if learner.poll() is not None and learner.returncode == 2:
            raise StartError(_last_error(logs / "learner.log"))
        if stopper.stopped:
            status = "interrupted"
        elif status == "finished":
            # stats still on their way are not waited for: mcem run takes missing rows from the checkpoint
            if learner.returncode == 1 and _last_error(logs / "learner.log"):
                status = _last_error(logs / "learner.log")  # it stopped: no progress could be made
            elif learner.returncode != 0:
                status = f"learner exited with code {learner.returncode}; see {logs}/learner.log"
    finally:
        # everything but the recorder first, so that their last messages are recorded
        _stop([pr for p, pr in procs if p.name != "recorder"])
        _stop([pr for p, pr in procs if p.name == "recorder"])
        executor.shutdown()
        node.destroy_node()
        ctx.try_shutdown()
    return status


def _stop(procs: list[subprocess.Popen], timeout: float = 10.0) -> None:
    """SIGTERM the process groups (clean shutdown), SIGKILL those not gone in time."""
    for pr in procs:
        if pr.poll() is None:
            try:
                os.killpg(pr.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + timeout
    for pr in procs:
        try:
            pr.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(pr.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            pr.wait(5)
