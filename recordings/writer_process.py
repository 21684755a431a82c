"""The MCAP writer's own process (:data:`COMMAND` ``FILE``).

:class:`recordings.recorder.McapRecorder` starts one per file and feeds it framed records on
its standard input (:func:`frame`); this process does the rest: it unpacks packed samples into
messages, runs the ``mcap`` writer's per-message work and chunk compression, and every
``--flush-interval`` seconds of wall time closes the open chunk and fsyncs. The session's
process then pays only for encoding what it logs (the Python writer's work is about 6 µs a
message, more than building most messages), and that work runs on another core.

Crash safety: end of input (the session closed the file, or was killed, even with SIGKILL)
finishes the file (summary, footer) after the last whole record; a record cut short by the
kill is dropped. SIGINT and SIGTERM are ignored, so a Ctrl-C or a SIGTERM to the session's
process group does not cut the file short: the session's own shutdown closes it. Killed itself
with SIGKILL, it leaves a file that reads back up to the last fsync (at most one interval).
An error (a full disk) is printed to stderr and the process exits with status 1, which the
session's next call reports.
"""

from __future__ import annotations

import argparse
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

import numpy as np
from mcap.writer import CompressionType, Writer

from recordings.schemas import SCHEMAS

PROFILE = "cm4rasse"
#: How a session starts it (``-c``, not ``-m``: the package imports this module first).
COMMAND = ("-c", "import sys; from recordings.writer_process import main; sys.exit(main())")
HEADER = struct.Struct("<cI")  # record kind, payload length
MESSAGE = struct.Struct("<QHH")  # log time (ns), topic length, schema length
PACKED = struct.Struct("<QdH")  # log time (ns), the same in s (exact), unpacker name length

#: An unpacker: (time in s, packed values) → [(topic, schema, message)].
Unpacker = Callable[[float, np.ndarray], list[tuple[str, str, dict]]]


def frame(kind: bytes, payload: bytes) -> bytes:
    return HEADER.pack(kind, len(payload)) + payload


def message_record(topic: str, schema: str, ns: int, data: bytes) -> bytes:
    t, s = topic.encode(), schema.encode()
    return frame(b"M", MESSAGE.pack(ns, len(t), len(s)) + t + s + data)


def metadata_record(name: str, values: dict[str, str]) -> bytes:
    return frame(b"D", json.dumps({"name": name, "values": values}).encode())


def packed_record(unpacker: str, t: float, values: np.ndarray) -> bytes:
    u = unpacker.encode()
    head = PACKED.pack(max(0, round(t * 1e9)), t, len(u))
    return frame(b"P", head + u + np.asarray(values, "<f8").tobytes())


@functools.lru_cache(maxsize=16)
def resolve_unpacker(name: str) -> Unpacker:
    """``"package.module:function"`` → the function (imported on first use)."""
    module, _, attr = name.partition(":")
    return getattr(importlib.import_module(module), attr)


class FileWriter:
    """The ``mcap`` writer and its channels; writes records as they arrive."""

    def __init__(self, path: str, compress: bool) -> None:
        import orjson

        self._dumps = functools.partial(orjson.dumps, option=orjson.OPT_SERIALIZE_NUMPY)
        self.file = open(path, "wb")  # noqa: SIM115 - closed in finish()
        compression = CompressionType.ZSTD if compress else CompressionType.NONE
        self.writer = Writer(self.file, compression=compression)
        self.writer.start(profile=PROFILE, library="cm4rasse")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}

    def record(self, kind: bytes, payload: memoryview) -> None:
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

    def durable(self) -> None:
        """Close the open chunk and fsync: what is written so far survives a crash."""
        self.writer.flush()
        os.fsync(self.file.fileno())

    def finish(self) -> None:
        try:
            self.writer.finish()
            self.file.flush()
            os.fsync(self.file.fileno())
        finally:
            self.file.close()


def serve(fd: int, out: FileWriter, flush_interval: float) -> None:
    """Read records from ``fd`` until its end; make the file durable every interval."""
    buf = bytearray()
    dirty, due = False, time.monotonic() + flush_interval
    while True:
        ready, _, _ = select.select([fd], [], [], max(0.0, due - time.monotonic()))
        if ready:
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                return  # a partial record left in buf was cut by a kill: dropped
            buf += chunk
            dirty |= _consume(buf, out)
        if time.monotonic() >= due:
            if dirty:
                out.durable()
                dirty = False
            due = time.monotonic() + flush_interval


def _consume(buf: bytearray, out: FileWriter) -> bool:
    """Write every whole record at the front of ``buf`` and remove them; whether any was."""
    view, at = memoryview(bytes(buf)), 0  # a copy: the records' views must not pin buf
    while len(view) - at >= HEADER.size:
        kind, n = HEADER.unpack_from(view, at)
        if len(view) - at - HEADER.size < n:
            break
        out.record(kind, view[at + HEADER.size : at + HEADER.size + n])
        at += HEADER.size + n
    del buf[:at]
    return at > 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("path")
    ap.add_argument("--flush-interval", type=float, default=1.0)
    ap.add_argument("--no-compress", action="store_true")
    args = ap.parse_args(argv)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    try:
        out = FileWriter(args.path, compress=not args.no_compress)
        try:
            serve(sys.stdin.fileno(), out, args.flush_interval)
        finally:
            out.finish()
    except Exception as e:  # noqa: BLE001 - reported to the session through stderr
        print(f"{type(e).__name__}: {e}", file=sys.stderr, flush=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
