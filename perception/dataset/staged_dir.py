"""A folder written under a temporary name and published by rename (issue 23).

A run that writes a folder ``NAME`` writes it as ``NAME.partial-<token>`` beside it and renames
it to ``NAME`` when it ends without an error, so that ``NAME`` is either absent or whole. A
run that raises removes its partial folder; one that is killed leaves it, and the next run of
the same name refuses to start (the leftovers are never reused silently) unless it is told to
``overwrite``: then the leftovers are removed at its start, and a ``NAME`` that exists is
replaced only when the new one is published (a run killed meanwhile leaves the old one).
"""

from __future__ import annotations

import glob
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

PARTIAL = ".partial-"


def leftovers(final: Path) -> list[Path]:
    """The partial folders of ``final`` that interrupted runs left beside it."""
    pattern = glob.escape(str(final)) + PARTIAL + "*"
    return sorted(Path(p) for p in glob.glob(pattern))


def _is_empty_dir(path: Path) -> bool:
    return path.is_dir() and not any(path.iterdir())


def _claim(final: Path, overwrite: bool, error: type[Exception]) -> Path:
    """The new partial folder of ``final``, after the checks (or clean-up) above."""
    left = leftovers(final)
    if left and not overwrite:
        raise error(
            f"{left[0]} is what an interrupted run left of {final.name}: "
            "remove it, or pass --overwrite to discard it"
        )
    if final.exists() and not _is_empty_dir(final) and not overwrite:
        raise error(f"{final} exists already: pass --overwrite to replace it")
    for path in left:
        shutil.rmtree(path)
    partial = final.with_name(final.name + PARTIAL + uuid.uuid4().hex[:8])
    partial.mkdir(parents=True)
    return partial


def _publish(partial: Path, final: Path) -> None:
    """``partial`` becomes ``final`` (an empty or, with overwrite, a whole one is replaced)."""
    if final.is_symlink() or final.is_file():
        final.unlink()
    elif final.exists():
        shutil.rmtree(final)
    partial.rename(final)


@contextmanager
def staged_dir(final: Path, overwrite: bool, error: type[Exception]) -> Iterator[Path]:
    """The partial folder to write ``final`` into: published as ``final`` when the body ends,
    removed if it raises. ``error``: the exception a refusal raises (its message says why
    and what to do)."""
    final = Path(final)
    partial = _claim(final, overwrite, error)
    try:
        yield partial
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    _publish(partial, final)
