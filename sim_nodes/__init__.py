"""Simulator nodes: each wraps a batch model of :mod:`mcem_ros.models` behind the ROS 2 contract
(`state` out, `command` in, `reset` service), so a real robot driver can take its place.

Belongs here: one node per simulator. It imports the models, the interfaces and the nodes'
shared helpers; nothing of mcem_ros imports it but ``mcem run``'s launcher."""
