"""Reproductions of the paper's experiments (Fig. 1, 2, 4) and baselines, as batch sweeps.

``get_experiment(name, **settings)`` returns the experiment (a ``common.Experiment``);
``sweep.sweep`` runs it over seeds, ``tables`` summarises and writes the results; ``cli``
registers ``mcem experiment``.
"""
from __future__ import annotations

from typing import Any

EXPERIMENTS = ("mdp2d", "helicopter", "robba", "robba_estimated")


def get_experiment(name: str, **settings: Any):
    """The experiment ``name`` (mdp2d, helicopter, robba, robba_estimated) with settings overriding its defaults."""
    if name == "mdp2d":
        from .mdp2d import MDP2DExperiment
        return MDP2DExperiment(**settings)
    if name == "helicopter":
        from .helicopter import HelicopterExperiment
        return HelicopterExperiment(**settings)
    if name == "robba":
        from .robba import RobbaExperiment
        return RobbaExperiment(**settings)
    if name == "robba_estimated":
        from .robba_estimated import RobbaEstimatedExperiment
        return RobbaEstimatedExperiment(**settings)
    raise ValueError(f"experiment {name!r}: allowed {', '.join(EXPERIMENTS)}")
