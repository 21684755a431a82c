"""The workspace's recordings: a listing from each file's metadata and summary, and the check
that a path a client sends names a recording inside the workspace.

Recordings live anywhere under the workspace (``HOME/recordings`` by default, but
``evaluate --record DIR`` may write elsewhere in it), so the whole tree is searched. Reading
a finished file costs its summary only; an unfinished one is read through and listed as
``truncated`` or ``open``, and a file that is no MCAP at all as ``unreadable``, never an error.
A :class:`RecordingIndex` keeps each file's row while the file stays as it was, and reads an
unfinished file that grew only from where it stopped last time: the live session's recording,
always open, costs each listing what was appended since the one before. It keeps each folder's
entries while the folder stays as it was, so that the thousands of images of a dataset cost a
listing one stat of their folder, and each row's JSON while its file stays
(:meth:`RecordingIndex.json` joins bytes). A finished file (complete, untouched for
:data:`SETTLE_NS`) in a folder that did not change is looked at again only once every
:data:`RECHECK_EVERY` listings: the files of a folder come and go with its mtime, and
cm4rasse's writer replaces a recording rather than rewriting it in place, so a listing of
hundreds of finished files costs a stat per folder and per file still being written. On a
loaded server (its threads share one interpreter lock with the live view's) the listing's time
is a multiple of its CPU time.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from stat import S_ISREG

from recordings import Info, Reading, RecordingError, being_written, follow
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


class RecordingInUse(RuntimeError):
    """The recording is still being written (by a running job, or the live session)."""


def delete_recording(home: Path, path: str, check_free: Callable[[Path], None]) -> None:
    """Delete the recording ``path`` names (a link: the link, not what it leads to), unless a
    running job writes it (``check_free`` raises) or a writer holds it open
    (:class:`RecordingInUse`: the live session's, say)."""
    target = recording_path(home, path)
    root = Path(home).resolve()
    entry = Path(os.path.normpath(root / path))
    if not entry.is_relative_to(root):  # a link outside that leads in: not ours to delete
        raise BadRecordingPath(f"{path!r} is outside the workspace")
    check_free(target)
    if being_written(target):
        raise RecordingInUse(f"{path!r} is still being written")
    (entry if entry.is_symlink() else target).unlink()


def _row(root: Path, path: Path, stat: os.stat_result, found: Info | str) -> RecordingSummary:
    """One file's row (``path`` inside the resolved workspace ``root``): what its metadata and
    summary say, or (``found`` a message) why it cannot be read."""
    row = RecordingSummary(
        path=path.relative_to(root).as_posix(),
        size_bytes=stat.st_size,
        modified=stat.st_mtime,
        state="unreadable",
    )
    if isinstance(found, str):
        row.error = found
        return row
    session = found.metadata.get("session", {})
    row.state, row.duration, row.messages = found.state, found.duration, sum(found.counts.values())
    row.kind, row.task = session.get("kind"), session.get("task")
    row.method, row.outcome = session.get("method"), session.get("outcome")
    return row


@dataclass(frozen=True)
class _Folder:
    """A folder's subfolders and ``*.mcap`` entries (full paths, each entry with whether it
    is a link) as of its mtime; ``settled``: that mtime was older than :data:`SETTLE_NS` when
    it was read."""

    mtime_ns: int
    settled: bool
    folders: tuple[str, ...]
    recordings: tuple[tuple[str, bool], ...]


#: A folder changed this recently when it was read may have changed again since within the
#: same tick of the file system's (coarse) clock, its mtime unchanged: it is read again.
SETTLE_NS = 2_000_000_000


class _Folders:
    """The folders under a root, each read again only when its mtime changes: finding the
    recordings costs a stat per folder, not a look at every file (a dataset's images)."""

    def __init__(self) -> None:
        self._known: dict[str, _Folder] = {}

    def recordings(self, root: str) -> list[tuple[str, bool, bool]]:
        """Every ``*.mcap`` entry under ``root`` (no link to a folder followed), with whether
        it is a link and whether its folder was read (again) now."""
        found, known, stack = [], {}, [root]
        while stack:
            path = stack.pop()
            try:
                folder = known[path] = self._read(path)
            except OSError:
                continue  # gone, or not readable
            stack.extend(folder.folders)
            fresh = folder is not self._known.get(path)
            found.extend((name, link, fresh) for name, link in folder.recordings)
        self._known = known  # the folders gone since are forgotten
        return found

    def _read(self, path: str) -> _Folder:
        mtime = os.stat(path).st_mtime_ns
        kept = self._known.get(path)
        if kept is not None and kept.settled and kept.mtime_ns == mtime:
            return kept
        folders, recordings = [], []
        with os.scandir(path) as entries:
            for entry in entries:
                if entry.is_dir(follow_symlinks=False):
                    folders.append(entry.path)
                elif entry.name.endswith(SUFFIX):
                    recordings.append((entry.path, entry.is_symlink()))
        settled = time.time_ns() - mtime > SETTLE_NS
        return _Folder(mtime, settled, tuple(folders), tuple(recordings))


@dataclass(frozen=True)
class _Listed:
    """A file's row as of ``key`` (size, mtime, device, inode), its JSON, and the reading it
    came from (None: the file is unreadable)."""

    key: tuple[int, int, int, int]
    row: RecordingSummary
    reading: Reading | None
    encoded: bytes
    finished: bool  # complete, and its mtime older than SETTLE_NS when it was read

    @classmethod
    def of(
        cls, key: tuple[int, int, int, int], row: RecordingSummary, reading: Reading | None
    ) -> _Listed:
        """The entry, its row encoded once."""
        settled = time.time_ns() - key[1] > SETTLE_NS
        finished = settled and row.state == "complete"
        return cls(key, row, reading, row.model_dump_json().encode(), finished)


#: A finished file in an unchanged folder is looked at again once in this many listings (in
#: case another program rewrote it in place): at the page's 5 s, within 80 s.
RECHECK_EVERY = 16


class RecordingIndex:
    """The listing of ``home``'s recordings, kept between calls: a file's row while its size,
    mtime and inode stay (a finished file's while its folder's mtime stays, checked again in
    turns); an unfinished file's reading, followed on from where it stopped
    (:func:`recordings.follow`); each folder's entries while its mtime stays. One per server;
    thread-safe (the routes run in a pool)."""

    def __init__(self, home: Path) -> None:
        self.home = Path(home)
        self._lock = threading.Lock()
        self._listed: dict[str, _Listed] = {}  # by path (str: hundreds of files a call)
        self._folders = _Folders()
        self._turn = 0  # which finished files this listing looks at again

    def rows(self) -> list[RecordingSummary]:
        """Every recording under ``home`` (links leading out of it skipped), newest first."""
        return [e.row for e in self._entries()]

    def json(self) -> bytes:
        """:meth:`rows` as the JSON of a :class:`~server.api_models.RecordingList`, from each
        row's JSON kept while its file stays as it was."""
        return b'{"recordings":[' + b",".join(e.encoded for e in self._entries()) + b"]}"

    def _entries(self) -> list[_Listed]:
        """Every recording's entry, newest first."""
        root = self.home.resolve()
        with self._lock:
            listed = {}
            self._turn = (self._turn + 1) % RECHECK_EVERY
            for name, link, fresh in self._folders.recordings(str(root)):
                kept = None if link or fresh else self._listed.get(name)
                if kept is not None and kept.finished and hash(name) % RECHECK_EVERY != self._turn:
                    listed[name] = kept  # a finished file in a folder as it was
                    continue
                try:  # a link is resolved and checked; any other file is inside ``root``
                    path = str(recording_path(root, name)) if link else name
                    listed[path] = self._listed_now(root, path)
                except (BadRecordingPath, NoSuchRecording, OSError):
                    continue  # a link out of the workspace, a directory named *.mcap, a file gone
            self._listed = listed  # the files gone since are forgotten
        return sorted(listed.values(), key=lambda e: e.row.modified, reverse=True)

    def _listed_now(self, root: Path, path: str) -> _Listed:
        """``path``'s entry: the one kept if the file is as it was, else read (on) now."""
        stat = os.stat(path)
        if not S_ISREG(stat.st_mode):
            raise IsADirectoryError(f"{path} is not a file")  # a directory named *.mcap
        key = (stat.st_size, stat.st_mtime_ns, stat.st_dev, stat.st_ino)
        kept = self._listed.get(path)
        if kept is not None and kept.key == key:
            return kept
        try:
            reading = follow(Path(path), None if kept is None else kept.reading)
        except RecordingError as e:
            return _Listed.of(key, _row(root, Path(path), stat, str(e)), None)
        return _Listed.of(key, _row(root, Path(path), stat, reading.info), reading)
