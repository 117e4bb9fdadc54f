"""Open rosbag2 MCAP bags (folders or .mcap files) and yield raw messages, also from damaged ones.

Every file is read by one record scanner over its data section, chunk by chunk. A chunk counts
only when it decompresses (zstd, lz4 or none) and its CRC matches; a chunk that does not is
skipped and reported in one line ("chunk at offset N unreadable: skipped, M messages lost", M from
the message index that follows it), and every other chunk is read. A file cut off by a crash
yields every complete chunk before the cut and the complete messages of an uncompressed chunk
cut in the middle. Channels are defined in the first chunk and repeated in the summary: in a file
with neither (its first chunk damaged, no summary) the messages cannot be given their topics.
Only regular files inside the bag folder are read: metadata.yaml paths with ``..`` or absolute
ones, links out of the folder, FIFOs and devices are refused by name.
"""
from __future__ import annotations

import os
import stat
import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import yaml

from mcem_ros.bag.errors import BagError, EmptyBagError, ForeignSchemaError, MissingTopicError
from mcem_ros.bag.types import installed_msgdef, normalize_msgdef, schema_main_part, typestore
from mcem_ros.core.config import read_yaml

MAGIC = b"\x89MCAP0\r\n"
(_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_MESSAGE_INDEX,
 _OP_ATTACHMENT, _OP_METADATA, _OP_DATA_END) = 1, 2, 3, 4, 5, 6, 7, 9, 0x0C, 0x0F
#: records that may follow one another in a data section
_DATA_OPS = frozenset({_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_MESSAGE_INDEX,
                       _OP_ATTACHMENT, _OP_METADATA, _OP_DATA_END})
_FOOTER_SIZE = 1 + 8 + 20
#: chunks larger than this are not decompressed (a damaged size field must not exhaust memory)
MAX_CHUNK_BYTES = 1 << 30
_CHUNK_HEAD = 8 + 8 + 8 + 4  # message start and end time, uncompressed size and CRC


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
    """One .mcap file read into memory: topics and messages in file order, and one line per
    damaged chunk or record that was skipped."""

    path: Path
    truncated: bool
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    messages: list[BagMessage] = field(default_factory=list)
    damaged: list[str] = field(default_factory=list)


def split_topic(topic: str) -> tuple[str, str]:
    """'/w0/steps' -> ('/w0', 'steps'); '/steps' -> ('', 'steps')."""
    ns, _, name = topic.rpartition("/")
    return ns, name


def _regular(path: Path, what: str) -> Path:
    """``path`` if it is a regular file (links followed), else BagError naming ``what``."""
    try:
        mode = os.stat(path).st_mode
    except OSError as err:
        raise BagError(f"{what}: cannot be read ({err.strerror})") from None
    if not stat.S_ISREG(mode):
        kind = ("a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or
                stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode) else "a folder"
                if stat.S_ISDIR(mode) else "not a regular file")
        raise BagError(f"{what} is {kind}; only regular files are read")
    return path


def _inside(folder: Path, name: str, what: str) -> Path:
    """The regular file ``name`` inside bag folder ``folder`` (resolved), else BagError: a name
    with '..' or an absolute one, a link that leads out of the folder, a FIFO or a device."""
    rel = Path(name)
    if rel.is_absolute() or ".." in rel.parts or not rel.parts:
        raise BagError(f"bag {folder}: {what} {name!r} is not a file name inside the bag folder; "
                       f"only files inside it are read")
    real = (folder / rel).resolve()
    if folder not in real.parents:
        raise BagError(f"bag {folder}: {what} {name!r} links to {real}, outside the bag folder; "
                       f"only files inside it are read")
    return _regular(real, f"bag {folder}: {what} {name!r}")


def bag_metadata(folder: Path | str) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` of a bag folder's metadata.yaml ({} when absent);
    BagError naming the file when it is not a regular file inside the folder or not a mapping."""

    folder = Path(folder).resolve()
    meta = folder / "metadata.yaml"
    if not os.path.lexists(meta):
        return {}
    path = _inside(folder, "metadata.yaml", "file")
    try:
        doc = read_yaml(path.read_text("utf8"))
    except (UnicodeDecodeError, yaml.YAMLError) as err:
        raise BagError(f"{path}: not a readable YAML file ({' '.join(str(err).split())})") from None
    info = doc.get("rosbag2_bagfile_information", {}) if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{path}: expected a mapping 'rosbag2_bagfile_information: {{...}}'")
    return info


def bag_task(path: Path | str) -> str:
    """The task of the run a bag recorded (its metadata.yaml's ``custom_data.task``, which the
    recorder writes as it closes the bag); '' when the bag does not name it (a recording that
    crashed, one of an older version, a bare .mcap file)."""
    p = Path(path)
    folder = p if p.is_dir() else p.parent
    try:
        info = bag_metadata(folder)
    except BagError:
        return ""
    names = info.get("relative_file_paths")
    if not p.is_dir() and not (isinstance(names, list) and p.name in names):
        return ""
    data = info.get("custom_data")
    task = data.get("task", "") if isinstance(data, dict) else ""
    return task if isinstance(task, str) else ""


def mcap_files(path: Path | str) -> list[Path]:
    """The .mcap files of a bag folder (metadata.yaml order when present), or [path] for a file.

    Only regular files inside the folder are returned; anything else is a BagError naming it.
    """
    p = Path(path)
    if not os.path.lexists(p):
        raise BagError(f"bag {p} does not exist")
    if not p.is_dir():
        if p.suffix != ".mcap":
            raise BagError(f"bag file {p}: expected a .mcap file (or a bag folder)")
        return [_regular(p, f"bag file {p}")]
    folder = p.resolve()
    files: list[Path] = []
    info = bag_metadata(folder)
    if info:
        if info.get("storage_identifier", "mcap") != "mcap":
            raise BagError(f"bag {p}: storage {info.get('storage_identifier')!r}, only mcap is read")
        names = info.get("relative_file_paths", [])
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise BagError(f"bag {p}: metadata.yaml 'relative_file_paths' must be a list of file "
                           f"names, got {names!r}")
        files = [_inside(folder, n, "metadata.yaml lists") for n in names
                 if os.path.lexists(folder / n) or Path(n).is_absolute() or ".." in Path(n).parts]
    if not files:
        files = [_inside(folder, f.name, "file") for f in sorted(folder.glob("*.mcap"))]
    if not files:
        raise EmptyBagError(f"bag folder {p} holds no .mcap file")
    return files


def missing_files(path: Path | str) -> list[str]:
    """The files a bag folder's metadata.yaml lists that are not there (a segment file lost:
    the bag is incomplete, whatever the files that are there hold)."""
    p = Path(path)
    if not p.is_dir():
        return []
    names = bag_metadata(p).get("relative_file_paths", [])
    return [n for n in names if isinstance(n, str) and not os.path.lexists(p / n)] if isinstance(names, list) else []


def read_mcap(path: Path) -> McapFile:
    """Read one .mcap file (a regular file: nothing else is opened, so nothing can hang)."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise BagError(f"MCAP file {path} is not a regular file; only regular files are read")
        data = f.read()
    if not data:
        raise EmptyBagError(f"MCAP file {path} is empty")
    if data[:len(MAGIC)] != MAGIC:
        raise BagError(f"file {path} is not an MCAP file (bad magic)")
    return _Scanner(path, data).run()


class _Bad(Exception):
    """A record or chunk that does not parse; the message says why."""


def _string(buf: bytes, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise _Bad("a string runs past its record")
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    if pos + n > end:
        raise _Bad("a string runs past its record")
    try:
        return buf[pos:pos + n].decode("utf8"), pos + n
    except UnicodeDecodeError:
        raise _Bad("a string is not UTF-8") from None


def _skip_bytes(buf: bytes, pos: int, end: int) -> int:
    """Past a u32-prefixed byte field (a map or a schema's data)."""
    if pos + 4 > end:
        raise _Bad("a field runs past its record")
    (n,) = struct.unpack_from("<I", buf, pos)
    if pos + 4 + n > end:
        raise _Bad("a field runs past its record")
    return pos + 4 + n


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    """The records of a compressed chunk (``size``: its uncompressed size); _Bad if they do not
    come out."""
    if size > MAX_CHUNK_BYTES:
        raise _Bad(f"its size field says {size} bytes")
    try:
        if compression == "zstd":
            import zstandard  # optional: only for zstd-compressed chunks

            framed = zstandard.frame_content_size(data)
            if framed > MAX_CHUNK_BYTES:
                raise _Bad(f"its zstd frame says {framed} bytes")
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size,
                                                           allow_extra_data=False)
        if compression == "lz4":
            import lz4.frame  # optional: only for lz4-compressed chunks

            framed = int(lz4.frame.get_frame_info(data).get("content_size") or 0)
            if framed > MAX_CHUNK_BYTES:
                raise _Bad(f"its lz4 frame says {framed} bytes")
            out, used = lz4.frame.decompress(data, return_bytes_read=True)
            if used != len(data):
                raise _Bad(f"its lz4 frame ends {len(data) - used} bytes early")
            return bytes(out)
    except _Bad:
        raise
    except Exception as err:  # each library raises its own errors on damaged data
        raise _Bad(f"it does not decompress: {' '.join(str(err).split()) or type(err).__name__}") from None
    raise _Bad(f"compression {compression!r} is not supported (allowed: zstd, lz4, none)")


class _Scanner:
    """One pass over the data section of an MCAP file (see the module docstring)."""

    def __init__(self, path: Path, data: bytes) -> None:
        self.path, self.data = path, data
        self.out = McapFile(path=path, truncated=True)
        self.schemas: dict[int, tuple[str, str, str]] = {}  #: id -> (name, encoding, text)
        self.channels: dict[int, tuple[str, str]] = {}  #: id -> (topic, type)
        self.loose: set = set()  #: channels defined outside chunks (messages outside chunks need one)
        self.limit, self.footer = len(data), False
        self.report: list[Any] | None = None  #: [offset, what, why, lost messages or None]
        # an intact footer says where the data section ends
        n = len(data)
        if n >= len(MAGIC) * 2 + _FOOTER_SIZE and data[-len(MAGIC):] == MAGIC:
            at = n - len(MAGIC) - _FOOTER_SIZE
            op, length = data[at], struct.unpack_from("<Q", data, at + 1)[0]
            start = struct.unpack_from("<Q", data, at + 9)[0]
            if op == _OP_FOOTER and length == 20:
                self.footer = True
                self.limit = start if len(MAGIC) < start <= at else at
                self._summary(start, at)

    def _summary(self, start: int, footer: int) -> None:
        """Schemas and channels of an intact summary (its CRC matches): messages of a chunk
        whose channels were defined in a damaged chunk still find their topic."""
        d = self.data
        (crc,) = struct.unpack_from("<I", d, footer + 9 + 16)
        if not (len(MAGIC) < start <= footer and crc and zlib.crc32(d[start:footer + 9 + 16]) == crc):
            return
        pos, found = start, []
        while pos + 9 <= footer:
            op, length = self._head(pos)
            end = pos + 9 + length
            if end > footer:
                return
            if op in (_OP_SCHEMA, _OP_CHANNEL):
                try:
                    found.extend(self._records_of(pos, end, loose=True))
                except _Bad:
                    return
            pos = end
        self._commit(found, loose=False)

    # -- the pass -------------------------------------------------------------------------------
    def run(self) -> McapFile:
        pos: int | None = len(MAGIC)
        while pos is not None and pos < self.limit:
            pos = self._record(pos)
        if pos is not None and self.footer:
            self.out.truncated = False  # the data section ends where the footer says
        self._close_report()
        return self.out

    def _head(self, pos: int) -> tuple[int, int]:
        return self.data[pos], struct.unpack_from("<Q", self.data, pos + 1)[0]

    def _plausible(self, pos: int) -> bool:
        """A record could start at ``pos`` (or the data section ends there)."""
        if pos == self.limit:
            return True
        if pos + 9 > self.limit:
            return False
        op, length = self._head(pos)
        end = pos + 9 + length
        if op == _OP_DATA_END:
            return length == 4
        return op in _DATA_OPS and (end <= self.limit or (op == _OP_CHUNK and not self.footer))

    def _cut(self, pos: int, what: str) -> int | None:
        """The data runs out inside the record at ``pos``: the end of a file cut off by a crash
        (None), unless a chunk follows (then the record's length is damaged: skip it)."""
        if not self.footer and self._resync(pos + 1) is None:
            return None
        return self._damaged(pos, None, what, "its length runs past the data")

    def _record(self, pos: int) -> int | None:
        """Read the record at ``pos``; the position of the next one (None: stop)."""
        if pos + 9 > self.limit:
            return self._cut(pos, "record")
        op, length = self._head(pos)
        end = pos + 9 + length
        if op != _OP_MESSAGE_INDEX:
            self._close_report()
        if op == _OP_CHUNK:
            return self._chunk(pos, length)
        if op == _OP_DATA_END and length == 4:
            self.out.truncated = False
            return None
        if op == _OP_FOOTER and length == 20:
            self.out.truncated = False
            return None
        if end > self.limit:
            return self._cut(pos, "record")
        if op == _OP_DATA_END or not (op in _DATA_OPS or (op == _OP_HEADER and pos == len(MAGIC))):
            return self._damaged(pos, end, "record", f"opcode 0x{op:02x} of length {length}")
        try:
            if op == _OP_MESSAGE_INDEX:
                self._message_index(pos + 9, end)
            elif op == _OP_METADATA:  # name, then a map
                _, q = _string(self.data, pos + 9, end)
                if _skip_bytes(self.data, q, end) != end:
                    raise _Bad("a metadata record does not add up")
            elif op == _OP_ATTACHMENT:  # two times, name, media type, data, CRC
                _, q = _string(self.data, pos + 9 + 16, end)
                _, q = _string(self.data, q, end)
                if q + 8 > end or q + 8 + struct.unpack_from("<Q", self.data, q)[0] + 4 != end:
                    raise _Bad("an attachment record does not add up")
            elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
                self._commit(self._records_of(pos, end, loose=True), loose=True)
        except _Bad as err:
            return self._damaged(pos, end, "record", str(err))
        if not self._plausible(end):
            return self._damaged(end, None, "record", "no record starts there")
        return end

    def _chunk(self, pos: int, length: int) -> int | None:
        d = self.data
        outer = pos + 9 + length
        compression, size, crc, start, inner = "", 0, 0, -1, -1
        try:  # the chunk's own header: where its records are, by its own fields
            size, crc = struct.unpack_from("<QI", d, pos + 9 + 16)
            head = pos + 9 + _CHUNK_HEAD
            compression, p = _string(d, head, min(len(d), head + 4 + 8))
            (rec_len,) = struct.unpack_from("<Q", d, p)
            start, inner = p + 8, p + 8 + rec_len
        except (_Bad, struct.error):
            pass
        if outer > self.limit and not self.footer and not (0 <= inner <= len(d) and self._plausible(inner)) \
                and self._resync(pos + 1) is None:
            # a file cut inside this chunk: an uncompressed chunk keeps its complete records
            if start >= 0 and not compression:
                self._commit(self._records_of(start, min(inner, len(d)), cut=True), loose=False)
            return None
        why = "its header does not parse"
        if start >= 0:
            # its records end where its own fields say, or (one of them damaged) where its length
            # says: only the exact records decompress and match the CRC
            for end in dict.fromkeys((inner, outer)):
                if start <= end <= self.limit:
                    try:
                        self._commit(self._unpack(d[start:end], compression, size, crc), loose=False)
                        return end
                    except _Bad as err:
                        why = str(err) if end == inner or why.startswith("its header") else why
        ends = [e for e in (outer, inner) if pos < e <= self.limit and self._plausible(e)]
        return self._damaged(pos, ends[0] if ends else None, "chunk", why)

    def _unpack(self, region: bytes, compression: str, size: int, crc: int) -> list[tuple[Any, ...]]:
        """The records of one chunk: decompressed, CRC checked, parsed; _Bad if any step fails."""
        records = _decompress(compression, region, size) if compression else region
        if crc and zlib.crc32(records) != crc:
            raise _Bad("it fails its CRC")
        if not crc and len(records) != size:
            raise _Bad(f"it holds {len(records)} bytes, its header says {size}")
        return self._records_of(0, len(records), buf=records)

    # -- records --------------------------------------------------------------------------------
    def _records_of(self, pos: int, end: int, buf: bytes | None = None, loose: bool = False,
                    cut: bool = False) -> list[tuple[Any, ...]]:
        """The schema, channel and message records in ``buf[pos:end]`` (the file when None);
        _Bad unless they fill it exactly (``cut``: up to the last complete one)."""
        b = self.data if buf is None else buf
        out: list[tuple[Any, ...]] = []
        while pos < end:
            if pos + 9 > end:
                if cut:
                    break
                raise _Bad("a record runs past its chunk")
            op, n = b[pos], struct.unpack_from("<Q", b, pos + 1)[0]
            q, stop = pos + 9, pos + 9 + n
            if stop > end:
                if cut:
                    break
                raise _Bad("a record runs past its chunk")
            if op == _OP_SCHEMA:
                if n < 2:
                    raise _Bad("a schema record is too short")
                (sid,) = struct.unpack_from("<H", b, q)
                name, q = _string(b, q + 2, stop)
                enc, q = _string(b, q, stop)
                if _skip_bytes(b, q, stop) != stop:
                    raise _Bad("a schema record has bytes left over")
                out.append((_OP_SCHEMA, sid, name, enc, b[q + 4:stop].decode("utf8", "replace")))
            elif op == _OP_CHANNEL:
                if n < 4:
                    raise _Bad("a channel record is too short")
                cid, sid = struct.unpack_from("<HH", b, q)
                topic, q = _string(b, q + 4, stop)
                enc, q = _string(b, q, stop)
                if _skip_bytes(b, q, stop) != stop:
                    raise _Bad("a channel record has bytes left over")
                out.append((_OP_CHANNEL, cid, sid, topic, enc))
            elif op == _OP_MESSAGE:
                if n < 22:
                    raise _Bad("a message record is too short")
                cid, _seq, log_time = struct.unpack_from("<HIQ", b, q)
                out.append((_OP_MESSAGE, cid, log_time, bytes(b[q + 22:stop])))
            elif not loose:
                raise _Bad(f"a chunk holds a record of opcode 0x{op:02x}")
            pos = stop
            if loose:
                break
        return out

    def _commit(self, records: list[tuple[Any, ...]], loose: bool) -> None:
        """Take the records of one chunk (or one record outside chunks) all or none: _Bad when a
        message names a channel that is not defined."""
        schemas, channels = dict(self.schemas), dict(self.channels)
        for r in records:
            if r[0] == _OP_SCHEMA:
                schemas[r[1]] = (r[2], r[3], r[4])
            elif r[0] == _OP_CHANNEL:
                channels[r[1]] = (r[3], schemas.get(r[2], ("", "", ""))[0])
            elif r[1] not in channels or (loose and r[1] not in self.loose):
                raise _Bad(f"a message names channel {r[1]}, which is not defined")
        self.schemas, self.channels = schemas, channels
        out = self.out
        for r in records:
            if r[0] == _OP_CHANNEL:
                name, senc, text = schemas.get(r[2], ("", "", ""))
                out.topics.setdefault(r[3], TopicInfo(msgtype=name, schema=text,
                                                      schema_encoding=senc, encoding=r[4]))
                if loose:
                    self.loose.add(r[1])
            elif r[0] == _OP_MESSAGE:
                topic, name = channels[r[1]]
                out.messages.append(BagMessage(topic, name, r[2], r[3]))
                out.topics[topic].count += 1

    def _message_index(self, pos: int, end: int) -> None:
        """A message index record: its entries count the messages of the chunk before it."""
        if end - pos < 6:
            raise _Bad("a message index record is too short")
        (n,) = struct.unpack_from("<I", self.data, pos + 2)
        if 6 + n != end - pos or n % 16:
            raise _Bad("a message index record does not add up")
        if self.report is not None:
            self.report[3] = (self.report[3] or 0) + n // 16

    # -- damage ---------------------------------------------------------------------------------
    def _damaged(self, pos: int, end: int | None, what: str, why: str) -> int | None:
        """Skip a damaged chunk or record: report it, go on at ``end`` (None: at the next place
        where a chunk, a message index or the end of the data section starts)."""
        self._close_report()
        self.report = [pos, what, why, None]
        if end is not None and self._plausible(end):
            return end
        return self._resync(pos + 1)

    def _resync(self, pos: int) -> int | None:
        d, best = self.data, None
        for op in (_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_DATA_END):
            q = d.find(bytes([op]), pos, self.limit)
            while q >= 0 and (best is None or q < best):
                if self._starts(q, op):
                    best = q
                    break
                q = d.find(bytes([op]), q + 1, self.limit)
        if best is None:
            return None if not self.footer else self.limit
        return best

    def _starts(self, q: int, op: int) -> bool:
        """A record of kind ``op`` whose fields agree with one another starts at ``q``."""
        if q + 9 > self.limit:
            return False
        length = struct.unpack_from("<Q", self.data, q + 1)[0]
        if op == _OP_DATA_END:
            return length == 4
        end = q + 9 + length
        if end > self.limit or not self._plausible(end):
            return False
        if op == _OP_MESSAGE_INDEX:
            if length < 6:
                return False
            (n,) = struct.unpack_from("<I", self.data, q + 11)
            return 6 + n == length and n % 16 == 0
        head = q + 9 + _CHUNK_HEAD
        if head + 4 > end:
            return False
        (clen,) = struct.unpack_from("<I", self.data, head)
        if clen > 8 or head + 4 + clen + 8 > end:
            return False
        (rec_len,) = struct.unpack_from("<Q", self.data, head + 4 + clen)
        return head + 4 + clen + 8 + rec_len == end

    def _close_report(self) -> None:
        r, self.report = self.report, None
        if r is None:
            return
        offset, what, why, lost = r
        if what == "chunk" or lost is not None:
            count = f"{lost} messages lost" if lost is not None else "an unknown number of messages lost"
            self.out.damaged.append(f"{self.path}: chunk at offset {offset} unreadable: skipped, "
                                    f"{count} ({why})")
        else:
            self.out.damaged.append(f"{self.path}: record at offset {offset} unreadable: skipped ({why})")


@dataclass
class Bag:
    """A bag (folder or .mcap file) read into memory."""

    path: Path
    files: list[McapFile]
    missing: list[str] = field(default_factory=list)  #: files metadata.yaml lists that are not there

    @property
    def truncated(self) -> bool:
        """True when some file lacked its footer (a crashed recording)."""
        return any(f.truncated for f in self.files)

    @property
    def damaged(self) -> list[str]:
        """One line per damaged chunk or record that was skipped, over all files, and per file
        that metadata.yaml lists but that is missing."""
        return ([f"{self.path}: metadata.yaml lists {name}, which is missing: its messages are lost"
                 for name in self.missing] + [line for f in self.files for line in f.damaged])

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topics over all files, with summed counts."""
        out: dict[str, TopicInfo] = {}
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

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages in file order, optionally only of ``topics``."""
        wanted = None if topics is None else set(topics)
        for f in self.files:
            for m in f.messages:
                if wanted is None or m.topic in wanted:
                    yield m


def open_bag(path: Path | str) -> Bag:
    """Read a bag folder (or a single .mcap file); EmptyBagError when it holds no message."""
    files = [read_mcap(p) for p in mcap_files(path)]
    bag = Bag(path=Path(path), files=files, missing=missing_files(path))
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


@cache
def _decoder(msgtype: str) -> Any:
    from mcap.records import Schema  # mcap: only when a message is decoded
    from mcap_ros2.decoder import DecoderFactory  # mcap: only when a message is decoded
    try:
        text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    except Exception as err:  # a type the typestore does not know
        raise BagError(f"message type {msgtype!r}: no definition to decode it with") from err
    schema = Schema(id=1, name=msgtype, encoding="ros2msg", data=text.encode())
    return DecoderFactory().decoder_for("cdr", schema)
