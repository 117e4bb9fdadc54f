"""The driver kit: :class:`Driver`, one class that puts a robot or a simulator behind the
stack's contract from ``reset(seed) -> x0`` and ``step(u) -> (x, reward, terminal, reason)``
(docs/robot.md, "Write your own driver").

Belongs here: the kit only; it sits in the nodes layer and imports the layers below it (the
nodes' shared helpers, the interfaces, the math); the simulator nodes are built on it."""
from mcem_ros.driver.kit import Driver

__all__ = ["Driver"]
