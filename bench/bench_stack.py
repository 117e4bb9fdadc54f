"""Lockstep throughput of the ROS 2 stack vs a raw rclpy ping-pong, and realtime timing.

Prints: steps/s through the stack (composed, multi-process), round trips/s of a raw rclpy
ping-pong with the same message sizes (same process / two processes) measured in this run,
their ratios, and for a 100 Hz realtime controller in the whole learning stack (2-D MDP sim in
realtime mode, the learner updating every 5 episodes, the recorder writing the bag): the
controller's timer period error p50/p99/max and the periods over 15 ms, composed (the default:
the controller in its own process; or on its own executor thread), with and without SCHED_FIFO
and garbage collection at episode boundaries, and one process per node. BENCH_REALTIME_S (default 60) sets the
realtime duration (BENCH_REALTIME_VARIANTS=0,3 picks variants); ``--realtime-only`` skips the
lockstep part, ``--lockstep-only`` the realtime part; ``--profile`` profiles a composed lockstep
run with cProfile instead.
"""
from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(90 + os.getpid() % 10))
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import rclpy  # noqa: E402
from mcem_msgs.msg import CommandVector, StateVector  # noqa: E402
from rclpy.context import Context  # noqa: E402

from mcem_ros.app.run import RunPlan  # noqa: E402
from mcem_ros.learning.rollout import train  # noqa: E402
from mcem_ros.learning.tasks import get_task, make_policy  # noqa: E402
from mcem_ros.nodes.common import QOS_RELIABLE, QOS_STATE, make_executor  # noqa: E402

ITER, EPISODES = 4, 50
#: steps (round trips) per CPU second of this process: composed stack (False), ping-pong ("pp")
CPU_RATE: dict = {}


def steps_per_iteration() -> list:
    """Steps of each iteration: the batch learner built from the same config settings (and
    seeds) runs the same episodes as the stack."""
    from mcem_ros.core.config import load_config
    from mcem_ros.learning.learner import Learner
    from mcem_ros.learning.settings import learner_settings
    task = get_task("mdp2d")
    model, policy = task.make_model(), make_policy(task.blocks, 2)
    settings = learner_settings(load_config(REPO / "config/mdp2d.yaml")["learner"], task)
    assert settings.values["episodes_per_iteration"] == EPISODES
    learner = Learner.from_settings(policy, settings, list(task.theta0))
    import mcem_ros.learning.rollout as ro
    orig, counts = ro.rollout, []

    def counting(*a, **kw):
        eps = orig(*a, **kw)
        counts.append(sum(e.length for e in eps))
        return eps
    ro.rollout = counting
    try:
        train(model, policy, learner, ITER)
    finally:
        ro.rollout = orig
    return counts


def stack_rate(processes: bool, counts: list, profile: str = "", recorded: str = "") -> float:
    """Steady-state steps/s: the steps of iterations 1.. over the time between their updates
    (start-up, discovery and shutdown excluded). ``profile``: write cProfile stats there.
    ``recorded``: 'true' or 'false' records a bag, the learner waiting for the recorder's
    acknowledgments or not ('' = no recorder)."""
    from mcem_ros.app.run import Stopper, run_composed, run_processes
    with tempfile.TemporaryDirectory() as d:
        sets = [f"learner.wait_recorded={recorded}"] if recorded else []
        args = argparse.Namespace(config=str(REPO / "config/mdp2d.yaml"), iterations=ITER, workers=1,
                                  processes=processes, out=f"{d}/run", algorithm=None, horizon=None,
                                  seed=None, set=sets, no_bag=not recorded, bags=f"{d}/bags",
                                  executor="events", quiet=True)
        opts = RunPlan.from_args(args)
        opts.out.mkdir(parents=True)
        stamps = []
        launch = run_processes if processes else run_composed
        prof = None
        if profile:
            import cProfile
            prof = cProfile.Profile()
            prof.enable()
        launch(opts, lambda row: stamps.append((time.perf_counter(), time.process_time())), Stopper())
        if prof is not None:
            prof.disable()
            prof.dump_stats(profile)
        assert len(stamps) == ITER, stamps
        n = sum(counts[1:])
        CPU_RATE[(processes, recorded)] = n / (stamps[-1][1] - stamps[0][1])
        return n / (stamps[-1][0] - stamps[0][0])


READY = -1.0  #: x[0] of the pong's "my publisher is matched" announcements


def add_pong(node) -> None:
    """Answer each command with a state; announce READY until the first command arrives."""
    pub = node.create_publisher(StateVector, "bench_state", QOS_STATE)
    started = []

    def on_cmd(m):
        started.append(True)
        pub.publish(StateVector(x=[m.u[0], 0.0]))

    def announce():
        if not started and pub.get_subscription_count():
            pub.publish(StateVector(x=[READY, 0.0]))
    node.create_subscription(CommandVector, "bench_cmd", on_cmd, QOS_RELIABLE)
    node.create_timer(0.05, announce)


def pong_main() -> None:
    """The ping-pong peer as its own process (``bench_stack.py --pong``)."""
    rclpy.init()
    node = rclpy.create_node("pong")
    add_pong(node)
    ex = make_executor("events")
    ex.add_node(node)
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
    except KeyboardInterrupt:
        pass


def pingpong(ctx, n: int, separate: bool) -> float:
    """Round trips/s: command (1 float) out, state (2 floats) back."""
    ping = rclpy.create_node("ping", context=ctx)
    ex = make_executor("events", ctx)
    ex.add_node(ping)
    proc = None
    if separate:
        proc = subprocess.Popen([sys.executable, __file__, "--pong"], start_new_session=True)
    else:
        pong = rclpy.create_node("pong", context=ctx)
        add_pong(pong)
        ex.add_node(pong)
    cmd = ping.create_publisher(CommandVector, "bench_cmd", QOS_RELIABLE)
    got, ready = [0], []

    def on_state(m):
        if m.x[0] == READY:
            ready.append(True)
            return
        got[0] += 1
        if got[0] < n:
            cmd.publish(CommandVector(u=[1.0]))
    ping.create_subscription(StateVector, "bench_state", on_state, QOS_STATE)
    deadline = time.monotonic() + 30
    # both directions matched: the pong's publisher reaches us, ours reaches it
    while not ready or cmd.get_subscription_count() == 0:
        if time.monotonic() > deadline:
            raise RuntimeError("ping-pong peers did not match within 30 s")
        ex.spin_once(timeout_sec=0.05)
    t0, c0 = time.perf_counter(), time.process_time()
    cmd.publish(CommandVector(u=[1.0]))
    while got[0] < n:
        ex.spin_once(timeout_sec=0.5)
    rate = n / (time.perf_counter() - t0)
    if not separate:
        CPU_RATE["pp"] = n / (time.process_time() - c0)
    ex.shutdown()
    ping.destroy_node()
    if proc is not None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    return rate


def realtime(seconds: float) -> dict:
    """Controller + sim in realtime mode at 100 Hz: command publication periods."""
    from mcem_msgs.msg import PolicyParams
    from rclpy.parameter import Parameter

    from mcem_ros.nodes.common import QOS_LATCHED
    from mcem_ros.nodes.controller import Controller
    from sim_nodes.mdp2d_sim import MDP2DSim

    ctx = Context()
    rclpy.init(context=ctx)
    p = [Parameter("mode", value="realtime"), Parameter("rate_hz", value=100.0)]
    sim, ctrl = MDP2DSim(context=ctx, parameter_overrides=p), Controller(context=ctx, parameter_overrides=p)
    probe = rclpy.create_node("rt_probe", context=ctx)
    stamps = []
    probe.create_subscription(CommandVector, "command", lambda m: stamps.append(time.perf_counter()), QOS_RELIABLE)
    pol = probe.create_publisher(PolicyParams, "policy", QOS_LATCHED)
    m = PolicyParams(episode_id=0, horizon=2**31 - 1, run_seed=1, theta=[5.0, -1.0], sigma=[0.5, 0.5],
                     block_sizes=[2], algorithm="mcem")
    m.header.stamp = probe.get_clock().now().to_msg()
    pol.publish(m)
    ex = make_executor("events", ctx)
    for node in (sim, ctrl, probe):
        ex.add_node(node)
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        ex.spin_once(timeout_sec=0.05)
    ex.shutdown()
    for node in (sim, ctrl, probe):
        node.destroy_node()
    ctx.try_shutdown()
    per = np.diff(np.array(stamps[10:]))
    err = np.abs(per - 0.01) * 1e3
    return dict(rate=len(per) / (stamps[-1] - stamps[10]), p50=float(np.percentile(err, 50)),
                p99=float(np.percentile(err, 99)), missed=int(np.sum(per > 0.015)), n=len(per))


def realtime_stack(seconds: float, processes: bool, gc_mode: str = "episodes", rt_priority: int = 20,
                   isolation: str = "process") -> dict:
    """The whole learning stack in realtime at 100 Hz for ``seconds``: the controller's timer
    ticks (read from the node when composed, from its timing log line with --processes)."""
    from mcem_ros.app import launch
    from mcem_ros.app.run import run_stack
    with tempfile.TemporaryDirectory() as d:
        sets = ["controller.mode=realtime", "controller.rate_hz=100.0", "mdp2d_sim.mode=realtime",
                "mdp2d_sim.rate_hz=100.0", "learner.episodes_per_iteration=5",
                "mcem_run.evaluation={runs: 0}", f"controller.gc={gc_mode}", f"controller.rt_priority={rt_priority}",
                f"controller.isolation={isolation}"]
        args = argparse.Namespace(config=str(REPO / "config/mdp2d.yaml"), iterations=100000,
                                  workers=1, processes=processes, out=f"{d}/run", algorithm=None,
                                  horizon=None, seed=None, set=sets, no_bag=False, bags=f"{d}/bags",
                                  executor="events", quiet=True)
        made: list = []
        make = launch._make_node

        def keep(plan, ctx):
            made.append(make(plan, ctx))
            return made[-1]
        launch._make_node = keep  # only to read the controller's tick times afterwards
        stop = threading.Timer(seconds, lambda: os.kill(os.getpid(), signal.SIGINT))
        stop.start()
        try:
            run_stack(RunPlan.from_args(args))
        finally:
            stop.cancel()
            launch._make_node = make
        import json
        updates = len(json.loads((Path(d) / "run" / "stats.json").read_text())["iterations"])
        ctrl = [n for n in made if hasattr(n, "tick_times")]
        if ctrl:
            ticks = ctrl[0].tick_times()
            err = np.abs(np.diff(ticks) - 0.01) * 1e3
            return dict(p50=float(np.percentile(err, 50)), p99=float(np.percentile(err, 99)),
                        max=float(err.max()), over=int(np.sum(np.diff(ticks) > 0.015)), n=len(err),
                        updates=updates, gc=ctrl[0].gc_seconds * 1e3)
        log = (Path(d) / "run" / "logs" / "controller.log").read_text()  # its own process
        m = re.search(r"timer: (\d+) ticks since .* p50 ([\d.]+) ms p99 ([\d.]+) ms max ([\d.]+) ms; "
                      r"periods over 1.5/rate_hz: (\d+); longest collection at an episode "
                      r"boundary ([\d.]+) ms", log)
        if m is None:
            raise RuntimeError(f"no timing line in the controller log:\n{log[-2000:]}")
        return dict(p50=float(m[2]), p99=float(m[3]), max=float(m[4]), over=int(m[5]), n=int(m[1]),
                    updates=updates, gc=float(m[6]))


def print_realtime(secs: float) -> None:
    own, thread = "composed, controller in its own process", "composed, controller on its own executor thread"
    variants = [  # the default first
        (False, "episodes", 20, "process", f"{own}, SCHED_FIFO 20, gc episodes"),
        (False, "default", 20, "process", f"{own}, SCHED_FIFO 20, gc default"),
        (False, "episodes", 0, "process", f"{own}, normal scheduling, gc episodes"),
        (False, "episodes", 20, "thread", f"{thread}, SCHED_FIFO 20, gc episodes"),
        (False, "default", 20, "thread", f"{thread}, SCHED_FIFO 20, gc default"),
        (True, "episodes", 20, "process", "one process per node, SCHED_FIFO 20, gc episodes")]
    only = os.environ.get("BENCH_REALTIME_VARIANTS")  # e.g. "0,3"
    for i, (processes, gc_mode, prio, isolation, what) in enumerate(variants):
        if only and str(i) not in only.split(","):
            continue
        rt = realtime_stack(secs, processes, gc_mode, prio, isolation)
        verdict = "met" if rt["p99"] <= 1.0 and rt["over"] == 0 else "MISSED"
        print(f"realtime stack at 100 Hz for {secs:.0f} s ({what}; {rt['updates']} learner updates, "
              f"recorder on): period error p50 {rt['p50']:.3f} ms p99 {rt['p99']:.3f} ms max "
              f"{rt['max']:.2f} ms, periods over 15 ms {rt['over']} of {rt['n']}, longest "
              f"boundary collection {rt['gc']:.2f} ms "
              f"(target p99 <= 1 ms, none over 15 ms: {verdict})", flush=True)


def main() -> None:
    secs = float(os.environ.get("BENCH_REALTIME_S", "60"))
    if "--realtime-only" in sys.argv:
        print_realtime(secs)
        return
    if "--profile" in sys.argv:
        import pstats
        counts = steps_per_iteration()
        out = "/tmp/bench_stack.prof"
        rate = stack_rate(False, counts, profile=out)
        print(f"composed lockstep under cProfile: {rate:.0f} steps/s; stats in {out}")
        pstats.Stats(out).sort_stats("tottime").print_stats(25)
        return
    counts = steps_per_iteration()
    composed = stack_rate(False, counts)
    multi = stack_rate(True, counts)
    ctx = Context()
    rclpy.init(context=ctx)
    pp_one = pingpong(ctx, 20000, separate=False)
    pp_two = pingpong(ctx, 5000, separate=True)
    ctx.try_shutdown()
    print(f"lockstep stack, steady state over {sum(counts[1:])} steps (iterations 1..{ITER - 1} of "
          f"{EPISODES} episodes, 2-D MDP, no recorder):")
    print(f"  composed      {composed:9.0f} steps/s   raw ping-pong one process {pp_one:9.0f} /s   "
          f"ratio {composed / pp_one:.2f} (target >= 0.35)")
    print(f"  composed per CPU second {CPU_RATE[(False, '')]:9.0f} steps   raw ping-pong one process "
          f"{CPU_RATE['pp']:9.0f}   ratio {CPU_RATE[(False, '')] / CPU_RATE['pp']:.2f} (less sensitive to "
          f"other load on the machine)")
    print(f"  multi-process {multi:9.0f} steps/s   raw ping-pong two processes {pp_two:7.0f} /s   "
          f"ratio {multi / pp_two:.2f}")
    acked, unacked = stack_rate(False, counts, recorded="true"), stack_rate(False, counts, recorded="false")
    print(f"  composed with the recorder: updates waiting for its acknowledgments {acked:9.0f} steps/s, "
          f"not waiting {unacked:9.0f} steps/s, ratio {acked / unacked:.2f}; per CPU second "
          f"{CPU_RATE[(False, 'true')] / CPU_RATE[(False, 'false')]:.2f}")
    if "--lockstep-only" in sys.argv:
        return
    rt = realtime(secs)
    print(f"realtime controller at 100 Hz for {secs:.0f} s: {rt['rate']:.2f} Hz achieved, period error "
          f"p50 {rt['p50']:.2f} ms p99 {rt['p99']:.2f} ms, missed periods (> 15 ms) {rt['missed']} of {rt['n']} "
          f"(controller + sim only, periods at the receiver)")
    print_realtime(secs)


if __name__ == "__main__":
    pong_main() if sys.argv[1:] == ["--pong"] else main()
