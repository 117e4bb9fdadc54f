"""`mcem`: run the learning stack, update offline from bags, inspect bags, run the experiments."""
from __future__ import annotations

import argparse
import sys
from typing import List, Optional


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog="mcem", description=__doc__)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    run = sub.add_parser("run", help="learn a controller over ROS 2 topics (sim in the loop)",
                         description="Start learner, controller(s), sim(s), recorder for a task; "
                                     "show progress; write a run folder.")
    run.add_argument("config", help="config/<task>.yaml")
    run.add_argument("--iterations", type=int, default=None, help="EM iterations (default: config)")
    run.add_argument("--workers", type=int, default=1, help="controller+sim pairs (namespaces /w0..)")
    run.add_argument("--processes", action="store_true", help="each node its own OS process (DDS)")
    run.add_argument("--out", default=None, help="run folder (default runs/<task>-<time>)")
    run.add_argument("--algorithm", choices=("mcem", "power"), default=None)
    run.add_argument("--horizon", type=int, default=None, help="PoWER horizon H")
    run.add_argument("--seed", type=int, default=None, help="run seed")
    run.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                     help="override a parameter, e.g. learner.episodes_per_iteration=20")
    run.add_argument("--no-bag", action="store_true", help="do not record a bag")
    run.add_argument("--executor", choices=("events", "single"), default="events")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_run)

    from mcem_ros.bag.cli import add_commands
    add_commands(sub)
    try:
        from mcem_ros.experiments.cli import add_commands as add_experiments
        add_experiments(sub)
    except ImportError:
        pass

    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


def _run(args: argparse.Namespace) -> int:
    from mcem_ros.run import RunOptions, run_stack
    try:
        opts = RunOptions.from_args(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"mcem run: error: {exc}", file=sys.stderr)
        return 2
    return run_stack(opts)


if __name__ == "__main__":
    raise SystemExit(main())
