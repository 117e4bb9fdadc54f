"""RL-Competition helicopter hover as a ROS 2 node (`ros2 run mcem_ros helicopter_sim`)."""
from __future__ import annotations

import numpy as np

from mcem_ros.core.params import Field, Table
from mcem_ros.models.helicopter import Helicopter
from mcem_ros.nodes.common import declare_fields, run_node
from sim_nodes.base import SimNode

#: largest wind component accepted [m/s]
MAX_WIND = 10.0
#: the simulator's own parameters
PARAMETERS: Table = (
    Field("noise", "bool", True, "AR(1) process noise on forces and rates"),
    Field("wind_n", "float", 0.0, "wind towards north [m/s]", -MAX_WIND, MAX_WIND),
    Field("wind_e", "float", 0.0, "wind towards east [m/s]", -MAX_WIND, MAX_WIND),
)


class HelicopterSim(SimNode):
    """Helicopter hover: 12 observations on `state`, eq-31 reward, competition reward as `native`."""

    TASK = "helicopter"

    def __init__(self, **kwargs) -> None:
        super().__init__("helicopter_sim", **kwargs)

    def make_model(self) -> Helicopter:
        """The helicopter with the declared noise and wind."""
        p = declare_fields(self, PARAMETERS)
        return Helicopter(noise=p.noise, wind=(p.wind_n, p.wind_e))

    def native_reward(self, s: np.ndarray, x: np.ndarray, reason: str, t: int) -> float:
        """The competition's per-step reward of this state, the crash penalty on a crash."""
        return float(Helicopter.native_reward(s, np.array([reason == "crash"]), t)[0])


def main(args: list[str] | None = None) -> int:
    """Run the helicopter simulator until shutdown; returns the exit status."""
    return run_node(lambda: HelicopterSim(), "helicopter_sim", HelicopterSim.__doc__, args)


if __name__ == "__main__":
    raise SystemExit(main())
