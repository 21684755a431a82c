"""Reading recordings back, finished or not, and following one that is still being written.

The records of a file are framed here (magic, then each record's opcode, length and body) and
parsed with the ``mcap`` package's record types, so a file whose writer was killed, or is still
writing, reads up to its last whole record: ``iter_messages`` yields every message of every
whole chunk and stops cleanly at a cut tail. ``info`` says what a file holds (channels, counts,
time span, metadata) and whether it was closed properly: from the summary section of a finished
file (no message read, so listing many recordings is cheap), from the records of an unfinished
one. It reads no message there either: a chunk's time span is in its header and its count per
channel in the message indexes that follow it, so a chunk's compressed records are seeked over;
only a chunk without indexes (yet: a file being written may end between a chunk and its
indexes) is decompressed and its records counted, and a chunk whose index names a channel not
met yet, which the chunk may define. ``follow`` does the same and keeps a
:class:`Reading` of how far it got, so that a file that grew by appends is next read only from
there: what listing a growing recording costs is what was appended since, a few bytes per chunk.
"""

from __future__ import annotations

import fcntl
import io
import json
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Literal

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk, get_chunk_data_stream

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEADER = struct.Struct("<BQ")  # a record's opcode and the length of its body
#: The start of a chunk's body: message start and end time, uncompressed size and CRC, and
#: the length of the compression's name (which follows, then the records' length and bytes).
CHUNK_HEADER = struct.Struct("<QQQII")
MESSAGE_HEADER = struct.Struct("<HIQ")  # channel id, sequence, log time (ns)
INDEX_HEADER = struct.Struct("<HI")  # a message index's channel id and entries' length
INDEX_ENTRY = 16  # bytes: log time and offset of one message
#: The records a reading takes in besides chunks, their indexes and messages; the others
#: (the summary's indexes and statistics, attachments) are seeked over, unread.
PARSED: dict[int, type[Schema | Channel | Metadata | Footer]] = {
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.METADATA: Metadata,
    Opcode.FOOTER: Footer,
}
TAIL = 16  # bytes before a reading's end that tell the same file grown from a rewritten one


class RecordingError(Exception):
    """A file is not a readable recording (the message says why)."""


class _UnknownChannel(LookupError):
    """Messages on a channel the reading has not met: one defined in a chunk that it counted
    by its indexes, without reading it."""


@dataclass(frozen=True)
class Entry:
    topic: str
    schema: str
    time: float  # seconds (log time)
    message: dict[str, Any]


@dataclass
class Info:
    path: str
    complete: bool  # the writer finished the file (footer present)
    truncated: bool  # the file ends inside a record (killed writer)
    counts: dict[str, int] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)
    start: float | None = None
    end: float | None = None
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        if self.start is None:
            return 0.0
        assert self.end is not None, "a reading counts start and end together"
        return self.end - self.start

    @property
    def state(self) -> Literal["complete", "truncated", "open"]:
        """``complete``, ``truncated`` (its writer was killed) or ``open`` (still being written,
        or killed at a chunk boundary)."""
        return "complete" if self.complete else ("truncated" if self.truncated else "open")


@dataclass
class _Chunk:
    """The last chunk a reading met: where its records are (``at``, ``length`` bytes,
    compressed), its time span (ns), the messages by channel id that its indexes have counted
    so far; ``scanned``: its messages were counted from its records (later indexes ignored)."""

    at: int
    length: int
    compression: str
    uncompressed_size: int
    start: int
    end: int
    indexed: dict[int, int] = field(default_factory=dict)
    scanned: bool = False

    @classmethod
    def read(cls, stream: BinaryIO) -> _Chunk:
        """The chunk whose body ``stream`` is at, its records seeked over."""
        start, end, size, _crc, n = CHUNK_HEADER.unpack(stream.read(CHUNK_HEADER.size))
        compression = stream.read(n).decode()
        (length,) = struct.unpack("<Q", stream.read(8))
        chunk = cls(stream.tell(), length, compression, size, start, end)
        stream.seek(length, io.SEEK_CUR)
        return chunk

    def records(self, stream: BinaryIO) -> bytes:
        """Its records, decompressed."""
        stream.seek(self.at)
        chunk = Chunk(
            compression=self.compression,
            data=stream.read(self.length),
            message_start_time=self.start,
            message_end_time=self.end,
            uncompressed_crc=0,
            uncompressed_size=self.uncompressed_size,
        )
        data, size = get_chunk_data_stream(chunk)
        return data.read(size)


@dataclass
class Reading:
    """A file read up to ``offset``, the end of its last whole record: ``info`` of what came
    before it, what the records after it refer to (schema and channel ids, the last chunk),
    and what tells the same file grown by appends from another one (its device and inode, its
    ``TAIL`` bytes before ``offset``). ``damaged``: a whole record there did not parse.
    ``scan_chunks``: every chunk counted from its records, none by its indexes."""

    info: Info
    scan_chunks: bool = False
    offset: int = 0
    schemas: dict[int, str] = field(default_factory=dict)
    channels: dict[int, tuple[str, str]] = field(default_factory=dict)
    chunk: _Chunk | None = None
    identity: tuple[int, int] | None = None
    tail: bytes = b""
    damaged: bool = False

    def continued_in(self, stream: BinaryIO) -> bool:
        """Whether ``stream`` is this file, grown by appends only since it was read (a finished
        or damaged file is read afresh when it changes)."""
        if self.info.complete or self.damaged:
            return False
        stat = os.fstat(stream.fileno())
        if (stat.st_dev, stat.st_ino) != self.identity or stat.st_size < self.offset:
            return False
        stream.seek(self.offset - len(self.tail))
        return stream.read(len(self.tail)) == self.tail

    def take(self, record: McapRecord) -> None:
        """Take in a schema, channel, metadata or footer record."""
        if isinstance(record, Schema):
            self.schemas[record.id] = record.name
        elif isinstance(record, Channel):
            self.channels[record.id] = (record.topic, self.schemas.get(record.schema_id, ""))
            self.info.schemas[record.topic] = self.channels[record.id][1]
        elif isinstance(record, Metadata):
            self.info.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Footer):
            self.info.complete = True

    def count(self, counts: dict[int, int], start: int, end: int) -> None:
        """Messages by channel id, in the time span ``start`` to ``end`` (ns)."""
        if not counts.keys() <= self.channels.keys():
            raise _UnknownChannel(sorted(counts.keys() - self.channels.keys()))
        for channel_id, n in counts.items():
            topic = self.channels[channel_id][0]
            self.info.counts[topic] = self.info.counts.get(topic, 0) + n
        if sum(counts.values()):
            info = self.info
            info.start = start / 1e9 if info.start is None else min(info.start, start / 1e9)
            info.end = end / 1e9 if info.end is None else max(info.end, end / 1e9)

    def record(self, opcode: int, length: int, stream: BinaryIO) -> None:
        """Take in the record whose body ``stream`` is at."""
        if opcode == Opcode.MESSAGE_INDEX:
            channel_id, entries = INDEX_HEADER.unpack(stream.read(INDEX_HEADER.size))
            self.index(channel_id, entries // INDEX_ENTRY, stream)
            return
        body = stream.tell()
        self.close_chunk(stream)
        stream.seek(body)
        if opcode == Opcode.CHUNK:
            self.chunk = _Chunk.read(stream)
        elif opcode == Opcode.MESSAGE:
            channel_id, _, t = MESSAGE_HEADER.unpack(stream.read(MESSAGE_HEADER.size))
            self.count({channel_id: 1}, t, t)
        else:
            for record in _parsed(opcode, length, stream):
                self.take(record)

    def index(self, channel_id: int, n: int, stream: BinaryIO) -> None:
        """The last chunk holds ``n`` messages on ``channel_id``: counted, or (a channel it
        may define) the chunk's records read."""
        chunk = self.chunk
        if chunk is None or chunk.scanned:
            return
        if self.scan_chunks or channel_id not in self.channels:
            self.scan(stream)
            return
        chunk.indexed[channel_id] = chunk.indexed.get(channel_id, 0) + n
        self.count({channel_id: n}, chunk.start, chunk.end)

    def close_chunk(self, stream: BinaryIO) -> None:
        """The last chunk's records read if no index has counted its messages."""
        chunk = self.chunk
        if chunk is not None and not chunk.scanned and not chunk.indexed:
            self.scan(stream)

    def scan(self, stream: BinaryIO) -> None:
        """Count the last chunk's messages from its records (those its indexes have not)."""
        chunk = self.chunk
        assert chunk is not None, "scanned after a chunk was met"
        chunk.scanned = True
        counts: dict[int, int] = {}
        for opcode, body in _chunk_records(chunk.records(stream)):
            if opcode == Opcode.MESSAGE:
                (channel_id,) = struct.unpack_from("<H", body)
                counts[channel_id] = counts.get(channel_id, 0) + 1
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                self.take(PARSED[opcode].read(ReadDataStream(io.BytesIO(body))))
        self.count(
            {c: n - chunk.indexed.get(c, 0) for c, n in counts.items()}, chunk.start, chunk.end
        )


def _chunk_records(data: bytes) -> Iterator[tuple[int, memoryview]]:
    """``(opcode, body)`` of each record in a chunk's decompressed ``data``."""
    view, at = memoryview(data), 0
    while at + RECORD_HEADER.size <= len(data):
        opcode, length = RECORD_HEADER.unpack_from(data, at)
        at += RECORD_HEADER.size + length
        yield opcode, view[at - length : at]


def _open(path: Path) -> io.FileIO:
    """``path`` unbuffered: a reading seeks over most of what it does not need, and reads
    exactly the rest."""
    try:
        return open(path, "rb", buffering=0)  # noqa: SIM115 - the caller closes it
    except OSError as e:
        raise RecordingError(f"{path}: {e.strerror}") from None


def _parsed(opcode: int, length: int, stream: BinaryIO) -> list[McapRecord]:
    """What the record whose body (``length`` bytes) ``stream`` is at holds: itself (one of
    :data:`PARSED`, a message), a chunk's records, or nothing (a record seeked over)."""
    kind = PARSED.get(opcode)
    if kind is None and opcode not in (Opcode.MESSAGE, Opcode.CHUNK):
        stream.seek(length, io.SEEK_CUR)
        return []
    body = ReadDataStream(io.BytesIO(stream.read(length)))
    if opcode == Opcode.MESSAGE:
        return [Message.read(body, length)]
    if opcode == Opcode.CHUNK:
        return breakup_chunk(Chunk.read(body))
    assert kind is not None, "a message or a chunk otherwise, both returned above"
    return [kind.read(body)]


def _read_magic(stream: BinaryIO, reading: Reading) -> None:
    stream.seek(0)
    head = stream.read(len(MAGIC))
    if not MAGIC.startswith(head):
        raise RecordingError(f"{reading.info.path}: not an MCAP file")
    reading.offset = len(head) if head == MAGIC else 0  # a file just created: none yet


def _frames(reading: Reading, stream: BinaryIO, size: int) -> Iterator[tuple[int, int, int]]:
    """``(opcode, body length, end)`` of each whole record after ``reading.offset`` (``stream``
    at its body) of the file of ``size`` bytes, until its footer."""
    if reading.offset == 0:
        _read_magic(stream, reading)
    at = reading.offset
    while not reading.info.complete and at + RECORD_HEADER.size <= size:
        stream.seek(at)
        opcode, length = RECORD_HEADER.unpack(stream.read(RECORD_HEADER.size))
        end = at + RECORD_HEADER.size + length
        if end > size:
            return  # being written, or cut short
        yield opcode, length, end
        at = end


def _read_on(reading: Reading, stream: BinaryIO) -> None:
    """Take in the whole records after ``reading.offset`` and count the last chunk."""
    size = os.fstat(stream.fileno()).st_size
    try:
        for opcode, length, end in _frames(reading, stream, size):
            reading.record(opcode, length, stream)
            reading.offset = end
        reading.close_chunk(stream)
    except RecordingError:
        raise
    except _UnknownChannel:
        if not reading.scan_chunks:
            raise  # for follow, which counts every chunk from its records then
        reading.damaged = True
    except Exception:  # mcap's, struct's, a decompressor's own: the file is damaged here
        reading.damaged = True
    # Ending right after a whole record: still being written (or killed between chunks),
    # "open"; ending inside one (or damaged): cut short, "truncated".
    reading.info.truncated = not reading.info.complete and reading.offset != size
    stat = os.fstat(stream.fileno())
    reading.identity = (stat.st_dev, stat.st_ino)
    stream.seek(max(0, reading.offset - TAIL))
    reading.tail = stream.read(reading.offset - stream.tell())


def iter_messages(path: Path, topics: set[str] | None = None) -> Iterator[Entry]:
    """Every message in file order (log time), optionally only on ``topics``; up to a damaged
    record, if any."""
    reading = Reading(Info(str(path), False, False))  # its schema and channel ids
    with _open(Path(path)) as stream:
        size = os.fstat(stream.fileno()).st_size
        for opcode, length, _ in _frames(reading, stream, size):
            try:
                records = _parsed(opcode, length, stream)
            except Exception:  # as in _read_on: what came before it is all there is
                return
            for record in records:
                if not isinstance(record, Message):
                    reading.take(record)
                    continue
                topic, schema = reading.channels[record.channel_id]
                if topics is None or topic in topics:
                    yield Entry(topic, schema, record.log_time / 1e9, json.loads(record.data))


def _summary_info(path: Path, stream: io.FileIO) -> Info | None:
    """What a finished file's summary section says; ``None`` if it has none (unfinished)."""
    stream.seek(0)
    buffered = io.BufferedReader(stream)  # detached below: closing it would close ``stream``
    try:
        reader = make_reader(buffered)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            return None
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except (McapError, OSError, ValueError, struct.error):
        return None  # no (valid) footer: an unfinished or foreign file, read it through
    finally:
        buffered.detach()
    stats = summary.statistics
    names = {i: s.name for i, s in summary.schemas.items()}
    topics = {i: c.topic for i, c in summary.channels.items()}
    result = Info(str(path), complete=True, truncated=False, metadata=metadata)
    result.schemas = {c.topic: names.get(c.schema_id, "") for c in summary.channels.values()}
    result.counts = {topics[i]: n for i, n in stats.channel_message_counts.items() if n}
    if stats.message_count:
        result.start, result.end = stats.message_start_time / 1e9, stats.message_end_time / 1e9
    return result


def follow(path: Path, reading: Reading | None = None) -> Reading:
    """What ``path`` holds, as a :class:`Reading` to follow it with: ``reading`` (updated in
    place) read on from where it stopped if the file is the same one grown by appends since,
    else a new one (from the summary section of a finished file, read through if unfinished)."""
    with _open(Path(path)) as stream:
        if reading is None or not reading.continued_in(stream):
            summary = _summary_info(Path(path), stream)
            reading = Reading(summary or Info(str(path), False, False))
        try:
            _read_on(reading, stream)
        except _UnknownChannel:
            reading = Reading(Info(str(path), False, False), scan_chunks=True)
            _read_on(reading, stream)
    return reading


def being_written(path: Path) -> bool:
    """Whether a writer holds ``path`` open (cm4rasse's writer process locks each file it
    writes until it closes it, or dies)."""
    with open(path, "rb") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    return False


def info(path: Path) -> Info:
    """Channels, message counts, time span and metadata of a recording."""
    return follow(path).info
