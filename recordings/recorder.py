"""Recorders: one small interface, two backends (an MCAP file and an in-memory list).

``McapRecorder`` writes with the official ``mcap`` writer, JSON-encoded messages on channels
whose schemas come from :mod:`recordings.schemas`. The writing runs in a process of its own
(:mod:`recordings.writer_process`, one per session process, started with its first file), so
it costs the session's process only the encoding of a message (orjson) and a copy: the Python
writer's per-message work, chunk compression and the fsyncs run on another core, and no writer
thread holds the GIL the physics loop needs. A high-rate sample need not be a message at all:
:meth:`McapRecorder.log_packed` ships a float vector that the writer process turns into
messages with a named unpacker.

Crash safety: a sender thread hands what was logged to the writer process every
``SEND_INTERVAL`` (0.05 s), whether or not anything new comes (a paused live cell's log lines
too); the writer process closes each file's chunk and fsyncs it every ``flush_interval`` of
wall time. A session killed with SIGKILL loses what it logged in its last 0.05 s (more only
if the writer process lags behind and the pipe is full), and its files are finished (summary
and all) by the writer process; if the writer process dies too, a file reads back with
:func:`recordings.reader.iter_messages` (a stream reader, since an unfinished file has no
summary) up to its last fsync, at most one interval before. ``close`` returns once the file
is finished for every reader; its fsync follows. A recorder left open is
closed at interpreter exit. An error writing a file (a full disk) is raised by its ``close``;
a writer process that died, by the next ``log``, ``metadata`` or ``close``.
"""

from __future__ import annotations

import atexit
import itertools
import json
import os
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np
import orjson

from recordings.schemas import SCHEMAS
from recordings.writer_process import (
    COMMAND,
    frame,
    message_record,
    metadata_record,
    open_record,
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

    messages: list[tuple[str, str, float, dict[str, Any]]] = field(default_factory=list)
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


class WriterProcess:
    """This process's writer process (started on first use, again after a fork, a death or a
    shutdown), the thread that hands it records, and the thread that reads its answers."""

    _current: ClassVar[WriterProcess | None] = None
    _starting: ClassVar[threading.Lock] = threading.Lock()

    @classmethod
    def get(cls) -> WriterProcess:
        with cls._starting:
            w = cls._current
            if w is None or not w.usable():
                w = cls._current = WriterProcess()
            return w

    @classmethod
    def forget(cls) -> None:
        """In a forked child: the parent's writer process is not this process's."""
        cls._current, cls._starting = None, threading.Lock()

    def __init__(self) -> None:
        self.owner = os.getpid()
        self._stderr = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            [sys.executable, *COMMAND],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
        )
        self.error: str | None = None
        self.closed = False
        self._ids = itertools.count(1)
        self._pending = bytearray()  # framed records not yet handed over
        self._lock = threading.Lock()  # guards _pending
        self._writing = threading.Lock()  # one hand-over at a time, in order; guards stdin
        self._answers: dict[int, str | None] = {}
        self._answered = threading.Condition()
        self._stop = threading.Event()
        self._sender = threading.Thread(target=self._send, name="mcap-sender", daemon=True)
        self._sender.start()
        threading.Thread(target=self._receive, name="mcap-answers", daemon=True).start()
        atexit.register(self.shutdown)

    def usable(self) -> bool:
        return self.owner == os.getpid() and self.error is None and not self.closed

    def new_file(self) -> int:
        return next(self._ids)

    def put(self, record: bytes) -> None:
        if self.error is not None:
            raise OSError(f"recording failed: {self.error}")
        if self.closed:
            raise OSError("recording failed: this process's writer process was shut down")
        with self._lock:
            self._pending += record

    def close_file(self, file_id: int, timeout: float = 120.0) -> str | None:
        """Close a file and wait until the writer process has finished it; its error, if any."""
        self.put(frame(b"C", file_id))
        self._hand_over()
        with self._answered:
            done = self._answered.wait_for(
                lambda: file_id in self._answers or self.error is not None, timeout
            )
            if file_id in self._answers:
                return self._answers.pop(file_id)
        return self.error if done else f"the writer process did not answer in {timeout:.0f} s"

    def shutdown(self) -> None:
        """Hand over the rest and end the writer process's input: it finishes every file."""
        atexit.unregister(self.shutdown)
        if self.owner != os.getpid():  # a forked child's copy: the parent's to shut down
            return
        self.closed = True
        self._stop.set()
        self._sender.join()
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def _hand_over(self, end: bool = False) -> None:
        """Write what is pending to the writer process (``end``: and close its input)."""
        with self._writing:
            with self._lock:
                batch, self._pending = self._pending, bytearray()
            stdin = self.proc.stdin
            assert stdin is not None, "opened with stdin=PIPE"
            if self.error is not None or stdin.closed:
                return
            try:
                if batch:
                    stdin.write(batch)
                    stdin.flush()
                if end:
                    stdin.close()
            except (OSError, ValueError):  # its end closed: it died; _receive says why
                pass

    def _send(self) -> None:
        while not self._stop.wait(SEND_INTERVAL) and self.error is None:
            self._hand_over()
        self._hand_over(end=True)

    def _receive(self) -> None:
        """Answers until the writer process's output ends; then, unless it was shut down
        cleanly, why it ended. Always wakes whoever waits for an answer."""
        assert self.proc.stdout is not None, "opened with stdout=PIPE"
        try:
            for line in self.proc.stdout:
                reply = json.loads(line)
                with self._answered:
                    self._answers[reply["closed"]] = reply["error"]
                    self._answered.notify_all()
            self.proc.wait()
        finally:
            with self._answered:
                if not self._stop.is_set() or self.proc.returncode != 0:
                    self._stderr.seek(0)
                    why = self._stderr.read().decode(errors="replace").strip()
                    self.error = why or f"the writer process exited ({self.proc.returncode})"
                self._answered.notify_all()


os.register_at_fork(after_in_child=WriterProcess.forget)


class McapRecorder:
    """An MCAP file of JSON messages, written by this process's writer process (see the
    module's docstring)."""

    def __init__(self, path: Path, flush_interval: float = 1.0, compress: bool = True) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_bytes(b"")  # there from now on, as listings and readers expect
        self._writer = WriterProcess.get()
        self._id = self._writer.new_file()
        self._topics: dict[str, str] = {}  # topic → schema, checked in the caller's thread
        self._closed = False
        self._closing = threading.Lock()
        absolute = str(self.path.absolute())  # the writer process's working directory may differ
        self._put(open_record(self._id, absolute, compress, flush_interval))
        atexit.register(self.close)

    def log(self, topic: str, schema: str, t: float, message: dict[str, Any]) -> None:
        """Encode now (the caller may reuse its arrays); the writer process writes it."""
        if self._topics.get(topic) != schema:
            self._check_topic(topic, schema)
        data = orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)
        self._put(message_record(self._id, topic, schema, max(0, round(t * 1e9)), data))

    def log_packed(self, unpacker: str, t: float, values: np.ndarray) -> None:
        """``values`` copied now; ``unpacker`` runs in the writer process."""
        self._put(packed_record(self._id, unpacker, t, values))

    def _check_topic(self, topic: str, schema: str) -> None:
        if schema not in SCHEMAS:
            raise KeyError(f"unknown schema {schema!r}; known: {', '.join(SCHEMAS)}")
        if topic in self._topics:
            raise KeyError(f"topic {topic!r} carries {self._topics[topic]}, not {schema}")
        self._topics[topic] = schema

    def metadata(self, name: str, values: dict[str, str]) -> None:
        """A metadata record, written in order with the messages around it."""
        self._put(metadata_record(self._id, name, {k: str(v) for k, v in values.items()}))

    def _put(self, record: bytes) -> None:
        if self._writer.owner != os.getpid():
            raise OSError(f"{self.path}: this recorder belongs to process {self._writer.owner}")
        try:
            self._writer.put(record)
        except OSError as e:
            raise OSError(f"{self.path}: {e}") from None

    def close(self) -> None:
        """Let the writer process finish the file (summary, footer) and wait for it. In a
        forked child, nothing: the file is its parent's to close."""
        with self._closing:
            if self._closed:
                return
            self._closed = True
        atexit.unregister(self.close)
        if self._writer.owner != os.getpid():
            return
        try:
            error = self._writer.close_file(self._id)
        except OSError as e:
            error = str(e)
        if error is not None:
            raise OSError(f"{self.path}: recording failed in its writer process: {error}")

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
