"""mcem_ros: model-free robot control learning with Monte Carlo EM (MCEM) and PoWER.

The modules directly under this package are pure numpy and never import rclpy;
the ROS 2 nodes live in :mod:`mcem_ros.nodes` and :mod:`sim_nodes`.
"""

__version__ = "0.1.0"
