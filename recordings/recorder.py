"""Recorders: one small interface, two backends (an MCAP file and an in-memory list).

``McapRecorder`` writes with the official ``mcap`` writer, JSON-encoded messages on channels
whose schemas come from :mod:`recordings.schemas`. The writing runs in a process of its own
(:mod:`recordings.writer_process`), so it costs the session's process only the encoding of a
message (orjson) and a copy: the Python writer's per-message work, chunk compression and the
fsyncs run on another core, and a GIL held by a writer thread cannot stall the physics. A
high-rate sample need not be a message at all: :meth:`McapRecorder.log_packed` ships a float
vector that the writer process turns into messages with a named unpacker.

Crash safety: a sender thread hands what was logged to the writer process every
``SEND_INTERVAL`` (0.05 s), whether or not anything new comes (a paused live cell's log lines
too); the writer process closes the chunk and fsyncs every ``flush_interval`` of wall time. A
session killed with SIGKILL loses what it logged in its last 0.05 s, and its file is finished
(summary and all) by the writer process; if the writer process dies too, the file reads back
with :func:`recordings.reader.iter_messages` (a stream reader, since an unfinished file has no
summary) up to at most one interval before. A recorder left open is closed at interpreter
exit. An error in the writer process (a full disk) is raised by the next ``log``,
``metadata`` or ``close``.
"""

from __future__ import annotations

import atexit
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import orjson

from recordings.schemas import SCHEMAS
from recordings.writer_process import (
    COMMAND,
    message_record,
    metadata_record,
    packed_record,
    resolve_unpacker,
)

SEND_INTERVAL = 0.05  # s between hand-overs to the writer process


class Recorder(Protocol):
    """Where a session's messages go."""

    def log(self, topic: str, schema: str, t: float, message: dict[str, Any]) -> None: ...

    def log_packed(self, unpacker: str, t: float, values: np.ndarray) -> None:
        """The messages ``unpacker`` (``"module:function"``, see
        :data:`recordings.writer_process.Unpacker`) makes of ``values`` at time ``t``."""
        ...

    def metadata(self, name: str, values: dict[str, str]) -> None: ...

    def close(self) -> None: ...


@dataclass
class MemoryRecorder:
    """Keeps every message in a list: for tests and for in-process consumers."""

    messages: list[tuple[str, str, float, dict]] = field(default_factory=list)
    meta: dict[str, dict[str, str]] = field(default_factory=dict)

    def log(self, topic: str, schema: str, t: float, message: dict[str, Any]) -> None:
        self.messages.append((topic, schema, t, message))

    def log_packed(self, unpacker: str, t: float, values: np.ndarray) -> None:
        for topic, schema, message in resolve_unpacker(unpacker)(t, np.array(values, float)):
            self.log(topic, schema, t, message)

    def metadata(self, name: str, values: dict[str, str]) -> None:
        self.meta[name] = dict(values)

    def close(self) -> None:
        pass


class McapRecorder:
    """An MCAP file of JSON messages, written by a process of its own (see the module's
    docstring)."""

    def __init__(self, path: Path, flush_interval: float = 1.0, compress: bool = True) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_bytes(b"")  # there from now on, as listings and readers expect
        cmd = [sys.executable, *COMMAND, str(self.path),
               "--flush-interval", str(flush_interval)]  # fmt: skip
        if not compress:
            cmd.append("--no-compress")
        self._stderr = tempfile.TemporaryFile()
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=self._stderr)
        self._topics: dict[str, str] = {}  # topic → schema, checked in the caller's thread
        self._pending = bytearray()  # framed records not yet handed over
        self._lock = threading.Lock()  # guards _pending
        self._closed = False
        self._stop = threading.Event()
        self._error: str | None = None
        self._thread = threading.Thread(target=self._run, name="mcap-sender", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    def log(self, topic: str, schema: str, t: float, message: dict[str, Any]) -> None:
        """Encode now (the caller may reuse its arrays); the writer process writes it."""
        if self._topics.get(topic) != schema:
            self._check_topic(topic, schema)
        data = orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)
        self._put(message_record(topic, schema, max(0, round(t * 1e9)), data))

    def log_packed(self, unpacker: str, t: float, values: np.ndarray) -> None:
        """``values`` copied now; ``unpacker`` runs in the writer process."""
        self._put(packed_record(unpacker, t, values))

    def _check_topic(self, topic: str, schema: str) -> None:
        if schema not in SCHEMAS:
            raise KeyError(f"unknown schema {schema!r}; known: {', '.join(SCHEMAS)}")
        if topic in self._topics:
            raise KeyError(f"topic {topic!r} carries {self._topics[topic]}, not {schema}")
        self._topics[topic] = schema

    def metadata(self, name: str, values: dict[str, str]) -> None:
        """A metadata record, written in order with the messages around it."""
        self._put(metadata_record(name, {k: str(v) for k, v in values.items()}))

    def _put(self, record: bytes) -> None:
        if self._error is not None:
            self._raise_writer_error()
        with self._lock:
            self._pending += record

    def close(self) -> None:
        """Hand over what is pending, let the writer process finish the file (summary,
        footer) and wait for it."""
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self.close)
        self._stop.set()
        self._thread.join()
        self._proc.wait()
        if self._proc.returncode != 0 and self._error is None:
            self._error = self._writer_message()
        self._stderr.close()
        self._raise_writer_error()

    # ------------------------------------------------------------------ sender thread
    def _run(self) -> None:
        """Every ``SEND_INTERVAL`` (and once more when stopped): hand the pending records to
        the writer process. Its end of the pipe closed means it failed: keep why."""
        pipe = self._proc.stdin
        while True:
            stopping = self._stop.wait(SEND_INTERVAL)
            with self._lock:
                batch, self._pending = self._pending, bytearray()
            if self._error is None:
                try:
                    if batch:
                        pipe.write(batch)
                        pipe.flush()
                    if stopping:
                        pipe.close()
                except (BrokenPipeError, OSError):
                    self._proc.wait()
                    self._error = self._writer_message()
            if stopping:
                return

    def _writer_message(self) -> str:
        self._stderr.seek(0)
        why = self._stderr.read().decode(errors="replace").strip()
        return why or f"the writer process exited with status {self._proc.returncode}"

    def _raise_writer_error(self) -> None:
        if self._error is not None:
            raise OSError(f"{self.path}: recording failed in its writer process: {self._error}")

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
