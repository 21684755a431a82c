"""The error curriculum of eq. 14: keep the success rate inside [α, β] by moving E_r.

    E_r ← E_r + ε·1[s_r > β] − ε·1[s_r < α]                                         (eq. 14)

``s_r`` is the success rate over a sliding window of the most recent episodes, and eq. 14 is
applied after every episode. The window is not cleared when E_r moves: a policy that keeps
succeeding as E_r grows climbs by ε per episode, one that starts failing stops within a few
episodes and falls back. (Clearing the window would cap the climb at ε per ``window`` episodes:
2 → 20 mm in 0.5 mm steps would then need at least 36 × 10 = 360 episodes, more than the
paper's 300.) The state is a plain dict, saved with every checkpoint.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

from workcell.errors import ConfigError


@dataclass(frozen=True)
class CurriculumConfig:
    """Paper's settings: start 2 mm, step 0.5 mm, band [0.5, 0.7]."""

    start: float = 0.002  # m
    step: float = 0.0005  # m (ε)
    alpha: float = 0.5
    beta: float = 0.7
    window: int = 10  # episodes in s_r
    minimum: float = 0.0005
    maximum: float = 0.030

    def __post_init__(self) -> None:
        if not 0.0 <= self.alpha < self.beta <= 1.0:
            raise ConfigError("need 0 ≤ alpha < beta ≤ 1")
        if self.step <= 0 or self.window < 1:
            raise ConfigError("step must be positive and window ≥ 1")
        if not self.minimum <= self.start <= self.maximum:
            raise ConfigError("start must lie in [minimum, maximum]")


class ErrorCurriculum:
    """Eq. 14 with its window of recent outcomes."""

    def __init__(self, cfg: CurriculumConfig | None = None) -> None:
        self.cfg = cfg or CurriculumConfig()
        self.E_r = self.cfg.start
        self.recent: deque[bool] = deque(maxlen=self.cfg.window)
        self.episodes = 0

    @property
    def success_rate(self) -> float | None:
        return sum(self.recent) / len(self.recent) if self.recent else None

    def record(self, success: bool) -> float:
        """Add one episode's outcome; return E_r for the next episode."""
        self.episodes += 1
        self.recent.append(bool(success))
        if len(self.recent) < self.cfg.window:
            return self.E_r
        s_r = sum(self.recent) / len(self.recent)  # success_rate, of a full window
        delta = self.cfg.step * ((s_r > self.cfg.beta) - (s_r < self.cfg.alpha))
        self.E_r = min(self.cfg.maximum, max(self.cfg.minimum, self.E_r + delta))
        return self.E_r

    def state_dict(self) -> dict[str, Any]:
        return {"E_r": self.E_r, "recent": list(self.recent), "episodes": self.episodes}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.E_r = float(state["E_r"])
        self.recent = deque((bool(x) for x in state["recent"]), maxlen=self.cfg.window)
        self.episodes = int(state["episodes"])
