"""Session recordings: MCAP writer and reader, Foxglove-compatible schemas.

Used by every other package and uses none of them. Public API: :class:`Recorder`,
:class:`McapRecorder`, :class:`MemoryRecorder`, :func:`iter_messages`, :func:`info`,
:func:`follow` (with its :class:`Reading`), :func:`being_written`, :data:`SCHEMAS`,
:func:`timestamp`.
"""

from recordings.reader import (
    Entry,
    Info,
    Reading,
    RecordingError,
    being_written,
    follow,
    info,
    iter_messages,
)
from recordings.recorder import McapRecorder, MemoryRecorder, Recorder
from recordings.schemas import SCHEMAS, timestamp

__all__ = [
    "SCHEMAS",
    "Entry",
    "Info",
    "McapRecorder",
    "MemoryRecorder",
    "Reading",
    "Recorder",
    "RecordingError",
    "being_written",
    "follow",
    "info",
    "iter_messages",
    "timestamp",
]
