"""Shared machinery of the experiments: methods, batched deterministic evaluation, one run
(method x seed) with timing, the multi-seed sweep, and the CSV/JSON output."""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
import numpy.typing as npt

from ..episode import discount_weights
from ..learner import Learner
from ..rollout import RewardFns, collect_iteration, deterministic_episodes  # noqa: F401 (re-export)
from ..schedules import schedule_from_spec
from ..checks import check_int


@dataclass(frozen=True)
class Method:
    """One learner configuration of a sweep.

    ``kind`` 'em' = the Learner with ``schedule`` (MCEM or PoWER, eq 23), 'cma' = CMA-ES over theta.
    """

    key: str  #: file-safe id, e.g. 'mcem', 'power_h80', 'power_best10_h80', 'cma'
    label: str  #: legend text
    kind: str = "em"
    schedule: Optional[Dict[str, Any]] = None  #: schedule spec (schedule_from_spec)
    reuse_iterations: int = 0  #: eq-16 reuse of that many past iterations
    per_decision: bool = False
    best_n: int = 0  #: Kober's best-N importance sampling (0 = off)
    #: LearnerSettings overrides: the learner is built by mcem_ros.settings from the package's
    #: defaults (exploration per episode, relative sigma, ...) plus the experiment's gamma,
    #: delta, episodes per iteration and these; None = the paper's learner above
    settings: Optional[Dict[str, Any]] = None

    def __post_init__(self) -> None:
        if self.kind not in ("em", "cma"):
            raise ValueError(f"Method.kind must be 'em' or 'cma', got {self.kind!r}")
        if self.kind == "em" and self.schedule is None and self.settings is None:
            raise ValueError(f"Method {self.key}: kind 'em' needs a schedule spec")


def new_defaults_method(overrides: Optional[Dict[str, Any]] = None) -> Method:
    """MCEM with the package's LearnerSettings defaults (exploration held per episode, sigma
    relative to theta0 and adapted, parameter-space importance reuse); ``overrides`` per task."""
    return Method("mcem_new", "MCEM (new defaults)", "em", settings=dict(overrides or {}))


@dataclass
class Timing:
    """Wall seconds spent in one run, by phase."""

    simulation: float = 0.0  #: rollouts of the learning episodes (CMA: candidate episodes)
    update: float = 0.0  #: M-step / importance weights (CMA: ask + tell)
    evaluation: float = 0.0  #: value of each theta (not part of learning)

    def add(self, other: "Timing") -> None:
        self.simulation += other.simulation
        self.update += other.update
        self.evaluation += other.evaluation

    @property
    def total(self) -> float:
        return self.simulation + self.update + self.evaluation


@dataclass
class RunResult:
    """Rows (one per theta_k, k = 0..K) of one method x seed, plus its final theta and timing."""

    method: str
    seed: int
    rows: List[Dict[str, Any]]
    theta_final: List[float]
    timing: Timing
    extra: Dict[str, Any] = field(default_factory=dict)


def episode_sums(episodes: Sequence[Any], gamma: float, reward_fns: RewardFns) -> Dict[str, np.ndarray]:
    """The same per-episode sums as :func:`deterministic_episodes` for recorded Episodes."""
    out: Dict[str, List[float]] = {f"{k}_{a}": [] for k in reward_fns for a in ("sum", "disc")}
    for e in episodes:
        disc = discount_weights(e.length, gamma)
        for k, fn in reward_fns.items():
            r = fn(e.x)
            out[f"{k}_sum"].append(float(np.sum(r)))
            out[f"{k}_disc"].append(float(np.sum(disc * r)))
    res = {k: np.asarray(v) for k, v in out.items()}
    res["length"] = np.array([e.length for e in episodes], dtype=int)
    res["terminal"] = np.array([bool(e.terminal) for e in episodes])
    return res


class Experiment:
    """A task's sweep: subclasses set the fields and override the hooks."""

    name = "experiment"
    task = ""
    default_seeds = 4
    default_iterations = 10

    def __init__(self, **overrides: Any) -> None:
        self.config: Dict[str, Any] = dict(self.defaults())
        for k, v in overrides.items():
            if k not in self.config:
                raise ValueError(f"{self.name}: unknown setting {k!r}; allowed: {sorted(self.config)}")
            self.config[k] = v
        self._model = self._policy = None

    # -- hooks ---------------------------------------------------------------------------------
    def defaults(self) -> Dict[str, Any]:
        raise NotImplementedError

    def make_model(self):
        from ..tasks import get_task
        return get_task(self.task).make_model()

    def make_policy(self):
        from ..tasks import get_task, make_policy
        t = get_task(self.task)
        return make_policy(t.blocks, self.model.obs_dim)

    def methods(self) -> List[Method]:
        raise NotImplementedError

    def theta0(self, seed: int) -> np.ndarray:
        raise NotImplementedError

    def learning_rewards(self) -> RewardFns:
        """Reward functions summarised over the learning episodes of each iteration."""
        return {"r": self.model.reward}

    def learning_metrics(self, sums: Dict[str, np.ndarray]) -> Dict[str, float]:
        """Per-iteration metrics of the learning episodes (prefixed 'learn_')."""
        return {"learn_return": float(np.mean(sums["r_sum"])),
                "learn_disc_return": float(np.mean(sums["r_disc"])),
                "learn_reward_per_step": float(np.mean(sums["r_sum"] / sums["length"])),
                "learn_steps": int(np.sum(sums["length"])),
                "learn_terminal": int(np.sum(sums["terminal"]))}

    def evaluate_theta(self, theta: np.ndarray, seed: int, iteration: int) -> Dict[str, float]:
        """Value metrics of theta_k; empty dict = not evaluated at this iteration."""
        raise NotImplementedError

    def cma_setup(self) -> Tuple[int, int, int]:
        """(popsize, episodes per candidate, candidate episode horizon) for CMA-ES."""
        raise NotImplementedError

    def finalize(self, results: List[RunResult]) -> Dict[str, Any]:
        """Extra summary after all runs (e.g. a long evaluation of the final thetas)."""
        return {}

    #: the column of the main learning curve and of the final-value table
    primary_metric = "value"
    #: further columns summarised in summary.json
    summary_metrics: Tuple[str, ...] = ()

    def plots(self) -> List[Tuple[str, str, str, str]]:
        """(column, file name, title, y label) of each PNG."""
        return [(self.primary_metric, f"{self.name}.png", self.name, self.primary_metric)]

    def claims(self, results: List[RunResult]) -> Dict[str, Any]:
        """Figures the paper's claims are checked against (added to summary.json)."""
        return {}

    # -- shared --------------------------------------------------------------------------------
    @property
    def model(self):
        if self._model is None:
            self._model = self.make_model()
        return self._model

    @property
    def policy(self):
        if self._policy is None:
            self._policy = self.make_policy()
        return self._policy

    def method(self, key: str) -> Method:
        for m in self.methods():
            if m.key == key:
                return m
        raise ValueError(f"{self.name}: unknown method {key!r}; allowed: {[m.key for m in self.methods()]}")

    def make_learner(self, method: Method, seed: int) -> Learner:
        c = self.config
        if method.settings is not None:
            from ..settings import LearnerSettings, build_learner
            from ..tasks import get_task
            base = {"sigma_relative": get_task(self.task).sigma_relative, "gamma": c["gamma"],
                    "delta": c.get("delta", 0.99), "run_seed": int(seed),
                    "episodes_per_iteration": c["episodes_per_iteration"],
                    "max_horizon": int(c.get("max_horizon") or 0)}
            st = LearnerSettings.from_params({**base, **method.settings}, section=None)
            return build_learner(st, self.policy, self.theta0(seed))
        assert method.schedule is not None  # Method: kind 'em' has a schedule or settings
        return Learner(self.policy, schedule_from_spec(dict(method.schedule)), self.theta0(seed),
                       c["sigma"], c["episodes_per_iteration"], run_seed=seed, gamma=c["gamma"],
                       reuse_iterations=method.reuse_iterations, per_decision=method.per_decision,
                       best_n=method.best_n)

    def _row(self, method: Method, seed: int, k: int, theta: np.ndarray) -> Dict[str, Any]:
        row: Dict[str, Any] = {"experiment": self.name, "method": method.key, "seed": seed,
                               "iteration": k, "episodes": k * self.config["episodes_per_iteration"]}
        row.update({f"theta{i}": float(v) for i, v in enumerate(theta)})
        return row

    def run(self, method: Method, seed: int, iterations: int) -> RunResult:
        """One method from theta0(seed) for ``iterations`` updates, evaluating every theta_k."""
        if method.kind == "cma":
            from .baselines import run_cma
            return run_cma(self, method, seed, iterations)
        timing = Timing()
        learner = self.make_learner(method, seed)
        fns = self.learning_rewards()
        rows = []
        for k in range(iterations + 1):
            theta = learner.theta.copy()
            row = self._row(method, seed, k, theta)
            t0 = time.perf_counter()
            row.update(self.evaluate_theta(theta, seed, k))
            timing.evaluation += time.perf_counter() - t0
            if k < iterations:
                episodes, sim = collect_iteration(self.model, self.policy, learner)
                timing.simulation += sim
                t0 = time.perf_counter()
                res = learner.update()
                timing.update += time.perf_counter() - t0
                row.update(self.learning_metrics(episode_sums(episodes, self.config["gamma"], fns)))
                row.update({"ess": res.ess, "reused": res.reused, "updated": int(res.updated)})
            rows.append(row)
        return RunResult(method.key, seed, rows, [float(v) for v in learner.theta], timing)


# -- sweep ---------------------------------------------------------------------------------------
def _run_job(job: Tuple[str, Dict[str, Any], str, int, int]) -> RunResult:
    from . import get_experiment
    name, config, key, seed, iterations = job
    exp = get_experiment(name, **config)
    return exp.run(exp.method(key), seed, iterations)


def sweep(exp: Experiment, seeds: Sequence[int], iterations: int, methods: Optional[Sequence[str]] = None,
          workers: int = 1, progress: bool = True) -> List[RunResult]:
    """Every method x seed (in a process pool when workers > 1), ordered by method then seed."""
    check_int("iterations", iterations, 1)
    check_int("workers", workers, 1)
    keys = [m.key for m in exp.methods()] if not methods else [exp.method(k).key for k in methods]
    jobs = [(exp.name, exp.config, k, int(s), int(iterations)) for s in seeds for k in keys]
    results: List[RunResult] = []
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), desc=f"{exp.name}", unit="run", dynamic_ncols=True)
    if workers == 1:
        for job in jobs:
            results.append(_run_job(job))
            if bar is not None:
                bar.update(1)
    else:
        import multiprocessing as mp
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        with ctx.Pool(min(workers, len(jobs))) as pool:
            for res in pool.imap_unordered(_run_job, jobs):
                results.append(res)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(f"{res.method} seed {res.seed}")
    if bar is not None:
        bar.close()
    order = {k: i for i, k in enumerate(keys)}
    results.sort(key=lambda r: (order[r.method], r.seed))
    return results


# -- summaries and files -------------------------------------------------------------------------
def curves(results: Sequence[RunResult], column: str) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
    """method -> (iterations (K',), values (seeds, K')) for the rows where ``column`` is set."""
    out: Dict[str, Tuple[np.ndarray, np.ndarray]] = {}
    by: Dict[str, List[RunResult]] = {}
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


def stats(v: npt.ArrayLike) -> Dict[str, float]:
    """mean, std (ddof 1), standard error, min, max, n."""
    a = np.asarray(v, dtype=float)
    n = a.size
    sd = float(np.std(a, ddof=1)) if n > 1 else 0.0
    return {"mean": float(np.mean(a)), "std": sd, "se": sd / math.sqrt(n) if n else float("nan"),
            "min": float(np.min(a)), "max": float(np.max(a)), "n": int(n)}


def final_table(results: Sequence[RunResult], column: str, reference: Optional[str] = None,
                iteration: Optional[int] = None) -> Dict[str, Dict[str, Any]]:
    """Per method: stats of ``column`` at the last evaluated iteration (or ``iteration``), and the
    paired difference to ``reference`` over common seeds."""
    cur = curves(results, column)
    table: Dict[str, Dict[str, Any]] = {}
    finals: Dict[str, Dict[int, float]] = {}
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


def timing_table(results: Sequence[RunResult]) -> Dict[str, Dict[str, float]]:
    """Per method: summed wall seconds by phase over its runs."""
    out: Dict[str, Timing] = {}
    for r in results:
        out.setdefault(r.method, Timing()).add(r.timing)
    total = Timing()
    for t in out.values():
        total.add(t)
    res = {k: {**dataclasses.asdict(t), "total": t.total} for k, t in out.items()}
    res["all"] = {**dataclasses.asdict(total), "total": total.total}
    return res


def write_results(out_dir: str, exp: Experiment, results: Sequence[RunResult],
                  summary: Dict[str, Any]) -> Tuple[str, str]:
    """results.csv (every row of every run) and summary.json in ``out_dir``."""
    os.makedirs(out_dir, exist_ok=True)
    rows = [row for r in results for row in r.rows]
    cols: List[str] = []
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
