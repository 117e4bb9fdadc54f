"""Bags checked by an independent MCAP validator (`pymcap-cli doctor`), compression round trips,
and a recorder killed with SIGKILL in the middle of a recording."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
from io import BytesIO
from pathlib import Path
from typing import List, Tuple

import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, QoSReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader

from mcem_msgs.msg import Step
from mcem_ros.bag.export import records_for
from mcem_ros.bag.reader import decode, open_bag
from mcem_ros.bag.types import python_class
from mcem_ros.bag.writer import BagWriter

from helpers import record_publishers, synthetic_episodes
from conftest import wait_for

DOCTOR = Path(sys.executable).with_name("pymcap-cli")


def doctor(mcap_file: Path) -> Tuple[List[dict], dict]:
    """Run `pymcap-cli doctor --format jsonl`; returns (findings, summary).

    Every JSON line is a finding or the closing summary; other lines (progress output) are
    ignored. Fails unless exactly one summary line names the file and its error count equals
    the error findings.
    """
    proc = subprocess.run([str(DOCTOR), "doctor", "--format", "jsonl", str(mcap_file)],
                          capture_output=True, text=True, timeout=120)
    findings, summaries = [], []
    for line in proc.stdout.splitlines():
        line = line.strip()
        if not line.startswith("{"):
            continue
        obj = json.loads(line)
        if obj.get("type") == "finding":
            findings.append(obj)
        elif obj.get("type") == "summary":
            summaries.append(obj)
    assert len(summaries) == 1, (proc.returncode, proc.stdout, proc.stderr)
    summary = summaries[0]
    assert summary["path"] == str(mcap_file)
    errors = [f for f in findings if f["severity"] == "error"]
    assert summary["errors"] == len(errors), proc.stdout
    return findings, summary


def _errors(findings: List[dict]) -> List[str]:
    return [f"{f['code']}: {f['message']}" for f in findings if f["severity"] == "error"]


def _records():
    return list(records_for(synthetic_episodes(40, seed=4)))


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_compression_round_trip_and_doctor(compression, tmp_path):
    recs = _records()
    path = tmp_path / "b"
    with BagWriter(path, chunk_bytes=8192, compression=compression) as w:
        w.add_topic("/imu", "sensor_msgs/msg/Imu")  # declared, never written
        for r in recs:
            w.write(*r)
    mcap_file = w.mcap_path
    findings, summary = doctor(mcap_file)
    assert _errors(findings) == [] and summary["complete"]
    assert summary["messages"] == len(recs) and summary["chunks"] > 3
    assert not [f for f in findings if f["severity"] == "warning"], findings

    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        s = reader.get_summary()
        assert reader.get_header().profile == "ros2"
        want = "" if compression == "none" else compression
        assert {c.compression for c in s.chunk_indexes} == {want}
        if want:
            assert sum(c.compressed_size for c in s.chunk_indexes) < \
                0.8 * sum(c.uncompressed_size for c in s.chunk_indexes)
        for ch in s.channels.values():
            assert ch.message_encoding == "cdr" and s.schemas[ch.schema_id].encoding == "ros2msg"
            assert yaml.safe_load(ch.metadata["offered_qos_profiles"]) == []
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        got = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()]
        steps = [d for _, c, _, d in reader.iter_decoded_messages(topics=["/steps"])]
    assert got == [(r[0], r[3], r[2]) for r in recs]
    assert [s_.t for s_ in steps] == [deserialize_message(r[2], Step).t for r in recs
                                      if r[0] == "/steps"]
    assert [(m.topic, m.log_time_ns, m.data) for m in open_bag(path).messages()] == got
    with AnyReader([path]) as any_reader:
        assert {c.topic for c in any_reader.connections} == {r[0] for r in recs} | {"/imu"}
        raw = [(c.topic, t, bytes(d)) for c, t, d in any_reader.messages()]
    assert sorted(raw, key=lambda x: x[1]) == sorted(got, key=lambda x: x[1])


def test_bag_without_messages_passes_doctor(tmp_path):
    with BagWriter(tmp_path / "b", compression="zstd") as w:
        w.add_topic("/steps", "mcem_msgs/msg/Step")
        w.add_topic("/imu", "sensor_msgs/msg/Imu")
    findings, summary = doctor(w.mcap_path)
    assert _errors(findings) == [] and summary["messages"] == 0
    with open(w.mcap_path, "rb") as f:
        assert sorted(c.topic for c in make_reader(f).get_summary().channels.values()) == \
            ["/imu", "/steps"]
    with AnyReader([tmp_path / "b"]) as any_reader:
        assert sorted(c.topic for c in any_reader.connections) == ["/imu", "/steps"]


def test_recorder_bag_passes_doctor(processes, rclpy_context, tmp_path):
    """The recorder's own bag (zstd by default, imu/joint_states silent) has no doctor error."""
    import rclpy

    recs = list(records_for(synthetic_episodes(20, seed=8, worker="/w0"), namespace="/w0"))
    node = rclpy.create_node("learner", context=rclpy_context)
    pubs = record_publishers(node, recs)
    bag = tmp_path / "run_bag"
    proc = processes.python("-m", "mcem_ros.nodes.recorder", "--ros-args",
                            "-p", f"bag_dir:={bag}", "-p", "namespaces:=[/w0]")
    wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 30,
             "recorder subscriptions")
    for topic, msgtype, data, _ in recs:
        pubs[topic].publish(deserialize_message(data, python_class(msgtype)))
    for p in pubs.values():
        assert p.wait_for_all_acked(Duration(seconds=10))
    assert processes.stop(proc, signal.SIGINT) == 0, proc.stdout.read()
    mcap_file = bag / f"{bag.name}.mcap"
    findings, summary = doctor(mcap_file)
    assert _errors(findings) == [], findings
    assert summary["messages"] == len(recs) and summary["complete"]
    with open(mcap_file, "rb") as f:
        s = make_reader(f).get_summary()
    assert {c.compression for c in s.chunk_indexes} == {"zstd"}
    topics = {c.topic for c in s.channels.values()}
    assert {"/w0/imu", "/w0/joint_states", "/w0/steps"} <= topics
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == len(recs)
    with AnyReader([bag]) as any_reader:
        assert sum(1 for _ in any_reader.messages()) == len(recs)


def _complete_chunks(data: bytes) -> List[List[Message]]:
    """Messages of every complete chunk of a (cut) MCAP file, read by mcap's stream reader."""
    chunks: List[List[Message]] = []
    try:
        for rec in StreamReader(BytesIO(data), emit_chunks=True, validate_crcs=True).records:
            if isinstance(rec, Chunk):
                chunks.append([m for m in breakup_chunk(rec, validate_crc=True)
                               if isinstance(m, Message)])
    except Exception:  # the cut: the stream reader stops at the incomplete record
        pass
    return chunks


def test_sigkill_mid_recording_keeps_every_complete_chunk(processes, rclpy_context, tmp_path):
    """SIGKILL while messages stream in: every chunk on disk reads back, nothing else is lost."""
    import rclpy

    node = rclpy.create_node("learner", context=rclpy_context)
    pub = node.create_publisher(Step, "/steps",
                                QoSProfile(depth=5000, reliability=QoSReliabilityPolicy.RELIABLE))
    bag = tmp_path / "killed"
    proc = processes.python("-m", "mcem_ros.nodes.recorder", "--ros-args",
                            "-p", f"bag_dir:={bag}", "-p", "topics:=[steps]",
                            "-p", "chunk_kib:=4", "-p", "compression:=zstd")
    wait_for(lambda: pub.get_subscription_count() > 0, 30, "recorder subscription")
    mcap_file = bag / f"{bag.name}.mcap"
    sent = 0

    def publish_some() -> bool:
        nonlocal sent
        for _ in range(20):
            pub.publish(Step(episode_id=1, t=sent, x=[0.1 * sent] * 4, phi=[0.2] * 4,
                             eps=[0.01 * (sent % 7)] * 4, u_raw=[0.3], u_applied=[0.3]))
            sent += 1
        return mcap_file.is_file() and mcap_file.stat().st_size > 12_000

    wait_for(publish_some, 60, "the recorder to write several chunks")
    processes.stop(proc, signal.SIGKILL)  # while the stream goes on: no close, no summary
    data = mcap_file.read_bytes()
    assert not (bag / "metadata.yaml").exists()

    chunks = _complete_chunks(data)
    expected = [m for c in chunks for m in c]
    assert len(chunks) >= 3 and all(chunks)
    b = open_bag(bag)
    got = list(b.messages())
    assert b.truncated
    assert [(m.log_time_ns, m.data) for m in got] == [(m.log_time, m.data) for m in expected]
    # reliable delivery in order: the chunks on disk hold the first messages sent, without gaps
    assert [decode(m).t for m in got] == list(range(len(got)))
    assert 0 < len(got) < sent

    # doctor: only the missing end of the file (and a cut record, if the kill hit one) is wrong;
    # it counts the same messages in the complete chunks
    findings, summary = doctor(mcap_file)
    codes = {f["code"] for f in findings if f["severity"] == "error"}
    assert {"MISSING_FOOTER", "MISSING_DATA_END"} <= codes <= {
        "MISSING_FOOTER", "MISSING_DATA_END", "BAD_TRAILING_MAGIC", "TRUNCATED_RECORD_BODY",
        "TRUNCATED_RECORD_HEADER", "TRUNCATED_CHUNK_RECORD_BODY",
        "TRUNCATED_CHUNK_RECORD_HEADER"}, findings
    assert summary["messages"] == len(got) and summary["chunks"] in (len(chunks), len(chunks) + 1)
