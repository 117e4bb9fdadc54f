"""Wall time of a reduced Fig. 1 sweep (2-D MDP, every method) and where the time goes.

Usage: python bench/bench_experiments.py [--seeds N] [--iterations K] [--workers W]
Default: 3 seeds x 20 iterations, one process (the full run is 10 x 50 with 2 workers).
"""
from __future__ import annotations

import argparse
import time

from mcem_ros.experiments import get_experiment
from mcem_ros.experiments.sweep import sweep
from mcem_ros.experiments.tables import timing_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args()
    exp = get_experiment("mdp2d")
    t0 = time.perf_counter()
    res = sweep(exp, range(a.seeds), a.iterations, workers=a.workers, progress=False)
    wall = time.perf_counter() - t0
    tt = timing_table(res)
    n_runs = len(res)
    steps = {k: sum(row.get("learn_steps", 0) for r in res if r.method == k for row in r.rows)
             for k in tt if k != "all"}
    print(f"Fig. 1 sweep (reduced): {len(exp.methods())} methods x {a.seeds} seeds x {a.iterations} "
          f"iterations = {n_runs} runs, workers={a.workers}")
    print(f"wall time: {wall:.2f} s  ({wall / n_runs:.2f} s per run)")
    print(f"{'method':<18} {'simulation':>10} {'update':>8} {'evaluation':>10} {'total':>8} "
          f"{'learn steps':>11} {'us/step':>8}")
    for k, t in tt.items():
        st = sum(steps.values()) if k == "all" else steps[k]
        print(f"{k:<18} {t['simulation']:>10.2f} {t['update']:>8.2f} {t['evaluation']:>10.2f} "
              f"{t['total']:>8.2f} {st:>11d} {1e6 * t['simulation'] / max(st, 1):>8.1f}")
    a_ = tt["all"]
    print("share of measured time: simulation {:.0%}, update {:.0%}, evaluation {:.0%}".format(
        a_["simulation"] / a_["total"], a_["update"] / a_["total"], a_["evaluation"] / a_["total"]))
    c = exp.config
    print(f"evaluation = {c['eval_runs']} runs x {c['eval_horizon']} steps per theta_k, "
          f"{n_runs * (a.iterations + 1)} thetas")
    full = wall / (a.seeds * a.iterations) * 10 * 50 / (2 if a.workers == 1 else 1)
    print(f"extrapolated full sweep (10 seeds x 50 iterations, 2 workers, ideal 2x): ~{full:.0f} s")


if __name__ == "__main__":
    main()
