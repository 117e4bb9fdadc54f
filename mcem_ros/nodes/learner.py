"""learner: hands out episodes, assembles them from topics, runs the MCEM / PoWER update.

Per worker namespace ``w`` (parameter ``workers``; '' = this node's namespace) it publishes
``w/policy`` (assignments, latched) and subscribes ``w/steps``, ``w/reward``, ``w/episode``.
After every iteration it publishes ``stats`` and writes the checkpoint; on start it resumes
from the checkpoint when one exists.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

import numpy as np
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node

from mcem_msgs.msg import EpisodeEvent, IterationStats, PolicyParams, Reward, Step

from mcem_ros.assembly import Dropped, DropKind, EpisodeAssembler, StepRecord
from mcem_ros.episode import EpisodeSpec
from mcem_ros.msgs import policy_to_msg, reward_from_bytes, stats_to_msg, step_from_bytes
from mcem_ros.nodes.common import (QOS_HISTORY, QOS_LATCHED, QOS_STEPS, QOS_STEPS_OUT, ParameterError,
                                   check_overrides, declare, warn_once)
from mcem_ros.runscope import RunScope, check_run_id, new_run_id
from mcem_ros.tasks import TASKS, format_blocks, get_task, make_policy, parse_blocks

#: times one episode id is run again before it is given up for a fresh one
MAX_RETRIES = 3


@dataclass
class _Worker:
    name: str
    pub: Any  #: rclpy Publisher of the worker's `policy`
    subs: List[Any] = field(default_factory=list)  #: steps, reward, episode subscriptions
    spec: Optional[EpisodeSpec] = None  #: the assignment in flight
    ready_since: float = -1.0  #: when all of the worker's publishers were first matched
    started: bool = False  #: its START event was seen
    avoid_until: float = 0.0  #: after a failed episode, others get the work first until then
    msg: Any = None  #: the assignment message in flight
    log: Any = None  #: rclpy Publisher of the worker's `assignments`
    sent: float = 0.0  #: when it was (last) published
    assigned: float = 0.0  #: when it was first published


#: the CMA-ES learner's own parameters (its other settings are the shared ones below)
CMA_PARAMETERS = (
    ("popsize", 0, "cma: candidates per generation (0 = episodes_per_iteration / "
     "episodes_per_candidate)", 0, 10**6),
    ("episodes_per_candidate", 5, "cma: episodes each candidate theta runs", 1, 10**6),
    ("cma_horizon", 0, "cma: horizon of every episode (0 = delta / (1 - delta))", 0, 10**7),
)


def build_learner(get, policy, task):
    """The core learner from parameter values (``get(name)``): Learner, or CmaLearner."""
    from mcem_ros.settings import FIELDS, build_learner as build, learner_settings

    values = {f.name: get(f.name) for f in FIELDS}
    try:
        if values["algorithm"] == "cma":
            from mcem_ros.cmaes import build_cma_learner
            settings = learner_settings(values, task)
            theta0 = settings.values["theta0"] or list(task.theta0)
            sigma0 = settings.initial_sigma(np.asarray(theta0, dtype=float))
            return build_cma_learner({
                "popsize": get("popsize") or None, "episodes_per_candidate": get("episodes_per_candidate"),
                "episodes_per_iteration": get("episodes_per_iteration"),
                "horizon": get("cma_horizon") or None, "delta": get("delta"),
                "sigma0": sigma0.tolist(), "theta0": theta0, "run_seed": get("run_seed"),
                "gamma": get("gamma")}, policy, task)
        return build(learner_settings(values, task), policy, theta0=list(task.theta0))
    except ValueError as exc:
        raise ParameterError(f"learner: {exc}") from exc


def declare_learning_parameters(node: Node, task) -> None:
    """The learner's settings (mcem_ros.settings.FIELDS: one table for the node, `mcem run`,
    `mcem offline` and the experiments), plus the CMA-ES ones."""
    from rclpy.parameter import Parameter
    from mcem_ros.settings import FIELDS, task_defaults

    over = task_defaults(task)
    for f in FIELDS:
        default = over.get(f.name, f.default)
        if f.type == "float_list" and not default:
            default = Parameter.Type.DOUBLE_ARRAY  # typed, no default value: empty
        elif f.type == "float":
            default = float(default)
        declare(node, f.name, default, f.description, lo=f.lo, hi=f.hi, choices=f.choices or None)
    for name, default, desc, lo, hi in CMA_PARAMETERS:
        declare(node, name, default, desc, lo=lo, hi=hi)


class LearnerNode(Node):
    """Thin wiring around :class:`mcem_ros.learner.Learner` and the episode assembler."""

    def __init__(self, **kwargs) -> None:
        super().__init__("learner", **kwargs)
        task = get_task(declare(self, "task", "mdp2d", "task whose defaults apply", choices=TASKS))
        model = task.make_model()
        obs_dim = declare(self, "obs_dim", int(model.obs_dim), "length of state.x", lo=1, hi=10000)
        blocks = parse_blocks(declare(self, "features", format_blocks(task.blocks),
                                      "feature blocks, as on the controller"))
        self.policy = make_policy(blocks, obs_dim)
        declare_learning_parameters(self, task)
        self.iterations = declare(self, "iterations", 0, "stop after this many iterations (0 = run on)",
                                  lo=0, hi=10**7)
        self.checkpoint = declare(self, "checkpoint", "", "checkpoint file, written after every "
                                  "iteration ('' = none)")
        resume = declare(self, "resume", True, "resume from the checkpoint when it exists")
        workers = declare(self, "workers", [""], "worker namespaces ('' = this node's)")
        reward_timeout = declare(self, "reward_timeout", 5.0, "wait this long after an episode "
                                 "ends for its last rewards [s]", lo=0.01, hi=3600.0)
        self.policy_subscribers = declare(
            self, "policy_subscribers", 1, "hand out episodes to a worker only when this many "
            "nodes subscribe its policy (e.g. 2 = controller + recorder)", lo=0, hi=1000)
        self.startup_grace = declare(
            self, "startup_grace", 1.0, "wait this long after a worker's publishers are matched "
            "before its first episode, so that no early reward is lost [s]", lo=0.0, hi=60.0)
        reuse_bags = declare(self, "reuse_bags", [""], "bags whose episodes seed the reuse buffer")
        self.assignment_resend = declare(
            self, "assignment_resend", 2.0, "publish an assignment again when its episode has not "
            "started after this long [s]", lo=0.1, hi=3600.0)
        self.start_timeout = declare(
            self, "start_timeout", 15.0, "with several workers, an assignment not started after "
            "this long is taken back and handed to another worker [s]", lo=0.5, hi=86400.0)
        run_id = declare(self, "run_id", "", "identity of the run on every message ('' = the "
                         "checkpoint's, else a new random one)")
        from mcem_ros.live import port_as_string
        port_as_string(self)  # -p live:=8765 is an integer
        live = declare(self, "live", "", "serve the live view (foxglove-sdk WebSocket) on PORT "
                       "(127.0.0.1) or HOST:PORT ('' = off)")
        def get(name: str) -> object:
            try:
                return self.get_parameter(name).value
            except ParameterUninitializedException:
                return []  # a typed list parameter left empty
        from mcem_ros.cmaes import checkpoint_kind, load_learner_checkpoint
        try:
            check_run_id(run_id)
        except ValueError as exc:
            raise ParameterError(f"learner: parameter {exc}") from exc
        if resume and self.checkpoint and os.path.exists(self.checkpoint):
            kind = checkpoint_kind(self.checkpoint)
            if (kind == "cma-es") != (get("algorithm") == "cma"):
                raise ParameterError(f"learner: checkpoint {self.checkpoint} is of a {kind} run, "
                                     f"parameter 'algorithm' is '{get('algorithm')}'")
            self.core = load_learner_checkpoint(self.checkpoint, policy=self.policy)
            if run_id and self.core.run_id and run_id != self.core.run_id:
                raise ParameterError(f"learner: parameter 'run_id' = '{run_id}' differs from the "
                                     f"run '{self.core.run_id}' of checkpoint {self.checkpoint}")
            self.get_logger().info(f"resumed run '{self.core.run_id}' from {self.checkpoint} at "
                                   f"iteration {self.core.iteration}")
        else:
            self.core = build_learner(get, self.policy, task)
        self.core.run_id = self.core.run_id or run_id or new_run_id()
        self.run_id = self.core.run_id
        self.scope = RunScope(self.run_id, warn=warn_once(self))
        self.retries: Dict[int, int] = {}
        bags = [b for b in reuse_bags if b]
        if bags:
            from mcem_ros.bag.reconstruct import episodes_from_bags
            try:
                added = self.core.seed_buffer(episodes_from_bags(bags).episodes)
            except ValueError as exc:
                raise ParameterError(f"learner: parameter 'reuse_bags': {exc}") from exc
            self.get_logger().info(f"reuse buffer seeded with {added} episodes from {bags}")
        self.algorithm = str(get("algorithm"))
        self.assembler = EpisodeAssembler(reward_timeout)
        self.stats_pub = self.create_publisher(IterationStats, "stats", QOS_HISTORY)
        self.workers: Dict[str, _Worker] = {}
        for ns in (workers or [""]):
            pre = f"{ns.rstrip('/')}/" if ns else ""
            w = _Worker(ns, self.create_publisher(PolicyParams, pre + "policy", QOS_LATCHED))
            # every assignment also on `assignments` (deep, transient local): the latched
            # `policy` keeps only the latest one, the recorder needs all of them
            w.log = self.create_publisher(PolicyParams, pre + "assignments", QOS_STEPS_OUT)
            self.workers[ns] = w
            w.subs = [
                # the two bulk topics arrive serialized and are decoded straight into arrays
                self.create_subscription(Step, pre + "steps", lambda m, n=ns: self.on_step(n, m),
                                         QOS_STEPS, raw=True),
                self.create_subscription(Reward, pre + "reward", lambda m, n=ns: self.on_reward(n, m),
                                         QOS_STEPS, raw=True),
                self.create_subscription(EpisodeEvent, pre + "episode",
                                         lambda m, n=ns: self.on_event(n, m), QOS_STEPS)]
        self.live = None
        if live:
            from mcem_ros.live import LiveView
            try:
                self.live = LiveView(live, task=task.name, blocks=blocks, obs_dim=obs_dim,
                                     workers=list(self.workers))
            except ValueError as exc:
                raise ParameterError(f"learner: {exc}") from exc
            self.live.attach(self, list(self.workers))
            self.get_logger().info(f"live view on ws://{self.live.host}:{self.live.port}")
        self.results: List = []
        from rclpy.task import Future
        self.finished: Future[bool] = Future()  #: done once `iterations` are complete
        self.on_result = None  #: optional callback(IterationResult), e.g. progress display
        self.done = self.iterations and self.core.iteration >= self.iterations
        check_overrides(self)  # before anything is handed out
        self.create_timer(0.2, self.on_timer)
        self.assign_idle()

    # -- inputs -----------------------------------------------------------------------------
    def on_step(self, worker: str, data: bytes) -> None:
        f = step_from_bytes(data)
        if not self.scope.accepts(f.run_id, "steps"):
            return
        if self.live is not None:
            self.live.on_step(worker, f)
        self.assembler.add_step(worker, f.episode_id, StepRecord(
            f.t, f.stamp_ns, f.x, f.phi, f.eps, f.u_raw, f.u_applied))

    def on_reward(self, worker: str, data: bytes) -> None:
        f = reward_from_bytes(data)
        if not self.scope.accepts(f.run_id, "reward"):
            return
        self.assembler.add_reward(worker, f.stamp_ns, f.reward, f.native)

    def on_event(self, worker: str, m: EpisodeEvent) -> None:
        if not self.scope.accepts(m.run_id, "episode event"):
            return
        w = self.workers[worker]
        if w.spec is None or m.episode_id != w.spec.episode_id:
            return  # from before a restart, or a superseded run
        if m.event == EpisodeEvent.START:
            self.assembler.forget(worker, m.episode_id)
            self.assembler.add_info(worker, w.spec)
            w.started = True
            return
        if not w.started:
            return  # end of the run this assignment superseded
        aborted = m.event == EpisodeEvent.ABORT
        self.assembler.end(worker, m.episode_id, m.steps, m.terminal, aborted, m.reason,
                           time.monotonic())
        w.spec, w.started = None, False
        if aborted:
            self.get_logger().warning(f"{worker or '/'} episode {m.episode_id} aborted: {m.reason}")
            if len(self.workers) > 1:
                w.avoid_until = time.monotonic() + 10.0
        self.collect()
        self.assign_idle()

    def on_timer(self) -> None:
        self.check_workers()
        self.collect()
        self.assign_idle()

    def check_workers(self) -> None:
        """A worker whose publishers are gone mid-episode is lost: its episode goes to the others.

        An assignment not started within ``assignment_resend`` s is published again (the same
        message: a controller that has it already ignores the copy).
        """
        now = time.monotonic()
        for w in self.workers.values():
            if w.spec is None:
                continue
            if not w.started and now - w.assigned > self.start_timeout and len(self.workers) > 1:
                eid = w.spec.episode_id
                self.get_logger().error(f"worker {w.name or '/'} did not start episode {eid} within "
                                        f"{self.start_timeout} s; it goes to the other workers")
                w.spec, w.avoid_until = None, now + 10.0
                self.give_back(Dropped(w.name, eid, DropKind.WORKER_LOST, "episode not started"))
                continue
            if not w.started and now - w.sent > self.assignment_resend:
                w.pub.publish(w.msg)
                w.sent = now
            gone = [s.topic_name for s in w.subs if s.get_publisher_count() == 0]
            if not gone:
                continue
            eid = w.spec.episode_id
            self.get_logger().error(f"worker {w.name or '/'} lost (no publisher on {', '.join(gone)}); "
                                    f"episode {eid} goes to the other workers")
            self.assembler.forget(w.name, eid)
            w.spec, w.started, w.ready_since = None, False, -1.0
            self.give_back(Dropped(w.name, eid, DropKind.WORKER_LOST, "no publisher"))

    def give_back(self, d: Dropped) -> None:
        """Run episode ``d`` again under its id, so that the loss cannot change what the run
        learns; or (retried too often, or an abort that may depend on the policy) replace it by
        a fresh episode."""
        n = self.retries.get(d.episode_id, 0)
        if d.retry and n < MAX_RETRIES and self.core.retry(d.episode_id):
            self.retries[d.episode_id] = n + 1
            return
        self.core.drop(d.episode_id, d.reason)

    # -- learning ---------------------------------------------------------------------------
    def collect(self) -> None:
        for worker, ep in self.assembler.poll(time.monotonic()):
            if self.live is not None:
                self.live.on_episode(worker, ep)
            try:
                self.core.tell(ep)
            except ValueError as exc:  # invalid data: logged, replaced by a fresh episode
                self.get_logger().error(f"{worker or '/'} episode {ep.episode_id} rejected: {exc}")
                self.core.drop(ep.episode_id, str(exc))
        for d in self.assembler.dropped:
            self.get_logger().warning(f"{d.worker or '/'} episode {d.episode_id} not usable: {d.reason}")
            if self.live is not None:
                self.live.on_dropped(d)
            self.give_back(d)
        self.assembler.dropped.clear()
        if self.core.ready and not self.done:
            res = self.core.update()
            self.retries.clear()
            self.results.append(res)
            self.publish_stats(res)
            if self.live is not None:
                self.live.on_iteration(res, self.run_id)
            if self.on_result is not None:
                self.on_result(res)
            if self.checkpoint:
                self.core.save_checkpoint(self.checkpoint)
            self.get_logger().info(
                f"iteration {res.iteration}: mean return {res.mean_return:.4g}, discounted "
                f"{res.mean_discounted_return:.4g}, ESS {res.ess:.1f}, theta "
                f"{np.array2string(np.asarray(res.theta), precision=4)}"
                + ("" if res.updated else f" (kept: {res.reason})"))
            if self.iterations and self.core.iteration >= self.iterations:
                self.done = True
                if not self.finished.done():
                    self.finished.set_result(True)

    def assign_idle(self) -> None:
        if self.done:
            return
        now = time.monotonic()
        workers = list(self.workers.values())
        # a worker that just failed an episode gets work only when nobody else is free
        workers.sort(key=lambda w: w.avoid_until > now)
        free_others = any(w.spec is None and w.avoid_until <= now for w in workers)
        for w in workers:
            if w.spec is not None:
                continue
            if w.avoid_until > now and free_others:
                continue
            if any(s.get_publisher_count() == 0 for s in w.subs) or \
                    w.pub.get_subscription_count() < self.policy_subscribers:
                # hand out nothing until steps, rewards and events of this worker can reach us
                self.get_logger().info(f"waiting for the nodes of worker {w.name or '/'}",
                                       throttle_duration_sec=5.0)
                w.ready_since = -1.0
                continue
            now = time.monotonic()
            if w.ready_since < 0:
                w.ready_since = now
            if now - w.ready_since < self.startup_grace:
                continue  # the publishers' side of the match completes a moment later
            spec = self.core.ask()
            if spec is None:
                return
            w.spec, w.started = spec, False
            w.msg = policy_to_msg(spec, run_id=self.run_id, block_sizes=self.policy.block_sizes,
                                  algorithm=self.algorithm, stamp=self.get_clock().now().nanoseconds)
            w.pub.publish(w.msg)
            w.log.publish(w.msg)
            w.sent = w.assigned = time.monotonic()

    def destroy_node(self) -> None:
        live = getattr(self, "live", None)
        if live is not None:
            live.close()
        super().destroy_node()

    def publish_stats(self, res) -> None:
        self.stats_pub.publish(stats_to_msg(res, run_id=self.run_id,
                                            stamp=self.get_clock().now().nanoseconds))


def main(args=None) -> int:
    from mcem_ros.nodes.common import run_node
    return run_node(lambda: LearnerNode(), "learner", __doc__, args)


if __name__ == "__main__":
    raise SystemExit(main())
