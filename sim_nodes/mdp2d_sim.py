"""The paper's 2-D MDP as a ROS 2 node (`ros2 run mcem_ros mdp2d_sim`)."""
from __future__ import annotations

from mcem_ros.core.params import Field, Table
from mcem_ros.models.mdp2d import MDP2D
from mcem_ros.nodes.common import declare_fields, run_node
from sim_nodes.base import SimNode

#: the simulator's own parameters (MDP2D's arguments)
PARAMETERS: Table = (
    Field("goal_terminates", "bool", False, "reaching the goal ends the episode"),
    Field("sigma_kappa", "float", 0.02, "process noise std", 0.0, 1.0),
    Field("goal_radius", "float", 0.1, "reward 1 inside this radius", 1e-6, 10.0),
)


class MDP2DSim(SimNode):
    """2-D MDP: x2' = x2 + sigmoid(u) - 0.5 + kappa, x1' = x1 - 0.1 x2' + kappa (eqs 25-26)."""

    TASK = "mdp2d"

    def __init__(self, **kwargs) -> None:
        super().__init__("mdp2d_sim", **kwargs)

    def make_model(self) -> MDP2D:
        """The 2-D MDP with the declared goal and noise parameters."""
        return MDP2D(**declare_fields(self, PARAMETERS))


def main(args: list[str] | None = None) -> int:
    """Run the 2-D MDP simulator until shutdown; returns the exit status."""
    return run_node(lambda: MDP2DSim(), "mdp2d_sim", MDP2DSim.__doc__, args)


if __name__ == "__main__":
    raise SystemExit(main())
