"""`mcem`: run the learning stack, update offline from bags, inspect bags, run the experiments,
write the SROS2 policy of a run."""
from __future__ import annotations

import argparse
import os
import sys
from typing import List, Optional

import yaml

#: errors that are the user's (bad config, arguments or files): one line and exit code 2
#: (MCEM_DEBUG=1 shows the traceback instead)
USER_ERRORS = (ValueError, OSError, KeyError, yaml.YAMLError)


def main(argv: Optional[List[str]] = None) -> int:
    """The `mcem` command: dispatch to a subcommand; returns the exit status."""
    parser = argparse.ArgumentParser(prog="mcem", description=__doc__)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    run = sub.add_parser("run", help="learn a controller over ROS 2 topics (sim in the loop)",
                         description="Start learner, controller(s), sim(s), recorder for a task; "
                                     "show progress; keep a run folder current after every "
                                     "iteration. `--resume RUN` continues a run.")
    run.add_argument("config", nargs="?", default=None, help="config/<task>.yaml")
    run.add_argument("--resume", default=None, metavar="RUN",
                     help="continue the run in folder RUN (its own settings; appends to its stats "
                          "and records a new bag segment)")
    run.add_argument("--iterations", type=int, default=None,
                     help="EM iterations in total (default: config)")
    run.add_argument("--workers", type=int, default=None,
                     help="controller+sim pairs (namespaces /w0..); default 1")
    run.add_argument("--processes", action="store_true", help="each node its own OS process (DDS)")
    run.add_argument("--out", default=None, help="run folder (default runs/<task>-<time>)")
    run.add_argument("--bags", default=None, metavar="DIR",
                     help="where bags are recorded: DIR/<run folder name>_<run id>/000, 001, ... "
                          "(default bags/)")
    run.add_argument("--algorithm", choices=("mcem", "power", "cma"), default=None,
                     help="cma: CMA-ES over theta (deterministic episodes; bags are recorded but "
                          "cannot be reweighted)")
    run.add_argument("--horizon", type=int, default=None, help="PoWER horizon H")
    run.add_argument("--seed", type=int, default=None, help="run seed")
    run.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                     help="override a parameter, e.g. learner.episodes_per_iteration=20")
    run.add_argument("--no-bag", action="store_true", help="do not record a bag")
    run.add_argument("--executor", choices=("events", "single"), default="events")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--live", default=None, metavar="[HOST:]PORT",
                     help="serve the live view to Foxglove on ws://HOST:PORT (default host "
                          "127.0.0.1); see docs/foxglove.md")
    run.set_defaults(func=_run)

    from mcem_ros.bag.cli import add_commands
    add_commands(sub)
    from mcem_ros.app.security import add_commands as add_security
    add_security(sub)
    try:
        from mcem_ros.experiments.cli import add_commands as add_experiments
        add_experiments(sub)
    except ImportError:
        pass

    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except USER_ERRORS as exc:
        if os.environ.get("MCEM_DEBUG"):
            raise
        print(f"mcem {args.command}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    from mcem_ros.app.run import RunOptions, run_stack
    if args.workers is None and not args.resume:
        args.workers = 1
    return run_stack(RunOptions.from_args(args))


if __name__ == "__main__":
    raise SystemExit(main())
