"""Scene-variation files: the conditions of a user's cell for evaluation (issue 6).

A file (``cm4rasse.scene/1``, JSON) says where the board may lie — the workspace side and the
rz range — and how the cell varies between trials: distractor objects (count, size), table and
board colours, light level and direction, camera noise (:class:`workcell.variation
.SceneVariation`). Every field is checked and a bad one is named. ``semi_structured`` is the
built-in setting (``policy/task/scenes/semi_structured.json``); ``--scene`` takes a built-in name
or a path.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from policy.task.task_spec import Range, Unconstrained
from workcell.errors import ConfigError
from workcell.variation import SceneVariation

SCHEMA = "cm4rasse.scene/1"
BUILTIN_DIR = Path(__file__).parent / "scenes"
MAX_WORKSPACE = 0.5  # m: the real experiment's 500 × 500 mm region


class SceneFileError(ConfigError):
    pass


@dataclass(frozen=True)
class SceneFile:
    name: str
    workspace_size: float = 0.35  # m, side of the square where the board may lie
    rz_deg: float = 30.0  # board rz in [−rz, rz]
    variation: SceneVariation = field(default_factory=SceneVariation)

    def __post_init__(self) -> None:
        if not 0.05 <= self.workspace_size <= MAX_WORKSPACE:
            raise SceneFileError(
                f"workspace_size = {self.workspace_size} m: must be in [0.05, {MAX_WORKSPACE}]"
            )
        if not 0.0 <= self.rz_deg <= 90.0:
            raise SceneFileError(f"rz_deg = {self.rz_deg}: must be in [0, 90]")

    def s_uncon(self, centre: tuple[float, float]) -> Unconstrained:
        """Where the board is placed: the square workspace around ``centre`` and the rz range."""
        h, rz = self.workspace_size / 2, math.radians(self.rz_deg)
        cx, cy = centre
        return Unconstrained(Range(cx - h, cx + h), Range(cy - h, cy + h), Range(-rz, rz))

    def to_json(self) -> dict:
        d = asdict(self)
        d["variation"] = self.variation.to_json()
        return {"schema": SCHEMA, **d}

    @staticmethod
    def from_json(d: object, source: str) -> SceneFile:
        if not isinstance(d, dict):
            raise SceneFileError(f"{source}: a scene file is a JSON object")
        if d.get("schema") != SCHEMA:
            raise SceneFileError(f"{source}: schema must be {SCHEMA!r}, got {d.get('schema')!r}")
        _known(d, {"schema", *(f.name for f in fields(SceneFile))}, source)
        v = d.get("variation", {})
        if not isinstance(v, dict):
            raise SceneFileError(f"{source}: variation must be an object")
        _known(v, {f.name for f in fields(SceneVariation)}, f"{source}: variation")
        try:
            values: dict[str, Any] = {k: _tuple(x) for k, x in v.items()}
            variation = SceneVariation(**values)
            rest = {k: x for k, x in d.items() if k not in ("schema", "variation")}
            return SceneFile(variation=variation, **rest)
        except TypeError as e:
            raise SceneFileError(f"{source}: {e}") from None
        except ConfigError as e:
            raise SceneFileError(f"{source}: {e}") from None


def _known(d: dict, allowed: set[str], source: str) -> None:
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise SceneFileError(
            f"{source}: unknown field {unknown[0]!r}; expected one of {', '.join(sorted(allowed))}"
        )


def _tuple(x: Any) -> Any:
    """A JSON list as a tuple (the dataclasses' field type); anything else as it is."""
    return tuple(x) if isinstance(x, list) else x


def load_scene(name_or_path: str) -> SceneFile:
    """A built-in scene by name, or a scene file by path."""
    builtin = BUILTIN_DIR / f"{name_or_path}.json"
    path = builtin if builtin.is_file() else Path(name_or_path)
    if not path.is_file():
        names = ", ".join(sorted(p.stem for p in BUILTIN_DIR.glob("*.json")))
        raise SceneFileError(f"{name_or_path}: no such scene file (built-in: {names})")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise SceneFileError(f"{path}: not JSON ({e})") from None
    return SceneFile.from_json(data, str(path))
