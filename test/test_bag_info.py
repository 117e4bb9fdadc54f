"""bag_info / `mcem bag info`: topics and counts, episodes, theta per iteration, returns."""
from __future__ import annotations

import argparse
import json

import numpy as np
from mcem_msgs.msg import IterationStats
from rclpy.serialization import serialize_message

from mcem_ros.bag.cli import add_commands
from mcem_ros.bag.export import records_for
from mcem_ros.bag.info import bag_info, format_bag_info
from mcem_ros.bag.writer import BagWriter

from helpers import synthetic_episodes


def _bag(path, with_stats=True):
    it0 = synthetic_episodes(5, seed=1, iteration=0)
    it1 = synthetic_episodes(4, seed=2, iteration=1, first_id=5)
    for e in it1:
        e.theta = it1[0].theta.copy()
    for e in it0:
        e.theta = it0[0].theta.copy()
    with BagWriter(path) as w:
        for r in records_for(it0 + it1):
            w.write(*r)
        if with_stats:
            s = IterationStats(iteration=0, episodes=5, ess=4.5, mean_return=1.25,
                               theta_old=list(it0[0].theta), theta=list(it1[0].theta),
                               sigma=[0.5, 0.5], updated=True)
            w.write("/stats", "mcem_msgs/msg/IterationStats", serialize_message(s), 2 * 10**18)
    return it0, it1


def test_bag_info_counts_and_iterations(tmp_path):
    it0, it1 = _bag(tmp_path / "b")
    info = bag_info(tmp_path / "b")
    assert info["episodes"] == 9 and info["skipped"] == {}
    assert info["steps"] == sum(e.length for e in it0 + it1)
    assert info["topics"]["/steps"] == {"type": "mcem_msgs/msg/Step", "count": info["steps"]}
    assert info["topics"]["/episode"]["count"] == 18 and info["topics"]["/stats"]["count"] == 1
    assert info["bags"][0]["metadata_counts_match"] is True and not info["bags"][0]["truncated"]
    its = info["iterations"]
    assert [i["iteration"] for i in its] == [0, 1] and [i["episodes"] for i in its] == [5, 4]
    assert its[1]["theta"] == it1[0].theta.tolist()
    assert its[0]["mean_return"] == float(np.mean([np.sum(e.r) for e in it0]))
    assert info["stats"][0]["ess"] == 4.5
    json.dumps(info)
    text = format_bag_info(info)
    assert "9 complete" in text and "/steps" in text and "ess 4.5" in text
    assert "metadata.yaml counts match" in text


def test_bag_info_truncated_and_without_episode_topics(tmp_path):
    _bag(tmp_path / "b")
    src = next((tmp_path / "b").glob("*.mcap"))
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / src.name).write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    info = bag_info([tmp_path / "cut"])
    assert info["bags"][0]["truncated"] and info["bags"][0]["metadata_counts_match"] is None
    assert 0 < info["episodes"] < 9
    assert "TRUNCATED" in format_bag_info(info)
    with BagWriter(tmp_path / "imu_only") as w:
        from sensor_msgs.msg import Imu
        w.write("/imu", "sensor_msgs/msg/Imu", serialize_message(Imu()), 1)
    info = bag_info(tmp_path / "imu_only")
    assert not info["episodes_rebuilt"] and info["topics"]["/imu"]["count"] == 1
    assert "not rebuilt" in format_bag_info(info)


def test_cli_bag_info(tmp_path, capsys):
    _bag(tmp_path / "b")
    parser = argparse.ArgumentParser(prog="mcem")
    add_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["bag", "info", str(tmp_path / "b"), "--json"])
    assert args.func(args) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 9
    args = parser.parse_args(["bag", "info", str(tmp_path / "missing")])
    assert args.func(args) == 2 and "does not exist" in capsys.readouterr().err


def test_a_run_bag_folder_whose_first_segment_is_empty_gives_every_episode(tmp_path, capsys):
    """A resumed run whose first start recorded nothing: segment 000 is skipped with a line,
    bag info and offline read segment 001 (a bag named on its own that is empty still fails)."""
    import pytest
    from mcem_ros.bag.errors import EmptyBagError
    from mcem_ros.bag.reconstruct import reconstruct
    root = tmp_path / "run_abc"
    with BagWriter(root / "000"):
        pass
    _bag(root / "001")
    info = bag_info(root)
    assert info["episodes"] == 9 and len(info["empty_segments"]) == 1
    assert "000 holds no complete message: segment skipped" in format_bag_info(info)
    assert len(reconstruct(root).episodes) == 9
    with pytest.raises(EmptyBagError, match="holds no complete message"):
        bag_info(root / "000")
    with BagWriter(tmp_path / "none" / "000"):
        pass
    with pytest.raises(EmptyBagError, match="none of its 1 segment"):
        reconstruct(tmp_path / "none")
    from conftest import REPO
    cfg = REPO / "config" / "mdp2d.yaml"
    parser = argparse.ArgumentParser()
    add_commands(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["offline", str(root), "--config", str(cfg), "--out", str(tmp_path / "t.yaml")])
    assert args.func(args) == 0, capsys.readouterr().err
    assert "9 complete" in capsys.readouterr().out


def test_a_segment_file_that_metadata_lists_but_that_is_missing_is_no_complete_bag(tmp_path):
    import yaml
    _bag(tmp_path / "b")
    meta = tmp_path / "b" / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    doc["rosbag2_bagfile_information"]["relative_file_paths"].append("b_1.mcap")
    meta.write_text(yaml.safe_dump(doc))
    info = bag_info(tmp_path / "b")
    assert info["bags"][0]["missing"] == ["b_1.mcap"] and info["bags"][0]["metadata_counts_match"] is False
    text = format_bag_info(info)
    assert "complete, " not in text and "INCOMPLETE (1 file(s) that metadata.yaml lists are missing)" in text
    assert "metadata.yaml lists b_1.mcap, which is missing" in text
