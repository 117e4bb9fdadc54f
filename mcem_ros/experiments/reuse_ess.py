"""Offline reuse figure: the episodes of iteration k, importance-weighted for theta_{k+1}
(what bag reuse and `mcem offline` do with a recorded batch), keep an effective sample size of
ESS / N. Paper method (per-step ratios, eq 16) vs the previous and the new defaults
(parameter-space ratio; the new defaults bound the step so that this ESS is >= trust_ess N).

    python -m mcem_ros.experiments.reuse_ess [--seeds 4] [--first-seed 0] [--iterations 10]
        [--out docs/results/reuse_ess]
"""
from __future__ import annotations

import argparse
import json
import os
from typing import Any

import numpy as np

from mcem_ros.experiments import get_experiment
from mcem_ros.learning.importance import episode_importance
from mcem_ros.learning.rollout import collect_iteration

CASES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("mdp2d", {}), ("robba", {}), ("robba", {"start_scale": 0.5}), ("robba", {"start_scale": 0.3}))
METHODS = (("mcem", "MCEM (paper: per-step ratios)"), ("mcem_prev", "MCEM (previous defaults)"),
           ("mcem_new", "MCEM (new defaults)"))


def reuse_ess(name: str, overrides: dict, method: str, seeds: int, iterations: int,
              first_seed: int = 0) -> np.ndarray:
    """ESS / N of iteration k's episodes at (theta_{k+1}, sigma_{k+1}) (seeds, iterations)."""
    exp = get_experiment(name, **overrides)
    out = np.zeros((seeds, iterations))
    for s in range(seeds):
        lr = exp.make_learner(exp.method(method), first_seed + s)
        for k in range(iterations):
            eps, _ = collect_iteration(exp.model, exp.policy, lr)
            lr.update()
            iw = episode_importance(eps, exp.policy, lr.theta, lr.sigma, lr.importance)
            out[s, k] = iw.ess / len(eps)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--out", default="docs/results/reuse_ess")
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    import matplotlib  # matplotlib: only when plots are drawn
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only when plots are drawn
    summary: dict[str, Any] = {"seeds": list(range(a.first_seed, a.first_seed + a.seeds))}
    fig, axes = plt.subplots(1, len(CASES), figsize=(4 * len(CASES), 3.2), sharey=True)
    for ax, (name, ov) in zip(axes, CASES):
        label = name + ("" if not ov else " " + ",".join(f"{k}={v}" for k, v in ov.items()))
        for key, text in METHODS:
            r = reuse_ess(name, ov, key, a.seeds, a.iterations, a.first_seed)
            summary[f"{label} / {key}"] = {"mean": float(r.mean()), "min": float(r.min()),
                                          "per_iteration_mean": r.mean(axis=0).tolist(),
                                          "per_iteration_min": r.min(axis=0).tolist()}
            ax.plot(np.arange(a.iterations), r.mean(axis=0), "o-", label=text)
            ax.fill_between(np.arange(a.iterations), r.min(axis=0), r.max(axis=0), alpha=0.2)
        ax.axhline(0.3, color="k", ls=":", lw=1)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("iteration k")
    axes[0].set_ylabel("ESS / N of batch k at θ_{k+1}")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(a.out, "reuse_ess.png"), dpi=110)
    with open(os.path.join(a.out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    for k, v in summary.items():
        if k != "seeds":
            print(f"{k}: mean {v['mean']:.3f} min {v['min']:.3f} (iteration 0: {v['per_iteration_mean'][0]:.3f}, "
                  f"min {v['per_iteration_min'][0]:.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
