"""Reading recordings back, finished or not.

``iter_messages`` uses the MCAP stream reader, which needs no summary, so it also reads a file
whose writer was killed: it yields every message of every complete chunk and stops cleanly at
the truncated tail. ``info`` says what a file holds (channels, counts, time span, metadata) and
whether it was closed properly.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader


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


def _records(path: Path, info: Info) -> Iterator:
    try:
        stream = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as e:
        raise RecordingError(f"{path}: {e.strerror}") from None
    with stream:
        reader = StreamReader(stream, record_size_limit=1 << 30)
        try:
            for record in reader.records:
                if isinstance(record, Footer):
                    info.complete = True
                yield record
        except McapError as e:
            if "magic" in str(e).lower() and info.start is None and not info.counts:
                raise RecordingError(f"{path}: not an MCAP file") from None
            info.truncated = True


def _scan(path: Path, info: Info) -> Iterator[Entry]:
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
            yield Entry(topic, schema, t, json.loads(record.data))


def iter_messages(path: Path, topics: set[str] | None = None) -> Iterator[Entry]:
    """Every message in file order (log time), optionally only on ``topics``."""
    for entry in _scan(path, Info(str(path), False, False)):
        if topics is None or entry.topic in topics:
            yield entry


def info(path: Path) -> Info:
    """Channels, message counts, time span and metadata of a recording."""
    result = Info(str(path), False, False)
    for _ in _scan(path, result):
        pass
    return result
