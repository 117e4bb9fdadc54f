"""`mcem`: run the learning stack, update offline from bags, inspect bags, run the experiments,
write the SROS2 policy of a run."""
from __future__ import annotations

import argparse
import os
import signal
import sys

#: exit code of a command interrupted by Ctrl-C (SIGINT) before it could stop in order
EXIT_INTERRUPTED = 130
#: and by SIGTERM (128 + 15)
EXIT_TERMINATED = 143


class Terminated(KeyboardInterrupt):
    """SIGTERM before a command installs its own handler: unwinds like Ctrl-C (what a start
    created is undone), and ends with one line and EXIT_TERMINATED."""


def _terminated(_signum: int, _frame: object) -> None:
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    """The `mcem` command: dispatch to a subcommand; returns the exit status. Ctrl-C at any
    moment (before `mcem run` installs its own handler too) ends it with one line and 130, and
    SIGTERM with one line and 143."""
    command = "mcem"
    previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        import yaml
        #: errors that are the user's (bad config, arguments or files): one line and exit code 2
        #: (MCEM_DEBUG=1 shows the traceback instead)
        user_errors = (ValueError, OSError, KeyError, yaml.YAMLError)
        parser = _parser()
        args = parser.parse_args(argv)
        command = f"mcem {args.command}"
        try:
            return int(args.func(args) or 0)
        except user_errors as exc:
            if os.environ.get("MCEM_DEBUG"):
                raise
            from mcem_ros.bag.cli import one_line
            print(f"{command}: error: {one_line(exc)}", file=sys.stderr)
            return 2
    except KeyboardInterrupt as exc:
        if os.environ.get("MCEM_DEBUG"):
            raise
        term = isinstance(exc, Terminated)
        print(f"{command}: interrupted ({'SIGTERM' if term else 'Ctrl-C'})", file=sys.stderr)
        return EXIT_TERMINATED if term else EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGTERM, previous)


def _parser() -> argparse.ArgumentParser:
    """The argument parser of `mcem` and its subcommands."""
    parser = argparse.ArgumentParser(prog="mcem", description=__doc__)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    run = sub.add_parser("run", help="learn a controller over ROS 2 topics (sim or robot in the loop)",
                         description="Start learner, controller(s), sim(s) (or wait for your robot's "
                                     "driver: --driver external), recorder for a task; show "
                                     "progress; keep a run folder current after every iteration. "
                                     "`--resume RUN` continues a run.")
    run.add_argument("config", nargs="?", default=None, help="config/<task>.yaml")
    run.add_argument("--resume", default=None, metavar="RUN",
                     help="continue the run in folder RUN (its own settings; appends to its stats "
                          "and records a new bag segment)")
    run.add_argument("--iterations", type=int, default=None,
                     help="EM iterations in total (default: config)")
    run.add_argument("--workers", default=None, metavar="K|NS,NS...",
                     help="K controller+sim pairs (namespaces /w0..), or the namespaces of your "
                          "robots, e.g. /robot1,/robot2 (default: mcem_run.workers, else 1)")
    run.add_argument("--driver", choices=("sim", "external"), default=None,
                     help="external: start no simulator; wait for your robot's driver "
                          "(docs/robot.md; default: mcem_run.driver, else sim)")
    run.add_argument("--ns", default=None, metavar="NS",
                     help="the namespace of the one worker (your driver's), e.g. /my_robot")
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

    check = sub.add_parser("check-driver", help="check a running driver against the contract of "
                                                 "docs/robot.md",
                           description="Run a few whole episodes with a running driver as a run "
                                       "of CONFIG would (the same names, QoS, commands, timeouts, and "
                                       "the learner's judgment of each episode) and print one line per "
                                       "contract item: pass, WARN (odd, but a run works) or FAIL (a run "
                                       "would not work), with the fix. Exit 0 when none FAILs, 1 otherwise.")
    check.add_argument("config", help="the run's config (obs_dim, features, controller settings, "
                                      "mcem_run.remap)")
    check.add_argument("--ns", default=None, metavar="NS", help="the driver's namespace, e.g. /robot1")
    check.add_argument("--episodes", type=int, default=2, help="whole episodes to run (default 2, at "
                                                                "least 2)")
    check.add_argument("--steps", type=int, default=None, help="cap each episode at this many steps "
                                                               "(default: the run's longest horizon)")
    check.add_argument("--timeout", type=float, default=10.0,
                       help="seconds to wait for the driver to appear (default 10)")
    check.set_defaults(func=_check_driver)

    from mcem_ros.bag.cli import add_commands
    add_commands(sub)
    from mcem_ros.app.security import add_commands as add_security
    add_security(sub)
    try:
        from mcem_ros.experiments.cli import add_commands as add_experiments
        add_experiments(sub)
    except ImportError:
        pass

    return parser


def _run(args: argparse.Namespace) -> int:
    from mcem_ros.app.run import RunPlan, run_stack
    return run_stack(RunPlan.from_args(args))


def _check_driver(args: argparse.Namespace) -> int:
    from mcem_ros.app.checkdriver import check_driver
    from mcem_ros.app.checktopics import check_topics, uses_topics
    if uses_topics(args.config):  # the robot's own topics first, then the contract through the driver
        return check_topics(args.config, ns=args.ns, timeout=args.timeout, steps=args.steps,
                            episodes=args.episodes)
    return check_driver(args.config, ns=args.ns, steps=args.steps, timeout=args.timeout, episodes=args.episodes)


if __name__ == "__main__":
    raise SystemExit(main())
