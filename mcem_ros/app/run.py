"""`mcem run`: the life cycle of a run.

Its plan (which nodes, with which parameters) is :mod:`mcem_ros.app.plan`; the launch (composed
or one process per node) is :mod:`mcem_ros.app.launch`; the run folder's files are
:mod:`mcem_ros.app.runfolder`. Everything a user can get wrong is checked before anything is
created, and a start that fails leaves no run folder behind.

With ``--driver external`` (``mcem_run.driver: external``) no simulator is started: the robot's
own driver provides ``state``, ``reset`` and ``reward`` (under the names of ``mcem_run.remap``,
in each worker's namespace), and the run waits for it before it begins.
"""
from __future__ import annotations

import inspect
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from mcem_ros.app import runfolder
from mcem_ros.app.launch import StartError, Stopper, params_file, run_composed, run_processes  # noqa: F401
from mcem_ros.app.plan import (  # noqa: F401  (what callers of mcem_ros.app.run use)
    TOPICS_NODE,
    NodePlan,
    RunArgs,
    RunPlan,
    check_total,
    fq_name,
    topics_params,
)
from mcem_ros.bag.reader import open_bag, split_topic
from mcem_ros.control.contract import resume_advice, write_failure_line
from mcem_ros.core.checks import check_float, check_int
from mcem_ros.core.config import (
    RUN_SECTION,
    ConfigError,
    node_params,
)
from mcem_ros.learning.rollout import evaluate
from mcem_ros.learning.settings import learner_settings
from mcem_ros.learning.tasks import get_task, make_policy, task_of
from mcem_ros.nodes.security import check_security

#: exit codes of an interrupted run: 128 + the signal
EXIT_SIGNAL = {2: 130, 15: 143}


class Evaluator:
    """Value of each deterministic theta on the batch model (the config's `mcem_run.evaluation`)."""

    def __init__(self, plan: RunPlan) -> None:
        assert plan.robot is not None, "RunPlan.checked validates the robot first"
        lp = node_params(plan.cfg, "learner")
        base = get_task(plan.task)
        sim = node_params(plan.cfg, plan.run.get("sim", base.sim)) if base.sim else lp
        task = task_of(plan.task, sim)
        self.model: Any = None
        if task.has_model:  # without a model (a robot of your own) there is no value
            names = plan.run.get("model_params") or []
            where = f"{RUN_SECTION}.model_params"
            try:  # the simulator section's values of them (the others keep the model's defaults)
                self.model = task.make_model(**{k: sim[k] for k in names if k in sim})
            except TypeError as exc:
                raise ConfigError(f"{where} = {names}: the model of task '{task.name}' does not take "
                                  f"them ({exc})") from None
            takes = [p for p in inspect.signature(type(self.model).__init__).parameters if p != "self"]
            for k in names:  # one the section does not set must at least be the model's
                if k not in sim and k not in takes:
                    raise ConfigError(f"{where} entry {k!r} is not a parameter of the model of task "
                                      f"'{task.name}' (allowed: {', '.join(takes)})")
        self.policy = make_policy(plan.robot.blocks, plan.robot.obs_dim)
        self.theta0 = plan.robot.theta0
        ev = plan.run.get("evaluation", {}) or {}
        where = f"{RUN_SECTION}.evaluation"
        runs = check_int(f"{where}.runs", ev.get("runs", 0), 0)
        self.runs = runs if self.model is not None else 0  # no batch model: no value
        self.horizon = check_int(f"{where}.horizon", ev.get("horizon", 300), 1)
        self.gamma = check_float(f"{where}.gamma", ev.get("gamma", lp.get("gamma", task.gamma)), 0.0, 1.0)
        self._evaluate = evaluate

    def __call__(self, theta: Any) -> float | None:
        if self.runs <= 0 or self.model is None:
            return None
        res = self._evaluate(self.model, self.policy, np.asarray(theta, float), self.runs,
                             self.horizon, self.gamma, seed=12345)
        return float(res.mean_discounted_return)


def learning_summary(plan: RunPlan) -> str:
    """One line: the algorithm, how eps is drawn and how sigma is chosen and adapted."""
    lp = node_params(plan.cfg, "learner")
    task = task_of(plan.task, lp)
    if lp.get("algorithm") == "cma":
        return ("algorithm cma: CMA-ES over theta with deterministic episodes; its bags are "
                "recorded, but cannot be reweighted for MCEM or `mcem offline`")
    v = learner_settings(lp, task).values
    algo = f"PoWER (H = {v['horizon']})" if v["algorithm"] == "power" else f"MCEM (delta = {v['delta']:g})"
    eps = {"episode": "held per episode", "mirrored": "held per episode, in mirrored pairs"}.get(
        v["exploration"], "fresh every step (eq 17)")
    sigma = (f"sigma = {v['sigma']}" if v["sigma"] else
             f"sigma = {v['sigma_relative']:g} x |theta0|")
    adapt = ("fixed" if v["sigma_adaptation"] == "none" else
             f"adapted by '{v['sigma_adaptation']}' within {v['sigma_bounds']} x sigma0")
    reuse = (f"reusing {v['reuse_iterations']} past iteration(s) ({v['importance']} weights)"
             if v["reuse_iterations"] else "no reuse")
    return f"{algo}: exploration {eps}; {sigma}, {adapt}; {reuse}"


#: seconds between redraws of curve.png while a run goes on (drawing takes tens of ms, spent in
#: the thread that spins the composed nodes)
PLOT_EVERY = 5.0


class _Progress:
    """Per iteration: the value of theta, one line of output, and the run folder rewritten
    (curve.png at most every PLOT_EVERY seconds, and by :meth:`plot` at the end)."""

    def __init__(self, plan: RunPlan, evaluator: Evaluator, rows: list[dict[str, Any]],
                 meta: dict[str, Any], bar: Any) -> None:
        self.plan, self.evaluator, self.rows, self.meta, self.bar = plan, evaluator, rows, meta, bar
        self.on_first: Callable[[], None] | None = None
        self.plotted_at = -math.inf
        self.seen = {r["iteration"] for r in rows}  #: iterations with a row (never one twice)

    def plot(self) -> None:
        """Redraw curve.png from every row so far."""
        runfolder.plot_curve(self.plan.out / "curve.png", self.rows, self.meta["value_theta0"],
                             self.plan.task)
        self.plotted_at = time.monotonic()

    def __call__(self, row: dict[str, Any]) -> None:
        if self.on_first is not None:
            self.on_first()
        if row["iteration"] in self.seen:
            return
        self.seen.add(row["iteration"])
        if self.evaluator.runs > 0:  # no batch model or no evaluation: no value column
            row["value"] = self.evaluator(row["theta"])
        self.rows.append(row)
        runfolder.write_stats(self.plan.out, self.meta, self.rows)
        runfolder.write_theta(self.plan.out, self.rows)
        if time.monotonic() - self.plotted_at >= PLOT_EVERY:
            self.plot()
        if self.bar is not None:
            self.bar.update(1)
            val = f" value {row['value']:.4f}" if row.get("value") is not None else ""
            nat = row.get("mean_native_return")  # the task's own return, when reward_transform maps it
            native = f" (native {nat:.4g})" if nat is not None and abs(nat - row["mean_return"]) > 1e-9 else ""
            self.bar.write(f"iteration {row['iteration']}: return {row['mean_return']:.4g}{native} discounted "
                           f"{row['mean_discounted_return']:.4g} ESS {row['ess']:.1f}{val} theta "
                           f"{np.round(row['theta'], 4).tolist()}"
                           + (" (clipped to theta_bounds / max_theta_step)" if row.get("clipped") else ""))


def run_stack(plan: RunPlan) -> int:
    """Run, show progress, keep the run folder current; returns the exit code.

    Everything is checked before the first file or folder is created; the run folder is held
    (run.lock) for the run's life. A start that fails before anything was learned or recorded
    (StartError: a node refused its parameters) undoes what it created: a new run leaves
    nothing, a resume leaves the run as it was.
    """
    check_security()  # ROS_SECURITY_ENABLE=true without DDS Security: one line, nothing created
    evaluator = Evaluator(plan)  # bad features, theta0 or evaluation settings
    value0 = None if plan.resume else evaluator(evaluator.theta0)
    check_writable(plan)
    lock = runfolder.RunLock.take(plan.out, "--resume" if plan.resume else "--out")
    start = runfolder.StartRecord(plan.out, lock)
    try:
        try:
            done, results = plan.done_before, plan.results
            if plan.resume:  # another start may have gone on since the plan was made
                done, results = runfolder.checkpoint_results(plan.out)
                check_total(plan.out, plan.iterations, done)
            elif runfolder.is_run_folder(plan.out):
                raise ConfigError(f"--out {plan.out} holds a run already; continue it with "
                                  f"`mcem run --resume {plan.out}`, or choose another --out")
        except BaseException:
            start.undo([])
            raise
        segment = runfolder.next_segment(plan.bag_root) if plan.record else None
        return _run_locked(plan.starting(segment, done, results), evaluator, value0, start)
    finally:
        lock.release()


def check_writable(plan: RunPlan) -> None:
    """ConfigError unless the run folder and (when recording) the bag folder can be created."""
    for flag, path in (("--out", plan.out), ("--bags", plan.bag_root if plan.record else None)):
        if path is None:
            continue
        base = path.absolute()
        while not base.exists():
            base = base.parent
        if not os.access(base, os.W_OK | os.X_OK):
            raise ConfigError(f"{flag} {path}: {base} is not writable (read-only file system or "
                              f"no permission); choose another {flag}")


def _holds_episodes(segment: Path | None) -> bool:
    """True when the bag segment recorded any step of an episode (that is data to keep)."""
    if segment is None or not segment.exists():
        return False
    try:
        bag = open_bag(segment)
    except ValueError:  # no message, or no bag at all
        return False
    return any(split_topic(t)[1] == "steps" and i.count for t, i in bag.topics.items())


def _rows_of_checkpoint(plan: RunPlan, rows: list[dict[str, Any]], status: str, evaluator: Evaluator) -> str:
    """The checkpoint is the truth: rows whose stats never reached this process (a --processes
    run's last stats, a signal as the last iteration finished) come from it. The status: a run
    interrupted once its checkpoint held every iteration is complete."""
    held, results = runfolder.checkpoint_results(plan.out)
    if held > len(rows):
        rows[:] = runfolder.resumed_rows(rows, held, results, evaluator)
        runfolder.write_theta(plan.out, rows)
    return "finished" if status == "interrupted" and held >= plan.iterations else status


def _run_locked(plan: RunPlan, evaluator: Evaluator, value0: float | None,
                start: runfolder.StartRecord) -> int:
    os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    old = runfolder.read_stats(plan.out)
    rows = list(old.get("iterations", []))
    if plan.resume:  # the checkpoint is the truth: one row per iteration it holds
        rows = runfolder.resumed_rows(rows, plan.done_before, plan.results, evaluator)
    meta: dict[str, Any] = {"task": plan.task, "config": str(plan.config), "run_id": plan.run_id,
                            "workers": plan.workers}
    meta["value_theta0"] = old.get("value_theta0") if plan.resume else value0
    segs = runfolder.run_segments(plan.bag_root, plan.previous_segments) if plan.record or plan.resume else []
    if plan.segment is not None:
        segs.append(plan.segment)
    runfolder.write_run(plan.out, {
        "run_id": plan.run_id, "task": plan.task, "config": str(plan.config), "cfg": plan.cfg,
        "sets": plan.sets, "iterations": plan.iterations, "workers": plan.workers,
        "bags": str(plan.bags), "bag_folder": str(plan.bag_root.resolve()),
        "segments": [str(s.resolve()) for s in segs]})
    if plan.record:
        start.made_folders(plan.bag_root)
        runfolder.link_bags(plan.out, plan.bag_root)
    progress = _Progress(plan, evaluator, rows, meta, None)

    def started() -> None:
        """All nodes are up: the progress display starts."""
        if plan.quiet or progress.bar is not None:
            return
        bar = tqdm(total=plan.iterations, initial=len(rows), desc=f"mcem {plan.task}", unit="it",
                   file=sys.stderr)
        what = "resumed" if plan.resume else "started"
        bar.write(f"run {plan.run_id} {what}: {plan.out}" +
                  (f", bag {plan.segment}" if plan.segment else ", no bag"))
        bar.write(learning_summary(plan))
        bar.write(f"learner and controllers: {plan.box.describe()}")
        if meta["value_theta0"] is not None and not plan.resume:
            bar.write(f"value of theta0 {np.round(evaluator.theta0, 4).tolist()}: "
                      f"{meta['value_theta0']:.4f}")
        progress.bar = bar

    n_before = len(rows)
    try:
        with Stopper() as stopper:
            stopper.on_started = progress.on_first = started
            launch = run_processes if plan.processes else run_composed
            status = launch(plan, progress, stopper)
            signum = stopper.signum
    except BaseException:
        # a start that failed before anything was learned or recorded undoes what it created
        if len(rows) == n_before and not _holds_episodes(plan.segment):
            start.undo(also=[plan.segment] if plan.segment is not None else [])
        raise
    finally:
        if progress.bar is not None:
            progress.bar.close()
    if status in ("finished", "interrupted"):
        status = _rows_of_checkpoint(plan, rows, status, evaluator)
    try:
        runfolder.write_stats(plan.out, meta, rows)
        if len(rows) > n_before:
            progress.plot()
    except OSError as exc:  # e.g. the disk is full: the files of every iteration before are kept
        status = status if status not in ("finished", "interrupted") else write_failure_line(exc, str(plan.out))
    done = f"{len(rows)} iteration(s) ({len(rows) - n_before} in this start)"
    if status in ("finished", "interrupted"):
        print(f"{status}: {done}; run folder {plan.out}" + (f"; continue with `mcem run --resume {plan.out}`"
                                                             if status == "interrupted" else ""), file=sys.stderr)
    else:  # one line: what went wrong, what is kept, how to go on
        print(f"{status}; {done} kept in {plan.out}; {resume_advice(status, str(plan.out))}", file=sys.stderr)
    best = runfolder.checkpoint_best(plan.out)
    if best is not None and rows:
        print(runfolder.deploy_line(best, rows, meta["value_theta0"]), file=sys.stderr)
    if status == "finished":
        return 0
    if status == "interrupted":
        return EXIT_SIGNAL.get(int(signum or 2), 130)
    return 1
