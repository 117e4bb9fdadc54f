"""BagWriter: raw CDR messages into a rosbag2 (version 9) bag with MCAP storage.

rosbags' MCAP writer keeps the pending chunk in memory and closes it only past 1 MiB, and the
summary and metadata.yaml are written on close. A crash would lose everything since the last
1 MiB chunk, which is minutes of a slow robot. BagWriter therefore closes the chunk itself once it
holds ``chunk_bytes`` or is ``flush_period_s`` old and flushes the file: a crash loses at most the
pending chunk. Every flushed chunk is a complete MCAP chunk record, so the reader in
:mod:`mcem_ros.bag.reader` recovers all of them from a file without summary or footer.
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from types import TracebackType
from typing import Dict, Optional, Sequence, Tuple, Type

from rosbags.interfaces import Connection, Qos
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError
from rosbags.typesys.base import TypesysError

from .errors import BagError, BagExistsError
from .types import typestore

#: default chunk size: ~150 helicopter steps; small enough to lose little, large enough to be cheap
DEFAULT_CHUNK_BYTES = 128 * 1024
#: default age after which a non-empty chunk is written even if small
DEFAULT_FLUSH_PERIOD_S = 1.0


class BagWriter:
    """Write serialized (CDR) messages to a new rosbag2 MCAP bag folder; never overwrites."""

    def __init__(
        self,
        path: Path | str,
        *,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        flush_period_s: float = DEFAULT_FLUSH_PERIOD_S,
        fsync: bool = False,
        custom_data: Optional[Dict[str, str]] = None,
    ) -> None:
        if not 1024 <= chunk_bytes <= 2**20:
            raise ValueError(f"chunk_bytes must be in [1024, 1048576], got {chunk_bytes}")
        if not flush_period_s > 0:
            raise ValueError(f"flush_period_s must be > 0, got {flush_period_s}")
        self.path = Path(path)
        if self.path.exists():
            raise BagExistsError(f"bag folder {self.path} exists already, not overwriting")
        self.chunk_bytes = int(chunk_bytes)
        self.flush_period_s = float(flush_period_s)
        self.fsync = bool(fsync)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, str(value))
        try:
            self._writer.open()
        except WriterError as err:
            raise BagExistsError(str(err)) from err
        storage = self._writer.storage
        if not all(hasattr(storage, a) for a in ("chunk", "close_chunk", "bio")):
            self._writer.abort()
            raise BagError("installed rosbags MCAP writer lacks chunk control (need rosbags 0.11)")
        self._storage = storage
        self._connections: Dict[str, Tuple[str, Connection]] = {}
        self._counts: Dict[str, int] = {}
        self._chunk_opened = time.monotonic()
        self._closed = False

    @property
    def mcap_path(self) -> Path:
        """The .mcap file inside the bag folder."""
        return Path(self._storage.path)

    @property
    def counts(self) -> Dict[str, int]:
        """Messages written per topic."""
        return dict(self._counts)

    @property
    def pending(self) -> int:
        """Messages in the chunk not yet written to the file."""
        return 0 if self._closed else sum(len(v) for v in self._storage.chunk.msgs.values())

    @property
    def closed(self) -> bool:
        """True after close()."""
        return self._closed

    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = ()) -> None:
        """Declare ``topic`` with ``msgtype`` (and offered QoS); write() does it on first use."""
        self._check_open()
        known = self._connections.get(topic)
        if known is not None:
            if known[0] != msgtype:
                raise ValueError(f"topic {topic!r} is {known[0]}, cannot also write {msgtype}")
            return
        if not topic.startswith("/"):
            raise ValueError(f"topic must be an absolute name starting with '/', got {topic!r}")
        try:
            conn = self._writer.add_connection(
                topic, msgtype, typestore=typestore(), offered_qos_profiles=list(qos))
        except (KeyError, TypesysError) as err:
            raise ValueError(f"msgtype {msgtype!r} of topic {topic!r} is not a known type") from err
        self._connections[topic] = (msgtype, conn)
        self._counts[topic] = 0

    def write(self, topic: str, msgtype: str, data: bytes, stamp_ns: int) -> None:
        """Append one serialized message with log time ``stamp_ns`` (ns since epoch, >= 0)."""
        self._check_open()
        if stamp_ns < 0:
            raise ValueError(f"stamp_ns must be >= 0, got {stamp_ns}")
        entry = self._connections.get(topic)
        if entry is None or entry[0] != msgtype:
            self.add_topic(topic, msgtype)
            entry = self._connections[topic]
        self._writer.write(entry[1], int(stamp_ns), data)
        self._counts[topic] += 1
        if self._storage.chunk.bio.tell() >= self.chunk_bytes:
            self.flush()
        elif time.monotonic() - self._chunk_opened >= self.flush_period_s:
            self.flush()

    def flush_if_due(self) -> None:
        """Flush the pending chunk when it is older than ``flush_period_s`` (call from a timer)."""
        if not self._closed and time.monotonic() - self._chunk_opened >= self.flush_period_s:
            self.flush()

    def flush(self) -> None:
        """Write the pending chunk (if it holds messages) to the file and flush the file."""
        self._check_open()
        if self._storage.chunk.msgs:
            self._storage.close_chunk()
        self._storage.bio.flush()
        if self.fsync:
            os.fsync(self._storage.bio.fileno())
        self._chunk_opened = time.monotonic()

    def close(self) -> None:
        """Write the last chunk, the MCAP summary and metadata.yaml. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._writer.close()

    def abort(self) -> None:
        """Close the file without summary or metadata.yaml (what a crash leaves, minus the chunk)."""
        if self._closed:
            return
        self._closed = True
        self._writer.abort()

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"bag {self.path} is closed")

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type: Optional[Type[BaseException]], exc: Optional[BaseException],
                 tb: Optional[TracebackType]) -> None:
        self.close()
