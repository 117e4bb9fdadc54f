"""reward: publishes the task's reward for every `state`, for drivers that do not publish one.

The reward function is the one the simulators use (``model.reward``), so learning on a robot
and in simulation optimize the same thing. The reward carries the state's stamp.
"""
from __future__ import annotations

import numpy as np
from mcem_msgs.msg import Reward, StateVector

from mcem_ros.control.repeats import shown
from mcem_ros.core.params import Field, Table
from mcem_ros.interfaces.msgs import reward_to_bytes, stamp_ns
from mcem_ros.nodes.common import (
    QOS_STEPS_OUT,
    STATE_QOS,
    BaseNode,
    ParameterError,
    declare_fields,
    declare_task,
    finite,
    publisher,
    run_node,
    run_scope,
    state_qos,
    subscription,
)

#: the reward node's parameters (and `task`, whose reward applies)
PARAMETERS: Table = (
    Field("state_qos", "str", "reliable", "QoS of the state subscription", choices=STATE_QOS),
    Field("run_id", "str", "", "reward only this run's states ('' = every state)"),
)


class RewardNode(BaseNode):
    """`state` in, `reward` out (same header)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("reward", **kwargs)
        task = declare_task(self, "task whose reward applies")
        if not task.has_model:
            raise ParameterError(f"reward: task '{task.name}' has no reward function: the driver "
                                 f"publishes `reward` (docs/robot.md)")
        self.model = task.make_model()
        if hasattr(self.model, "transition_reward"):
            raise ParameterError(f"reward: task '{task.name}' has no reward of a state (a gymnasium "
                                 f"env rewards each transition): its driver publishes `reward` "
                                 f"(gym_sim: publish_reward true)")
        p = declare_fields(self, PARAMETERS)
        self.scope = run_scope(self, p.run_id)
        self.pub = publisher(self, Reward, "reward", QOS_STEPS_OUT)
        subscription(self, StateVector, "state", self.on_state, state_qos(p.state_qos))
        self.published = 0

    def on_state(self, msg: StateVector) -> None:
        """Publish the task reward of one state of the served run."""
        if not self.scope.accepts(msg.run_id, "state"):
            return
        if len(msg.x) != self.model.obs_dim or not finite(msg.x):
            self.get_logger().error(f"state rejected: expected {self.model.obs_dim} finite values, "
                                    f"got {shown(msg.x)}", throttle_duration_sec=1.0)
            return
        self.pub.publish(reward_to_bytes(
            run_id=msg.run_id, reward=float(self.model.reward(np.asarray(msg.x, float)[None, :])[0]),
            stamp=stamp_ns(msg.header.stamp), frame_id=msg.header.frame_id))
        self.published += 1


def main(args: list[str] | None = None) -> int:
    """Run the reward node until shutdown; returns the exit status."""
    return run_node(lambda: RewardNode(), "reward", __doc__, args)


if __name__ == "__main__":
    raise SystemExit(main())
