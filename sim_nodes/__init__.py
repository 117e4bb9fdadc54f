"""Simulator nodes: each wraps a batch model of :mod:`mcem_ros.models` behind the ROS 2 contract
(`state` out, `command` in, `reset` service), so a real robot driver can take its place."""
