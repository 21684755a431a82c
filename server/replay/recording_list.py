"""The workspace's recordings: a listing from each file's metadata and summary, and the check
that a path a client sends names a recording inside the workspace.

Recordings live anywhere under the workspace (``HOME/recordings`` by default, but
``evaluate --record DIR`` may write elsewhere in it), so the whole tree is searched. Reading
a finished file costs its summary only; an unfinished one is read through and listed as
``truncated`` or ``open``, and a file that is no MCAP at all as ``unreadable``, never an error.
"""

from __future__ import annotations

from pathlib import Path

from recordings import RecordingError, info
from server.api_models import RecordingSummary
from server.guard import MAX_PART, too_long

SUFFIX = ".mcap"


class BadRecordingPath(ValueError):
    """The path cannot name a recording of the workspace (outside it, or not an MCAP file)."""


class NoSuchRecording(LookupError):
    """The path is a valid place for a recording, but there is no file there."""


def recording_path(home: Path, path: str) -> Path:
    """The file that ``path`` (relative to ``home``, or absolute inside it) names, checked."""
    root = Path(home).resolve()
    if too_long(path):
        raise BadRecordingPath(f"a component of the path is over {MAX_PART} bytes")
    try:
        target = (root / path).resolve()  # resolves ``..`` and symbolic links
        found = target.is_file()
    except (ValueError, OSError) as e:  # a NUL byte, a path too long
        raise BadRecordingPath(f"{path!r} is not a usable path: {e}") from None
    if not target.is_relative_to(root):
        raise BadRecordingPath(f"{path!r} is outside the workspace")
    if target.suffix != SUFFIX:
        raise BadRecordingPath(f"{path!r} is not an MCAP recording (*{SUFFIX})")
    if not found:
        raise NoSuchRecording(f"no recording {path!r} in the workspace")
    return target


def summarise(home: Path, path: Path) -> RecordingSummary:
    """One file's row: what its metadata and summary say, or why it cannot be read."""
    stat = path.stat()
    row = RecordingSummary(
        path=path.relative_to(Path(home).resolve()).as_posix(),
        size_bytes=stat.st_size,
        modified=stat.st_mtime,
        state="unreadable",
    )
    try:
        i = info(path)
    except RecordingError as e:
        row.error = str(e)
        return row
    session = i.metadata.get("session", {})
    row.state, row.duration, row.messages = i.state, i.duration, sum(i.counts.values())
    row.kind, row.task = session.get("kind"), session.get("task")
    row.method, row.outcome = session.get("method"), session.get("outcome")
    return row


def list_recordings(home: Path) -> list[RecordingSummary]:
    """Every recording under ``home`` (links leading out of it skipped), newest first."""
    rows = []
    for candidate in Path(home).rglob(f"*{SUFFIX}"):
        try:
            rows.append(summarise(home, recording_path(home, str(candidate.absolute()))))
        except (BadRecordingPath, NoSuchRecording, OSError):
            continue  # a link out of the workspace, a directory named *.mcap, a vanished file
    return sorted(rows, key=lambda r: r.modified, reverse=True)
