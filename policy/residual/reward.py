"""Reward of the residual policy (eq. 13), a pure function of the state.

    R_guid = ‖diag(W)⁻¹ (X − X_E^g)‖                                              (eq. 13-1)
    R_forc = ‖diag(F_max)⁻¹ F‖                                                    (eq. 13-2)
    R_succ, d = (100, 1) if c4 else (0, 0)                                        (eq. 13-3)
    r = −λ1 R_guid − λ2 R_forc + λ3 R_succ                                        (eq. 13)

The paper writes r as a weighted sum and calls R_guid a reward that grows as the tool nears the
goal and R_forc a penalty; the distance and the force norm therefore enter with a minus sign.
Weights (1, 0.8, 1) as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workcell.errors import ConfigError
from workcell.maths.spatial import Pose

SUCCESS_BONUS = 100.0


@dataclass(frozen=True)
class RewardWeights:
    guide: float = 1.0
    force: float = 0.8
    success: float = 1.0

    def __post_init__(self) -> None:
        if min(self.guide, self.force, self.success) < 0:
            raise ConfigError("reward weights must be non-negative")


PAPER_WEIGHTS = RewardWeights()


@dataclass(frozen=True)
class RewardTerms:
    guide: float
    force: float
    success: float
    total: float
    done: bool


def reward(
    X: Pose,
    X_g: Pose,
    W: np.ndarray,
    F: np.ndarray,
    F_max: np.ndarray,
    seated: bool,
    weights: RewardWeights = PAPER_WEIGHTS,
) -> RewardTerms:
    """Eq. 13 for one step; ``seated`` is c4. Poses compared as ``[Δp, rotvec]``."""
    guide = float(np.linalg.norm(X_g.error_to(X) / np.asarray(W, dtype=float)))
    force = float(np.linalg.norm(np.asarray(F, dtype=float) / np.asarray(F_max, dtype=float)))
    success = SUCCESS_BONUS if seated else 0.0
    total = -weights.guide * guide - weights.force * force + weights.success * success
    return RewardTerms(guide, force, success, total, bool(seated))
