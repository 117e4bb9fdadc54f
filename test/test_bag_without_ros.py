"""`mcem bag info` and `mcem offline` read bags with no ROS installed (rclpy made unimportable)."""
from __future__ import annotations

import subprocess
import sys

from helpers import synthetic_episodes
from conftest import REPO
from mcem_ros.bag.export import write_episodes

NO_ROS = "import sys; sys.modules['rclpy'] = None; from mcem_ros.cli import main; sys.exit(main(sys.argv[1:]))"


def test_bag_info_and_offline_need_no_rclpy(tmp_path):
    bag = write_episodes(tmp_path / "bag", synthetic_episodes(6, seed=3), run_seed=1, run_id="r1")
    info = subprocess.run([sys.executable, "-c", NO_ROS, "bag", "info", str(bag)],
                          capture_output=True, text=True, timeout=120)
    assert info.returncode == 0, info.stderr
    assert "episodes: 6 complete" in info.stdout and "runs: r1 (6 episodes)" in info.stdout
    off = subprocess.run([sys.executable, "-c", NO_ROS, "offline", str(bag), "--config",
                          str(REPO / "config" / "mdp2d.yaml"), "--out", str(tmp_path / "t.yaml")],
                         capture_output=True, text=True, timeout=120)
    assert off.returncode == 0, off.stderr
    assert "ESS" in off.stdout and (tmp_path / "t.yaml").exists()
