"""The multi-seed sweep of an experiment: every method x seed, in a process pool when asked."""
from __future__ import annotations

import multiprocessing as mp
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from mcem_ros.core.checks import check_int
from mcem_ros.experiments import get_experiment
from mcem_ros.experiments.baselines import run_ars, run_cma
from mcem_ros.experiments.results import RunResult

if TYPE_CHECKING:
    from mcem_ros.experiments.common import Experiment  # type only


def run_method(exp: Experiment, key: str, seed: int, iterations: int) -> RunResult:
    """One method x seed: an EM method by :meth:`Experiment.run`, CMA-ES and ARS by the baselines."""
    method = exp.method(key)
    if method.kind == "cma":
        return run_cma(exp, method, seed, iterations)
    if method.kind == "ars":
        return run_ars(exp, method, seed, iterations)
    return exp.run(method, seed, iterations)


def _run_job(job: tuple[str, dict[str, Any], str, int, int]) -> RunResult:
    name, config, key, seed, iterations = job
    return run_method(get_experiment(name, **config), key, seed, iterations)


def sweep(exp: Experiment, seeds: Sequence[int], iterations: int, methods: Sequence[str] | None = None,
          workers: int = 1, progress: bool = True) -> list[RunResult]:
    """Every method x seed (in a process pool when workers > 1), ordered by method then seed."""
    check_int("iterations", iterations, 1)
    check_int("workers", workers, 1)
    keys = [m.key for m in exp.methods()] if not methods else [exp.method(k).key for k in methods]
    jobs = [(exp.name, exp.config, k, int(s), int(iterations)) for s in seeds for k in keys]
    results: list[RunResult] = []
    bar = None
    if progress:
        from tqdm import tqdm  # tqdm: only with the progress bar
        bar = tqdm(total=len(jobs), desc=f"{exp.name}", unit="run", dynamic_ncols=True)
    if workers == 1:
        for job in jobs:
            results.append(_run_job(job))
            if bar is not None:
                bar.update(1)
    else:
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
