"""The residual policy's observation (eq. 8's inputs), one builder for training and deployment.

    F_d = π_θ(I_atten, R_p, F)                                                         (eq. 8)

``I_atten`` is the attention crop of the eye-in-hand image (eq. 5), ``R_p = X − X_E^g`` the
tool's pose relative to the planned goal (in units of the exploration space W), ``F`` the recent
wrench history (in units of F_max). The paper's baselines change only what the policy sees: the
force-only residual (baseline 4) has no image, baseline 5 sees the raw, uncropped eye-in-hand
image. The attention box comes from an ``AttentionSource``: the simulator's projection of the
fit (oracle) until the attention detector exists, behind the same interface.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol

import cv2
import gymnasium as gym
import numpy as np

from perception.dataset.ground_truth import ROI_HALF
from perception.localisation import pixel_box
from policy.skills.coarse_planner import CoarsePlan
from policy.task.task_spec import TaskSpec
from workcell.errors import ConfigError
from workcell.scene import EYE_IN_HAND
from workcell.workcell import Workcell

WRENCH_BOUND = 10.0  # observations in units of F_max, clipped (the safety limit is 4 F_max)
POSE_BOUND = 50.0  # relative pose in units of the exploration space W, clipped


class ImageInput(StrEnum):
    ATTENTION = "attention"  # eq. 5's crop (ours)
    RAW = "raw"  # the whole eye-in-hand image, resized (baseline 5)
    NONE = "none"  # no image (baseline 4)


class AttentionSource(Protocol):
    """Local attention (eq. 5): the ROI box ``(u0, v0, u1, v1)`` in the eye-in-hand image."""

    def roi(self, cell: Workcell, image: np.ndarray) -> tuple[int, int, int, int]: ...


@dataclass(frozen=True)
class OracleAttention:
    """The fit's entry region (``half`` m around its centre) projected by the camera model.

    The box is wide enough (±25 mm) that the object in the hand stays inside it for goal errors
    up to the curriculum's 20 mm, so the crop shows the fit *and* where the tool is against it.
    Its half side is the ROI labels' and the attention detector's
    (``perception.dataset.ground_truth``).
    """

    half: float = ROI_HALF

    def roi(self, cell: Workcell, image: np.ndarray) -> tuple[int, int, int, int]:
        entry, _ = cell.fit_frames()
        h = self.half
        corners = entry.apply(np.array([[x, y, 0.0] for x in (-h, h) for y in (-h, h)]))
        uv = cell.camera(EYE_IN_HAND).project(corners)
        H, W = image.shape[:2]
        return pixel_box(np.concatenate([np.nanmin(uv, axis=0), np.nanmax(uv, axis=0)]), W, H)


def attention_crop(image: np.ndarray, box: tuple[int, int, int, int], size: int) -> np.ndarray:
    """Eq. 5: ``I_atten = crop(box, I_eih)``, resized to ``size × size``."""
    u0, v0, u1, v1 = box
    return cv2.resize(image[v0:v1, u0:u1], (size, size), interpolation=cv2.INTER_AREA)


@dataclass(frozen=True)
class ObservationConfig:
    image: ImageInput = ImageInput.ATTENTION
    size: int = 64  # px, side of the image the policy sees
    history: int = 8  # policy steps of wrench history

    def __post_init__(self) -> None:
        object.__setattr__(self, "image", ImageInput(self.image))
        if self.size < 16 or self.history < 1:
            raise ConfigError("observation size must be ≥ 16 px and history ≥ 1 step")


@dataclass(frozen=True)
class Seen:
    """The image the policy last saw and, for the attention crop, its box in the eye-in-hand
    image (for recordings and viewers)."""

    image: np.ndarray
    box: tuple[int, int, int, int] | None


class Observer:
    """Builds eq. 8's inputs step by step; keeps the wrench history of the current episode."""

    def __init__(self, cfg: ObservationConfig, attention: AttentionSource | None = None) -> None:
        self.cfg = cfg
        self.attention = attention or OracleAttention()
        self._wrenches: deque[np.ndarray] = deque(maxlen=cfg.history)
        self.last: Seen | None = None

    def space(self) -> gym.spaces.Dict:
        c, n = self.cfg.size, self.cfg.history
        spaces: dict[str, gym.spaces.Space[Any]] = {
            "wrench": gym.spaces.Box(-WRENCH_BOUND, WRENCH_BOUND, (n, 6), np.float32),
            "relative_pose": gym.spaces.Box(-POSE_BOUND, POSE_BOUND, (6,), np.float32),
        }
        if self.cfg.image is not ImageInput.NONE:
            spaces["image"] = gym.spaces.Box(0, 255, (c, c, 3), np.uint8)
        return gym.spaces.Dict(spaces)

    def reset(self) -> None:
        self._wrenches.clear()

    def observe(self, cell: Workcell, spec: TaskSpec, plan: CoarsePlan) -> dict[str, np.ndarray]:
        self._wrenches.append(cell.wrench() / spec.F_max)
        history = np.zeros((self.cfg.history, 6))
        history[-len(self._wrenches) :] = np.array(self._wrenches)
        R_p = plan.X_g.error_to(cell.tcp_pose()) / plan.W
        obs = {
            "wrench": np.clip(history, -WRENCH_BOUND, WRENCH_BOUND).astype(np.float32),
            "relative_pose": np.clip(R_p, -POSE_BOUND, POSE_BOUND).astype(np.float32),
        }
        if self.cfg.image is not ImageInput.NONE:
            obs["image"] = self._image(cell)
        return obs

    def _image(self, cell: Workcell) -> np.ndarray:
        image = cell.render(EYE_IN_HAND)
        s = self.cfg.size
        if self.cfg.image is ImageInput.RAW:
            self.last = Seen(cv2.resize(image, (s, s), interpolation=cv2.INTER_AREA), None)
        else:
            box = self.attention.roi(cell, image)
            self.last = Seen(attention_crop(image, box, s), box)
        return self.last.image
