"""Session recordings: MCAP writer and reader, Foxglove-compatible schemas.

Used by every other package and uses none of them. Public API: :class:`Recorder`,
:class:`McapRecorder`, :class:`MemoryRecorder`, :func:`iter_messages`, :func:`info`,
:data:`SCHEMAS`, :func:`timestamp`.
"""

from recordings.reader import Entry, Info, RecordingError, info, iter_messages
from recordings.recorder import McapRecorder, MemoryRecorder, Recorder
from recordings.schemas import SCHEMAS, timestamp

__all__ = [
    "SCHEMAS",
    "Entry",
    "Info",
    "McapRecorder",
    "MemoryRecorder",
    "Recorder",
    "RecordingError",
    "info",
    "iter_messages",
    "timestamp",
]
