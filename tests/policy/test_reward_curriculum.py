"""Eq. 13 on hand-built states and eq. 14 on scripted success sequences."""

from __future__ import annotations

import numpy as np
import pytest

from policy.residual.curriculum import CurriculumConfig, ErrorCurriculum
from policy.residual.reward import RewardWeights, reward
from workcell.errors import ConfigError
from workcell.maths.spatial import Pose, rpy_to_matrix

DOWN = rpy_to_matrix(np.pi, 0, 0)
G = Pose(np.array([0.5, 0.0, 0.05]), DOWN)
W = np.array([0.002, 0.002, 0.027, 0.005, 0.005, 0.005])
F_MAX = np.array([10, 10, 10, 0.1, 0.1, 0.1])


def test_reward_at_goal_without_force_is_zero_and_bonus_on_c4() -> None:
    r = reward(G, G, W, np.zeros(6), F_MAX, seated=False)
    assert r.total == 0.0 and not r.done
    r = reward(G, G, W, np.zeros(6), F_MAX, seated=True)
    assert r.total == 100.0 and r.done


def test_reward_terms_are_the_normalised_norms_of_eq_13() -> None:
    X = Pose(G.p + np.array([0.002, 0.0, 0.027]), G.R)  # one W away along x and along z
    F = np.array([6.0, 0.0, 8.0, 0.0, 0.0, 0.0])  # |F / F_max| = 1
    r = reward(X, G, W, F, F_MAX, seated=False)
    assert r.guide == pytest.approx(np.sqrt(2)) and r.force == pytest.approx(1.0)
    assert r.total == pytest.approx(-np.sqrt(2) - 0.8)
    closer = reward(Pose(G.p + np.array([0.001, 0, 0]), G.R), G, W, np.zeros(6), F_MAX, False)
    assert closer.total > r.total  # closer is better
    weighted = reward(X, G, W, F, F_MAX, seated=True, weights=RewardWeights(2.0, 0.0, 0.5))
    assert weighted.total == pytest.approx(-2 * np.sqrt(2) + 50.0)


def test_curriculum_moves_as_eq_14_after_every_episode() -> None:
    c = ErrorCurriculum(CurriculumConfig(window=4))
    assert c.E_r == 0.002
    for ok in (True, True, True):  # window not yet full: no judgement
        c.record(ok)
    assert c.E_r == pytest.approx(0.002)
    c.record(True)  # [T, T, T, T]: s_r = 1 > β → harder
    assert c.E_r == pytest.approx(0.0025)
    c.record(True)  # the window slides, still all successes → harder again
    assert c.E_r == pytest.approx(0.003)
    c.record(False)  # [T, T, T, F]: s_r = 0.75 > β → harder
    assert c.E_r == pytest.approx(0.0035)
    c.record(False)  # [T, T, F, F]: s_r = 0.5 ∈ [α, β] → unchanged
    assert c.E_r == pytest.approx(0.0035)
    c.record(False)  # [T, F, F, F]: s_r = 0.25 < α → easier
    assert c.E_r == pytest.approx(0.003)
    assert c.success_rate == pytest.approx(0.25)


def test_curriculum_is_bounded_and_its_state_round_trips() -> None:
    c = ErrorCurriculum(CurriculumConfig(window=1, minimum=0.001, maximum=0.003))
    for _ in range(10):
        c.record(True)
    assert c.E_r == pytest.approx(0.003)
    for _ in range(10):
        c.record(False)
    assert c.E_r == pytest.approx(0.001)
    d = ErrorCurriculum(c.cfg)
    d.load_state_dict(c.state_dict())
    assert d.state_dict() == c.state_dict()
    with pytest.raises(ConfigError):
        CurriculumConfig(alpha=0.8, beta=0.7)
