"""The rules of running episodes, as pure objects with their own fake-clock tests: the
controller's per-step runner and its supervisor (phases, watchdog, e-stop, run identity,
theta bounds; :mod:`.supervisor`, :mod:`.supervisor_io`, :mod:`.runner`), the learner's
assembly of episodes from topics (:mod:`.assembly`), its worker bookkeeping (:mod:`.dispatch`),
and the recorder's acknowledgment of complete episodes that the learner waits for
(:mod:`.recorded`).

Belongs here: decisions a node carries out. It imports :mod:`mcem_ros.core` and
:mod:`mcem_ros.learning`; never rclpy or the message types."""
