"""Batch dynamics models of the tasks (the :class:`.base.BatchModel` protocol): numpy plus
numba kernels over rows, one ``<model>_kernels.py`` per model (numba keys its disk cache by the
source file), the Robba sensors and the Kalman tilt estimator.

Belongs here: what a simulator or an experiment steps. It imports only :mod:`mcem_ros.core`
(and numpy, numba, filterpy); never the learning, ROS or tools."""
from mcem_ros.models.helicopter import Helicopter
from mcem_ros.models.mdp2d import MDP2D
from mcem_ros.models.robba import Robba, RobbaParams

__all__ = ["MDP2D", "Helicopter", "Robba", "RobbaParams"]
