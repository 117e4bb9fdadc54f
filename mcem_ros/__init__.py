"""mcem_ros: model-free robot control learning with Monte Carlo EM (MCEM) and PoWER on ROS 2.

The subpackages are the layers of docs/architecture.md, lowest first; each imports only the
layers below it (test/test_package.py checks every import):

- :mod:`mcem_ros.core`: episode types, argument checks, random streams, run identity, config files;
- :mod:`mcem_ros.models`: the tasks' batch dynamics (numba kernels);
- :mod:`mcem_ros.learning`: the paper's math: policy, schedules, E- and M-step, importance
  weights, sigma, the ask/tell learners (MCEM/PoWER, CMA-ES), settings, the batch rollout;
- :mod:`mcem_ros.control`: the controller's episode rules and the learner's episode bookkeeping
  (pure objects, tested without DDS);
- :mod:`mcem_ros.interfaces`: mcem_msgs messages to and from the pure types (CDR bytes);
- :mod:`mcem_ros.bag`: rosbag2 MCAP bags, their reconstruction and the offline update;
- :mod:`mcem_ros.nodes` (and :mod:`sim_nodes`): the ROS 2 nodes, thin wiring;
- :mod:`mcem_ros.app`, :mod:`mcem_ros.experiments`: ``mcem run`` and ``mcem experiment``;
  :mod:`mcem_ros.cli` is the ``mcem`` command.
"""

__version__ = "0.1.0"
