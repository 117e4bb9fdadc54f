"""Reproductions of the paper's experiments (Fig. 1, 2, 4) and baselines, as batch sweeps.

``get_experiment(name, **settings)`` returns the experiment (a ``common.Experiment``);
``sweep.sweep`` runs it over seeds, ``tables`` summarises and writes the results; ``cli``
registers ``mcem experiment``.

Belongs here: ``mcem experiment``, a tool on top of the batch layers (core, models, learning);
nothing below imports it.
"""
from __future__ import annotations

from typing import Any

EXPERIMENTS = ("mdp2d", "helicopter", "robba", "robba_estimated", "gym")


def get_experiment(name: str, **settings: Any):
    """The experiment ``name`` (mdp2d, helicopter, robba, robba_estimated, gym) with settings overriding its
    defaults."""
    if name == "mdp2d":
        from mcem_ros.experiments.mdp2d import MDP2DExperiment  # only the chosen one loads
        return MDP2DExperiment(**settings)
    if name == "helicopter":
        from mcem_ros.experiments.helicopter import HelicopterExperiment  # only the chosen one loads
        return HelicopterExperiment(**settings)
    if name == "robba":
        from mcem_ros.experiments.robba import RobbaExperiment  # only the chosen one loads
        return RobbaExperiment(**settings)
    if name == "robba_estimated":
        from mcem_ros.experiments.robba_estimated import RobbaEstimatedExperiment  # only the chosen one loads
        return RobbaEstimatedExperiment(**settings)
    if name == "gym":
        from mcem_ros.experiments.gym import GymExperiment  # only the chosen one loads
        return GymExperiment(**settings)
    raise ValueError(f"experiment {name!r}: allowed {', '.join(EXPERIMENTS)}")
