"""Scene variation of a semi-structured cell: table colour and texture, light, board colours,
distractor objects on the table, camera noise.

:class:`SceneVariation` says how much varies (a frozen config, stored in a dataset's metadata);
:class:`Variator` applies one random draw of it to a cell's compiled model — around the
model's own values, which it records once, so draws never drift. Distractors and table
textures need slots in the model (``SceneConfig.distractors``, ``SceneConfig.table_textures``);
without them those parts are left out. Nothing here touches the physics: distractors are
visual-only mocap bodies, placed clear of the board.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import mujoco
import numpy as np

from workcell.errors import ConfigError
from workcell.workcell import Workcell

_BOX, _CYLINDER, _SPHERE = (
    mujoco.mjtGeom.mjGEOM_BOX,
    mujoco.mjtGeom.mjGEOM_CYLINDER,
    mujoco.mjtGeom.mjGEOM_SPHERE,
)
#: The region of the table (m, around the workspace centre) where distractors may lie: what
#: the eye-to-hand camera sees.
DISTRACTOR_REGION = (0.36, 0.26)
#: Clearance (m) between a distractor and the board's plate.
BOARD_CLEARANCE = 0.01


@dataclass(frozen=True)
class SceneVariation:
    """Ranges of one draw (uniform). Colours vary per channel by ``±`` the given amount;
    ``light`` scales the lights' diffuse and ambient parts; ``light_tilt`` (rad) tilts the
    overhead light; ``distractors`` is the most shown at once; ``camera_noise`` the σ of
    Gaussian pixel noise (grey levels) that :func:`camera_noise` adds to an image."""

    table_rgb: float = 0.2
    table_texture: float = 0.5  # chance that the table wears one of its textures
    board_rgb: float = 0.12
    feature_rgb: float = 0.1
    light: tuple[float, float] = (0.6, 1.5)
    light_tilt: float = 0.5
    distractors: int = 6
    distractor_size: tuple[float, float] = (0.008, 0.03)  # m, half extent
    camera_noise: float = 3.0

    def __post_init__(self) -> None:
        lo, hi = self.light
        s0, s1 = self.distractor_size
        ok = all(0 <= v <= 1 for v in (self.table_rgb, self.board_rgb, self.feature_rgb))
        ok &= 0 <= self.table_texture <= 1 and 0 < lo <= hi <= 3 and 0 <= self.light_tilt < 1.4
        ok &= 0 <= self.distractors <= 32 and 0 < s0 <= s1 <= 0.1 and 0 <= self.camera_noise <= 50
        if not ok:
            raise ConfigError(f"scene variation out of range: {self}")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def camera_noise(image: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """``image`` (uint8) plus Gaussian noise of ``sigma`` grey levels, clipped."""
    if sigma <= 0:
        return image
    noisy = image.astype(np.float32) + rng.normal(0.0, sigma, image.shape).astype(np.float32)
    return np.clip(noisy, 0, 255).astype(np.uint8)


class Variator:
    """Applies draws of a :class:`SceneVariation` to one cell's model."""

    def __init__(self, cell: Workcell) -> None:
        m = cell.model
        self.cell = cell
        self._table = m.geom("table").id
        board = m.body("board").id
        named = {m.geom(n).id for n in ("feature_1", "feature_2")}
        on_board = [g for g in range(m.ngeom) if m.geom_bodyid[g] == board]
        self._features = sorted(named | {g for g in on_board if m.geom_rgba[g, :3].max() < 0.3})
        self._plate = [g for g in on_board if g not in self._features]
        self._textures = [
            m.material(i).id for i in range(m.nmat) if m.material(i).name.startswith("table_tex")
        ]
        self._distractors = [
            (m.body(f"distractor_{i}").mocapid[0], m.geom(f"distractor_{i}").id)
            for i in range(cell.cfg.scene.distractors)
        ]
        self._rgba = m.geom_rgba.copy()
        self._light = (m.light_diffuse.copy(), m.light_dir.copy())
        self._head = (m.vis.headlight.ambient.copy(), m.vis.headlight.diffuse.copy())

    def apply(self, v: SceneVariation, rng: np.random.Generator) -> None:
        """One random draw: colours, light and distractors (call after placing the board)."""
        m = self.cell.model
        m.geom_rgba[:] = self._rgba
        self._tint([self._table], v.table_rgb, rng, per_geom=False)
        self._tint(self._plate, v.board_rgb, rng, per_geom=False)
        self._tint(self._features, v.feature_rgb, rng, per_geom=True)
        wear = self._textures and rng.random() < v.table_texture
        m.geom_matid[self._table] = rng.choice(self._textures) if wear else -1
        self._lights(v, rng)
        self._place_distractors(v, rng)
        mujoco.mj_forward(m, self.cell.data)

    def _tint(
        self, geoms: list[int], amount: float, rng: np.random.Generator, per_geom: bool
    ) -> None:
        rgba = self.cell.model.geom_rgba
        shift = rng.uniform(-amount, amount, (len(geoms) if per_geom else 1, 3))
        rgba[geoms, :3] = np.clip(self._rgba[geoms, :3] + shift, 0.0, 1.0)

    def _lights(self, v: SceneVariation, rng: np.random.Generator) -> None:
        m = self.cell.model
        diffuse, direction = self._light
        gain = rng.uniform(*v.light)
        m.light_diffuse[:] = np.clip(diffuse * gain, 0, 1)
        tilt, azimuth = rng.uniform(0, v.light_tilt), rng.uniform(0, 2 * np.pi)
        d = np.array(
            [np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)]
        )
        m.light_dir[:] = np.where(np.abs(direction[:, 2:3]) > 0.99, d, direction)
        ambient, head = self._head
        m.vis.headlight.ambient[:] = np.clip(ambient * rng.uniform(*v.light), 0, 1)
        m.vis.headlight.diffuse[:] = np.clip(head * gain, 0, 1)

    def _place_distractors(self, v: SceneVariation, rng: np.random.Generator) -> None:
        m, d = self.cell.model, self.cell.data
        shown = rng.integers(0, min(v.distractors, len(self._distractors)) + 1)
        for k, (mocap, geom) in enumerate(self._distractors):
            if k >= shown:
                d.mocap_pos[mocap] = [0.0, 0.0, -0.5]
                continue
            kind = rng.choice(np.array([_BOX, _CYLINDER, _SPHERE]))  # choice makes it an array
            half = rng.uniform(*v.distractor_size, 3)
            if kind == _SPHERE:
                half[:] = half[0]
            m.geom_type[geom] = kind
            m.geom_size[geom] = half
            m.geom_rbound[geom] = float(np.linalg.norm(half))
            m.geom_rgba[geom] = [*rng.uniform(0.05, 0.95, 3), 1.0]
            d.mocap_pos[mocap] = [
                *self._clear_spot(half, rng),
                half[2] if kind != _SPHERE else half[0],
            ]
            rz = rng.uniform(-np.pi, np.pi)
            d.mocap_quat[mocap] = [np.cos(rz / 2), 0.0, 0.0, np.sin(rz / 2)]

    def _clear_spot(self, half: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A point on the visible table where a distractor of ``half`` extents clears the
        board's plate (rejection sampling in the board frame)."""
        cfg = self.cell.cfg.scene
        board = self.cell.board_pose()
        (px, py), (hx, hy, _) = cfg.resolved_board.plate_centre_xy, cfg.resolved_board.plate_half
        reach = float(np.linalg.norm(half[:2])) + BOARD_CLEARANCE
        centre = np.array(cfg.workspace.centre)
        while True:
            xy = centre + rng.uniform(-1, 1, 2) * DISTRACTOR_REGION
            local = board.inverse().apply(np.array([*xy, board.p[2]]))
            if abs(local[0] - px) > hx + reach or abs(local[1] - py) > hy + reach:
                return xy
