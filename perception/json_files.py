"""Small file helpers shared by the perception formats."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


def write_json_atomic(path: Path, obj: object) -> None:
    """Write ``obj`` as JSON so that a reader sees the old file or the new one, never half.

    The text goes to a temporary file of a name of its own in the same directory (so that two
    writers, threads or processes, never share one), is flushed to disk, and replaces the
    target by ``os.replace`` (atomic on POSIX within one file system): the last writer wins.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    tmp = Path(name)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(obj, indent=1) + "\n")
            f.flush()
            os.fchmod(f.fileno(), 0o644)  # mkstemp's file is 0600; a JSON file is for all
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def read_json(path: Path, error: type[Exception], what: str) -> object:
    """Parse a JSON file, raising ``error`` with the path when it is absent or not JSON."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except json.JSONDecodeError as e:
        raise error(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None


def expect_object(v: object, path: str, error: type[Exception]) -> dict:
    """``v`` if it is a JSON object, else ``error`` naming the field ``path``."""
    if not isinstance(v, dict):
        raise error(f"{path} must be a JSON object")
    return v


def expect_numbers(
    v: object, n: int, path: str, error: type[Exception], kind: type = float
) -> tuple:
    """``v`` as a tuple of ``n`` numbers (``kind`` int or float), else ``error`` naming ``path``."""
    items: list[Any] = v if isinstance(v, list) else []
    ok = isinstance(v, list) and len(items) == n
    if ok and kind is int:
        ok = all(isinstance(x, int) and not isinstance(x, bool) for x in items)
    elif ok:
        ok = all(isinstance(x, int | float) and not isinstance(x, bool) for x in items)
    if not ok:
        raise error(f"{path} must be {n} {'integers' if kind is int else 'numbers'}")
    return tuple(kind(x) for x in items)
