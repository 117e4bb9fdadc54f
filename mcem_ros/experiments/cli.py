"""`mcem experiment {mdp2d,helicopter,robba,robba_estimated,gym}`: run a sweep, write CSV/JSON results and PNG plots."""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

import yaml

from mcem_ros.core.checks import check_int
from mcem_ros.core.config import did_you_mean, read_yaml
from mcem_ros.experiments import EXPERIMENTS, get_experiment
from mcem_ros.learning.ars import ARS_VERSIONS


def add_commands(subparsers: argparse._SubParsersAction[Any]) -> None:
    """Register `experiment`; it sets ``func(args) -> int``."""
    p = subparsers.add_parser(
        "experiment", help="reproduce a figure of the paper (batch sweeps over seeds, no ROS)",
        description="Run every method over seeds; write results.csv, summary.json and PNG plots.")
    p.add_argument("name", choices=EXPERIMENTS)
    p.add_argument("--seeds", type=int, default=None, help="number of seeds 0..N-1 (default: per experiment)")
    p.add_argument("--first-seed", type=int, default=0, metavar="K",
                   help="seeds K..K+N-1 instead (e.g. other seeds than those settings were tuned on)")
    p.add_argument("--iterations", type=int, default=None, help="EM iterations per run (default: per experiment)")
    p.add_argument("--out", default=None, help="output folder (default docs/results/<name>)")
    p.add_argument("--workers", type=int, default=1, help="processes over runs (default 1)")
    p.add_argument("--methods", default=None, help="comma-separated method keys (default: all)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override an experiment setting (YAML value), e.g. eval_horizon=300")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--report", default=None, nargs="?", const="", metavar="METRIC",
                   help="print the Markdown table of the finished sweep in --out (its "
                        "summary.json; optionally of METRIC) instead of running")
    p.set_defaults(func=run_experiment)


#: the range of an experiment setting that is not a learner setting, by the kind of its default
#: (integers are counts, horizons and periods)
KIND_LIMITS: dict[str, dict[str, Any]] = {"int": {"lo": 1}}
#: ... and by name where the kind alone says too little
NAME_LIMITS: dict[str, dict[str, Any]] = {"sigma": {"lo": 0.0, "lo_open": True},
                                          "ars_step": {"lo": 0.0, "lo_open": True},
                                          "ars_noise": {"lo": 0.0, "lo_open": True},
                                          "ars_version": {"choices": ARS_VERSIONS}}


def setting_fields(config: dict[str, Any]) -> dict[str, Any]:
    """A :class:`~mcem_ros.learning.settings.Field` per setting of an experiment's ``config``
    (its defaults): the learner setting of that name and kind, else one of its default's kind."""
    from mcem_ros.learning.settings import FIELDS, Field  # numba (via learning): only when run
    learner = {f.name: f for f in FIELDS}
    out = {}
    for k, d in config.items():
        kind = ("bool" if isinstance(d, bool) else "int" if isinstance(d, int) else "float"
                if isinstance(d, float) else "str" if isinstance(d, str) else "float_list"
                if isinstance(d, list) else None)
        f = learner.get(k)
        if f is None or kind not in (None, f.type):
            kind = kind or "int"
            f = Field(k, kind, d, "", **NAME_LIMITS.get(k, KIND_LIMITS.get(kind, {})))
        out[k] = f
    return out


def typed_setting(f: Any, value: Any) -> Any:
    """``value`` of setting ``f`` (a Field whose default is the experiment's), or ValueError
    naming it and what is allowed."""
    if value is None and f.default is None:
        return None
    if isinstance(f.default, dict):  # `learner`: settings of the table (the new defaults' row)
        from mcem_ros.learning.settings import LearnerSettings  # numba (via learning): only when run
        if not isinstance(value, dict):
            raise ValueError(f"{f.name} = {value!r}: must be a mapping of learner settings, e.g. "
                             f"{{sigma_adaptation: none}}")
        LearnerSettings.from_params(value, section=f.name)
        if "run_seed" in value:  # each run's seed is the sweep's seed
            raise ValueError(f"{f.name}.run_seed: the sweep seeds each run itself (--seeds, "
                             "--first-seed); remove it")
        return dict(value)
    if isinstance(f.default, str):
        if f.name == "env_kwargs":  # a mapping of gymnasium.make arguments, or its YAML text
            from mcem_ros.models.gym import parse_env_kwargs  # gymnasium: only for gym experiments
            parse_env_kwargs(value)  # ValueError naming the argument
            return dict(value) if isinstance(value, dict) else value
        if f.choices:
            return f.check(value)
        if not isinstance(value, str) or (f.default and not value.strip()):
            raise ValueError(f"{f.name} = {value!r}: must be a{' non-empty' if f.default else ''} string, "
                             f"e.g. {f.default!r}")
        return value
    v = f.check(value)
    d = f.default
    if isinstance(d, list) and d and all(isinstance(x, int) for x in d):
        if not v or not all(float(x).is_integer() and x >= 1 for x in v):
            raise ValueError(f"{f.name} = {value!r}: must be a list of integers >= 1, e.g. {d}")
        return [int(x) for x in v]
    if isinstance(d, list) and len(d) == 2 and not (len(v) == 2 and v[0] < v[1]):
        raise ValueError(f"{f.name} = {value!r}: must be [lo, hi] with lo < hi, e.g. {d}")
    return v


def _settings(name: str, pairs: list[str]) -> dict[str, Any]:
    """The ``--set KEY=VALUE`` pairs as typed settings of experiment ``name``; ValueError with
    one line per bad pair, naming the key and what is allowed."""

    fields = setting_fields(get_experiment(name).config)
    out: dict[str, Any] = {}
    bad: list[str] = []
    for item in pairs:
        key, sep, text = item.partition("=")
        key = key.strip()
        try:
            if not sep:
                raise ValueError("expected KEY=VALUE")
            if key not in fields:
                raise ValueError(f"unknown setting of experiment {name}{did_you_mean(key, fields)} "
                                 f"(allowed: {', '.join(fields)})")
            try:
                value = read_yaml(text)
            except yaml.YAMLError:
                raise ValueError(f"{key}: the value {text!r} is not valid YAML") from None
            out[key] = typed_setting(fields[key], value)
        except ValueError as exc:
            bad.append(f"--set {item!r}: {exc}")
    if bad:
        raise ValueError("\n".join(bad))
    return out


def run_experiment(args: argparse.Namespace) -> int:
    """The `experiment` command."""
    if args.report is not None:
        from mcem_ros.experiments.report import final_value_table  # only when the subcommand runs
        path = os.path.join(args.out or os.path.join("docs", "results", args.name), "summary.json")
        if not os.path.isfile(path):
            print(f"mcem experiment: error: --report: no {path} (run the sweep first)", file=sys.stderr)
            return 2
        with open(path) as fh:
            print(final_value_table(json.load(fh), args.report or None))
        return 0
    try:
        exp = get_experiment(args.name, **_settings(args.name, args.set))
        seeds = exp.default_seeds if args.seeds is None else args.seeds
        iterations = exp.default_iterations if args.iterations is None else args.iterations
        check_int("--seeds", seeds, 1)
        check_int("--iterations", iterations, 1)
        check_int("--first-seed", args.first_seed, 0)
        if args.workers < 1:
            raise ValueError(f"--workers must be an integer >= 1, got {args.workers}")
        methods = [m.strip() for m in args.methods.split(",")] if args.methods else None
        if methods:
            for m in methods:
                exp.method(m)
        if any(m.kind == "ars" for m in exp.methods() if not methods or m.key in methods):
            from mcem_ros.experiments.baselines import ars_iterations  # only when the subcommand runs
            ars_iterations(exp, iterations)  # 2N divides the run's episodes
        out = args.out or os.path.join("docs", "results", args.name)
        if os.path.exists(out) and not os.path.isdir(out):
            raise ValueError(f"--out {out} is a file, not a folder")
    except ValueError as exc:
        for line in str(exc).splitlines():  # one line per bad setting
            print(f"mcem experiment: error: {line}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    summary = run_and_write(exp, list(range(args.first_seed, args.first_seed + seeds)), iterations, out,
                            methods, args.workers,
                            progress=not args.quiet)
    summary_line = {k: v["final"]["mean"] for k, v in summary["final"].items()}
    print(f"{args.name}: {seeds} seeds x {iterations} iterations in {time.perf_counter() - t0:.1f} s "
          f"-> {out}")
    print(f"final {summary['primary']} (mean over seeds): " + json.dumps(
        {k: round(v, 4) for k, v in summary_line.items()}))
    return 0


def run_and_write(exp, seeds: list[int], iterations: int, out: str, methods=None, workers: int = 1,
                  progress: bool = True) -> dict[str, Any]:
    """Sweep, finalize, write results.csv, summary.json and the plots; return the summary."""
    from mcem_ros.experiments.sweep import sweep  # only when the subcommand runs
    from mcem_ros.experiments.tables import final_table, timing_table, write_results  # only when the subcommand runs

    t0 = time.perf_counter()
    results = sweep(exp, seeds, iterations, methods, workers, progress)
    wall = time.perf_counter() - t0
    extra = exp.finalize(results)
    ref = "mcem" if any(r.method == "mcem" for r in results) else None
    primary = exp.primary_metric
    summary: dict[str, Any] = {
        "seeds": list(seeds), "iterations": iterations, "workers": workers,
        "wall_seconds": wall, "primary": primary,
        "final": final_table(results, primary, ref),
        "final_by_metric": {c: final_table(results, c, ref) for c in exp.summary_metrics},
        "timing": timing_table(results), **extra}
    summary.update(exp.claims(results))
    os.makedirs(out, exist_ok=True)
    summary["plots"] = draw_plots(exp, results, out, len(seeds))
    write_results(out, exp, results, summary)
    return summary


def draw_plots(exp, results, out: str, n_seeds: int) -> list[str]:
    """Every plot the experiment declares, into ``out``; the paths written."""
    from mcem_ros.experiments.plots import plot_curves  # matplotlib: only when plots are drawn

    labels = {m.key: m.label for m in exp.methods()}
    paths = []
    for column, fname, title, ylabel, *opt in exp.plots():
        kw = dict(opt[0]) if opt else {}
        what = "mean ± 1 se" if kw.get("band") == "se" else "mean ± 1 sd"
        path = plot_curves(results, column, os.path.join(out, fname), labels,
                           f"{title} ({n_seeds} seeds, {what})", ylabel, **kw)
        if path:
            paths.append(path)
    return paths
