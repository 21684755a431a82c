"""Viser's websocket wire format, read as a browser reads it: what a viewer really receives
(for ``bench/stream_rate.py`` and the live view's tests). A frame is
``[8 B size][8 B compressed size][zstd msgpack {"messages": [...]}][buffers]``."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

import msgspec
import viser
import websockets
import zstandard
from websockets.typing import Subprotocol


def decode(raw: bytes) -> list[dict]:
    """The messages of one websocket frame."""
    size, compressed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + compressed], size)
    return msgspec.msgpack.decode(inner)["messages"]


async def receive(
    url: str, seconds: float, on_message: Callable[[float, dict], bool | None]
) -> None:
    """Connect to ``url`` (``ws://…``) as viser's client and call ``on_message(arrival time,
    message)`` for every message received in ``seconds`` of wall time, or until it returns
    True (the caller has what it waited for)."""
    protocol = f"viser-v{viser.__version__}"
    async with websockets.connect(url, subprotocols=[Subprotocol(protocol)], max_size=None) as ws:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=left)
            except TimeoutError:
                return
            now = time.monotonic()
            assert isinstance(raw, bytes), "viser sends binary frames"
            for m in decode(raw):
                if on_message(now, m):
                    return
