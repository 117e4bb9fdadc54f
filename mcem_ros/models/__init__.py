"""Batch dynamics models of the tasks (numpy and numba kernels, no ROS)."""
from mcem_ros.models.helicopter import Helicopter
from mcem_ros.models.mdp2d import MDP2D
from mcem_ros.models.robba import Robba, RobbaParams

__all__ = ["MDP2D", "Helicopter", "Robba", "RobbaParams"]
