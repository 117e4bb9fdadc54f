"""Reader: crashed (truncated) files, foreign schemas, missing topics, empty folders."""
from __future__ import annotations

import shutil

import pytest
from mcap.reader import make_reader
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from mcem_msgs.msg import Step
from mcem_ros.bag.errors import BagError, EmptyBagError, ForeignSchemaError, MissingTopicError
from mcem_ros.bag.export import records_for, write_episodes
from mcem_ros.bag.reader import decode, open_bag, split_topic
from mcem_ros.bag.reconstruct import reconstruct
from mcem_ros.bag.writer import BagWriter

from helpers import assert_episodes_equal, synthetic_episodes
from conftest import REPO

MDP2D = REPO / "config" / "mdp2d.yaml"


@pytest.fixture
def closed_bag(tmp_path):
    eps = synthetic_episodes(30, seed=3)
    recs = list(records_for(eps))
    # uncompressed chunks: a chunk cut in the middle still yields its complete messages
    path = write_episodes(tmp_path / "full", eps, chunk_bytes=4096, compression="none")
    return path, eps, recs


def _cut_copy(src_bag, dst, nbytes):
    dst.mkdir()
    src = next(src_bag.glob("*.mcap"))
    (dst / src.name).write_bytes(src.read_bytes()[:nbytes])  # no metadata.yaml: crashed run
    return dst


def test_truncated_mid_chunk_yields_every_complete_message(closed_bag, tmp_path):
    path, eps, recs = closed_bag
    src = next(path.glob("*.mcap"))
    with open(src, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 4
    last = 0
    for k, c in enumerate(chunks[1:-1], start=1):
        for frac in (0.3, 0.97):
            cut = c.chunk_start_offset + int(c.chunk_length * frac)
            bag = open_bag(_cut_copy(path, tmp_path / f"cut{k}_{frac}", cut))
            got = list(bag.messages())
            assert bag.truncated
            before = sum(_count(x, recs) for x in chunks[:k])
            # all messages of the complete chunks, plus the complete ones of the cut chunk
            assert len(got) > before if frac > 0.5 else len(got) >= before
            assert len(got) < len(recs) and len(got) >= last
            assert [(m.topic, m.log_time_ns) for m in got] == [(r[0], r[3]) for r in recs[:len(got)]]
            assert [repr(decode(m)) for m in got[-3:]] == [repr(_decode(r)) for r in recs[len(got) - 3:len(got)]]
            last = len(got)


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_truncated_compressed_bag_yields_every_complete_chunk(compression, tmp_path):
    """A cut compressed chunk is lost whole; every chunk before the cut is read back."""
    eps = synthetic_episodes(30, seed=5)
    recs = list(records_for(eps))
    path = write_episodes(tmp_path / "full", eps, chunk_bytes=4096, compression=compression)
    src = next(path.glob("*.mcap"))
    with open(src, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 4 and all(c.compression == compression for c in chunks)
    assert all(c.compressed_size < c.uncompressed_size for c in chunks)
    for k, c in enumerate(chunks[1:], start=1):
        for frac in (0.0, 0.5, 1.0):
            cut = c.chunk_start_offset + int(c.chunk_length * frac) - (frac == 1.0)
            bag = open_bag(_cut_copy(path, tmp_path / f"cut{k}_{frac}", cut))
            got = list(bag.messages())
            before = sum(_count(x, recs) for x in chunks[:k])
            assert bag.truncated and len(got) == before
            assert [(m.topic, m.log_time_ns) for m in got] == [(r[0], r[3]) for r in recs[:before]]
            assert [repr(decode(m)) for m in got[-3:]] == [repr(_decode(r)) for r in recs[before - 3:before]]
    # cut right after the last chunk and its message indexes: every message is there
    end = chunks[-1].chunk_start_offset + chunks[-1].chunk_length + chunks[-1].message_index_length
    bag = open_bag(_cut_copy(path, tmp_path / "cut_end", end))
    assert bag.truncated and len(list(bag.messages())) == len(recs)


def _decode(rec):
    """rclpy leaves CDR padding bytes uninitialized: compare decoded messages, not bytes."""
    from mcem_ros.bag.reader import BagMessage
    return decode(BagMessage(rec[0], rec[1], rec[3], rec[2]))


def _count(chunk, recs):
    """Messages of a chunk (log times are unique and increasing in these bags)."""
    return sum(1 for r in recs if chunk.message_start_time <= r[3] <= chunk.message_end_time)


def test_truncated_bag_reconstructs_complete_episodes(closed_bag, tmp_path):
    path, eps, recs = closed_bag
    src = next(path.glob("*.mcap"))
    with open(src, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    c = chunks[len(chunks) * 3 // 5]
    cut = c.chunk_start_offset + c.chunk_length // 2  # a crash in the middle of a chunk write
    bag_dir = _cut_copy(path, tmp_path / "cut", cut)
    got = list(open_bag(bag_dir).messages())
    running = decode(next(m for m in reversed(got) if m.topic == "/steps")).episode_id
    rec = reconstruct(bag_dir)
    n = len(rec.episodes)
    assert 0 < n < len(eps)
    assert_episodes_equal(rec.episodes, eps[:n])
    ended = {decode(m).episode_id for m in got if m.topic == "/episode" and decode(m).event == 1}
    assert n == len(ended)
    if running not in ended:  # the episode running at the cut is reported, not rebuilt
        assert [(s.episode_id, "END/ABORT" in s.reason) for s in rec.skipped] == [(running, True)]


def test_foreign_type_on_contract_topic(tmp_path):
    store = get_typestore(Stores.ROS2_KILTED)
    with Writer(tmp_path / "b", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/w0/steps", "std_msgs/msg/String", typestore=store)
        w.write(conn, 1, store.serialize_cdr(store.types["std_msgs/msg/String"](data="x"),
                                             "std_msgs/msg/String"))
    with pytest.raises(ForeignSchemaError, match=r"/w0/steps.*std_msgs/msg/String"):
        reconstruct(tmp_path / "b")


def test_foreign_definition_of_own_type(tmp_path):
    with Writer(tmp_path / "b", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/steps", "mcem_msgs/msg/Step", msgdef="float64 x\nint32 t\n",
                                rihs01="RIHS01_" + "0" * 64)
        w.write(conn, 1, b"\x00\x01\x00\x00" + b"\x00" * 12)
    with pytest.raises(ForeignSchemaError, match=r"mcem_msgs/msg/Step.*differs"):
        reconstruct(tmp_path / "b")


def test_missing_topic_is_named(tmp_path):
    recs = [r for r in records_for(synthetic_episodes(2)) if split_topic(r[0])[1] != "reward"]
    with BagWriter(tmp_path / "b") as w:
        for r in recs:
            w.write(*r)
    with pytest.raises(MissingTopicError, match="reward"):
        reconstruct(tmp_path / "b")


def test_empty_folder_and_empty_files(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(EmptyBagError, match="no .mcap file"):
        open_bag(tmp_path / "empty")
    with pytest.raises(BagError, match="does not exist"):
        open_bag(tmp_path / "nope")
    w = BagWriter(tmp_path / "crashed_at_start")
    w.write("/steps", "mcem_msgs/msg/Step", serialize_message(Step(x=[1.0])), 5)
    w.abort()  # only the header reached the disk
    with pytest.raises(EmptyBagError, match="no complete message"):
        open_bag(tmp_path / "crashed_at_start")
    (tmp_path / "zero").mkdir()
    (tmp_path / "zero" / "zero.mcap").write_bytes(b"")
    with pytest.raises(EmptyBagError, match="empty"):
        open_bag(tmp_path / "zero")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "junk.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(BagError, match="not an MCAP"):
        open_bag(tmp_path / "junk")


def test_single_mcap_file_and_empty_sequences(tmp_path):
    """rclpy pads empty float sequences; decoding goes through rclpy, so they read back."""
    with BagWriter(tmp_path / "b") as w:
        w.write("/steps", "mcem_msgs/msg/Step", serialize_message(Step(t=4, x=[])), 7)
        w.write("/steps", "mcem_msgs/msg/Step", serialize_message(Step(t=5, phi=[2.0])), 8)
    mcap_file = next((tmp_path / "b").glob("*.mcap"))
    msgs = list(open_bag(mcap_file).messages())
    out = [decode(m) for m in msgs]
    assert [m.t for m in out] == [4, 5] and list(out[0].x) == [] and list(out[1].phi) == [2.0]
    assert [m.log_time_ns for m in msgs] == [7, 8]


def test_damaged_summary_falls_back_to_scan(closed_bag, tmp_path):
    path, eps, recs = closed_bag
    dst = tmp_path / "damaged"
    shutil.copytree(path, dst)
    f = next(dst.glob("*.mcap"))
    data = bytearray(f.read_bytes())
    data[-30:-22] = b"\xff" * 8  # summary offset in the footer points nowhere
    f.write_bytes(bytes(data))
    bag = open_bag(dst)
    assert len(list(bag.messages())) == len(recs) and not bag.truncated


@pytest.fixture(scope="module")
def recorded_bag(tmp_path_factory):
    """A bag recorded by `mcem run` (recorder node, zstd chunks of 4 KiB) and, per chunk of its
    .mcap file, (offset, length, message index length, its messages) read by the mcap library."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    from mcem_ros.app.run import RunPlan, run_stack
    from helpers import run_args
    out = tmp_path_factory.mktemp("recorded") / "run"
    assert run_stack(RunPlan.from_args(run_args(out, iterations=1, no_bag=False, set=[
        "learner.episodes_per_iteration=5", "mcem_run.evaluation={runs: 0}",
        "recorder.chunk_kib=4"]))) == 0
    bag = (out / "bag" / "000").resolve()
    mcap_file = next(bag.glob("*.mcap"))
    chunks = []
    with open(mcap_file, "rb") as f:
        reader = make_reader(f)
        for c in reader.get_summary().chunk_indexes:
            f.seek(c.chunk_start_offset + 9)
            from mcap.data_stream import ReadDataStream
            chunk = Chunk.read(ReadDataStream(f))
            msgs = [(reader.get_summary().channels[m.channel_id].topic, m.log_time, m.data)
                    for m in breakup_chunk(chunk, validate_crc=True) if isinstance(m, Message)]
            chunks.append((c.chunk_start_offset, c.chunk_length, c.message_index_length, msgs))
    assert len(chunks) >= 10 and all(c.compression == "zstd" for c in reader.get_summary().chunk_indexes)
    return bag, mcap_file, chunks


def _flipped(bag, tmp_path, flips):
    """A copy of bag folder ``bag`` with the bytes at the file offsets of ``flips`` XOR-ed."""
    dst = tmp_path / "damaged"
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(bag, dst)
    f = next(dst.glob("*.mcap"))
    data = bytearray(f.read_bytes())
    for offset, xor in flips:
        data[offset] ^= xor
    f.write_bytes(bytes(data))
    return dst


def _check_damaged(bag_dir, chunks, damaged, cut=None):
    """Every message of every chunk not in ``damaged`` (and before the chunk ``cut`` when the
    file was cut there) comes back, nothing that was not recorded does, in file order; each
    damaged chunk whose messages are gone is reported with its count (its message index is
    intact when its flips were not in it)."""
    bag = open_bag(bag_dir)
    got = [(m.topic, m.log_time_ns, m.data) for m in bag.messages()]
    original = [m for c in chunks for m in c[3]]
    want = [m for k, c in enumerate(chunks[:cut]) if k not in damaged for m in c[3]]
    assert set(want) <= set(got), (damaged, bag.damaged)
    it = iter(original)
    assert all(any(m == o for o in it) for m in got), "a message that was not recorded"
    for k in damaged:
        offset, _, _, msgs = chunks[k]
        if not set(msgs) <= set(got):
            assert any(f"chunk at offset {offset} unreadable: skipped" in line for line in bag.damaged), \
                (k, bag.damaged)
    return bag


def test_damaged_chunks_are_skipped_and_every_other_chunk_is_read(recorded_bag, tmp_path):
    """One byte flipped at every offset of a chunk's header and at many of its data and message
    index: never an error, every other chunk's messages, the damaged one reported."""
    import random

    bag, _, chunks = recorded_bag
    rng = random.Random(19)
    reported = 0
    for k in (0, len(chunks) // 2, len(chunks) - 1):  # the first chunk defines the channels
        offset, length, index_length, msgs = chunks[k]
        where = list(range(56)) + rng.sample(range(56, length), 8)
        where += [length + rng.randrange(index_length) for _ in range(4)]
        for n, o in enumerate(where):
            xor = (0xFF, 0x01, rng.randrange(2, 255))[n % 3]  # far, near and anything
            got = _check_damaged(_flipped(bag, tmp_path, [(offset + o, xor)]), chunks, {k})
            lost = [line for line in got.damaged if f"offset {offset} " in line]
            if lost and o < length:  # its message index is intact: the count is known
                assert f"skipped, {len(msgs)} messages lost" in lost[0], lost
                reported += 1
    assert reported >= 60  # most flips make the chunk unreadable; the rest leave it intact


def test_flips_in_several_chunks_lose_only_those_chunks(recorded_bag, tmp_path):
    import random

    bag, _, chunks = recorded_bag
    rng = random.Random(7)
    for _ in range(12):
        damaged = set(rng.sample(range(len(chunks)), 3))
        damaged.add(min(min(damaged) + 1, len(chunks) - 1))  # two neighbours too
        flips = [(chunks[k][0] + rng.randrange(chunks[k][1]), rng.randrange(1, 256)) for k in damaged]
        _check_damaged(_flipped(bag, tmp_path, flips), chunks, damaged)
    # a crashed recording (cut in its last chunk, no summary), flips in message indexes too; not
    # in its first chunk: without a summary, the channels are defined only there
    cut = len(chunks) - 1
    for _ in range(12):
        damaged = set(rng.sample(range(1, cut), 2))
        flips = [(chunks[k][0] + rng.randrange(chunks[k][1] + chunks[k][2]), rng.randrange(1, 256))
                 for k in damaged]
        bag_dir = _flipped(bag, tmp_path, flips)
        f = next(bag_dir.glob("*.mcap"))
        f.write_bytes(f.read_bytes()[:chunks[cut][0] + chunks[cut][1] // 2])
        (bag_dir / "metadata.yaml").unlink()
        assert _check_damaged(bag_dir, chunks, damaged, cut=cut).truncated


def test_bag_info_offline_and_reuse_report_the_skipped_chunk(recorded_bag, tmp_path, capsys):
    from mcem_ros.bag.reconstruct import reconstruct, seed_from_bags
    from mcem_ros.cli import main
    from mcem_ros.learning.opening import new_learner
    from mcem_ros.learning.settings import learner_settings
    from mcem_ros.learning.tasks import get_task, make_policy

    bag, _, chunks = recorded_bag
    offset, length, _, msgs = chunks[len(chunks) // 2]
    damaged = _flipped(bag, tmp_path, [(offset + length // 2, 0x5A)])  # inside its zstd data
    line = f"chunk at offset {offset} unreadable: skipped, {len(msgs)} messages lost"
    assert main(["bag", "info", str(damaged)]) == 0
    out = capsys.readouterr()
    assert line in out.out and "Traceback" not in out.out + out.err
    assert main(["offline", str(damaged), "--config", str(MDP2D), "--out", str(tmp_path / "t.yaml")]) == 0
    out = capsys.readouterr()
    warnings = [ln for ln in out.err.splitlines() if ln.strip()]
    assert len(warnings) == 1 and line in warnings[0], out.err
    rec = reconstruct(damaged)
    assert 0 < len(rec.episodes) < 10 and len(rec.damaged) == 1
    task = get_task("mdp2d")
    learner = new_learner(learner_settings({"reuse_iterations": 1}, task), make_policy(task.blocks, 2),
                            theta0=list(task.theta0))
    added, lines = seed_from_bags(learner, [damaged])
    assert added == len(rec.episodes) and lines == rec.damaged
