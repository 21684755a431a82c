"""The MCAP writer's own process: one per session process, writing every file it records.

:class:`recordings.recorder.McapRecorder` starts it on first use (:data:`COMMAND`) and feeds
it framed records on its standard input (:func:`frame`), each naming the file it belongs to:
open, message, packed sample, metadata, close. This process does the rest: it unpacks packed
samples into messages, runs the ``mcap`` writer's per-message work and chunk compression, and
every ``flush_interval`` seconds of wall time closes each file's open chunk and fsyncs it. The
session's process then pays only for encoding what it logs (the Python writer's work is about
6 µs a message, more than building most messages), and that work runs on another core. It
answers each close on its standard output with a JSON line ``{"closed": id, "error": …}``.

Crash safety: end of input (the session was killed, even with SIGKILL, or exited) finishes
every open file (summary, footer) after the last whole record; a record cut short by the kill
is dropped. SIGINT, SIGTERM and SIGHUP are ignored, so a Ctrl-C, a SIGTERM to the session's
process group or a closed terminal does not cut files short: the session's own shutdown (or
its death, which ends the input) closes them. Killed itself with
SIGKILL, it leaves files that read back up to their last fsync (at most one interval). An
error in one file (a full disk) stops that file, not the others, and is reported at its
close.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import importlib
import json
import os
import select
import signal
import struct
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer

from recordings.schemas import SCHEMAS

PROFILE = "cm4rasse"
#: How a session starts it (``-c``, not ``-m``: the package imports this module first).
COMMAND = ("-c", "import sys; from recordings.writer_process import main; sys.exit(main())")
HEADER = struct.Struct("<cII")  # record kind, file id, payload length
MESSAGE = struct.Struct("<QHH")  # log time (ns), topic length, schema length
PACKED = struct.Struct("<QdH")  # log time (ns), the same in s (exact), unpacker name length

#: An unpacker: (time in s, packed values) → [(topic, schema, message)].
Unpacker = Callable[[float, np.ndarray], list[tuple[str, str, dict[str, Any]]]]


def frame(kind: bytes, file_id: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(kind, file_id, len(payload)) + payload


def open_record(file_id: int, path: str, compress: bool, flush_interval: float) -> bytes:
    spec = {"path": path, "compress": compress, "flush_interval": flush_interval}
    return frame(b"O", file_id, json.dumps(spec).encode())


def message_record(file_id: int, topic: str, schema: str, ns: int, data: bytes) -> bytes:
    t, s = topic.encode(), schema.encode()
    return frame(b"M", file_id, MESSAGE.pack(ns, len(t), len(s)) + t + s + data)


def metadata_record(file_id: int, name: str, values: dict[str, str]) -> bytes:
    return frame(b"D", file_id, json.dumps({"name": name, "values": values}).encode())


def packed_record(file_id: int, unpacker: str, t: float, values: np.ndarray) -> bytes:
    u = unpacker.encode()
    head = PACKED.pack(max(0, round(t * 1e9)), t, len(u))
    return frame(b"P", file_id, head + u + np.asarray(values, "<f8").tobytes())


@functools.lru_cache(maxsize=16)
def resolve_unpacker(name: str) -> Unpacker:
    """``"package.module:function"`` → the function (imported on first use)."""
    module, _, attr = name.partition(":")
    return getattr(importlib.import_module(module), attr)


class FileWriter:
    """One file: the ``mcap`` writer, its channels, and when it is next made durable."""

    def __init__(self, path: str, compress: bool, flush_interval: float) -> None:
        import orjson

        self._dumps = functools.partial(orjson.dumps, option=orjson.OPT_SERIALIZE_NUMPY)
        # A new file, never the old one rewritten: a recording of the same name is unlinked
        # first, so that its folder's mtime says so to a listing that trusts finished files.
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        self.file = open(path, "xb")  # noqa: SIM115 - closed in finish()
        # Held while the file is written, gone once it is complete or its writer dies: another
        # process (the dashboard's delete) can tell a recording in progress.
        fcntl.flock(self.file.fileno(), fcntl.LOCK_EX)
        compression = CompressionType.ZSTD if compress else CompressionType.NONE
        self.writer = Writer(self.file, compression=compression)
        self.writer.start(profile=PROFILE, library="cm4rasse")
        self.file.flush()  # magic and header on disk now: a reader sees an open file, not a cut
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.interval = flush_interval
        self.due = time.monotonic() + flush_interval
        self.dirty = False

    def record(self, kind: bytes, payload: memoryview) -> None:
        self.dirty = True
        if kind == b"M":
            ns, n_topic, n_schema = MESSAGE.unpack_from(payload)
            names = bytes(payload[MESSAGE.size : MESSAGE.size + n_topic + n_schema])
            data = bytes(payload[MESSAGE.size + n_topic + n_schema :])
            self.message(names[:n_topic].decode(), names[n_topic:].decode(), ns, data)
        elif kind == b"P":
            ns, t, nu = PACKED.unpack_from(payload)
            name = bytes(payload[PACKED.size : PACKED.size + nu]).decode()
            values = np.frombuffer(payload[PACKED.size + nu :], "<f8")
            for topic, schema, msg in resolve_unpacker(name)(t, values):
                self.message(topic, schema, ns, self._dumps(msg))
        elif kind == b"D":
            d = json.loads(bytes(payload))
            self.writer.add_metadata(d["name"], d["values"])
        else:
            raise ValueError(f"unknown record kind {kind!r}")

    def message(self, topic: str, schema: str, ns: int, data: bytes) -> None:
        channel = self.channels.get(topic)
        if channel is None:
            if schema not in self.schemas:
                encoded = json.dumps(SCHEMAS[schema]).encode()
                self.schemas[schema] = self.writer.register_schema(schema, "jsonschema", encoded)
            channel = self.writer.register_channel(topic, "json", self.schemas[schema])
            self.channels[topic] = channel
        self.writer.add_message(channel, ns, data, ns)

    def tick(self, now: float) -> None:
        """If its interval is up: close the open chunk and fsync, so that what is written
        so far survives a crash."""
        if now < self.due:
            return
        if self.dirty:
            self.writer.flush()
            os.fsync(self.file.fileno())
            self.dirty = False
        self.due = now + self.interval

    def complete(self) -> None:
        """Summary and footer: from now on every reader sees a finished file, and no longer
        one being written (the lock goes before the answer; the fsync comes after it)."""
        self.writer.finish()
        self.file.flush()
        fcntl.flock(self.file.fileno(), fcntl.LOCK_UN)

    def close(self) -> None:
        """Make it durable and close it."""
        try:
            os.fsync(self.file.fileno())
        finally:
            self.file.close()


class Files:
    """The open files by id; an error in one is kept for its close, the others go on."""

    def __init__(self, answer: Callable[[dict[str, Any]], None]) -> None:
        self.open: dict[int, FileWriter] = {}
        self.failed: dict[int, str] = {}
        self.answer = answer

    def record(self, kind: bytes, file_id: int, payload: memoryview) -> None:
        if kind == b"C":
            self.close(file_id)
            return
        if file_id in self.failed:
            return
        try:
            if kind == b"O":
                spec = json.loads(bytes(payload))
                self.open[file_id] = FileWriter(**spec)
            else:
                self.open[file_id].record(kind, payload)
        except Exception as e:  # noqa: BLE001 - kept for the file's close
            self._fail(file_id, e)

    def close(self, file_id: int) -> None:
        """Finish the file and answer; the fsync comes after the answer (a reader sees the
        file finished either way), so the session does not wait for the disk."""
        f = self.open.pop(file_id, None)
        try:
            if f is not None:
                f.complete()
        except Exception as e:  # noqa: BLE001 - the answer says it
            self.failed[file_id] = f"{type(e).__name__}: {e}"
        self.answer({"closed": file_id, "error": self.failed.pop(file_id, None)})
        if f is not None:
            try:
                f.close()
            except OSError as e:
                print(f"{f.file.name}: fsync after close: {e}", file=sys.stderr, flush=True)

    def tick(self) -> float:
        """Make due files durable; seconds until the next is due."""
        now = time.monotonic()
        for file_id, f in list(self.open.items()):
            try:
                f.tick(now)
            except Exception as e:  # noqa: BLE001 - kept for the file's close
                self._fail(file_id, e)
        return min((f.due for f in self.open.values()), default=now + 1.0) - now

    def finish_all(self) -> None:
        for f in self.open.values():
            try:
                f.complete()
                f.close()
            except Exception as e:  # noqa: BLE001 - nobody is left to tell but stderr
                print(f"{f.file.name}: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
        self.open.clear()

    def _fail(self, file_id: int, e: Exception) -> None:
        self.failed[file_id] = f"{type(e).__name__}: {e}"
        f = self.open.pop(file_id, None)
        if f is not None:
            with contextlib.suppress(OSError):  # its buffer may fail to flush as well
                f.file.close()


def serve(fd: int, files: Files) -> None:
    """Read records from ``fd`` until its end."""
    buf = bytearray()
    while True:
        ready, _, _ = select.select([fd], [], [], max(0.0, files.tick()))
        if ready:
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                return  # a partial record left in buf was cut by a kill: dropped
            buf += chunk
            _consume(buf, files)


def _consume(buf: bytearray, files: Files) -> None:
    """Hand every whole record at the front of ``buf`` on, and remove them."""
    view, at = memoryview(bytes(buf)), 0  # a copy: the records' views must not pin buf
    while len(view) - at >= HEADER.size:
        kind, file_id, n = HEADER.unpack_from(view, at)
        if len(view) - at - HEADER.size < n:
            break
        files.record(kind, file_id, view[at + HEADER.size : at + HEADER.size + n])
        at += HEADER.size + n
    del buf[:at]


def main() -> int:
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    # Answers go out on the original stdout only; anything else printed here (a module an
    # unpacker imports) goes to stderr and cannot garble them.
    answers = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)

    def answer(reply: dict[str, Any]) -> None:
        try:
            answers.write(json.dumps(reply) + "\n")
            answers.flush()
        except OSError:  # the session is gone; its files are finished all the same
            pass

    files = Files(answer)
    try:
        serve(sys.stdin.fileno(), files)
    finally:
        files.finish_all()
    return 0
