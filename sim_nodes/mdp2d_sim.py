"""The paper's 2-D MDP as a ROS 2 node (`ros2 run mcem_ros mdp2d_sim`)."""
from __future__ import annotations

from typing import List, Optional

from mcem_ros.models.mdp2d import MDP2D
from mcem_ros.nodes.common import declare, run_node
from sim_nodes.base import SimNode


class MDP2DSim(SimNode):
    """2-D MDP: x2' = x2 + sigmoid(u) - 0.5 + kappa, x1' = x1 - 0.1 x2' + kappa (eqs 25-26)."""

    TASK = "mdp2d"

    def __init__(self, **kwargs) -> None:
        super().__init__("mdp2d_sim", **kwargs)

    def make_model(self) -> MDP2D:
        """The 2-D MDP with the declared goal and noise parameters."""
        return MDP2D(
            goal_terminates=declare(self, "goal_terminates", False, "reaching the goal ends the episode"),
            sigma_kappa=declare(self, "sigma_kappa", 0.02, "process noise std", lo=0.0, hi=1.0),
            goal_radius=declare(self, "goal_radius", 0.1, "reward 1 inside this radius", lo=1e-6, hi=10.0),
        )


def main(args: Optional[List[str]] = None) -> int:
    """Run the 2-D MDP simulator until shutdown; returns the exit status."""
    return run_node(lambda: MDP2DSim(), "mdp2d_sim", MDP2DSim.__doc__, args)


if __name__ == "__main__":
    raise SystemExit(main())
