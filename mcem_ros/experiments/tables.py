"""Summaries of a sweep's results (learning curves, final-value and timing tables) and its
files: results.csv (every row of every run) and summary.json."""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from mcem_ros.experiments.results import RunResult, Timing

if TYPE_CHECKING:
    from mcem_ros.experiments.common import Experiment  # type only


def curves(results: Sequence[RunResult], column: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """method -> (iterations (K',), values (seeds, K')) for the rows where ``column`` is set."""
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    by: dict[str, list[RunResult]] = {}
    for r in results:
        by.setdefault(r.method, []).append(r)
    for key, runs in by.items():
        its = [row["iteration"] for row in runs[0].rows if _finite(row.get(column))]
        vals = np.array([[row[column] for row in run.rows if row["iteration"] in its
                          and _finite(row.get(column))] for run in runs], dtype=float)
        if its and vals.ndim == 2 and vals.shape[1] == len(its):
            out[key] = (np.asarray(its), vals)
    return out


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(float(v))


def stats(v: npt.ArrayLike) -> dict[str, float]:
    """mean, std (ddof 1), standard error, min, max, n."""
    a = np.asarray(v, dtype=float)
    n = a.size
    sd = float(np.std(a, ddof=1)) if n > 1 else 0.0
    return {"mean": float(np.mean(a)), "std": sd, "se": sd / math.sqrt(n) if n else float("nan"),
            "min": float(np.min(a)), "max": float(np.max(a)), "n": int(n)}


def final_table(results: Sequence[RunResult], column: str, reference: str | None = None,
                iteration: int | None = None) -> dict[str, dict[str, Any]]:
    """Per method: stats of ``column`` at the last evaluated iteration (or ``iteration``), and the
    paired difference to ``reference`` over common seeds."""
    cur = curves(results, column)
    table: dict[str, dict[str, Any]] = {}
    finals: dict[str, dict[int, float]] = {}
    for key, (its, vals) in cur.items():
        j = len(its) - 1 if iteration is None else int(np.flatnonzero(its == iteration)[0])
        seeds = [r.seed for r in results if r.method == key]
        finals[key] = dict(zip(seeds, vals[:, j]))
        table[key] = {"iteration": int(its[j]), "start": stats(vals[:, 0]), "final": stats(vals[:, j])}
    if reference in finals:
        for key, f in finals.items():
            common = sorted(set(f) & set(finals[reference]))
            if key == reference or not common:
                continue
            d = np.array([f[s] - finals[reference][s] for s in common])
            table[key]["minus_" + reference] = stats(d)
            table[key]["wins_vs_" + reference] = int(np.sum(d > 0))
    return table


def timing_table(results: Sequence[RunResult]) -> dict[str, dict[str, float]]:
    """Per method: summed wall seconds by phase over its runs."""
    out: dict[str, Timing] = {}
    for r in results:
        out.setdefault(r.method, Timing()).add(r.timing)
    total = Timing()
    for t in out.values():
        total.add(t)
    res = {k: {**dataclasses.asdict(t), "total": t.total} for k, t in out.items()}
    res["all"] = {**dataclasses.asdict(total), "total": total.total}
    return res


def write_results(out_dir: str, exp: Experiment, results: Sequence[RunResult],
                  summary: dict[str, Any]) -> tuple[str, str]:
    """results.csv (every row of every run) and summary.json in ``out_dir``."""
    os.makedirs(out_dir, exist_ok=True)
    rows = [row for r in results for row in r.rows]
    cols: list[str] = []
    for row in rows:
        for c in row:
            if c not in cols:
                cols.append(c)
    csv_path = os.path.join(out_dir, "results.csv")
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, restval="")
        w.writeheader()
        for row in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    json_path = os.path.join(out_dir, "summary.json")
    doc = {"experiment": exp.name, "config": exp.config,
           "methods": [dataclasses.asdict(m) for m in exp.methods() if m.key in {r.method for r in results}],
           "runs": [{"method": r.method, "seed": r.seed, "theta_final": r.theta_final,
                     "timing": dataclasses.asdict(r.timing), **r.extra} for r in results],
           **summary}
    with open(json_path, "w") as fh:
        json.dump(doc, fh, indent=1, default=_json_default)
    return csv_path, json_path


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON-able: {type(o).__name__}")
