"""`mcem offline` and `mcem bag info` sub-commands (registered by :func:`add_commands`)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml

from mcem_ros.core.runscope import check_run_id

#: an error line longer than this is cut in its middle (a value of a YAML alias bomb can be megabytes long)
MAX_LINE = 1000


def one_line(err: BaseException) -> str:
    """An error's message on one line (YAML errors span several), at most MAX_LINE characters."""
    text = " ".join(str(err).split())
    if len(text) > MAX_LINE:
        keep = MAX_LINE // 2  # the start names the field, the end the reason
        text = f"{text[:keep]} ... ({len(text) - 2 * keep} characters left out) ... {text[-keep:]}"
    return text


def add_commands(subparsers: argparse._SubParsersAction[Any]) -> None:
    """Register `offline` and `bag info`; each sets ``func(args) -> int`` as its default."""
    off = subparsers.add_parser(
        "offline", help="importance-weighted updates (eq 16, 23) from recorded episodes only",
        description="Rebuild the episodes of BAG... and run EM updates on them alone; print ESS "
                    "and weight spread per iteration; write theta as a parameter YAML.")
    off.add_argument("bags", nargs="+", metavar="BAG", help="bag folders or .mcap files")
    off.add_argument("--config", required=True, help="task config YAML (learner parameters)")
    off.add_argument("--theta", help="start theta: parameter YAML (theta) or a YAML list; "
                                     "default: the config's theta0")
    off.add_argument("--iterations", type=int, default=1, help="number of updates (>= 1)")
    off.add_argument("--out", required=True, help="output parameter YAML")
    off.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    off.add_argument("--run", default=None, help="learning run id to use when the bags hold several")
    off.set_defaults(func=run_offline)

    bag = subparsers.add_parser("bag", help="inspect recorded bags")
    bag_sub = bag.add_subparsers(dest="bag_command", metavar="{info}")
    bag_sub.required = True
    info = bag_sub.add_parser("info", help="episodes, steps, topics, theta per iteration, returns")
    info.add_argument("bags", nargs="+", metavar="BAG", help="bag folders or .mcap files")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.add_argument("--run", default=None, help="learning run id whose episodes to summarize")
    info.set_defaults(func=run_bag_info)


def run_bag_info(args: argparse.Namespace) -> int:
    """`mcem bag info BAG...`."""
    from mcem_ros.bag.info import bag_info, format_bag_info  # only when the subcommand runs

    try:
        if args.run is not None:
            check_run_id(args.run, "--run")
        info = bag_info(args.bags, args.run)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(info, indent=2) if args.json else format_bag_info(info))
    return 0


def run_offline(args: argparse.Namespace) -> int:
    """`mcem offline BAG... --config FILE [--theta FILE] [--iterations N] --out FILE [--force]`."""
    from mcem_ros.bag.offline import (  # only when the subcommand runs
        best_path,
        check_task,
        load_theta,
        offline_updates,
        settings_from_config,
        write_theta,
    )
    from mcem_ros.bag.reconstruct import reconstruct  # only when the subcommand runs

    out = Path(args.out)
    if out.exists() and not args.force:
        print(f"error: --out {out} exists; pass --force to overwrite", file=sys.stderr)
        return 2
    try:
        if args.iterations < 1:
            raise ValueError(f"--iterations must be >= 1, got {args.iterations}")
        theta = load_theta(args.theta) if args.theta else None
        if args.run is not None:
            check_run_id(args.run, "--run")
        rec = reconstruct(args.bags, args.run)
        for line in rec.damaged:
            print(f"warning: {line}", file=sys.stderr)
        skipped = ", ".join(f"{k}: {v}" for k, v in sorted(rec.skipped_counts.items())) or "none"
        run = f" of run {rec.run_id}" if rec.run_id else ""
        if not rec.episodes:
            print(f"episodes{run}: 0 complete; skipped: {skipped}")
            raise ValueError("no complete episodes in the bags")
        settings = settings_from_config(args.config, rec.episodes[0].x.shape[1], theta)
        task = check_task(rec.tasks, settings.task, args.config)
        print(f"episodes{run}: {len(rec.episodes)} complete; skipped: {skipped}; {task}")
        its = offline_updates(rec.episodes, settings, args.iterations)
        for it in its:
            note = "" if it.updated else f"  (kept theta: {it.reason})"
            note += "  (clipped to theta_bounds / max_theta_step)" if it.clipped else ""
            print(f"iteration {it.iteration}: ESS {it.ess:.2f} of {it.episodes}, weights "
                  f"[{it.w_min:.3g}, {it.w_max:.3g}] (mean 1), log-ratio range {it.log_w_range:.3g}, "
                  f"theta {[round(float(v), 6) for v in it.theta]}{note}")
        write_theta(out, its[-1].theta, force=args.force)  # refuses a non-finite theta
        best = its[-1].theta_best
        if best is not None:  # beside it: the best theta by its importance-weighted value estimate
            write_theta(best_path(out), best, force=True)
    except (ValueError, OSError, yaml.YAMLError) as err:
        print(f"error: {one_line(err)}", file=sys.stderr)
        return 2
    clip = " clipped to theta_bounds" if its[-1].best_clipped else ""
    print(f"wrote {out}" + (f" and {best_path(out)} (theta_best{clip})" if its[-1].theta_best is not None else ""))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (`python -m mcem_ros.bag.cli ...`) for when the mcem CLI is absent."""
    parser = argparse.ArgumentParser(prog="mcem")
    add_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
