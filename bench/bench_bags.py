"""Bag benchmarks: bag size and BagWriter throughput per chunk compression (zstd, lz4, none) for
the same messages, throughput per chunk size, the recorder node over DDS, and the time to rebuild
+ update offline from a synthetic 1,000-episode bag. Prints figures and ratios."""
from __future__ import annotations

import os
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 100)))

from mcem_msgs.msg import Step  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from mcem_ros.bag.export import write_episodes  # noqa: E402
from mcem_ros.bag.offline import OfflineSettings, offline_updates  # noqa: E402
from mcem_ros.bag.reconstruct import reconstruct  # noqa: E402
from mcem_ros.bag.writer import BagWriter  # noqa: E402
from mcem_ros.core.episode import Episode  # noqa: E402
from mcem_ros.learning.rewards import make_transform  # noqa: E402
from mcem_ros.learning.schedules import GeometricSchedule  # noqa: E402
from mcem_ros.learning.tasks import get_task, make_policy  # noqa: E402


def step_bytes(obs: int = 12, n_theta: int = 12, actions: int = 4) -> bytes:
    """A helicopter-sized Step message."""
    s = Step(episode_id=1, t=3, x=[0.1] * obs, phi=[0.2] * n_theta, eps=[0.01] * n_theta,
             u_raw=[0.3] * actions, u_applied=[0.3] * actions)
    return serialize_message(s)


def bench_writer(root: Path, n_episodes: int = 1000) -> None:
    """Bag size and write throughput per chunk compression, for the same messages.

    The messages are those of a 2-D MDP run (policy, START, steps + rewards, END per episode),
    with random states and exploration noise, written with the recorder's run chunk size."""
    from mcem_ros.bag.export import records_for

    recs = list(records_for(synthetic_mdp2d_episodes(n_episodes, seed=1)))
    raw = sum(len(r[2]) for r in recs)
    print(f"BagWriter: {len(recs)} messages of a 2-D MDP run ({raw / 2**20:.1f} MiB of CDR), "
          f"256 KiB chunks")
    sizes = {}
    for compression in ("none", "zstd", "lz4"):
        t0 = time.perf_counter()
        with BagWriter(root / f"c_{compression}", chunk_bytes=256 * 1024,
                       compression=compression) as w:
            for r in recs:
                w.write(*r)
        dt = time.perf_counter() - t0
        sizes[compression] = w.mcap_path.stat().st_size
        print(f"  {compression:>4}: {sizes[compression] / 2**20:7.2f} MiB "
              f"(compressed/uncompressed = {sizes[compression] / sizes['none']:.3f}), "
              f"{len(recs) / dt:>8.0f} msgs/s, {raw / dt / 2**20:5.1f} MiB/s of CDR")
    data = step_bytes()
    n = 100_000
    print(f"BagWriter, zstd: {n} helicopter-sized Step messages of {len(data)} B per chunk size")
    base = None
    for kib in (32, 128, 1024):
        t0 = time.perf_counter()
        with BagWriter(root / f"w{kib}", chunk_bytes=kib * 1024, compression="zstd") as w:
            for i in range(n):
                w.write("/steps", "mcem_msgs/msg/Step", data, 1_000_000 + i)
        dt = time.perf_counter() - t0
        rate = n / dt
        base = base or rate
        print(f"  chunk {kib:>5} KiB: {rate:>10.0f} msgs/s  {rate * len(data) / 2**20:6.1f} MiB/s"
              f"  (x{rate / base:.2f} of 32 KiB)")


_PUBLISHER = """
import sys, time, rclpy
from rclpy.qos import QoSProfile
from mcem_msgs.msg import Step
n = int(sys.argv[1])
rclpy.init()
node = rclpy.create_node("bench_pub")
pub = node.create_publisher(Step, "steps", QoSProfile(depth=5000))
while pub.get_subscription_count() == 0:
    time.sleep(0.05)
time.sleep(0.5)
msg = Step(x=[0.1] * 12, phi=[0.2] * 12, eps=[0.01] * 12, u_raw=[0.3] * 4, u_applied=[0.3] * 4)
t0 = time.perf_counter()
for i in range(n):
    msg.t = i
    pub.publish(msg)
print(f"{n / (time.perf_counter() - t0):.0f}", flush=True)
pub.wait_for_all_acked()
time.sleep(0.5)
rclpy.shutdown()
"""


def bench_recorder(root: Path, n: int = 30_000) -> None:
    """Recorder node (this process) fed by a publisher process over DDS loopback."""
    import subprocess

    import rclpy
    from rclpy.parameter import Parameter

    from mcem_ros.nodes.common import make_executor
    from mcem_ros.nodes.recorder import Recorder

    rclpy.init()
    proc = subprocess.Popen([sys.executable, "-c", _PUBLISHER, str(n)], stdout=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        rec = Recorder(parameter_overrides=[Parameter("bag_dir", value=str(root / "rec")),
                                            Parameter("topics", value=["steps"])])
        ex = make_executor("events")
        ex.add_node(rec)
        first = last = None
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
            c = rec.counts["/steps"]
            if c and first is None:
                first = (time.perf_counter(), c)
            if c and (last is None or c != last[1]):
                last = (time.perf_counter(), c)
        assert proc.stdout is not None  # started with stdout=PIPE
        pub_rate = (proc.stdout.read() or "nan").strip()
        got = rec.counts["/steps"]
        rate = (last[1] - first[1]) / max(last[0] - first[0], 1e-9) if first and last else 0.0
        print(f"recorder node over DDS (publisher process at {pub_rate} msgs/s, reliable "
              f"depth 5000): {rate:.0f} msgs/s recorded, {got}/{n} received")
        rec.close()
        ex.shutdown()
        rec.destroy_node()
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(10)
        rclpy.try_shutdown()


def synthetic_mdp2d_episodes(n: int, seed: int = 0) -> list[Episode]:
    """n episodes shaped like the 2-D MDP with delta = 0.99 (mean length ~100), eps ~ N(0, 0.5)."""
    rng = np.random.default_rng(seed)
    theta, sigma = np.array([5.0, -1.0]), np.full(2, 0.5)
    out: list[Episode] = []
    for i in range(n):
        L = int(rng.geometric(0.01))
        x = rng.normal(size=(L, 2))
        eps = rng.normal(scale=0.5, size=(L, 2))
        u = ((theta + eps) * x).sum(1, keepdims=True)
        out.append(Episode(i, 0, theta, sigma, L - 1, x, x.copy(), eps, u, u,
                           (np.linalg.norm(x, axis=1) < 0.5).astype(float), worker="/"))
    return out


def bench_offline(root: Path, n: int = 1000) -> None:
    """Write n synthetic episodes to a bag, rebuild them and time offline EM updates on them."""
    eps = synthetic_mdp2d_episodes(n)
    steps = sum(e.length for e in eps)
    t0 = time.perf_counter()
    write_episodes(root / "offline", eps)
    t_write = time.perf_counter() - t0
    t0 = time.perf_counter()
    rec = reconstruct(root / "offline")
    t_read = time.perf_counter() - t0
    task = get_task("mdp2d")
    policy = make_policy(task.blocks, 2)
    s = OfflineSettings(policy, GeometricSchedule(0.95, 0.99), np.array([5.2, -1.1]),
                        np.full(2, 0.5), make_transform(None))
    t0 = time.perf_counter()
    its = offline_updates(rec.episodes, s, iterations=5)
    t_upd = (time.perf_counter() - t0) / len(its)
    print(f"offline: {n} episodes, {steps} steps, {2 * steps + 3 * n} messages")
    print(f"  write bag {t_write:.2f} s, rebuild episodes {t_read:.2f} s "
          f"({(2 * steps + 3 * n) / t_read:.0f} msgs/s), one update {t_upd * 1e3:.1f} ms "
          f"(ESS {its[0].ess:.1f}); rebuild/update = {t_read / t_upd:.0f}x")
    assert len(rec.episodes) == n


def main() -> int:
    """Run every bag benchmark in a temporary folder."""
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        bench_writer(root)
        bench_recorder(root)
        bench_offline(root)
    return 0


if __name__ == "__main__":
    sys.exit(main())
