"""Recorders: one small interface, two backends (an MCAP file and an in-memory list).

``McapRecorder`` writes with the official ``mcap`` writer, JSON-encoded messages on channels
whose schemas come from :mod:`recordings.schemas`. Cost: a message is encoded when logged and
handed to the writer with the others at the next flush, in one tight loop (the Python writer's
per-message work costs about 6 µs so, some 15 µs interleaved with the simulation). Crash safety:
the Python writer keeps the open chunk in memory, so the recorder writes what is pending, closes
the chunk and fsyncs the file at least every ``flush_interval`` seconds of wall time; a process
killed with SIGKILL loses at most that much, and the file reads back with
:func:`recordings.reader.iter_messages` (a stream reader, since an unfinished file has no
summary).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import orjson
from mcap.writer import CompressionType, Writer

from recordings.schemas import SCHEMAS

PROFILE = "cm4rasse"


class Recorder(Protocol):
    """Where a session's messages go."""

    def log(self, topic: str, schema: str, t: float, message: dict[str, Any]) -> None: ...

    def metadata(self, name: str, values: dict[str, str]) -> None: ...

    def close(self) -> None: ...


@dataclass
class MemoryRecorder:
    """Keeps every message in a list: for tests and for in-process consumers."""

    messages: list[tuple[str, str, float, dict]] = field(default_factory=list)
    meta: dict[str, dict[str, str]] = field(default_factory=dict)

    def log(self, topic: str, schema: str, t: float, message: dict[str, Any]) -> None:
        self.messages.append((topic, schema, t, message))

    def metadata(self, name: str, values: dict[str, str]) -> None:
        self.meta[name] = dict(values)

    def close(self) -> None:
        pass


class McapRecorder:
    """An MCAP file of JSON messages, made crash-safe by periodic chunk flush + fsync."""

    def __init__(self, path: Path, flush_interval: float = 1.0, compress: bool = True) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(
            self._file, compression=CompressionType.ZSTD if compress else CompressionType.NONE
        )
        self._writer.start(profile=PROFILE, library="cm4rasse")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._pending: list[tuple[int, int, bytes]] = []  # encoded, not yet in a chunk
        self._flush_interval = flush_interval
        self._last_flush = time.monotonic()
        self._closed = False

    def _channel(self, topic: str, schema: str) -> int:
        if topic not in self._channels:
            if schema not in SCHEMAS:
                raise KeyError(f"unknown schema {schema!r}; known: {', '.join(SCHEMAS)}")
            if schema not in self._schemas:
                self._schemas[schema] = self._writer.register_schema(
                    schema, "jsonschema", json.dumps(SCHEMAS[schema]).encode()
                )
            self._channels[topic] = self._writer.register_channel(
                topic, "json", self._schemas[schema]
            )
        return self._channels[topic]

    def log(self, topic: str, schema: str, t: float, message: dict[str, Any]) -> None:
        """Encode now (the caller may reuse its arrays), write at the next flush."""
        ns = max(0, round(t * 1e9))
        data = orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)
        self._pending.append((self._channel(topic, schema), ns, data))
        if time.monotonic() - self._last_flush >= self._flush_interval:
            self.flush()

    def _write_pending(self) -> None:
        """Hand the encoded messages to the writer in one tight loop (see the module's doc)."""
        add = self._writer.add_message
        for channel, ns, data in self._pending:
            add(channel, ns, data, ns)
        self._pending.clear()

    def metadata(self, name: str, values: dict[str, str]) -> None:
        self._write_pending()
        self._writer.add_metadata(name, {k: str(v) for k, v in values.items()})

    def flush(self) -> None:
        """Close the open chunk and make everything so far durable on disk."""
        self._write_pending()
        self._writer.flush()
        os.fsync(self._file.fileno())
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._write_pending()
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
