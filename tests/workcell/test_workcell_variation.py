"""Scene variation: slots only when asked for, draws around the model's own values (no
drift), reproducible by seed, distractors on the table clear of the board, camera noise."""

from __future__ import annotations

import numpy as np
import pytest

from workcell.errors import ConfigError
from workcell.scene import EYE_TO_HAND, BoardMode, SceneConfig, build_model
from workcell.variation import SceneVariation, Variator, camera_noise
from workcell.workcell import Workcell, WorkcellConfig


@pytest.fixture(scope="module")
def cell():
    scene = SceneConfig(board_mode=BoardMode.FREE, distractors=4, table_textures=2)
    with Workcell(WorkcellConfig(scene=scene)) as w:
        yield w


def test_the_default_model_has_no_variation_slots() -> None:
    m = build_model(SceneConfig())
    names = [m.body(i).name for i in range(m.nbody)]
    assert not any(n.startswith("distractor") for n in names)
    assert not any(m.material(i).name.startswith("table_tex") for i in range(m.nmat))
    with pytest.raises(ConfigError):
        SceneConfig(distractors=-1)
    with pytest.raises(ConfigError):
        SceneVariation(light=(2.0, 1.0))


def test_draws_are_seeded_and_do_not_drift(cell) -> None:
    vary, v = Variator(cell), SceneVariation(distractors=4)
    base = cell.model.geom_rgba.copy()
    vary.apply(v, np.random.default_rng(3))
    first = cell.model.geom_rgba.copy(), cell.data.mocap_pos.copy()
    for seed in range(5):
        vary.apply(v, np.random.default_rng(seed))
    fixed = [g for g in range(cell.model.ngeom) if not cell.model.geom(g).name.startswith("distr")]
    drift = np.abs(cell.model.geom_rgba[fixed] - base[fixed])
    assert np.all(drift <= max(v.table_rgb, v.board_rgb) + 1e-9)
    vary.apply(v, np.random.default_rng(3))
    np.testing.assert_array_equal(cell.model.geom_rgba, first[0])
    np.testing.assert_array_equal(cell.data.mocap_pos, first[1])


def test_distractors_lie_on_the_table_clear_of_the_board(cell) -> None:
    vary, rng = Variator(cell), np.random.default_rng(0)
    geo = cell.cfg.scene.board
    seen = 0
    for _ in range(10):
        cell.reset((rng.uniform(0.35, 0.65), rng.uniform(-0.15, 0.15), rng.uniform(-0.5, 0.5)))
        vary.apply(SceneVariation(distractors=4), rng)
        board = cell.board_pose()
        for i in range(4):
            p = cell.data.mocap_pos[cell.model.body(f"distractor_{i}").mocapid[0]]
            if p[2] < 0:
                continue  # parked under the table
            seen += 1
            local = board.inverse().apply(np.array([p[0], p[1], board.p[2]]))
            inside = abs(local[0] - geo.plate_centre_xy[0]) < geo.plate_half[0]
            inside &= abs(local[1] - geo.plate_centre_xy[1]) < geo.plate_half[1]
            assert not inside and cell.camera(EYE_TO_HAND).in_view(p[None])[0]
    assert seen > 5
    before = cell.render(EYE_TO_HAND)
    vary.apply(SceneVariation(distractors=4, light=(1.0, 1.0)), np.random.default_rng(1))
    assert np.abs(cell.render(EYE_TO_HAND).astype(int) - before).mean() > 1.0


def test_camera_noise_has_the_asked_spread() -> None:
    image = np.full((64, 64, 3), 128, np.uint8)
    noisy = camera_noise(image, 5.0, np.random.default_rng(0)).astype(float)
    assert 4.5 < noisy.std() < 5.5 and abs(noisy.mean() - 128) < 0.5
    assert camera_noise(image, 0.0, np.random.default_rng(0)) is image
