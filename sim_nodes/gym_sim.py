"""Any gymnasium env with Box observation and action spaces as a ROS 2 node
(`ros2 run mcem_ros gym_sim --ros-args -p env:=InvertedPendulum-v5`), on the driver kit.

Each episode's env is reset with the seed of (run_seed, episode_id); commands are clipped to the
action Box; ``terminated`` ends an episode with reason 'terminated', the episode limit
``max_steps`` (default: the env's registered one) with 'time limit'. The reward of each step
arrives with the state it leads to, 0 on the reset state (docs/robot.md).
"""
from __future__ import annotations

import numpy as np

from mcem_ros.driver import Driver
from mcem_ros.learning.tasks import TASK_PARAMETERS
from mcem_ros.models.gym import GymEnv
from mcem_ros.nodes.common import ParameterError, declare_fields


class GymSim(Driver):
    """A gymnasium env: `state` = its observation, `reward` = its reward, `command` = its action."""

    env: GymEnv  #: built by setup

    def __init__(self, **kwargs) -> None:
        super().__init__("gym_sim", task="gym", **kwargs)

    def setup(self) -> None:
        """The env of the `env` and `env_kwargs` parameters, and its spaces."""
        values = declare_fields(self, TASK_PARAMETERS["gym"])
        try:
            self.env = GymEnv(values["env"], values["env_kwargs"], max_steps=0)  # the kit's max_steps
        except ValueError as exc:
            raise ParameterError(f"gym_sim: parameter {exc}") from None
        e = self.env
        self.obs_dim, self.action_dim, self.u_low, self.u_high, self.dt, self.max_steps = (
            e.obs_dim, e.action_dim, e.u_low, e.u_high, e.dt, e.limit)

    def reset(self, seed: int) -> np.ndarray:
        return self.env.reset(seed)

    def step(self, u: np.ndarray):
        return self.env.step(u)

    def close(self) -> None:
        """The env's resources (called once the node stops)."""
        self.env.close()


def main(args: list[str] | None = None) -> int:
    """Run the gymnasium simulator until shutdown; returns the exit status."""
    return GymSim.main(args)


if __name__ == "__main__":
    raise SystemExit(main())
