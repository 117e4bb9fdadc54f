"""`mcem run`: the plan of a run (which nodes, with which parameters) and its life cycle.

The launch (composed or one process per node) is :mod:`mcem_ros.app.launch`; the run folder's files
are :mod:`mcem_ros.app.runfolder`. Everything a user can get wrong is checked before anything is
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mcem_ros.app import runfolder
from mcem_ros.app.launch import StartError, Stopper, fq_name, params_file, run_composed, run_processes  # noqa: F401
from mcem_ros.control.preflight import Need
from mcem_ros.control.topics import controller_reset_timeout, topics_needs
from mcem_ros.core.checks import check_float, check_int, check_theta
from mcem_ros.core.config import (
    EXTRA_NODES,
    RUN_SECTION,
    ConfigError,
    coerce,
    flatten,
    load_config,
    node_params,
    set_param,
)
from mcem_ros.core.names import check_remap, driver_name, namespace, namespaces, remap_rules, remap_type_clash
from mcem_ros.core.runscope import new_run_id
from mcem_ros.learning.bounds import ThetaBounds
from mcem_ros.learning.robot import RobotSpec, robot_spec
from mcem_ros.learning.tasks import CUSTOM, format_blocks, get_task, make_policy, task_of

#: what a resumed run may change; everything else is the run's own
RESUME_FLAGS = ("iterations", "workers", "ns", "processes", "executor", "quiet", "no_bag", "bags", "live")
#: what mcem_run.driver may be, and the config-only driver's node
TOPICS, TOPICS_NODE = "topics", "topics_driver"
DRIVERS = ("sim", "external", TOPICS)
#: node parameters that hold a theta (the learner's start, the controller's deployed one)
THETA_PARAMETERS = ("theta0", "theta")
#: exit codes of an interrupted run: 128 + the signal
EXIT_SIGNAL = {2: 130, 15: 143}
#: node parameters `mcem run` sets itself (every node also gets the run's run_id and task), and
#: where the user chooses them instead
RUN_SETS = {"learner": {"iterations": "use --iterations", "workers": "use --workers or mcem_run.workers",
                        "checkpoint": "OUT/checkpoint.npz: use --out", "live": "use --live",
                        "policy_subscribers": "one per run"},
            "recorder": {"bag_dir": "use --bags", "namespaces": "the workers': use --workers",
                         "learner": "the run's learner node"},
            "controller": {"learner": "the run's learner node"}}
#: list settings whose empty value means "the default" (ROS cannot type an empty list: left out)
EMPTY_IS_DEFAULT = ("theta0", "sigma", "theta_bounds", "max_theta_step")


@dataclass
class NodePlan:
    """One node to start: its name, namespace and parameters."""

    name: str
    namespace: str
    params: dict[str, Any]
    remaps: list[str] = field(default_factory=list)  #: ROS remap rules 'from:=to'


@dataclass
class RunOptions:
    """Everything `mcem run` needs, resolved from the config and the command line."""

    config: Path
    task: str
    iterations: int
    workers: list[str]
    processes: bool
    out: Path
    cfg: dict[str, dict[str, Any]]
    record: bool = True
    executor: str = "events"
    quiet: bool = False
    run: dict[str, Any] = field(default_factory=dict)
    run_id: str = ""
    bags: Path = Path("bags")
    resume: bool = False
    sets: list[str] = field(default_factory=list)
    done_before: int = 0  #: iterations the run's checkpoint holds (a resume goes on from there)
    results: list[Any] | None = None  #: their results, as the checkpoint keeps them
    segment: Path | None = None  #: the bag segment this start records into
    live: str = ""  #: [HOST:]PORT of the learner's live view ('' = off)
    driver: str = "sim"  #: 'sim' (the task's simulator), 'external' (the robot's driver) or 'topics
    #: (the robot's standard topics through the config-only driver, section topics_driver)
    remap: dict[str, str] = field(default_factory=dict)  #: contract name -> the driver's name
    driver_timeout: float = 60.0  #: external: how long to wait for the driver [s]
    robot: RobotSpec | None = None  #: the validated robot fields of the config
    bag_folder: Path | None = None  #: a resumed run's bag folder (None: from bags, out, run id)
    previous_segments: list[str] = field(default_factory=list)  #: run.json's segments (a resume)

    @classmethod
    def from_args(cls, args: Any) -> RunOptions:
        resume = getattr(args, "resume", None)
        bags = Path(getattr(args, "bags", None) or "bags")
        if resume:
            return cls._resumed(args, Path(resume), bags)
        if not args.config:
            raise ConfigError("a config file is required (or --resume RUN)")
        cfg = load_config(args.config)
        learner = cfg.setdefault("learner", dict(cfg.get("_common", {})))
        for item in args.set:
            set_param(cfg, item)
        if args.algorithm:
            learner["algorithm"] = args.algorithm
        if args.horizon is not None:
            learner["horizon"] = args.horizon
        if args.seed is not None:
            learner["run_seed"] = args.seed
        if getattr(args, "driver", None):  # kept in run.json's config, so that resume knows it
            cfg.setdefault(RUN_SECTION, dict(cfg.get("_common", {})))["driver"] = args.driver
        task = learner.get("task", cfg.get("_common", {}).get("task", CUSTOM))
        try:
            get_task(task)
        except ValueError as exc:
            raise ConfigError(f"learner.{exc}") from None
        run = node_params(cfg, RUN_SECTION)
        iterations = args.iterations if args.iterations is not None else int(run.get("iterations", 15))
        out = Path(args.out) if args.out else Path("runs") / f"{task}-{time.strftime('%Y%m%d-%H%M%S')}"
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out} is a file, not a run folder")
        if (out / runfolder.LOCK_FILE).exists():  # another start holds it: say so, not "not empty"
            runfolder.RunLock.take(out, "--out").release()
        if out.exists() and runfolder.is_run_folder(out):
            raise ConfigError(f"--out {out} holds a run already; continue it with "
                              f"`mcem run --resume {out}`, or choose another --out")
        if out.exists() and any(out.iterdir()):
            raise ConfigError(f"--out {out} exists and is not empty")
        workers = _workers(args.workers, getattr(args, "ns", None), run.get("workers"))
        opts = cls(Path(args.config), task, iterations, workers, args.processes, out,
                   cfg, record=not args.no_bag, executor=args.executor, quiet=args.quiet, run=run,
                   run_id=new_run_id(), bags=bags, sets=list(args.set),
                   live=getattr(args, "live", None) or "")
        opts.check()
        opts.check_sections()
        return opts

    @classmethod
    def _resumed(cls, args: Any, out: Path, bags: Path) -> RunOptions:
        changed = [f"--{k}" for k in ("algorithm", "horizon", "seed", "driver") if getattr(args, k, None) is not None]
        if args.set:
            changed.append("--set")
        if args.config:
            changed.append("CONFIG")
        if getattr(args, "out", None):
            changed.append("--out")
        if changed:
            raise ConfigError(f"--resume {out}: {', '.join(changed)} cannot change a run; it "
                              f"continues with its own settings (allowed: --iterations, --workers, "
                              f"--processes, --executor, --bags, --no-bag, --quiet)")
        doc = runfolder.read_run(out)
        runfolder.check_checkpoint_kept(out)
        cfg = doc["cfg"]
        run = node_params(cfg, RUN_SECTION)
        done, results = runfolder.checkpoint_results(out)
        iterations = args.iterations if args.iterations is not None else int(doc["iterations"])
        check_total(out, iterations, done)
        ns = getattr(args, "ns", None)
        workers = (_workers(args.workers, ns, None) if args.workers is not None or ns is not None
                   else namespaces(f"--resume {out}: {runfolder.RUN_FILE} workers", doc.get("workers", [])))
        opts = cls(Path(doc["config"]), doc["task"], iterations, workers, args.processes, out, cfg,
                   record=not args.no_bag, executor=args.executor, quiet=args.quiet, run=run,
                   run_id=doc["run_id"], bags=Path(doc.get("bags", bags)) if not getattr(args, "bags", None)
                   else bags, resume=True, sets=list(doc.get("sets", [])), done_before=done,
                   results=results, live=getattr(args, "live", None) or "")
        if not getattr(args, "bags", None):  # the run's own bag folder, also after a move
            opts.bag_folder = runfolder.resumed_bag_root(out, doc)
        segs = doc.get("segments")
        opts.previous_segments = [s for s in segs if isinstance(s, str)] if isinstance(segs, list) else []
        opts.check()
        return opts

    def check(self) -> None:
        """Values the nodes would only see later; the robot's fields; the driver's settings."""
        if self.live:
            from mcem_ros.nodes.live import parse_address
            try:
                parse_address(self.live)
            except ValueError as exc:
                raise ConfigError(str(exc).replace("parameter 'live'", "--live")) from None
        if self.iterations < 1:
            raise ConfigError(f"--iterations must be >= 1, got {self.iterations}")
        if self.bags.exists() and not self.bags.is_dir():
            raise ConfigError(f"--bags {self.bags} is a file, not a folder")
        if node_params(self.cfg, "learner").get("wait_recorded") is True and not self.record:
            raise ConfigError("learner.wait_recorded = true needs the recorder: drop --no-bag "
                              "(or set learner.wait_recorded=false)")
        task = task_of(self.task, node_params(self.cfg, "learner"))
        self.robot = robot_spec({s: node_params(self.cfg, s) for s in ("learner", "controller")}, task)
        self.driver = str(self.run.get("driver", "sim"))
        if self.driver not in DRIVERS:
            raise ConfigError(f"mcem_run.driver = {self.driver!r}: allowed {', '.join(map(repr, DRIVERS))}")
        if self.driver == TOPICS:
            self._check_topics_driver()
        if self.driver == "sim" and not task.sim:
            raise ConfigError(f"task '{task.name}' has no simulator: start your robot's driver and run "
                              f"`mcem run CONFIG --driver external` (or set mcem_run.driver: external)")
        if self.run.get("reward_node") and not task.has_model:
            raise ConfigError(f"mcem_run.reward_node: task '{task.name}' has no reward function; the "
                              f"driver publishes `reward` (docs/robot.md)")
        self.remap = check_remap("mcem_run.remap", self.run.get("remap") or {}, len(self.workers))
        clash = remap_type_clash("mcem_run.remap", self.remap, self.workers)
        if clash:
            raise ConfigError(clash)
        t = self.run.get("driver_timeout", 60.0)
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 < t <= 86400:
            raise ConfigError(f"mcem_run.driver_timeout = {t!r}: must be a number of seconds in (0, 86400]")
        self.driver_timeout = float(t)
        self.theta_bounds()
        for n in self.plan():  # the parameter files never get a non-finite theta
            for key in THETA_PARAMETERS:
                if isinstance(n.params.get(key), list) and n.params[key]:
                    check_theta(f"{n.name}.{key}", n.params[key])

    def _check_topics_driver(self) -> None:
        """The config-only driver's section is there, and the controller acts on a wall timer."""
        if TOPICS_NODE not in self.cfg:
            raise ConfigError(f"config {self.config}: mcem_run.driver is 'topics', but there is no "
                              f"'{TOPICS_NODE}' section (the robot's topics; see "
                              f"config/ros2_control_cartpole.yaml)")
        mode = node_params(self.cfg, "controller").get("mode", "lockstep")
        if mode != "realtime":
            raise ConfigError(f"controller.mode = {mode!r}: with mcem_run.driver 'topics' the robot runs "
                              f"on its own clock: set controller.mode: realtime (and rate_hz)")

    def started(self) -> list[str]:
        """The names of the nodes this run starts (in each worker, and once)."""
        sim = ([str(self.run.get("sim", get_task(self.task).sim))] if self.driver == "sim" else
               [TOPICS_NODE] if self.driver == TOPICS else [])
        return (["learner", *sim, *(self.run.get("extra_nodes") or []), "controller"]
                + (["reward"] if self.run.get("reward_node") else [])
                + (["recorder"] if self.record else []))

    def check_sections(self) -> None:
        """ConfigError for a --set of a node the run does not start, a section of a node it could
        not start, or a parameter that `mcem run` sets itself (a new run's; a resume keeps its own)."""
        started = self.started()
        set_nodes = {i.partition("=")[0].partition(".")[0]: i for i in self.sets}
        set_keys = {i.partition("=")[0]: i for i in self.sets}
        for node, item in set_nodes.items():
            if node != RUN_SECTION and node not in started:
                raise ConfigError(f"--set {item!r}: this run does not start {node} (it starts "
                                  f"{', '.join(started)})")
        optional = {"recorder", "reward", TOPICS_NODE, *EXTRA_NODES,
                    str(self.run.get("sim", get_task(self.task).sim))}
        common = self.cfg.get("_common", {})
        for node, params in self.cfg.items():
            if node in ("_common", RUN_SECTION):
                continue
            if node not in started and node not in optional:
                raise ConfigError(f"config {self.config}: section '{node}' is for a node this run "
                                  f"does not start (it starts {', '.join(started)})")
            own = {k for k, v in params.items() if k not in common or common[k] != v}
            owned = dict(RUN_SETS.get(node, {}), run_id="each run has its own")
            for k in sorted(own | ({"run_id"} & set(common))):
                where = set_keys.get(f"{node}.{k}")
                where = f"--set {where!r}" if where else f"config {self.config}: {node}.{k} = {params[k]!r}"
                if k in owned:
                    raise ConfigError(f"{where}: `mcem run` sets {node}.{k} itself ({owned[k]})")
                if k == "task" and params[k] != self.task and node != "learner":
                    raise ConfigError(f"{where}: `mcem run` gives every node the run's task "
                                      f"({self.task!r}); set the task under '/**' or learner.task")

    def theta_bounds(self) -> ThetaBounds:
        """The run's theta_bounds / max_theta_step, which the learner and every controller get:
        the config's value (the controller's or the learner's section; they may not differ),
        else the default box from the learner's theta0 and sigma0. ConfigError naming the field."""
        from mcem_ros.learning.settings import BOUND_KEYS, box_settings, shared_box
        lp, cp = node_params(self.cfg, "learner"), node_params(self.cfg, "controller")
        task = task_of(self.task, lp)
        try:
            given = shared_box(lp, cp)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        where = "controller" if any(cp.get(k) is not None for k in BOUND_KEYS) else "learner"
        try:  # only the settings the box depends on (the nodes report any other themselves)
            st = box_settings({**lp, **given}, task)
            th = np.asarray(st.values["theta0"], dtype=float)
            bounds = st.bounds(th.size, th)
            problem = bounds.check_start(th, st.initial_sigma(th))
        except ValueError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        if problem:
            raise ConfigError(f"{where}: {problem}")
        epi = lp.get("episodes_per_iteration", st.values["episodes_per_iteration"])
        if bounds.max_step is not None and isinstance(epi, int) and len(self.workers) > epi:
            raise ConfigError(f"{where}.max_theta_step with {len(self.workers)} workers and "
                              f"episodes_per_iteration = {epi}: a worker that misses an iteration "
                              f"would see a larger step; use at most {epi} workers")
        return bounds

    @property
    def bag_root(self) -> Path:
        if self.bag_folder is not None:
            return self.bag_folder
        return runfolder.bag_root(self.bags, self.out, self.run_id)

    def plan(self) -> list[NodePlan]:
        """The nodes of this run with their final parameters."""
        task = get_task(self.task)
        assert self.robot is not None, "check() validates the robot first"
        common = {"task": self.task, "run_id": self.run_id}
        b = self.theta_bounds()
        # one value for the learner and every controller (an empty list is left out: typeless)
        box = {"theta_bounds": b.pairs(), **({"max_theta_step": b.steps()} if b.max_step is not None else {})}
        use_reward_node = bool(self.run.get("reward_node", False))
        sim_name = self.run.get("sim", task.sim)
        # learner and controller share the state's length and the features (given once)
        shape = {"obs_dim": self.robot.obs_dim, "features": format_blocks(self.robot.blocks)}
        learner = {**node_params(self.cfg, "learner"), **common, **box, **shape}
        learner.update(iterations=self.iterations, workers=self.workers,
                       checkpoint=str(self.out / "checkpoint.npz"),
                       policy_subscribers=1)
        learner.setdefault("wait_recorded", self.record)  # an update uses only what the bag holds
        if self.driver == "external":  # a driver that goes away mid-run: the run stops, it does not hang
            learner.setdefault("link_timeout", self.driver_timeout + 10.0)
        if self.live:
            learner["live"] = self.live
        nodes = [NodePlan("learner", "", learner)]
        # controllers and the recorder follow only this node's assignments (control.source)
        ours = {"learner": fq_name(nodes[0])}
        for ns in self.workers:
            if self.driver == "sim":
                sim = dict(self._params(sim_name), **common)
                if use_reward_node:
                    sim["publish_reward"] = False
                nodes.append(NodePlan(sim_name, ns, sim))
            elif self.driver == TOPICS:
                nodes.append(NodePlan(TOPICS_NODE, ns, self._topics_params(common)))
            for extra in self.run.get("extra_nodes", []) or []:
                nodes.append(NodePlan(extra, ns, dict(self._params(extra), **common)))
            nodes.append(NodePlan("controller", ns, {**self._controller_params(), **common, **box, **shape,
                                                     **ours}))
            if use_reward_node:
                nodes.append(NodePlan("reward", ns, dict(self._params("reward"), **common)))
        if self.record:
            rec = dict(self._params("recorder"), **common, **ours)
            segment = self.segment or runfolder.next_segment(self.bag_root)
            rec.update(bag_dir=str(segment), namespaces=[w for w in self.workers if w] or [""])
            nodes.append(NodePlan("recorder", "", rec))
        rules = remap_rules(self.remap, self.workers)
        for n in nodes:
            n.params = {k: v for k, v in coerce(n.params).items()
                        if not (k in EMPTY_IS_DEFAULT and v == [])}
            n.remaps = list(rules)
        return nodes

    def _controller_params(self) -> dict[str, Any]:
        """The controller's section; with the config-only driver, a reset deadline that covers the
        driver's own reset (an operator's: an hour) unless the section sets one."""
        params = node_params(self.cfg, "controller")
        if self.driver == TOPICS and "reset_timeout" not in params:
            params["reset_timeout"] = controller_reset_timeout(flatten(node_params(self.cfg, TOPICS_NODE)))
        return params

    def _topics_params(self, common: dict[str, Any]) -> dict[str, Any]:
        assert self.robot is not None, "check() validates the robot first"
        return dict(topics_params(self.cfg, len(self.robot.blocks)), **common)

    def _params(self, node: str) -> dict[str, Any]:
        """A node's section without the state's shape (obs_dim, features under '/**'), which
        only the learner and the controller take."""
        return {k: v for k, v in node_params(self.cfg, node).items() if k not in ("obs_dim", "features")}

    def driver_names(self, ns: str) -> dict[str, str]:
        """The absolute names the driver of worker ``ns`` uses: contract key -> name (reward
        only when the driver publishes it)."""
        keys = ("state", "command", "reset") + (() if self.run.get("reward_node") else ("reward",))
        return {k: driver_name(k, ns, self.remap) for k in keys}

    def stack_qos(self) -> dict[str, Any]:
        """The QoS the run's nodes use on each topic of the driver (contract key -> Qos)."""
        from mcem_ros.nodes.common import QOS_RELIABLE, QOS_STEPS, qos_values, state_qos
        kind = str(node_params(self.cfg, "controller").get("state_qos", "reliable"))
        out = {"state": qos_values(state_qos(kind)), "command": qos_values(QOS_RELIABLE)}
        if not self.run.get("reward_node"):
            out["reward"] = qos_values(QOS_STEPS)
        return out

    def driver_needs(self) -> list[Need]:
        """What the external driver of each worker must provide before the run can begin: its
        `state` (or the estimator's sensor topics), `reset`, its subscription of `command`, and
        `reward` unless the reward node runs."""
        extra = self.run.get("extra_nodes", []) or []
        states = ("imu", "joint_states") if "tilt_estimator" in extra else ("state",)
        needs: list[Need] = []
        if self.driver == TOPICS:
            return [need for ns in self.workers for need in topics_needs(flatten(self._params(TOPICS_NODE)), ns)]
        for ns in self.workers:
            name = lambda key: driver_name(key, ns, self.remap)  # noqa: E731
            needs += [Need("publisher", name(k)) for k in states]
            needs += [Need("service", name("reset")), Need("subscription", name("command"))]
            if not self.run.get("reward_node"):
                needs.append(Need("publisher", name("reward")))
        return needs


def topics_params(cfg: dict[str, dict[str, Any]], outputs: int) -> dict[str, Any]:
    """The config-only driver's parameters: its section (nested keys as dotted names, without the
    state's shape), the number of outputs, and the controller's command limits and rate."""
    # an empty list is left out (ROS cannot type it): the driver's default, or its own line
    params = {k: v for k, v in flatten(node_params(cfg, TOPICS_NODE)).items()
              if k not in ("obs_dim", "features") and v != []}
    params.setdefault("command.size", outputs)
    cp = node_params(cfg, "controller")
    for key in ("u_low", "u_high", "safe_command", "rate_hz"):
        if key in cp:
            params.setdefault(key, cp[key])
    return coerce(params)


def _workers(value: Any, ns: str | None, configured: Any) -> list[str]:
    """The worker namespaces: ``--workers`` (a count K: /w0../wK-1, or a comma-separated list),
    ``--ns`` (one worker's namespace), else ``mcem_run.workers`` (a list), else one worker."""
    if ns is not None:
        if value is not None and str(value) != "1":
            raise ConfigError(f"--ns {ns} names one worker's namespace; for several use "
                              f"--workers /robot1,/robot2 (got --workers {value})")
        return [namespace("--ns", ns)]
    if value is None:
        if configured is not None:
            return namespaces("mcem_run.workers", configured)
        value = 1
    text = str(value).strip()
    if text.lstrip("-").isdigit():
        k = int(text)
        if not 1 <= k <= 64:
            raise ConfigError(f"--workers must be in 1..64, got {k}")
        return [""] if k == 1 else [f"/w{i}" for i in range(k)]
    names = [w.strip() for w in text.split(",") if w.strip()]
    if not names or not all(w.startswith("/") for w in names):
        raise ConfigError(f"--workers {value}: expected a count in 1..64 or namespaces such as /robot1,/robot2")
    return namespaces("--workers", names)


class Evaluator:
    """Value of each deterministic theta on the batch model (the config's `mcem_run.evaluation`)."""

    def __init__(self, opts: RunOptions) -> None:
        from mcem_ros.learning.rollout import evaluate
        assert opts.robot is not None, "RunOptions.check() validates the robot first"
        lp = node_params(opts.cfg, "learner")
        base = get_task(opts.task)
        sim = node_params(opts.cfg, opts.run.get("sim", base.sim)) if base.sim else lp
        task = task_of(opts.task, sim)
        self.model: Any = None
        if task.has_model:  # without a model (a robot of your own) there is no value
            names = opts.run.get("model_params") or []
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
        self.policy = make_policy(opts.robot.blocks, opts.robot.obs_dim)
        self.theta0 = opts.robot.theta0
        ev = opts.run.get("evaluation", {}) or {}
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


def learning_summary(opts: RunOptions) -> str:
    """One line: the algorithm, how eps is drawn and how sigma is chosen and adapted."""
    from mcem_ros.learning.settings import learner_settings
    lp = node_params(opts.cfg, "learner")
    task = task_of(opts.task, lp)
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

    def __init__(self, opts: RunOptions, evaluator: Evaluator, rows: list[dict[str, Any]],
                 meta: dict[str, Any], bar: Any) -> None:
        self.opts, self.evaluator, self.rows, self.meta, self.bar = opts, evaluator, rows, meta, bar
        self.on_first: Callable[[], None] | None = None
        self.plotted_at = -math.inf
        self.seen = {r["iteration"] for r in rows}  #: iterations with a row (never one twice)

    def plot(self) -> None:
        """Redraw curve.png from every row so far."""
        runfolder.plot_curve(self.opts.out / "curve.png", self.rows, self.meta["value_theta0"],
                             self.opts.task)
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
        runfolder.write_stats(self.opts.out, self.meta, self.rows)
        runfolder.write_theta(self.opts.out, self.rows)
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


def run_stack(opts: RunOptions) -> int:
    """Run, show progress, keep the run folder current; returns the exit code.

    Everything is checked before the first file or folder is created; the run folder is held
    (run.lock) for the run's life. A start that fails before anything was learned or recorded
    (StartError: a node refused its parameters) undoes what it created: a new run leaves
    nothing, a resume leaves the run as it was.
    """
    from mcem_ros.nodes.security import check_security
    check_security()  # ROS_SECURITY_ENABLE=true without DDS Security: one line, nothing created
    evaluator = Evaluator(opts)  # bad features, theta0 or evaluation settings
    value0 = None if opts.resume else evaluator(evaluator.theta0)
    check_writable(opts)
    lock = runfolder.RunLock.take(opts.out, "--resume" if opts.resume else "--out")
    start = runfolder.StartRecord(opts.out, lock)
    try:
        try:
            if opts.resume:  # another start may have gone on since the options were read
                opts.done_before, opts.results = runfolder.checkpoint_results(opts.out)
                check_total(opts.out, opts.iterations, opts.done_before)
            elif runfolder.is_run_folder(opts.out):
                raise ConfigError(f"--out {opts.out} holds a run already; continue it with "
                                  f"`mcem run --resume {opts.out}`, or choose another --out")
        except BaseException:
            start.undo([])
            raise
        return _run_locked(opts, evaluator, value0, start)
    finally:
        lock.release()


def check_writable(opts: RunOptions) -> None:
    """ConfigError unless the run folder and (when recording) the bag folder can be created."""
    for flag, path in (("--out", opts.out), ("--bags", opts.bag_root if opts.record else None)):
        if path is None:
            continue
        base = path.absolute()
        while not base.exists():
            base = base.parent
        if not os.access(base, os.W_OK | os.X_OK):
            raise ConfigError(f"{flag} {path}: {base} is not writable (read-only file system or "
                              f"no permission); choose another {flag}")


def check_total(out: Path, iterations: int, done: int) -> None:
    """ConfigError unless the total ``iterations`` goes beyond the ``done`` ones of run ``out``."""
    if iterations <= done:
        raise ConfigError(f"--resume {out}: the run has {done} iteration(s) already; pass "
                          f"--iterations N with N > {done} (the total to reach)")


def _holds_episodes(segment: Path | None) -> bool:
    """True when the bag segment recorded any step of an episode (that is data to keep)."""
    from mcem_ros.bag.reader import open_bag, split_topic
    if segment is None or not segment.exists():
        return False
    try:
        bag = open_bag(segment)
    except ValueError:  # no message, or no bag at all
        return False
    return any(split_topic(t)[1] == "steps" and i.count for t, i in bag.topics.items())


def _run_locked(opts: RunOptions, evaluator: Evaluator, value0: float | None,
                start: runfolder.StartRecord) -> int:
    os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    old = runfolder.read_stats(opts.out)
    rows = list(old.get("iterations", []))
    if opts.resume:  # the checkpoint is the truth: one row per iteration it holds
        rows = runfolder.resumed_rows(rows, opts.done_before, opts.results, evaluator)
    meta: dict[str, Any] = {"task": opts.task, "config": str(opts.config), "run_id": opts.run_id,
                            "workers": opts.workers}
    meta["value_theta0"] = old.get("value_theta0") if opts.resume else value0
    segs = runfolder.run_segments(opts.bag_root, opts.previous_segments) if opts.record or opts.resume else []
    if opts.record:
        opts.segment = runfolder.next_segment(opts.bag_root)
        segs.append(opts.segment)
    runfolder.write_run(opts.out, {
        "run_id": opts.run_id, "task": opts.task, "config": str(opts.config), "cfg": opts.cfg,
        "sets": opts.sets, "iterations": opts.iterations, "workers": opts.workers,
        "bags": str(opts.bags), "bag_folder": str(opts.bag_root.resolve()),
        "segments": [str(s.resolve()) for s in segs]})
    if opts.record:
        start.made_folders(opts.bag_root)
        runfolder.link_bags(opts.out, opts.bag_root)
    progress = _Progress(opts, evaluator, rows, meta, None)

    def started() -> None:
        """All nodes are up: the progress display starts."""
        if opts.quiet or progress.bar is not None:
            return
        from tqdm import tqdm
        bar = tqdm(total=opts.iterations, initial=len(rows), desc=f"mcem {opts.task}", unit="it",
                   file=sys.stderr)
        what = "resumed" if opts.resume else "started"
        bar.write(f"run {opts.run_id} {what}: {opts.out}" +
                  (f", bag {opts.segment}" if opts.segment else ", no bag"))
        bar.write(learning_summary(opts))
        bar.write(f"learner and controllers: {opts.theta_bounds().describe()}")
        if meta["value_theta0"] is not None and not opts.resume:
            bar.write(f"value of theta0 {np.round(evaluator.theta0, 4).tolist()}: "
                      f"{meta['value_theta0']:.4f}")
        progress.bar = bar

    n_before = len(rows)
    try:
        with Stopper() as stopper:
            stopper.on_started = progress.on_first = started
            launch = run_processes if opts.processes else run_composed
            status = launch(opts, progress, stopper)
            signum = stopper.signum
    except BaseException:
        # a start that failed before anything was learned or recorded undoes what it created
        if len(rows) == n_before and not _holds_episodes(opts.segment):
            start.undo(also=[opts.segment] if opts.segment is not None else [])
        raise
    finally:
        if progress.bar is not None:
            progress.bar.close()
    if status == "interrupted":  # a signal as the last iteration finished: the run is complete
        held, results = runfolder.checkpoint_results(opts.out)
        if held >= opts.iterations:
            rows[:] = runfolder.resumed_rows(rows, held, results, evaluator)
            runfolder.write_theta(opts.out, rows)
            status = "finished"
    try:
        runfolder.write_stats(opts.out, meta, rows)
        if len(rows) > n_before:
            progress.plot()
    except OSError as exc:  # e.g. the disk is full: the files of every iteration before are kept
        from mcem_ros.control.contract import write_failure_line
        status = status if status not in ("finished", "interrupted") else write_failure_line(exc, str(opts.out))
    done = f"{len(rows)} iteration(s) ({len(rows) - n_before} in this start)"
    if status in ("finished", "interrupted"):
        print(f"{status}: {done}; run folder {opts.out}" + (f"; continue with `mcem run --resume {opts.out}`"
                                                             if status == "interrupted" else ""), file=sys.stderr)
    else:  # one line: what went wrong, what is kept, how to go on
        from mcem_ros.control.contract import resume_advice
        print(f"{status}; {done} kept in {opts.out}; {resume_advice(status, str(opts.out))}", file=sys.stderr)
    best = runfolder.checkpoint_best(opts.out)
    if best is not None and rows:
        print(runfolder.deploy_line(best, rows, meta["value_theta0"]), file=sys.stderr)
    if status == "finished":
        return 0
    if status == "interrupted":
        return EXIT_SIGNAL.get(int(signum or 2), 130)
    return 1
