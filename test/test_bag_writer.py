"""BagWriter: rosbag2 v9 MCAP that other tools read, metadata counts, chunking, no overwrite."""
from __future__ import annotations

import yaml
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader

from mcem_msgs.msg import EpisodeEvent, Step
from mcem_ros.bag.errors import BagError, BagExistsError
from mcem_ros.bag.export import records_for, write_episodes
from mcem_ros.bag.reader import open_bag
from mcem_ros.bag.writer import BagWriter

from helpers import synthetic_episodes


def _write(path, episodes, **kw):
    return write_episodes(path, episodes, **kw)


def test_metadata_counts_match_file_and_writer(tmp_path):
    eps = synthetic_episodes(6)
    recs = list(records_for(eps))
    path = tmp_path / "b"
    with BagWriter(path) as w:
        for r in recs:
            w.write(*r)
        counts = w.counts
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == len(recs) == sum(counts.values())
    from_meta = {t["topic_metadata"]["name"]: t["message_count"]
                 for t in meta["topics_with_message_count"]}
    assert from_meta == counts
    with open(path / meta["relative_file_paths"][0], "rb") as f:
        summary = make_reader(f).get_summary()
    by_topic = {summary.channels[c].topic: n
                for c, n in summary.statistics.channel_message_counts.items()}
    assert by_topic == counts


def test_opens_with_anyreader_from_embedded_schemas(tmp_path):
    eps = synthetic_episodes(3, native=False)
    path = _write(tmp_path / "b", eps)
    steps = []
    with AnyReader([path]) as reader:  # no typestore given: types come from the bag's schemas
        conns = [c for c in reader.connections if c.topic == "/steps"]
        assert conns and conns[0].msgtype == "mcem_msgs/msg/Step"
        for conn, _, raw in reader.messages(connections=conns):
            steps.append(reader.deserialize(raw, conn.msgtype))
    assert len(steps) == sum(e.length for e in eps)
    first = steps[0]
    assert list(first.x) == eps[0].x[0].tolist() and first.episode_id == eps[0].episode_id
    assert list(first.eps) == eps[0].eps[0].tolist()


def test_opens_with_mcap_reader_and_ros2_decoder(tmp_path):
    eps = synthetic_episodes(3)
    path = _write(tmp_path / "b", eps)
    mcap_file = next(path.glob("*.mcap"))
    events = []
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _, msg in reader.iter_decoded_messages(topics=["/episode"]):
            assert schema.encoding == "ros2msg" and "uint8 END=1" in schema.data.decode()
            events.append(msg)
    ends = [e for e in events if e.event == EpisodeEvent.END]
    assert [e.episode_id for e in ends] == [e.episode_id for e in eps]
    assert [e.steps for e in ends] == [e.length for e in eps]


def test_type_hash_matches_installed_interface(tmp_path):
    import json
    from mcem_ros.bag.types import msg_dir

    path = _write(tmp_path / "b", synthetic_episodes(1))
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    for t in meta["topics_with_message_count"]:
        name = t["topic_metadata"]["type"].rsplit("/", 1)[1]
        desc = json.loads((msg_dir() / f"{name}.json").read_text())
        assert t["topic_metadata"]["type_description_hash"] == desc["type_hashes"][0]["hash_string"]


def test_never_overwrites(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagExistsError, match="exists"):
        BagWriter(tmp_path / "empty")
    _write(tmp_path / "b", synthetic_episodes(1))
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / "b")


def test_chunks_are_on_disk_before_close(tmp_path):
    """A crash (no close) loses only the pending chunk; flush() leaves nothing pending."""
    recs = list(records_for(synthetic_episodes(40)))
    w = BagWriter(tmp_path / "b", chunk_bytes=4096, flush_period_s=3600)
    for r in recs:
        w.write(*r)
    pending = w.pending
    assert 0 < pending < len(recs)
    got = list(open_bag(w.mcap_path).messages())  # unclosed file: no summary, no footer
    assert len(got) == len(recs) - pending
    assert [(m.topic, m.log_time_ns) for m in got] == [(r[0], r[3]) for r in recs[:len(got)]]
    w.flush()
    assert len(list(open_bag(w.mcap_path).messages())) == len(recs)
    w.abort()
    assert not (tmp_path / "b" / "metadata.yaml").exists()


def test_chunk_size_bounds_chunks(tmp_path):
    recs = list(records_for(synthetic_episodes(40)))
    with BagWriter(tmp_path / "b", chunk_bytes=8192) as w:
        for r in recs:
            w.write(*r)
    with open(w.mcap_path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    biggest = max(len(r[2]) for r in recs) + 31
    assert len(chunks) > 3
    assert all(c.uncompressed_size < 8192 + biggest + 4096 for c in chunks)


def test_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="chunk_bytes"):
        BagWriter(tmp_path / "a", chunk_bytes=10)
    with pytest.raises(ValueError, match="flush_period_s"):
        BagWriter(tmp_path / "a", flush_period_s=0)
    w = BagWriter(tmp_path / "c")
    data = serialize_message(Step(x=[1.0]))
    with pytest.raises(ValueError, match="stamp_ns"):
        w.write("/steps", "mcem_msgs/msg/Step", data, -1)
    with pytest.raises(ValueError, match="absolute"):
        w.write("steps", "mcem_msgs/msg/Step", data, 1)
    w.write("/steps", "mcem_msgs/msg/Step", data, 1)
    with pytest.raises(ValueError, match="/steps"):
        w.add_topic("/steps", "mcem_msgs/msg/Reward")
    with pytest.raises(ValueError, match="foo_msgs/msg/Nope"):
        w.write("/x", "foo_msgs/msg/Nope", data, 1)
    w.close()
    w.close()
    with pytest.raises(BagError, match="closed"):
        w.write("/steps", "mcem_msgs/msg/Step", data, 2)
