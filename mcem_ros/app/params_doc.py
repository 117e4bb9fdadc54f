"""docs/parameters.md, generated from the parameter tables the nodes and the learner declare
(:mod:`mcem_ros.core.params`): ``python -m mcem_ros.app.params_doc --write`` rewrites it, and a
test checks that it matches."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mcem_ros.core.params import Table, table_markdown
from mcem_ros.driver import kit, topics
from mcem_ros.learning import cma_settings, settings, tasks
from mcem_ros.nodes import controller, learner, live, recorder, reward, tilt_estimator
from sim_nodes import helicopter_sim, mdp2d_sim, robba_sim

#: the file this module writes
DOC = Path(__file__).resolve().parents[2] / "docs" / "parameters.md"

HEADER = """# Parameters

Every parameter of the nodes and every learner setting, generated from the tables in the code
(`python -m mcem_ros.app.params_doc --write`; a test checks that this file matches them). A
setting is one row of its module's table (`mcem_ros.core.params.Field`); a config section or
`-p name:=value` sets it, and a bad value stops the node with one line naming the parameter and
what it allows (exit code 2).
"""


def sections() -> list[tuple[str, str, Table]]:
    """(title, where it is declared, table) of every table."""
    return [
        ("learner: settings", "mcem_ros.learning.settings.FIELDS (also `mcem run` / `mcem offline`'s "
         "`learner` section)", settings.FIELDS),
        ("learner: node", "mcem_ros.nodes.learner (with `task`; the dispatcher's and the intake's "
         "rows are mcem_ros.control.dispatch / intake.PARAMETERS)",
         tasks.POLICY_PARAMETERS + learner.NODE_PARAMETERS + live.PARAMETERS),
        ("controller", "mcem_ros.nodes.controller.PARAMETERS (with `task`)", controller.PARAMETERS),
        ("task", "mcem_ros.learning.tasks (every node that builds the task; gym's model parameters "
         "are shared by all nodes)", (tasks.TASK_FIELD,) + tasks.TASK_PARAMETERS["gym"]),
        ("reward", "mcem_ros.nodes.reward.PARAMETERS (with `task`)", reward.PARAMETERS),
        ("recorder", "mcem_ros.nodes.recorder.PARAMETERS", recorder.PARAMETERS),
        ("tilt_estimator", "mcem_ros.nodes.tilt_estimator.PARAMETERS", tilt_estimator.PARAMETERS),
        ("driver kit (every driver and simulator)", "mcem_ros.driver.kit",
         kit.SCOPE_PARAMETERS + kit.PARAMETERS),
        ("topics_driver (a robot on the common interfaces; with the kit's)",
         "mcem_ros.driver.topics.PARAMETERS", topics.PARAMETERS),
        ("topics_driver: each source NAME of `sources`", "mcem_ros.driver.topics.SOURCE_PARAMETERS",
         topics.source_table("NAME")),
        ("mdp2d_sim", "sim_nodes.mdp2d_sim.PARAMETERS", mdp2d_sim.PARAMETERS),
        ("helicopter_sim", "sim_nodes.helicopter_sim.PARAMETERS", helicopter_sim.PARAMETERS),
        ("robba_sim", "sim_nodes.robba_sim", robba_sim.MODEL_PARAMETERS + robba_sim.PARAMETERS),
        ("CMA-ES (build_cma_learner)", "mcem_ros.learning.cma_settings.SETTINGS", cma_settings.SETTINGS),
    ]


def render() -> str:
    """The text of docs/parameters.md."""
    parts = [HEADER]
    for title, where, table in sections():
        parts.append(f"\n## {title}\n\n{where}\n\n{table_markdown(table)}")
    return "".join(parts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mcem_ros.app.params_doc", description=__doc__)
    ap.add_argument("--write", action="store_true", help=f"write {DOC} (else print it)")
    args = ap.parse_args(argv)
    text = render()
    if args.write:
        DOC.write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
