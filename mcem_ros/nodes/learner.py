"""learner: hands out episodes, assembles them from topics, runs the MCEM / PoWER update.

Per worker namespace ``w`` (parameter ``workers``; '' = this node's namespace) it publishes
``w/policy`` (assignments, latched) and subscribes ``w/steps``, ``w/reward``, ``w/episode``
(and ``w/recorded`` with ``wait_recorded``: an episode is used once it is in the bag). After
every iteration it writes the checkpoint and publishes ``stats``; on start it resumes from the
checkpoint when one exists. After ``max_unusable`` unusable episodes in a row it stops (exit
code 1) with one line naming the most frequent problem.
"""
from __future__ import annotations

import os
import time
from typing import Any

from mcem_msgs.msg import EpisodeEvent, IterationStats, PolicyParams, Reward, Step
from rclpy.task import Future

from mcem_ros.control import dispatch, intake
from mcem_ros.control.assembly import StepRecord
from mcem_ros.control.contract import write_failure_line
from mcem_ros.control.dispatch import Assign, Dispatcher, Links, Lost, Resend, Waiting
from mcem_ros.control.intake import EpisodeIntake
from mcem_ros.core.params import Field, Table
from mcem_ros.core.runscope import RunScope
from mcem_ros.interfaces.msgs import policy_to_msg, reward_from_bytes, stats_to_msg, step_from_bytes
from mcem_ros.learning.opening import open_learner
from mcem_ros.learning.tasks import POLICY_PARAMETERS, make_policy, parse_blocks
from mcem_ros.nodes.common import (
    QOS_HISTORY,
    QOS_LATCHED,
    QOS_STEPS,
    QOS_STEPS_OUT,
    BaseNode,
    ParameterError,
    Params,
    check_overrides,
    declare_fields,
    declare_settings,
    declare_task,
    publisher,
    run_node,
    subscription,
    warn_once,
)
from mcem_ros.nodes.live import LiveView, declare_live

#: the node's own parameters; those of the dispatcher and the intake are theirs, the learner's
#: settings are mcem_ros.learning.settings.FIELDS
NODE_PARAMETERS: Table = (
    Field("iterations", "int", 0, "stop after this many iterations (0 = run on)", 0, 10**7),
    Field("checkpoint", "str", "", "checkpoint file, written after every iteration ('' = none)"),
    Field("resume", "bool", True, "resume from the checkpoint when it exists"),
    Field("reuse_bags", "str_list", [""], "bags whose episodes seed the reuse buffer"),
    Field("run_id", "str", "", "identity of the run on every message ('' = the checkpoint's, else "
          "a new random one)"),
) + dispatch.PARAMETERS + intake.PARAMETERS

class LearnerNode(BaseNode):
    """Thin wiring around the learner (:mod:`mcem_ros.learning`), the worker bookkeeping
    (:class:`mcem_ros.control.dispatch.Dispatcher`) and the episodes' way to the learner
    (:class:`mcem_ros.control.intake.EpisodeIntake`)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("learner", **kwargs)
        task = declare_task(self, "task whose defaults apply")
        pp = declare_fields(self, POLICY_PARAMETERS,
                            context={"task": task, "model": task.make_model() if task.has_model else None})
        obs_dim, blocks = pp.obs_dim, parse_blocks(pp.features)
        self.policy = make_policy(blocks, obs_dim)
        settings = declare_settings(self, task)
        p = declare_fields(self, NODE_PARAMETERS)
        self.iterations, self.checkpoint = p["iterations"], p["checkpoint"]
        live = declare_live(self)
        self.core = self.open(task, settings, p)
        self.run_id = self.core.run_id
        self.scope = RunScope(self.run_id, warn=warn_once(self), since_ns=self.get_clock().now().nanoseconds)
        self.algorithm = settings.algorithm
        self.dispatch = Dispatcher.from_params(self.core, p, self.iterations)
        self.intake = EpisodeIntake.from_params(self.dispatch, p)
        self.failure = ""  #: why the run stopped without finishing ('' = it did not)
        self.stats_pub = publisher(self, IterationStats, "stats", QOS_HISTORY)
        self.pubs: dict[str, Any] = {}  #: worker -> its `policy` publisher
        self.logs: dict[str, Any] = {}  #: worker -> its `assignments` publisher
        self.subs: dict[str, list[Any]] = {}  #: worker -> its steps, reward, episode subscriptions
        self.msgs: dict[str, Any] = {}  #: worker -> the assignment message in flight
        for ns in self.dispatch.workers:
            pre = f"{ns.rstrip('/')}/" if ns else ""
            self.pubs[ns] = publisher(self, PolicyParams, pre + "policy", QOS_LATCHED)
            # every assignment also on `assignments` (deep, transient local): the latched
            # `policy` keeps only the latest one, the recorder needs all of them
            self.logs[ns] = publisher(self, PolicyParams, pre + "assignments", QOS_STEPS_OUT)
            self.subs[ns] = [  # the two bulk topics arrive serialized, decoded straight into arrays
                subscription(self, Step, pre + "steps", lambda m, n=ns: self.on_step(n, m),
                             QOS_STEPS, raw=True),
                subscription(self, Reward, pre + "reward", lambda m, n=ns: self.on_reward(n, m),
                             QOS_STEPS, raw=True),
                subscription(self, EpisodeEvent, pre + "episode",
                             lambda m, n=ns: self.on_event(n, m), QOS_STEPS)]
            if p["wait_recorded"]:  # no work for the worker until its recorder is there
                self.subs[ns].append(subscription(
                    self, EpisodeEvent, pre + "recorded", lambda m, n=ns: self.on_recorded(n, m), QOS_STEPS))
        self.live = LiveView.serve(self, live, task=task.name, blocks=blocks, obs_dim=obs_dim,
                                   workers=list(self.dispatch.workers)) if live else None
        self.finished: Future[bool] = Future()  #: done once `iterations` are complete
        self.on_result = None  #: optional callback(IterationResult), e.g. progress display
        check_overrides(self)  # before anything is handed out
        self.create_timer(0.2, self.on_timer)
        self.assign_idle()

    def open(self, task, settings: Params, p: Params):
        """The learner, resumed from the checkpoint or new, its reuse buffer seeded from ``reuse_bags``."""
        resumed = p["resume"] and self.checkpoint and os.path.exists(self.checkpoint)
        try:
            core = open_learner(settings, task, self.policy,
                                self.checkpoint if p["resume"] else "", p["run_id"])
        except ValueError as exc:
            raise ParameterError(f"learner: {exc}") from exc
        if resumed:
            self.get_logger().info(f"resumed run '{core.run_id}' from {self.checkpoint} at "
                                   f"iteration {core.iteration}")
        if bags := [b for b in p["reuse_bags"] if b]:
            from mcem_ros.bag.reconstruct import seed_from_bags  # only when the run seeds from bags
            try:
                added, damaged = seed_from_bags(core, bags)
            except ValueError as exc:
                raise ParameterError(f"learner: parameter 'reuse_bags': {exc}") from exc
            for line in damaged:
                self.get_logger().warning(line)
            self.get_logger().info(f"reuse buffer seeded with {added} episodes from {bags}")
        return core

    # -- inputs -----------------------------------------------------------------------------
    def on_step(self, worker: str, data: bytes) -> None:
        f = step_from_bytes(data)
        if not self.scope.accepts(f.run_id, "steps"):
            return
        if self.live is not None:
            self.live.on_step(worker, f)
        self.intake.step(worker, f.episode_id, StepRecord(
            f.t, f.stamp_ns, f.x, f.phi, f.eps, f.u_raw, f.u_applied))

    def on_reward(self, worker: str, data: bytes) -> None:
        f = reward_from_bytes(data)
        if not self.scope.accepts(f.run_id, "reward", f.stamp_ns):
            return
        self.intake.reward(worker, f.stamp_ns, f.reward, f.native)

    def on_event(self, worker: str, m: EpisodeEvent) -> None:
        if not self.scope.accepts(m.run_id, "episode event"):
            return
        if m.event == EpisodeEvent.START:
            self.intake.started(worker, m.episode_id, m.horizon)
        elif self.intake.ended(worker, m.episode_id, m.steps, m.terminal, m.event == EpisodeEvent.ABORT,
                               m.reason, time.monotonic()):
            self.collect()

    def on_recorded(self, worker: str, m: EpisodeEvent) -> None:
        """The recorder's acknowledgment: the episode is complete in the bag."""
        if not self.scope.accepts(m.run_id, "recorded"):
            return
        self.intake.acked(worker, m.episode_id, m.steps, time.monotonic())
        self.collect()

    def on_timer(self) -> None:
        for a in self.dispatch.check(time.monotonic(), self.links):
            if isinstance(a, Resend):
                self.pubs[a.worker].publish(self.msgs[a.worker])
            elif isinstance(a, Lost):
                self.get_logger().error(a.message)
                self.intake.lost(a.worker, a.episode_id)
        self.collect()

    def links(self, worker: str) -> Links:
        """The worker's topics without a publisher, and its policy's subscriber count."""
        return Links([s.topic_name for s in self.subs[worker] if s.get_publisher_count() == 0],
                     self.pubs[worker].get_subscription_count())

    # -- learning ---------------------------------------------------------------------------
    def collect(self) -> None:
        """Complete episodes to the learner, unusable ones back; the update when it is due;
        then work for the idle workers."""
        c = self.intake.collect(time.monotonic())
        for line in c.errors:
            self.get_logger().error(line)
        for line in c.warnings:
            self.get_logger().warning(line)
        if self.live is not None:
            for worker, ep in c.assembled:
                self.live.on_episode(worker, ep)
            for d in c.dropped:
                self.live.on_dropped(d)
        if self.core.ready and not self.dispatch.done:
            self.iterate()
        self.assign_idle()  # (it may find that no worker stays connected: a stop too)
        # done, or the run cannot make progress (the checkpoint holds every finished iteration)
        self.failure = self.dispatch.stopped
        if self.dispatch.done and not self.finished.done():
            self.finished.set_result(not self.failure)

    def iterate(self) -> None:
        """The update, its checkpoint, then its stats (the checkpoint is the truth: what a
        kill leaves after it is an iteration that resume knows)."""
        res = self.core.update()
        self.dispatch.new_iteration()
        try:
            if self.checkpoint:
                self.core.save_checkpoint(self.checkpoint)
            self.stats_pub.publish(stats_to_msg(res, run_id=self.run_id,
                                                stamp=self.get_clock().now().nanoseconds))
            if self.live is not None:
                self.live.on_iteration(res, self.run_id)
            if self.on_result is not None:
                self.on_result(res)  # (a composed run writes its run folder here)
        except OSError as exc:  # e.g. a full disk: the run stops, what was written is kept
            self.dispatch.stopped = write_failure_line(exc, self.checkpoint or "the run folder")
            return
        self.get_logger().info(res.line())

    def assign_idle(self) -> None:
        for a in self.dispatch.assign(time.monotonic(), self.links):
            if isinstance(a, Waiting):
                # hand out nothing until steps, rewards and events of this worker can reach us
                self.get_logger().info(f"waiting for the nodes of worker {a.worker or '/'}",
                                       throttle_duration_sec=5.0)
            elif isinstance(a, Assign):
                msg = policy_to_msg(a.spec, run_id=self.run_id, block_sizes=self.policy.block_sizes,
                                    algorithm=self.algorithm, stamp=self.get_clock().now().nanoseconds)
                self.msgs[a.worker] = msg
                self.pubs[a.worker].publish(msg)
                self.logs[a.worker].publish(msg)

    @property
    def done(self) -> bool:
        """All `iterations` are done: run_node stops spinning (nothing more is handed out)."""
        return self.dispatch.done

    def destroy_node(self) -> None:
        live = getattr(self, "live", None)
        if live is not None:
            live.close()
        super().destroy_node()


def main(args=None) -> int:
    return run_node(LearnerNode, "learner", __doc__, args)


if __name__ == "__main__":
    raise SystemExit(main())
