"""The plan of a run of `mcem run` (:class:`RunPlan`): resolved from the command line and the
config and checked once, before anything is created; which nodes it starts, with which
parameters. What the launchers (:mod:`mcem_ros.app.launch`) and the run's life cycle
(:mod:`mcem_ros.app.run`) take.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from mcem_ros.app import runfolder
from mcem_ros.control.preflight import Need
from mcem_ros.control.topics import controller_reset_timeout, topics_needs
from mcem_ros.core.checks import check_theta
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
from mcem_ros.learning.settings import BOUND_KEYS, box_settings, shared_box
from mcem_ros.learning.tasks import CUSTOM, format_blocks, get_task, task_of

#: what a resumed run may change; everything else is the run's own
RESUME_FLAGS = ("iterations", "workers", "ns", "processes", "executor", "quiet", "no_bag", "bags", "live")
#: what mcem_run.driver may be, and the config-only driver's node
TOPICS, TOPICS_NODE = "topics", "topics_driver"
DRIVERS = ("sim", "external", TOPICS)
#: node parameters that hold a theta (the learner's start, the controller's deployed one)
THETA_PARAMETERS = ("theta0", "theta")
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


@dataclass(frozen=True)
class RunArgs:
    """The command line of `mcem run`, every flag with its default (a caller may give only some)."""

    config: str | None = None
    resume: str | None = None
    iterations: int | None = None
    workers: Any = None
    driver: str | None = None
    ns: str | None = None
    processes: bool = False
    out: str | None = None
    bags: str | None = None
    algorithm: str | None = None
    horizon: int | None = None
    seed: int | None = None
    set: tuple[str, ...] = ()
    no_bag: bool = False
    executor: str = "events"
    quiet: bool = False
    live: str | None = None

    @classmethod
    def of(cls, args: Any) -> RunArgs:
        """The flags of an argparse namespace (those it lacks at their defaults)."""
        given = {f.name: v for f in fields(cls) if (v := vars(args).get(f.name, f.default)) is not None}
        return cls(**dict(given, set=tuple(given.get("set", ()))))


@dataclass(frozen=True)
class RunPlan:
    """A run, resolved from the config and the command line and checked once
    (:meth:`checked`): its settings, the theta box of the learner and every controller, and the
    nodes it starts with their final parameters. What the launchers take."""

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
    bag_folder: Path | None = None  #: a resumed run's bag folder (None: from bags, out, run id)
    previous_segments: list[str] = field(default_factory=list)  #: run.json's segments (a resume)
    # -- what :meth:`checked` derives
    driver: str = "sim"  #: 'sim' (the task's simulator), 'external' (the robot's driver) or 'topics'
    #: (the robot's standard topics through the config-only driver, section topics_driver)
    remap: dict[str, str] = field(default_factory=dict)  #: contract name -> the driver's name
    driver_timeout: float = 60.0  #: external: how long to wait for the driver [s]
    robot: RobotSpec | None = None  #: the validated robot fields of the config
    bounds: ThetaBounds | None = None  #: theta_bounds / max_theta_step of the learner and controllers
    nodes: tuple[NodePlan, ...] = ()  #: the nodes of this run with their final parameters

    @classmethod
    def from_args(cls, args: Any) -> RunPlan:
        """The plan of `mcem run` with these arguments (argparse's, or :class:`RunArgs`)."""
        a = args if isinstance(args, RunArgs) else RunArgs.of(args)
        bags = Path(a.bags or "bags")
        if a.resume:
            return cls._resumed(a, Path(a.resume), bags)
        if not a.config:
            raise ConfigError("a config file is required (or --resume RUN)")
        cfg = load_config(a.config)
        learner = cfg.setdefault("learner", dict(cfg.get("_common", {})))
        for item in a.set:
            set_param(cfg, item)
        if a.algorithm:
            learner["algorithm"] = a.algorithm
        if a.horizon is not None:
            learner["horizon"] = a.horizon
        if a.seed is not None:
            learner["run_seed"] = a.seed
        if a.driver:  # kept in run.json's config, so that resume knows it
            cfg.setdefault(RUN_SECTION, dict(cfg.get("_common", {})))["driver"] = a.driver
        task = learner.get("task", cfg.get("_common", {}).get("task", CUSTOM))
        try:
            get_task(task)
        except ValueError as exc:
            raise ConfigError(f"learner.{exc}") from None
        run = node_params(cfg, RUN_SECTION)
        iterations = a.iterations if a.iterations is not None else int(run.get("iterations", 15))
        out = Path(a.out) if a.out else Path("runs") / f"{task}-{time.strftime('%Y%m%d-%H%M%S')}"
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out} is a file, not a run folder")
        if (out / runfolder.LOCK_FILE).exists():  # another start holds it: say so, not "not empty"
            runfolder.RunLock.take(out, "--out").release()
        if out.exists() and runfolder.is_run_folder(out):
            raise ConfigError(f"--out {out} holds a run already; continue it with "
                              f"`mcem run --resume {out}`, or choose another --out")
        if out.exists() and any(out.iterdir()):
            raise ConfigError(f"--out {out} exists and is not empty")
        workers = _workers(a.workers, a.ns, run.get("workers"))
        plan = cls.checked(config=Path(a.config), task=task, iterations=iterations, workers=workers,
                           processes=a.processes, out=out, cfg=cfg, record=not a.no_bag, executor=a.executor,
                           quiet=a.quiet, run=run, run_id=new_run_id(), bags=bags, sets=list(a.set),
                           live=a.live or "")
        check_sections(plan)
        return plan

    @classmethod
    def _resumed(cls, a: RunArgs, out: Path, bags: Path) -> RunPlan:
        changed = [f"--{k}" for k in ("algorithm", "horizon", "seed", "driver") if getattr(a, k) is not None]
        if a.set:
            changed.append("--set")
        if a.config:
            changed.append("CONFIG")
        if a.out:
            changed.append("--out")
        if changed:
            raise ConfigError(f"--resume {out}: {', '.join(changed)} cannot change a run; it "
                              f"continues with its own settings (allowed: --iterations, --workers, "
                              f"--processes, --executor, --bags, --no-bag, --quiet)")
        doc = runfolder.read_run(out)
        runfolder.check_checkpoint_kept(out)
        cfg = doc["cfg"]
        done, results = runfolder.checkpoint_results(out)
        iterations = a.iterations if a.iterations is not None else int(doc["iterations"])
        check_total(out, iterations, done)
        workers = (_workers(a.workers, a.ns, None) if a.workers is not None or a.ns is not None
                   else namespaces(f"--resume {out}: {runfolder.RUN_FILE} workers", doc.get("workers", [])))
        segs = doc.get("segments")
        return cls.checked(
            config=Path(doc["config"]), task=doc["task"], iterations=iterations, workers=workers,
            processes=a.processes, out=out, cfg=cfg, record=not a.no_bag, executor=a.executor, quiet=a.quiet,
            run=node_params(cfg, RUN_SECTION), run_id=doc["run_id"],
            bags=Path(doc.get("bags", bags)) if not a.bags else bags, resume=True,
            sets=list(doc.get("sets", [])), done_before=done, results=results, live=a.live or "",
            # the run's own bag folder, also after a move
            bag_folder=runfolder.resumed_bag_root(out, doc) if not a.bags else None,
            previous_segments=[s for s in segs if isinstance(s, str)] if isinstance(segs, list) else [])

    @classmethod
    def checked(cls, **given: Any) -> RunPlan:
        """The plan of ``given`` (the fields up to ``previous_segments``): values the nodes would
        only see later, the robot's fields, the driver's settings, the theta box and every node's
        parameters checked (ConfigError naming the field), what they give derived."""
        p = cls(**given)
        if p.live:
            from mcem_ros.nodes.live import parse_address  # rclpy and foxglove: only for a live view
            try:
                parse_address(p.live)
            except ValueError as exc:
                raise ConfigError(str(exc).replace("parameter 'live'", "--live")) from None
        if p.iterations < 1:
            raise ConfigError(f"--iterations must be >= 1, got {p.iterations}")
        if p.bags.exists() and not p.bags.is_dir():
            raise ConfigError(f"--bags {p.bags} is a file, not a folder")
        if node_params(p.cfg, "learner").get("wait_recorded") is True and not p.record:
            raise ConfigError("learner.wait_recorded = true needs the recorder: drop --no-bag "
                              "(or set learner.wait_recorded=false)")
        task = task_of(p.task, node_params(p.cfg, "learner"))
        robot = robot_spec({s: node_params(p.cfg, s) for s in ("learner", "controller")}, task)
        driver = str(p.run.get("driver", "sim"))
        if driver not in DRIVERS:
            raise ConfigError(f"mcem_run.driver = {driver!r}: allowed {', '.join(map(repr, DRIVERS))}")
        if driver == TOPICS:
            _check_topics_driver(p)
        if driver == "sim" and not task.sim:
            raise ConfigError(f"task '{task.name}' has no simulator: start your robot's driver and run "
                              f"`mcem run CONFIG --driver external` (or set mcem_run.driver: external)")
        if p.run.get("reward_node") and not task.has_model:
            raise ConfigError(f"mcem_run.reward_node: task '{task.name}' has no reward function; the "
                              f"driver publishes `reward` (docs/robot.md)")
        remap = check_remap("mcem_run.remap", p.run.get("remap") or {}, len(p.workers))
        clash = remap_type_clash("mcem_run.remap", remap, p.workers)
        if clash:
            raise ConfigError(clash)
        t = p.run.get("driver_timeout", 60.0)
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 < t <= 86400:
            raise ConfigError(f"mcem_run.driver_timeout = {t!r}: must be a number of seconds in (0, 86400]")
        p = replace(p, driver=driver, remap=remap, driver_timeout=float(t), robot=robot)
        p = replace(p, bounds=_theta_bounds(p))
        return replace(p, nodes=_node_plans(p))

    def starting(self, segment: Path | None, done_before: int, results: list[Any] | None) -> RunPlan:
        """This plan as a start goes (its run folder held): the bag segment it records into (the
        recorder's bag_dir), what the checkpoint holds by now."""
        nodes = tuple(NodePlan(n.name, n.namespace, dict(n.params, bag_dir=str(segment)), list(n.remaps))
                      if n.name == "recorder" and segment is not None else n for n in self.nodes)
        return replace(self, segment=segment, done_before=done_before, results=results, nodes=nodes)

    @property
    def box(self) -> ThetaBounds:
        assert self.bounds is not None, "RunPlan.checked derives the bounds"
        return self.bounds

    @property
    def bag_root(self) -> Path:
        if self.bag_folder is not None:
            return self.bag_folder
        return runfolder.bag_root(self.bags, self.out, self.run_id)

    def started(self) -> list[str]:
        """The names of the nodes this run starts (in each worker, and once)."""
        sim = ([str(self.run.get("sim", get_task(self.task).sim))] if self.driver == "sim" else
               [TOPICS_NODE] if self.driver == TOPICS else [])
        return (["learner", *sim, *(self.run.get("extra_nodes") or []), "controller"]
                + (["reward"] if self.run.get("reward_node") else [])
                + (["recorder"] if self.record else []))

    def driver_names(self, ns: str) -> dict[str, str]:
        """The absolute names the driver of worker ``ns`` uses: contract key -> name (reward
        only when the driver publishes it)."""
        keys = ("state", "command", "reset") + (() if self.run.get("reward_node") else ("reward",))
        return {k: driver_name(k, ns, self.remap) for k in keys}

    def stack_qos(self) -> dict[str, Any]:
        """The QoS the run's nodes use on each topic of the driver (contract key -> Qos)."""
        from mcem_ros.nodes.common import QOS_RELIABLE, QOS_STEPS, qos_values, state_qos  # rclpy: keeps the CLI light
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
            return [need for ns in self.workers for need in topics_needs(flatten(_params(self.cfg, TOPICS_NODE)), ns)]
        for ns in self.workers:
            name = lambda key: driver_name(key, ns, self.remap)  # noqa: E731
            needs += [Need("publisher", name(k)) for k in states]
            needs += [Need("service", name("reset")), Need("subscription", name("command"))]
            if not self.run.get("reward_node"):
                needs.append(Need("publisher", name("reward")))
        return needs


def _check_topics_driver(p: RunPlan) -> None:
    """The config-only driver's section is there, and the controller acts on a wall timer."""
    if TOPICS_NODE not in p.cfg:
        raise ConfigError(f"config {p.config}: mcem_run.driver is 'topics', but there is no "
                          f"'{TOPICS_NODE}' section (the robot's topics; see "
                          f"config/ros2_control_cartpole.yaml)")
    mode = node_params(p.cfg, "controller").get("mode", "lockstep")
    if mode != "realtime":
        raise ConfigError(f"controller.mode = {mode!r}: with mcem_run.driver 'topics' the robot runs "
                          f"on its own clock: set controller.mode: realtime (and rate_hz)")


def check_sections(p: RunPlan) -> None:
    """ConfigError for a --set of a node the run does not start, a section of a node it could
    not start, or a parameter that `mcem run` sets itself (a new run's; a resume keeps its own)."""
    started = p.started()
    set_nodes = {i.partition("=")[0].partition(".")[0]: i for i in p.sets}
    set_keys = {i.partition("=")[0]: i for i in p.sets}
    for node, item in set_nodes.items():
        if node != RUN_SECTION and node not in started:
            raise ConfigError(f"--set {item!r}: this run does not start {node} (it starts "
                              f"{', '.join(started)})")
    optional = {"recorder", "reward", TOPICS_NODE, *EXTRA_NODES, str(p.run.get("sim", get_task(p.task).sim))}
    common = p.cfg.get("_common", {})
    for node, params in p.cfg.items():
        if node in ("_common", RUN_SECTION):
            continue
        if node not in started and node not in optional:
            raise ConfigError(f"config {p.config}: section '{node}' is for a node this run "
                              f"does not start (it starts {', '.join(started)})")
        own = {k for k, v in params.items() if k not in common or common[k] != v}
        owned = dict(RUN_SETS.get(node, {}), run_id="each run has its own")
        for k in sorted(own | ({"run_id"} & set(common))):
            where = set_keys.get(f"{node}.{k}")
            where = f"--set {where!r}" if where else f"config {p.config}: {node}.{k} = {params[k]!r}"
            if k in owned:
                raise ConfigError(f"{where}: `mcem run` sets {node}.{k} itself ({owned[k]})")
            if k == "task" and params[k] != p.task and node != "learner":
                raise ConfigError(f"{where}: `mcem run` gives every node the run's task "
                                  f"({p.task!r}); set the task under '/**' or learner.task")


def _theta_bounds(p: RunPlan) -> ThetaBounds:
    """The run's theta_bounds / max_theta_step, which the learner and every controller get:
    the config's value (the controller's or the learner's section; they may not differ),
    else the default box from the learner's theta0 and sigma0. ConfigError naming the field."""
    lp, cp = node_params(p.cfg, "learner"), node_params(p.cfg, "controller")
    task = task_of(p.task, lp)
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
    if bounds.max_step is not None and isinstance(epi, int) and len(p.workers) > epi:
        raise ConfigError(f"{where}.max_theta_step with {len(p.workers)} workers and "
                          f"episodes_per_iteration = {epi}: a worker that misses an iteration "
                          f"would see a larger step; use at most {epi} workers")
    return bounds


def _node_plans(p: RunPlan) -> tuple[NodePlan, ...]:
    """The nodes of run ``p`` with their final parameters (never a non-finite theta)."""
    task = get_task(p.task)
    assert p.robot is not None, "RunPlan.checked validates the robot first"
    common = {"task": p.task, "run_id": p.run_id}
    b = p.box
    # one value for the learner and every controller (an empty list is left out: typeless)
    box = {"theta_bounds": b.pairs(), **({"max_theta_step": b.steps()} if b.max_step is not None else {})}
    use_reward_node = bool(p.run.get("reward_node", False))
    sim_name = p.run.get("sim", task.sim)
    # learner and controller share the state's length and the features (given once)
    shape = {"obs_dim": p.robot.obs_dim, "features": format_blocks(p.robot.blocks)}
    learner = {**node_params(p.cfg, "learner"), **common, **box, **shape}
    learner.update(iterations=p.iterations, workers=p.workers, checkpoint=str(p.out / "checkpoint.npz"),
                   policy_subscribers=1)
    learner.setdefault("wait_recorded", p.record)  # an update uses only what the bag holds
    if p.driver == "external":  # a driver that goes away mid-run: the run stops, it does not hang
        learner.setdefault("link_timeout", p.driver_timeout + 10.0)
    if p.live:
        learner["live"] = p.live
    nodes = [NodePlan("learner", "", learner)]
    # controllers and the recorder follow only this node's assignments (control.source)
    ours = {"learner": fq_name(nodes[0])}
    for ns in p.workers:
        if p.driver == "sim":
            sim = dict(_params(p.cfg, sim_name), **common)
            if use_reward_node:
                sim["publish_reward"] = False
            nodes.append(NodePlan(sim_name, ns, sim))
        elif p.driver == TOPICS:
            nodes.append(NodePlan(TOPICS_NODE, ns, dict(topics_params(p.cfg, len(p.robot.blocks)), **common)))
        for extra in p.run.get("extra_nodes", []) or []:
            nodes.append(NodePlan(extra, ns, dict(_params(p.cfg, extra), **common)))
        nodes.append(NodePlan("controller", ns, {**_controller_params(p), **common, **box, **shape, **ours}))
        if use_reward_node:
            nodes.append(NodePlan("reward", ns, dict(_params(p.cfg, "reward"), **common)))
    if p.record:
        rec = dict(_params(p.cfg, "recorder"), **common, **ours)
        segment = p.segment or runfolder.next_segment(p.bag_root)
        rec.update(bag_dir=str(segment), namespaces=[w for w in p.workers if w] or [""])
        nodes.append(NodePlan("recorder", "", rec))
    rules = remap_rules(p.remap, p.workers)
    for n in nodes:
        n.params = {k: v for k, v in coerce(n.params).items() if not (k in EMPTY_IS_DEFAULT and v == [])}
        n.remaps = list(rules)
        for key in THETA_PARAMETERS:  # the parameter files never get a non-finite theta
            if isinstance(n.params.get(key), list) and n.params[key]:
                check_theta(f"{n.name}.{key}", n.params[key])
    return tuple(nodes)


def _controller_params(p: RunPlan) -> dict[str, Any]:
    """The controller's section; with the config-only driver, a reset deadline that covers the
    driver's own reset (an operator's: an hour) unless the section sets one."""
    params = node_params(p.cfg, "controller")
    if p.driver == TOPICS and "reset_timeout" not in params:
        params["reset_timeout"] = controller_reset_timeout(flatten(node_params(p.cfg, TOPICS_NODE)))
    return params


def _params(cfg: dict[str, dict[str, Any]], node: str) -> dict[str, Any]:
    """A node's section without the state's shape (obs_dim, features under '/**'), which
    only the learner and the controller take."""
    return {k: v for k, v in node_params(cfg, node).items() if k not in ("obs_dim", "features")}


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


def check_total(out: Path, iterations: int, done: int) -> None:
    """ConfigError unless the total ``iterations`` goes beyond the ``done`` ones of run ``out``."""
    if iterations <= done:
        raise ConfigError(f"--resume {out}: the run has {done} iteration(s) already; pass "
                          f"--iterations N with N > {done} (the total to reach)")


def fq_name(plan: NodePlan) -> str:
    """The fully qualified node name of a node plan: '/learner', '/w0/controller'."""
    return f"{plan.namespace.rstrip('/')}/{plan.name}" if plan.namespace else f"/{plan.name}"
