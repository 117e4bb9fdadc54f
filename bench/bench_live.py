"""Lockstep steps/s with the live view on and a client subscribed, as a ratio to the live view off.

Both measured in this run, on the composed mdp2d stack without a bag: steady-state steps/s is
the steps of iterations 1.. over the time between their updates (start-up excluded). The client
is a separate process (like the Foxglove app) that subscribes every channel and reads all it gets.
Target: ratio >= 0.9. BENCH_LIVE_PAIRS (default 2) sets the number of off/on pairs.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(80 + os.getpid() % 10))
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench_stack import ITER, steps_per_iteration  # noqa: E402 (the same run and its steps)


def client_main(port: int) -> None:
    """`bench_live.py --client PORT`: subscribe every channel, read until the server goes away."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol
    deadline = time.monotonic() + 120
    while True:
        try:
            ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol("foxglove.sdk.v1")],
                         open_timeout=2, max_size=None).__enter__()
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
    counts = {"messages": 0, "bytes": 0}
    try:
        while True:
            frame = ws.recv()
            if isinstance(frame, str):
                m = json.loads(frame)
                if m.get("op") == "advertise":
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": c["id"], "channelId": c["id"]} for c in m["channels"]]}))
                continue
            counts["messages"] += 1
            counts["bytes"] += len(frame)
    except (ConnectionClosed, KeyboardInterrupt):
        pass
    print(json.dumps(counts), flush=True)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stack_rate(counts: list, live: bool, with_client: bool = True) -> tuple:
    """(steps/s, messages the client received) of one composed run."""
    from mcem_ros.app.launch import Stopper
    from mcem_ros.app.run import RunPlan, run_composed
    port = free_port() if live else 0
    client = None
    if live and with_client:
        client = subprocess.Popen([sys.executable, __file__, "--client", str(port)],
                                  stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        with tempfile.TemporaryDirectory() as d:
            args = argparse.Namespace(config=str(REPO / "config/mdp2d.yaml"), iterations=ITER,
                                      workers=1, processes=False, out=f"{d}/run", algorithm=None,
                                      horizon=None, seed=None, set=[], no_bag=True,
                                      executor="events", quiet=True,
                                      live=f"127.0.0.1:{port}" if live else None)
            opts = RunPlan.from_args(args)
            opts.out.mkdir(parents=True)
            stamps = []
            with Stopper() as stopper:
                run_composed(opts, lambda row: stamps.append(time.perf_counter()), stopper)
            assert len(stamps) == ITER, stamps
        got = None
        if client is not None:
            out = client.communicate(timeout=30)[0]
            got = json.loads(out.strip().splitlines()[-1])["messages"]
        return sum(counts[1:]) / (stamps[-1] - stamps[0]), got
    finally:
        if client is not None and client.poll() is None:
            os.killpg(client.pid, signal.SIGKILL)
            client.wait(5)


def on_step_cost(n: int = 200_000) -> float:
    """Seconds per LiveView.on_step call, a client subscribed to everything (in this process)."""
    from mcem_ros.interfaces.cdr import StepFields
    from mcem_ros.learning.tasks import get_task
    from mcem_ros.nodes.live import LiveView
    live = LiveView("0", task="mdp2d", blocks=get_task("mdp2d").blocks, obs_dim=2)
    client = subprocess.Popen([sys.executable, __file__, "--client", str(live.port)],
                              stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while not (live.state[""].has_sinks() and live.command[""].has_sinks()):
            if time.monotonic() > deadline:
                raise RuntimeError("the client did not subscribe within 30 s")
            time.sleep(0.02)
        x, u = np.array([1.0, 0.0]), np.array([0.5])
        steps = [StepFields(t, "", 1, 0, t, x, x, x, u, u) for t in range(1000)]
        t0 = time.perf_counter()
        for i in range(n):
            live.on_step("", steps[i % 1000])
        return (time.perf_counter() - t0) / n
    finally:
        live.close()
        client.communicate(timeout=30)


def main() -> None:
    """Time learning runs with and without the live view (and a client) in alternating pairs."""
    pairs = int(os.environ.get("BENCH_LIVE_PAIRS", "2"))
    counts = steps_per_iteration()
    off, on, bare, received = [], [], [], []
    for _ in range(pairs):
        off.append(stack_rate(counts, live=False)[0])
        rate, got = stack_rate(counts, live=True)
        on.append(rate)
        received.append(got)
        bare.append(stack_rate(counts, live=True, with_client=False)[0])
    r_off, r_on, r_bare = float(np.mean(off)), float(np.mean(on)), float(np.mean(bare))
    fmt = lambda v: ", ".join(f"{x:.0f}" for x in v)  # noqa: E731
    print(f"lockstep steps/s, composed mdp2d, {pairs} round(s): live off {r_off:.0f} ({fmt(off)}); "
          f"live on + 1 client {r_on:.0f} ({fmt(on)}), client received {received} messages; "
          f"live on, no client {r_bare:.0f} ({fmt(bare)})")
    print(f"ratio live on + client / off: {r_on / r_off:.3f} (target >= 0.9); "
          f"live on without a client / off: {r_bare / r_off:.3f}")
    cost = on_step_cost()
    print(f"LiveView.on_step: {cost * 1e6:.2f} us per step with a client subscribed "
          f"(decimated to 30/s), {cost * r_off * 100:.2f} % of a step at {r_off:.0f} steps/s")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--client":
        client_main(int(sys.argv[2]))
    else:
        main()
