"""BagWriter: raw CDR messages into a rosbag2 (version 9) bag folder with MCAP storage.

The MCAP file is written with ``mcap.writer.Writer`` and follows rosbag2's conventions: header
profile ``ros2``, one ``ros2msg`` schema per type (the .msg text with its dependencies), channels
with message encoding ``cdr`` and the metadata keys ``offered_qos_profiles`` (YAML list) and
``topic_type_hash`` (RIHS01), a ``rosbag2`` metadata record holding the bag information, and
metadata.yaml beside the file.

Chunks are compressed (zstd, lz4 or none) and closed by BagWriter itself, never by the library:
once a chunk holds ``chunk_bytes`` (uncompressed) or is ``flush_period_s`` old, it is written and
the file flushed. A crash therefore loses at most the pending chunk; every chunk on disk is a
complete MCAP chunk record that :mod:`mcem_ros.bag.reader` recovers from a file without summary.

Schemas and channels are registered in the MCAP file together with the first message of the bag
(topics added later: with their first message), so that they always sit in a chunk that is
written: the summary, the statistics and the data section list the same channels.
"""
from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, TypedDict

import yaml
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, McapRecord, Schema
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer
from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys.base import TypesysError

from mcem_ros.bag.errors import BagError, BagExistsError
from mcem_ros.bag.types import typestore

if TYPE_CHECKING:  # rosbags defines its metadata TypedDicts for type checkers only
    from rosbags.rosbag2.metadata import QosDict  # type only

#: default chunk size: ~150 helicopter steps; small enough to lose little, large enough to be cheap
DEFAULT_CHUNK_BYTES = 128 * 1024
#: default age after which a non-empty chunk is written even if small
DEFAULT_FLUSH_PERIOD_S = 1.0
#: chunk compressions: name -> mcap CompressionType
COMPRESSIONS: dict[str, CompressionType] = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}
#: BagWriter writes uncompressed chunks unless told otherwise (the recorder node compresses with
#: zstd by default); a crash then still leaves the complete messages of a cut chunk readable
DEFAULT_COMPRESSION = "none"
#: rosbag2 bag format version written to metadata.yaml
BAG_VERSION = 9
#: the library never closes a chunk by itself (BagWriter does, by size and age)
_NEVER = 2**62
#: record overhead of a Message in a chunk: opcode, length, channel, sequence, two times
_MESSAGE_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8


class WriterOptions(TypedDict, total=False):
    """The keyword options of :class:`BagWriter` (for callers that pass them through)."""

    chunk_bytes: int
    flush_period_s: float
    compression: str
    fsync: bool
    custom_data: dict[str, str] | None


@dataclass
class _Topic:
    msgtype: str
    schema_text: str
    type_hash: str
    qos: list[QosDict]
    channel_id: int | None = None
    count: int = 0


def _record_size(record: McapRecord) -> int:
    """Bytes ``record`` takes in the file."""
    builder = RecordBuilder()
    record.write(builder)
    return builder.count


class BagWriter:
    """Write serialized (CDR) messages to a new rosbag2 MCAP bag folder; never overwrites."""

    def __init__(
        self,
        path: Path | str,
        *,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        flush_period_s: float = DEFAULT_FLUSH_PERIOD_S,
        compression: str = DEFAULT_COMPRESSION,
        fsync: bool = False,
        custom_data: dict[str, str] | None = None,
    ) -> None:
        if not 1024 <= chunk_bytes <= 2**20:
            raise ValueError(f"chunk_bytes must be in [1024, 1048576], got {chunk_bytes}")
        if not flush_period_s > 0:
            raise ValueError(f"flush_period_s must be > 0, got {flush_period_s}")
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {', '.join(COMPRESSIONS)}, "
                             f"got {compression!r}")
        self.path = Path(path)
        self.chunk_bytes = int(chunk_bytes)
        self.flush_period_s = float(flush_period_s)
        self.compression = compression
        self.fsync = bool(fsync)
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        try:
            self.path.mkdir(parents=True, exist_ok=False)
        except FileExistsError as err:
            raise BagExistsError(f"bag folder {self.path} exists already, not overwriting") from err
        self._topics: dict[str, _Topic] = {}
        self._file = open(self.mcap_path, "xb")
        self._mcap = self._start(chunked=True)
        self._schema_ids: dict[str, int] = {}
        self._started = False
        self._pending = 0
        self._chunk_size = 0
        self._chunk_opened = time.monotonic()
        self._t_min: int | None = None
        self._t_max = 0
        self._closed = False

    @property
    def mcap_path(self) -> Path:
        """The .mcap file inside the bag folder."""
        return self.path / f"{self.path.name}.mcap"

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return {name: t.count for name, t in self._topics.items()}

    @property
    def pending(self) -> int:
        """Messages in the chunk not yet written to the file."""
        return 0 if self._closed else self._pending

    @property
    def closed(self) -> bool:
        """True after close() or abort()."""
        return self._closed

    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = ()) -> None:
        """Declare ``topic`` with ``msgtype`` (and offered QoS); write() does it on first use."""
        self._check_open()
        known = self._topics.get(topic)
        if known is not None:
            if known.msgtype != msgtype:
                raise ValueError(f"topic {topic!r} is {known.msgtype}, cannot also write {msgtype}")
            return
        if not topic.startswith("/"):
            raise ValueError(f"topic must be an absolute name starting with '/', got {topic!r}")
        store = typestore()
        try:
            text, _ = store.generate_msgdef(msgtype, ros_version=2)
            type_hash = store.hash_rihs01(msgtype)
        except (KeyError, TypesysError) as err:
            raise ValueError(f"msgtype {msgtype!r} of topic {topic!r} is not a known type") from err
        # registered in the file with the bag's (or, when added later, its own) first message
        self._topics[topic] = _Topic(msgtype, text, type_hash, dump_qos_v9(list(qos)))

    def write(self, topic: str, msgtype: str, data: bytes, stamp_ns: int) -> None:
        """Append one serialized message with log time ``stamp_ns`` (ns since epoch, >= 0)."""
        self._check_open()
        if stamp_ns < 0:
            raise ValueError(f"stamp_ns must be >= 0, got {stamp_ns}")
        entry = self._topics.get(topic)
        if entry is None or entry.msgtype != msgtype:
            self.add_topic(topic, msgtype)
            entry = self._topics[topic]
        if not self._started:
            self._started = True
            for name in self._topics:
                self._register(name)
        elif entry.channel_id is None:
            self._register(topic)
        assert entry.channel_id is not None
        stamp = int(stamp_ns)
        entry.count += 1
        self._mcap.add_message(entry.channel_id, log_time=stamp, data=data, publish_time=stamp,
                               sequence=entry.count)
        self._pending += 1
        self._chunk_size += _MESSAGE_OVERHEAD + len(data)
        self._t_min = stamp if self._t_min is None else min(self._t_min, stamp)
        self._t_max = max(self._t_max, stamp)
        if (self._chunk_size >= self.chunk_bytes
                or time.monotonic() - self._chunk_opened >= self.flush_period_s):
            self.flush()

    def flush_if_due(self) -> None:
        """Flush the pending chunk when it is older than ``flush_period_s`` (call from a timer)."""
        if not self._closed and time.monotonic() - self._chunk_opened >= self.flush_period_s:
            self.flush()

    def flush(self) -> None:
        """Write the pending chunk (if it holds messages) to the file and flush the file."""
        self._check_open()
        self._mcap.flush()  # closes the chunk (when it holds messages), flushes the stream
        if self.fsync:
            os.fsync(self._file.fileno())
        self._pending = 0
        self._chunk_size = 0
        self._chunk_opened = time.monotonic()

    def close(self) -> None:
        """Write the last chunk, the MCAP summary and metadata.yaml. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if not self._started:  # no message: an unchunked file that still lists the topics
                self._file.seek(0)
                self._file.truncate()
                self._mcap = self._start(chunked=False)
                for name in self._topics:
                    self._register(name)
            self._mcap.flush()
            info = self.bag_information()
            self._mcap.add_metadata("rosbag2", {
                "serialized_metadata": yaml.safe_dump(info, default_flow_style=False,
                                                      sort_keys=True).strip()})
            self._mcap.finish()
            self._file.flush()
            if self.fsync:
                os.fsync(self._file.fileno())
        finally:
            self._file.close()
        meta = self.path / "metadata.yaml"
        tmp = meta.with_suffix(".yaml.tmp")
        tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info},
                                      default_flow_style=False, sort_keys=True), "utf8")
        tmp.replace(meta)

    def abort(self) -> None:
        """Close the file without summary or metadata.yaml (what a crash leaves, minus the chunk)."""
        if self._closed:
            return
        self._closed = True
        self._file.close()

    def bag_information(self) -> dict:
        """The rosbag2 (v9) bag information of what was written so far (metadata.yaml content)."""
        start = self._t_min if self._t_min is not None else 0
        duration = self._t_max - start if self._t_min is not None else 0
        total = sum(t.count for t in self._topics.values())
        return {
            "version": BAG_VERSION,
            "storage_identifier": "mcap",
            "relative_file_paths": [self.mcap_path.name],
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": [
                {"topic_metadata": {"name": name, "type": t.msgtype,
                                    "serialization_format": MessageEncoding.CDR,
                                    "offered_qos_profiles": t.qos,
                                    "type_description_hash": t.type_hash},
                 "message_count": t.count}
                for name, t in self._topics.items()],
            # rosbag2's own (file or message) compression: none; chunks are compressed by MCAP
            "compression_format": "",
            "compression_mode": "",
            "files": [{"path": self.mcap_path.name,
                       "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration},
                       "message_count": total}],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": os.environ.get("ROS_DISTRO", "kilted"),
        }

    def _start(self, *, chunked: bool) -> Writer:
        """An mcap Writer on the file, started (magic and header written and flushed).

        Summary offsets are written only for groups that will be non-empty: a bag with messages
        has schemas, channels, chunk indexes, statistics and the rosbag2 metadata index; a bag
        without messages is written unchunked (schemas and channels in the data section).
        """
        if chunked:
            index = IndexType.CHUNK | IndexType.MESSAGE | IndexType.METADATA
        else:
            index = IndexType.METADATA
        writer = Writer(self._file, chunk_size=_NEVER, compression=COMPRESSIONS[self.compression],
                        index_types=index, use_chunking=chunked,
                        use_summary_offsets=chunked or bool(self._topics))
        writer.start(profile=Profile.ROS2, library=f"mcem_ros; {LIBRARY_IDENTIFIER}")
        self._file.flush()
        return writer

    def _register(self, topic: str) -> None:
        """Schema (once per type) and channel of ``topic`` into the pending chunk."""
        t = self._topics[topic]
        sid = self._schema_ids.get(t.msgtype)
        if sid is None:
            data = t.schema_text.encode("utf8")
            sid = self._mcap.register_schema(t.msgtype, SchemaEncoding.ROS2, data)
            self._schema_ids[t.msgtype] = sid
            self._chunk_size += _record_size(Schema(id=sid, name=t.msgtype,
                                                    encoding=SchemaEncoding.ROS2, data=data))
        meta = {"offered_qos_profiles": yaml.safe_dump(t.qos, default_flow_style=False).strip(),
                "topic_type_hash": t.type_hash}
        t.channel_id = self._mcap.register_channel(topic, MessageEncoding.CDR, sid, meta)
        self._chunk_size += _record_size(Channel(id=t.channel_id, topic=topic,
                                                 message_encoding=MessageEncoding.CDR,
                                                 schema_id=sid, metadata=meta))

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"bag {self.path} is closed")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
