"""Frame pacing of the live cell: frames go out between 120 Hz controller ticks."""

from __future__ import annotations

import numpy as np

from server.live.sim_loop import Pacer


def frames_sent(pacer: Pacer, ticks: np.ndarray) -> np.ndarray:
    return np.array([t for t in ticks if pacer.due(t)])


def test_30_hz_on_120_hz_ticks_is_30_hz_not_the_tick_grid_rounded_up() -> None:
    ticks = np.arange(0, 10, 1 / 120)
    assert len(frames_sent(Pacer(30), ticks)) == 300  # "1/30 s since the last": 245
    jitter = np.random.default_rng(0).uniform(0, 0.006, ticks.size)  # late ticks, up to 6 ms
    sent = frames_sent(Pacer(30), np.sort(ticks + jitter))
    assert abs(len(sent) - 300) <= 1 and np.diff(sent).min() > 1 / 60  # that rule: 263


def test_after_a_stall_the_pacer_restarts_instead_of_bursting() -> None:
    ticks = np.concatenate([np.arange(0, 1, 1 / 120), np.arange(3, 4, 1 / 120)])  # 2 s stall
    sent = frames_sent(Pacer(30), ticks)
    assert np.diff(sent[sent >= 3]).min() > 1 / 40  # no catch-up burst
    assert abs(len(sent) - 60) <= 1
