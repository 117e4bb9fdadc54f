"""The paper's math: the linear-Gaussian policy and its one eps draw (eq 17), a(T) and b(t)
(:mod:`.schedules`), Q and the M-step (eqs 21-23, :mod:`.mstep`), importance weights (eq 16),
sigma and its adaptation, episode selection, reward transforms, the ask/tell learners (MCEM and
PoWER share :class:`.learner.Learner`; CMA-ES is :class:`.cmaes.CmaLearner`), their checkpoint
files, the settings table, the tasks and the batch rollout.

Belongs here: everything that decides what is learned, in plain numpy. It imports
:mod:`mcem_ros.core` and :mod:`mcem_ros.models` only; never rclpy, foxglove or matplotlib."""
