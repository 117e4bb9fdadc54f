"""Open rosbag2 MCAP bags (folders or .mcap files) and yield raw messages, also from crashed ones.

An intact file is read through the ``mcap`` reader with its summary. A file without a valid
footer (the recorder was killed) is scanned record by record: every complete message before the
cut is yielded: all messages of every complete chunk (compressed with zstd or lz4, or not), and
the complete messages of an uncompressed chunk cut in the middle.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, Mapping, Optional, Sequence, Tuple

from functools import lru_cache

from mcap.reader import make_reader

from mcem_ros.bag.errors import BagError, EmptyBagError, ForeignSchemaError, MissingTopicError
from mcem_ros.bag.types import installed_msgdef, normalize_msgdef, schema_main_part, typestore

MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_FOOTER, _OP_DATA_END = 3, 4, 5, 6, 2, 0x0F


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: topic, type, log time (ns) and its CDR bytes."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass
class TopicInfo:
    """A topic of a bag: its type, schema text, encoding and message count."""

    msgtype: str
    schema: str = ""
    schema_encoding: str = "ros2msg"
    encoding: str = "cdr"
    count: int = 0


@dataclass
class McapFile:
    """One .mcap file read into memory: topics and messages in file order."""

    path: Path
    truncated: bool
    topics: Dict[str, TopicInfo] = field(default_factory=dict)
    messages: List[BagMessage] = field(default_factory=list)


def split_topic(topic: str) -> Tuple[str, str]:
    """'/w0/steps' -> ('/w0', 'steps'); '/steps' -> ('', 'steps')."""
    ns, _, name = topic.rpartition("/")
    return ns, name


def mcap_files(path: Path | str) -> List[Path]:
    """The .mcap files of a bag folder (metadata.yaml order when present), or [path] for a file."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"bag {p} does not exist")
    if p.is_file():
        if p.suffix != ".mcap":
            raise BagError(f"bag file {p}: expected a .mcap file (or a bag folder)")
        return [p]
    files: List[Path] = []
    meta = p / "metadata.yaml"
    if meta.is_file():
        import yaml

        info = (yaml.safe_load(meta.read_text("utf8")) or {}).get("rosbag2_bagfile_information", {})
        if info.get("storage_identifier", "mcap") != "mcap":
            raise BagError(f"bag {p}: storage {info.get('storage_identifier')!r}, only mcap is read")
        files = [p / f for f in info.get("relative_file_paths", []) if (p / f).is_file()]
    if not files:
        files = sorted(p.glob("*.mcap"))
    if not files:
        raise EmptyBagError(f"bag folder {p} holds no .mcap file")
    return files


def read_mcap(path: Path) -> McapFile:
    """Read one .mcap file; falls back to a record scan when footer or summary are missing."""
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            if not head:
                raise EmptyBagError(f"MCAP file {path} is empty")
            raise BagError(f"file {path} is not an MCAP file (bad magic)")
        f.seek(0, 2)
        size = f.tell()
        f.seek(size - len(MAGIC))
        intact = size >= 2 * len(MAGIC) + 29 and f.read(len(MAGIC)) == MAGIC
        f.seek(0)
        if intact:
            try:
                return _read_indexed(path, f)
            except Exception:  # damaged summary: scan the data section instead
                f.seek(0)
        data = f.read()
    return _scan(path, data)


def _read_indexed(path: Path, f: Any) -> McapFile:
    reader = make_reader(f)
    summary = reader.get_summary()
    if summary is None:
        raise BagError("no summary")
    out = McapFile(path=path, truncated=False)
    for ch in summary.channels.values():
        sc = summary.schemas.get(ch.schema_id)
        out.topics.setdefault(ch.topic, TopicInfo(
            msgtype=sc.name if sc else "", schema=sc.data.decode("utf8", "replace") if sc else "",
            schema_encoding=sc.encoding if sc else "", encoding=ch.message_encoding))
    for sc, ch, msg in reader.iter_messages(log_time_order=False):
        out.messages.append(BagMessage(ch.topic, sc.name if sc else "", msg.log_time, msg.data))
        out.topics[ch.topic].count += 1
    return out


class _Cut(Exception):
    """The data ended inside a record."""


def _take(buf: memoryview, pos: int, n: int) -> Tuple[memoryview, int]:
    if pos + n > len(buf):
        raise _Cut
    return buf[pos:pos + n], pos + n


def _string(buf: memoryview, pos: int) -> Tuple[str, int]:
    raw, pos = _take(buf, pos, 4)
    (n,) = struct.unpack("<I", raw)
    raw, pos = _take(buf, pos, n)
    return bytes(raw).decode("utf8", "replace"), pos


def _scan(path: Path, data: bytes) -> McapFile:
    """Linear scan of a (possibly cut) MCAP file; keeps every complete message."""
    out = McapFile(path=path, truncated=True)
    schemas: Dict[int, Tuple[str, str, str]] = {}
    channels: Dict[int, Tuple[str, str]] = {}
    buf = memoryview(data)
    pos = len(MAGIC)
    try:
        while pos < len(buf):
            raw, pos = _take(buf, pos, 9)
            op, length = raw[0], struct.unpack("<Q", raw[1:9])[0]
            if op == _OP_CHUNK:
                _chunk(buf, pos, length, schemas, channels, out)
                pos += length
                if pos > len(buf):
                    raise _Cut
            elif op in (_OP_DATA_END, _OP_FOOTER):
                out.truncated = False  # data section complete, only the summary is bad
                break
            else:
                rec, pos = _take(buf, pos, length)
                _record(op, rec, schemas, channels, out)
    except _Cut:
        out.truncated = True
    return out


def _chunk(buf: memoryview, pos: int, length: int, schemas: Dict[int, Tuple[str, str, str]],
           channels: Dict[int, Tuple[str, str]], out: McapFile) -> None:
    """Records of one chunk; a cut uncompressed chunk yields its complete records.

    A compressed chunk is decoded only when complete (a cut one raises _Cut: its messages are
    lost, those of every complete chunk before it are kept).
    """
    end = min(pos + length, len(buf))
    body = buf[pos:end]
    raw, p = _take(body, 0, 28)
    (size,) = struct.unpack("<Q", raw[16:24])
    compression, p = _string(body, p)
    raw, p = _take(body, p, 8)
    (rec_len,) = struct.unpack("<Q", raw)
    if compression:
        if p + rec_len > len(body):
            raise _Cut
        records = memoryview(_decompress(compression, bytes(body[p:p + rec_len]), size, out.path))
    else:
        records = body[p:p + rec_len]
    q = 0
    while q < len(records):
        raw, q = _take(records, q, 9)
        op, n = raw[0], struct.unpack("<Q", raw[1:9])[0]
        rec, q = _take(records, q, n)
        _record(op, rec, schemas, channels, out)
    if len(records) < rec_len:
        raise _Cut


def _decompress(compression: str, data: bytes, size: int, path: Path) -> bytes:
    """Chunk records of a compressed chunk (``size``: its uncompressed size)."""
    try:
        if compression == "zstd":
            import zstandard

            out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        elif compression == "lz4":
            import lz4.frame

            out = lz4.frame.decompress(data)
        else:
            raise BagError(f"MCAP file {path}: chunk compression {compression!r} is not supported "
                           f"(allowed: zstd, lz4, none)")
    except BagError:
        raise
    except Exception as err:
        raise BagError(f"MCAP file {path}: a {compression} chunk does not decompress: {err}") from err
    if len(out) != size:
        raise BagError(f"MCAP file {path}: a {compression} chunk decompresses to {len(out)} bytes, "
                       f"its record says {size}")
    return out


def _record(op: int, rec: memoryview, schemas: Dict[int, Tuple[str, str, str]],
            channels: Dict[int, Tuple[str, str]], out: McapFile) -> None:
    if op == _OP_SCHEMA:
        (sid,) = struct.unpack("<H", rec[:2])
        name, p = _string(rec, 2)
        enc, p = _string(rec, p)
        (n,) = struct.unpack("<I", rec[p:p + 4])
        schemas[sid] = (name, enc, bytes(rec[p + 4:p + 4 + n]).decode("utf8", "replace"))
    elif op == _OP_CHANNEL:
        cid, sid = struct.unpack("<HH", rec[:4])
        topic, p = _string(rec, 4)
        enc, p = _string(rec, p)
        name, senc, text = schemas.get(sid, ("", "", ""))
        channels[cid] = (topic, name)
        out.topics.setdefault(topic, TopicInfo(msgtype=name, schema=text, schema_encoding=senc,
                                               encoding=enc))
    elif op == _OP_MESSAGE:
        cid, _seq, log_time = struct.unpack("<HIQ", rec[:14])
        if cid not in channels:
            raise BagError(f"MCAP file {out.path}: message on unknown channel {cid}")
        topic, name = channels[cid]
        out.messages.append(BagMessage(topic, name, log_time, bytes(rec[22:])))
        out.topics[topic].count += 1


@dataclass
class Bag:
    """A bag (folder or .mcap file) read into memory."""

    path: Path
    files: List[McapFile]

    @property
    def truncated(self) -> bool:
        """True when some file lacked its footer (a crashed recording)."""
        return any(f.truncated for f in self.files)

    @property
    def topics(self) -> Dict[str, TopicInfo]:
        """Topics over all files, with summed counts."""
        out: Dict[str, TopicInfo] = {}
        for f in self.files:
            for name, info in f.topics.items():
                if name in out:
                    if out[name].msgtype != info.msgtype:
                        raise ForeignSchemaError(
                            f"bag {self.path}: topic {name} is {out[name].msgtype} in one file and "
                            f"{info.msgtype} in another")
                    out[name].count += info.count
                else:
                    out[name] = TopicInfo(info.msgtype, info.schema, info.schema_encoding,
                                          info.encoding, info.count)
        return out

    def messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
        """Messages in file order, optionally only of ``topics``."""
        wanted = None if topics is None else set(topics)
        for f in self.files:
            for m in f.messages:
                if wanted is None or m.topic in wanted:
                    yield m


def open_bag(path: Path | str) -> Bag:
    """Read a bag folder (or a single .mcap file); EmptyBagError when it holds no message."""
    files = [read_mcap(p) for p in mcap_files(path)]
    bag = Bag(path=Path(path), files=files)
    if not any(f.messages for f in files):
        raise EmptyBagError(f"bag {path} holds no complete message")
    return bag


def check_schemas(bag: Bag, expected: Mapping[str, str]) -> None:
    """Validate the bag's types: ``expected`` maps relative topic names to their types.

    Raises ForeignSchemaError naming the topic and schema when a topic named like a contract
    topic (with any namespace) carries another type, when an mcem_msgs schema in the bag differs
    from the installed definition, or when the encoding is not CDR.
    """
    for topic, info in bag.topics.items():
        _, name = split_topic(topic)
        want = expected.get(name)
        if want is not None and info.msgtype != want:
            raise ForeignSchemaError(
                f"bag {bag.path}: topic {topic} carries foreign schema {info.msgtype!r}, "
                f"expected {want}")
        if want is None and installed_msgdef(info.msgtype) is None:
            continue
        if info.encoding != "cdr":
            raise ForeignSchemaError(
                f"bag {bag.path}: topic {topic} uses message encoding {info.encoding!r}, "
                f"expected 'cdr'")
        mine = installed_msgdef(info.msgtype)
        if mine is None:
            continue
        if mine == "":
            raise ForeignSchemaError(
                f"bag {bag.path}: topic {topic} has foreign schema {info.msgtype!r} (not a "
                f"mcem_msgs type)")
        if info.schema_encoding == "ros2msg":
            theirs = normalize_msgdef(schema_main_part(info.schema))
            if theirs != mine:
                diff = next((f"{a!r} vs {b!r}" for a, b in zip(theirs.splitlines() + [""] * 99,
                                                               mine.splitlines() + [""] * 99)
                             if a != b), "")
                raise ForeignSchemaError(
                    f"bag {bag.path}: schema {info.msgtype!r} of topic {topic} differs from the "
                    f"installed definition (first difference: bag {diff})")


def require_topics(bags: Sequence[Bag], names: Iterable[str]) -> None:
    """MissingTopicError unless every relative name appears (under any namespace) in some bag."""
    present = {split_topic(t)[1] for b in bags for t in b.topics}
    missing = [n for n in names if n not in present]
    if missing:
        paths = ", ".join(str(b.path) for b in bags)
        raise MissingTopicError(f"bag {paths}: missing topic(s) {', '.join(missing)} "
                                f"(present: {', '.join(sorted(present)) or 'none'})")


def decode(msg: BagMessage) -> Any:
    """Deserialize a recorded message without ROS (mcap_ros2's decoder for the type's ros2msg
    definition; like rclpy it tolerates the padding rclpy leaves after empty float sequences,
    which rosbags' strict decoder rejects)."""
    try:
        return _decoder(msg.msgtype)(msg.data)
    except ValueError:
        raise
    except Exception as err:
        raise BagError(f"message on {msg.topic} ({msg.msgtype}) does not deserialize: {err}") from err


@lru_cache(maxsize=None)
def _decoder(msgtype: str) -> Any:
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory
    try:
        text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    except Exception as err:  # a type the typestore does not know
        raise BagError(f"message type {msgtype!r}: no definition to decode it with") from err
    schema = Schema(id=1, name=msgtype, encoding="ros2msg", data=text.encode())
    return DecoderFactory().decoder_for("cdr", schema)
