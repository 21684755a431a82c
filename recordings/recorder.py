"""Recorders: one small interface, two backends (an MCAP file and an in-memory list).

``McapRecorder`` writes with the official ``mcap`` writer, JSON-encoded messages on channels
whose schemas come from :mod:`recordings.schemas`. Cost: a message is encoded (orjson) when
logged, in the caller's thread, and appended to a pending list; everything else — the Python
writer's per-message work (about 6 µs a message), chunk compression, fsync — runs on the
recorder's own writer thread, which takes the pending list every ``flush_interval`` seconds
of wall time whether or not anything is logged (a paused live cell's log lines too). MuJoCo
releases the GIL while it steps, so on a machine with a free core that work runs beside the
physics instead of in it. Crash safety: the Python writer keeps the open chunk in memory, so
the writer thread writes what it took, closes the chunk and fsyncs the file each time; a
process killed with SIGKILL loses at most about one interval, and the file reads back with
:func:`recordings.reader.iter_messages` (a stream reader, since an unfinished file has no
summary). A recorder left open is closed at interpreter exit. An error on the writer thread
(a full disk) is raised by the next ``log``, ``metadata`` or ``close``.
"""

from __future__ import annotations

import atexit
import json
import os
import threading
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
    """An MCAP file of JSON messages, made crash-safe by periodic chunk flush + fsync, written
    by a thread of its own (see the module's docstring)."""

    def __init__(self, path: Path, flush_interval: float = 1.0, compress: bool = True) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(
            self._file, compression=CompressionType.ZSTD if compress else CompressionType.NONE
        )
        self._writer.start(profile=PROFILE, library="cm4rasse")
        self._schemas: dict[str, int] = {}  # writer thread only, as are the writer's calls
        self._channels: dict[str, int] = {}
        self._topics: dict[str, str] = {}  # topic → schema, checked in the caller's thread
        self._pending: list[tuple] = []  # encoded, not yet taken by the writer thread
        self._lock = threading.Lock()  # guards _pending
        self._flush_interval = flush_interval
        self._closed = False
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    def log(self, topic: str, schema: str, t: float, message: dict[str, Any]) -> None:
        """Encode now (the caller may reuse its arrays); the writer thread writes it."""
        if self._error is not None:
            self._raise_writer_error()
        if self._topics.get(topic) != schema:
            self._check_topic(topic, schema)
        ns = max(0, round(t * 1e9))
        data = orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)
        with self._lock:
            self._pending.append((topic, schema, ns, data))

    def _check_topic(self, topic: str, schema: str) -> None:
        if schema not in SCHEMAS:
            raise KeyError(f"unknown schema {schema!r}; known: {', '.join(SCHEMAS)}")
        if topic in self._topics:
            raise KeyError(f"topic {topic!r} carries {self._topics[topic]}, not {schema}")
        self._topics[topic] = schema

    def metadata(self, name: str, values: dict[str, str]) -> None:
        """A metadata record, written in order with the messages around it."""
        self._raise_writer_error()
        with self._lock:
            self._pending.append((name, {k: str(v) for k, v in values.items()}))

    def close(self) -> None:
        """Write what is pending, finish the file (summary, footer) and close it."""
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self.close)
        self._stop.set()
        self._thread.join()
        try:
            self._raise_writer_error()
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()

    # ------------------------------------------------------------------ writer thread
    def _run(self) -> None:
        """Every interval (and once more when stopped): take the pending list, write it,
        close the chunk, fsync. After an error, stop writing and keep it for the caller."""
        while True:
            stopping = self._stop.wait(self._flush_interval)
            with self._lock:
                batch, self._pending = self._pending, []
            if self._error is None and (batch or stopping):
                try:
                    self._write(batch)
                    if not stopping:  # close() finishes the file instead
                        self._writer.flush()
                        os.fsync(self._file.fileno())
                except BaseException as e:  # noqa: BLE001 - handed to the caller's thread
                    self._error = e
            if stopping:
                return

    def _write(self, batch: list[tuple]) -> None:
        add = self._writer.add_message
        for item in batch:
            if len(item) == 2:  # metadata, in order with the messages around it
                self._writer.add_metadata(*item)
                continue
            topic, schema, ns, data = item
            channel = self._channels.get(topic)
            if channel is None:
                channel = self._channel(topic, schema)
            add(channel, ns, data, ns)

    def _channel(self, topic: str, schema: str) -> int:
        if schema not in self._schemas:
            self._schemas[schema] = self._writer.register_schema(
                schema, "jsonschema", json.dumps(SCHEMAS[schema]).encode()
            )
        self._channels[topic] = self._writer.register_channel(topic, "json", self._schemas[schema])
        return self._channels[topic]

    def _raise_writer_error(self) -> None:
        if self._error is not None:
            raise OSError(f"{self.path}: recording failed on its writer thread: {self._error}")

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
