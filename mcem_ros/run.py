"""`mcem run`: the whole learning stack for a task, composed in one process or one per node."""
from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import yaml

from .config import RUN_SECTION, coerce, load_config, node_params
from .tasks import get_task, make_policy, parse_blocks, format_blocks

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
}


@dataclass
class NodePlan:
    """One node to start: its name, namespace and parameters."""

    name: str
    namespace: str
    params: Dict[str, Any]


@dataclass
class RunOptions:
    """Everything `mcem run` needs, resolved from the config and the command line."""

    config: Path
    task: str
    iterations: int
    workers: List[str]
    processes: bool
    out: Path
    cfg: Dict[str, Dict[str, Any]]
    record: bool = True
    executor: str = "events"
    quiet: bool = False
    run: Dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_args(cls, args) -> "RunOptions":
        cfg = load_config(args.config)
        learner = cfg.setdefault("learner", dict(cfg.get("_common", {})))
        for item in args.set:
            key, sep, value = item.partition("=")
            node, dot, param = key.partition(".")
            if not sep or not dot:
                raise ValueError(f"--set {item!r}: expected NODE.PARAM=VALUE")
            cfg.setdefault(node, dict(cfg.get("_common", {})))[param] = yaml.safe_load(value)
        if args.algorithm:
            learner["algorithm"] = args.algorithm
        if args.horizon is not None:
            learner["horizon"] = args.horizon
        if args.seed is not None:
            learner["run_seed"] = args.seed
        task = learner.get("task", cfg.get("_common", {}).get("task", "mdp2d"))
        get_task(task)
        run = node_params(cfg, RUN_SECTION)
        iterations = args.iterations if args.iterations is not None else int(run.get("iterations", 15))
        if iterations < 1:
            raise ValueError(f"--iterations must be >= 1, got {iterations}")
        if not 1 <= args.workers <= 64:
            raise ValueError(f"--workers must be in 1..64, got {args.workers}")
        workers = [""] if args.workers == 1 else [f"/w{i}" for i in range(args.workers)]
        out = Path(args.out) if args.out else Path("runs") / f"{task}-{time.strftime('%Y%m%d-%H%M%S')}"
        if out.exists() and any(out.iterdir()) and not (out / "checkpoint.npz").exists():
            raise ValueError(f"--out {out} exists and is not a run folder to resume")
        return cls(Path(args.config), task, iterations, workers, args.processes, out, cfg,
                   record=not args.no_bag, executor=args.executor, quiet=args.quiet, run=run)

    def plan(self) -> List[NodePlan]:
        """The nodes of this run with their final parameters."""
        task = get_task(self.task)
        common = {"task": self.task}
        use_reward_node = bool(self.run.get("reward_node", False))
        sim_name = self.run.get("sim", task.sim)
        learner = dict(common, **node_params(self.cfg, "learner"))
        learner.update(iterations=self.iterations, workers=self.workers,
                       checkpoint=str(self.out / "checkpoint.npz"),
                       policy_subscribers=2 if self.record else 1)
        nodes = [NodePlan("learner", "", learner)]
        for ns in self.workers:
            sim = node_params(self.cfg, sim_name)
            sim.pop("task", None)
            if use_reward_node:
                sim["publish_reward"] = False
            nodes.append(NodePlan(sim_name, ns, sim))
            for extra in self.run.get("extra_nodes", []) or []:
                nodes.append(NodePlan(extra, ns, dict(common, **node_params(self.cfg, extra))))
            nodes.append(NodePlan("controller", ns, dict(common, **node_params(self.cfg, "controller"))))
            if use_reward_node:
                nodes.append(NodePlan("reward", ns, dict(common, **node_params(self.cfg, "reward"))))
        if self.record:
            rec = node_params(self.cfg, "recorder")
            rec.pop("task", None)
            rec.update(bag_dir=str(self.out / "bag"), namespaces=[w for w in self.workers if w] or [""])
            nodes.append(NodePlan("recorder", "", rec))
        for n in nodes:
            n.params = coerce(n.params)
        return nodes


# -- composed: every node on one executor in this process --------------------------------------
def _make_node(plan: NodePlan, context):
    import importlib
    from rclpy.parameter import Parameter
    module, cls = NODE_CLASSES[plan.name]
    klass = getattr(importlib.import_module(module), cls)
    overrides = [Parameter(k, value=v) for k, v in plan.params.items()]
    return klass(namespace=plan.namespace or "/", parameter_overrides=overrides, context=context)


def run_composed(opts: RunOptions, progress) -> str:
    import rclpy
    from rclpy.context import Context
    from .nodes.common import make_executor

    from rclpy.signals import SignalHandlerOptions

    ctx = Context()
    # Ctrl-C is handled here (between spin slices), so the run folder is always written
    rclpy.init(context=ctx, args=[], signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    status = "finished"
    try:
        nodes = [_make_node(p, ctx) for p in opts.plan()]
        learner = nodes[0]
        executor = make_executor(opts.executor, ctx)
        for n in nodes:
            executor.add_node(n)
        learner.on_result = lambda res: progress(_result_row(res))
        from rclpy.logging import LoggingSeverity
        learner.get_logger().set_level(LoggingSeverity.WARN)  # the progress display says it all
        stop = []

        def on_signal(*_):
            stop.append(True)
            if not learner.finished.done():
                learner.finished.set_result(False)  # a busy executor returns only then
        previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            # short slices, so that Ctrl-C is seen between them
            while ctx.ok() and not learner.done and not stop:
                executor.spin_until_future_complete(learner.finished, timeout_sec=0.25)
        except KeyboardInterrupt:
            status = "interrupted"
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        if not learner.done:
            status = "interrupted"
        # let the last events and steps in flight reach the recorder before it closes
        quiet_until = time.monotonic() + 0.5
        while ctx.ok() and time.monotonic() < quiet_until:
            executor.spin_once(timeout_sec=0.05)
        executor.shutdown()
    finally:
        for n in reversed(nodes):
            close = getattr(n, "close", None)
            if close:
                close()
            n.destroy_node()
        ctx.try_shutdown()
    return status


def _result_row(res) -> Dict[str, Any]:
    return dict(iteration=int(res.iteration), episodes=int(res.episodes), reused=int(res.reused),
                dropped=int(res.dropped), mean_return=float(res.mean_return),
                mean_discounted_return=float(res.mean_discounted_return), ess=float(res.ess),
                updated=bool(res.updated), reason=res.reason,
                theta_old=[float(v) for v in res.theta_old], theta=[float(v) for v in res.theta],
                sigma=[float(v) for v in res.sigma])


# -- one OS process per node ---------------------------------------------------------------------
def params_file(plans: List[NodePlan], path: Path) -> Path:
    """A ROS 2 parameter file with each node under its fully qualified name."""
    doc = {}
    for p in plans:
        fq = f"{p.namespace.rstrip('/')}/{p.name}" if p.namespace else f"/{p.name}"
        doc[fq] = {"ros__parameters": p.params}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def run_processes(opts: RunOptions, progress) -> str:
    import rclpy
    from rclpy.context import Context
    from mcem_msgs.msg import IterationStats
    from .nodes.common import QOS_HISTORY, make_executor

    plans = opts.plan()
    pfile = params_file(plans, opts.out / "params.yaml")
    procs: List[Tuple[NodePlan, subprocess.Popen]] = []
    logs = opts.out / "logs"
    logs.mkdir(exist_ok=True)
    ctx = Context()
    rclpy.init(context=ctx, args=[])
    node = rclpy.create_node("mcem_run_monitor", context=ctx)
    rows: List[Dict[str, Any]] = []

    def on_stats(m):
        rows.append(dict(iteration=int(m.iteration), episodes=int(m.episodes), reused=int(m.reused),
                         dropped=int(m.dropped), mean_return=m.mean_return,
                         mean_discounted_return=m.mean_discounted_return, ess=m.ess,
                         updated=m.updated, reason=m.reason, theta_old=list(m.theta_old),
                         theta=list(m.theta), sigma=list(m.sigma)))
        progress(rows[-1])

    node.create_subscription(IterationStats, "stats", on_stats, QOS_HISTORY)
    executor = make_executor(opts.executor, ctx)
    executor.add_node(node)
    status = "finished"
    try:
        for p in plans:
            module = NODE_CLASSES[p.name][0]
            args = [sys.executable, "-m", module, "--ros-args", "--params-file", str(pfile)]
            if p.namespace:
                args += ["-r", f"__ns:={p.namespace}"]
            tag = (p.namespace.strip("/") + "_" if p.namespace else "") + p.name
            log = open(logs / f"{tag}.log", "w")
            procs.append((p, subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT,
                                              start_new_session=True)))
        learner = procs[0][1]
        try:
            while learner.poll() is None:
                executor.spin_once(timeout_sec=0.1)
                dead = [p.name for p, pr in procs[1:] if pr.poll() is not None]
                if dead:
                    raise RuntimeError(f"node process(es) exited early: {dead}; see {logs}")
            end = time.monotonic() + 2.0
            while time.monotonic() < end and len(rows) < opts.iterations:
                executor.spin_once(timeout_sec=0.1)
            if learner.returncode != 0:
                status = f"learner exited with code {learner.returncode}; see {logs}/learner.log"
        except KeyboardInterrupt:
            status = "interrupted"
    finally:
        for p, pr in reversed(procs):
            _stop(pr)
        executor.shutdown()
        node.destroy_node()
        ctx.try_shutdown()
    return status


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """SIGINT the process group (clean shutdown), SIGKILL if it does not exit in time."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGINT)
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
        except ProcessLookupError:
            pass


# -- the run folder -------------------------------------------------------------------------------
class Evaluator:
    """Value of each deterministic theta on the batch model (the config's `mcem_run.evaluation`)."""

    def __init__(self, opts: RunOptions) -> None:
        from .rollout import evaluate
        task = get_task(opts.task)
        lp = node_params(opts.cfg, "learner")
        blocks = parse_blocks(lp.get("features", format_blocks(task.blocks)))
        sim = node_params(opts.cfg, opts.run.get("sim", task.sim))
        kw = {k: sim[k] for k in opts.run.get("model_params", []) if k in sim}
        self.model = task.make_model(**kw)
        self.policy = make_policy(blocks, self.model.obs_dim)
        ev = opts.run.get("evaluation", {}) or {}
        self.runs = int(ev.get("runs", 0))
        self.horizon = int(ev.get("horizon", 300))
        self.gamma = float(ev.get("gamma", lp.get("gamma", task.gamma)))
        self._evaluate = evaluate

    def __call__(self, theta) -> Optional[float]:
        if self.runs <= 0:
            return None
        res = self._evaluate(self.model, self.policy, np.asarray(theta, float), self.runs,
                             self.horizon, self.gamma, seed=12345)
        return res.mean_discounted_return


def write_outputs(opts: RunOptions, rows: List[Dict[str, Any]], theta0_value: Optional[float]) -> None:
    """stats.csv, stats.json, curve.png and theta.yaml in the run folder."""
    out = opts.out
    (out / "stats.json").write_text(json.dumps({"task": opts.task, "config": str(opts.config),
                                                "workers": opts.workers, "value_theta0": theta0_value,
                                                "iterations": rows}, indent=1))
    with open(out / "stats.csv", "w", newline="") as f:
        cols = ["iteration", "episodes", "reused", "dropped", "mean_return",
                "mean_discounted_return", "ess", "value", "updated", "reason", "theta"]
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([r.get(c) if c != "theta" else " ".join(f"{v:.6g}" for v in r["theta"])
                        for c in cols])
    if rows:
        from .bag.offline import theta_yaml
        (out / "theta.yaml").write_text(theta_yaml(rows[-1]["theta"]))
        _plot(out / "curve.png", rows, theta0_value, opts.task)


def _plot(path: Path, rows, theta0_value, task: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    it = [r["iteration"] + 1 for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(it, [r["mean_discounted_return"] for r in rows], "o-", label="mean discounted return (episodes)")
    if rows[0].get("value") is not None:
        ax.plot([0] + it, [theta0_value] + [r["value"] for r in rows], "s-",
                label="value of deterministic theta")
    ax.set_xlabel("iteration")
    ax.set_ylabel("value")
    ax.set_title(f"mcem run: {task}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run_stack(opts: RunOptions) -> int:
    """Run, show progress, write the run folder; returns the exit code."""
    opts.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    evaluator = Evaluator(opts)
    lp = node_params(opts.cfg, "learner")
    theta0 = lp.get("theta0") or list(get_task(opts.task).theta0)
    v0 = evaluator(theta0)
    rows: List[Dict[str, Any]] = []
    bar = None
    if not opts.quiet:
        from tqdm import tqdm
        bar = tqdm(total=opts.iterations, desc=f"mcem {opts.task}", unit="it", file=sys.stderr)
        if v0 is not None:
            bar.write(f"value of theta0 {np.round(theta0, 4).tolist()}: {v0:.4f}")

    def progress(row):
        row["value"] = evaluator(row["theta"])
        rows.append(row)
        if bar is not None:
            bar.update(1)
            val = f" value {row['value']:.4f}" if row["value"] is not None else ""
            bar.write(f"iteration {row['iteration']}: return {row['mean_return']:.4g} discounted "
                      f"{row['mean_discounted_return']:.4g} ESS {row['ess']:.1f}{val} theta "
                      f"{np.round(row['theta'], 4).tolist()}")

    try:
        if opts.processes:
            status = run_processes(opts, progress)
        else:
            status = run_composed(opts, progress)
    finally:
        if bar is not None:
            bar.close()
        write_outputs(opts, rows, v0)
    print(f"{status}: {len(rows)} iteration(s); run folder {opts.out}", file=sys.stderr)
    return 0 if status in ("finished", "interrupted") else 1
