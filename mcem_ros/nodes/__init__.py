"""The ROS 2 nodes (one per module, each with ``main()``): learner, controller, reward,
recorder, tilt_estimator, the shared QoS and parameter helpers (:mod:`.common`) and the
Foxglove live view the learner serves (:mod:`.live`).

Belongs here: thin wiring of parameters, topics and timers around the pure objects of the
layers below, which it may all import; never :mod:`mcem_ros.app` or the experiments."""
