"""Reading recordings back, finished or not.

``iter_messages`` uses the MCAP stream reader, which needs no summary, so it also reads a file
whose writer was killed: it yields every message of every complete chunk and stops cleanly at
the truncated tail. ``info`` says what a file holds (channels, counts, time span, metadata) and
whether it was closed properly: from the summary section of a finished file (no message read,
so listing many recordings is cheap), by reading an unfinished one through.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import MAGIC_SIZE, StreamReader


class RecordingError(Exception):
    """A file is not a readable recording (the message says why)."""


@dataclass(frozen=True)
class Entry:
    topic: str
    schema: str
    time: float  # seconds (log time)
    message: dict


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
        return 0.0 if self.start is None else self.end - self.start

    @property
    def state(self) -> str:
        """``complete``, ``truncated`` (its writer was killed) or ``open`` (still being written,
        or killed at a chunk boundary)."""
        return "complete" if self.complete else ("truncated" if self.truncated else "open")


def _records(path: Path, info: Info) -> Iterator:
    try:
        stream = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as e:
        raise RecordingError(f"{path}: {e.strerror}") from None
    with stream:
        reader = StreamReader(stream, record_size_limit=1 << 30)
        whole = MAGIC_SIZE  # where the last whole record ends (a chunk's records: the chunk's)
        try:
            for record in reader.records:
                if isinstance(record, Footer):
                    info.complete = True
                whole = stream.tell()
                yield record
        except (McapError, struct.error) as e:  # struct.error: cut inside a record's header
            if "magic" in str(e).lower() and info.start is None and not info.counts:
                raise RecordingError(f"{path}: not an MCAP file") from None
            # Ending right after a whole record: still being written (or killed between
            # chunks), "open"; ending inside one: cut short, "truncated".
            info.truncated = os.fstat(stream.fileno()).st_size != whole


def _scan(path: Path, info: Info) -> Iterator[tuple[str, str, Message]]:
    """``(topic, schema, message record)`` of every message, filling ``info`` on the way."""
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    for record in _records(Path(path), info):
        if isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel):
            channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
            info.schemas[record.topic] = channels[record.id][1]
        elif isinstance(record, Metadata):
            info.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Message):
            topic, schema = channels[record.channel_id]
            t = record.log_time / 1e9
            info.counts[topic] = info.counts.get(topic, 0) + 1
            info.start = t if info.start is None else min(info.start, t)
            info.end = t if info.end is None else max(info.end, t)
            yield topic, schema, record


def iter_messages(path: Path, topics: set[str] | None = None) -> Iterator[Entry]:
    """Every message in file order (log time), optionally only on ``topics``."""
    for topic, schema, record in _scan(path, Info(str(path), False, False)):
        if topics is None or topic in topics:
            yield Entry(topic, schema, record.log_time / 1e9, json.loads(record.data))


def _summary_info(path: Path) -> Info | None:
    """What a finished file's summary section says; ``None`` if it has none (unfinished)."""
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except (McapError, OSError, ValueError, struct.error):
        return None  # no (valid) footer: an unfinished or foreign file, read it through
    stats = summary.statistics
    names = {i: s.name for i, s in summary.schemas.items()}
    topics = {i: c.topic for i, c in summary.channels.items()}
    result = Info(str(path), complete=True, truncated=False, metadata=metadata)
    result.schemas = {c.topic: names.get(c.schema_id, "") for c in summary.channels.values()}
    result.counts = {topics[i]: n for i, n in stats.channel_message_counts.items() if n}
    if stats.message_count:
        result.start, result.end = stats.message_start_time / 1e9, stats.message_end_time / 1e9
    return result


def info(path: Path) -> Info:
    """Channels, message counts, time span and metadata of a recording."""
    fast = _summary_info(Path(path))
    if fast is not None:
        return fast
    result = Info(str(path), False, False)
    for _ in _scan(path, result):
        pass
    return result
