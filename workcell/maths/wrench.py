"""Wrist force/torque sensing: frames, gravity compensation and zeroing (pure math).

MuJoCo's ``force``/``torque`` sensors at a site report the interaction wrench between the site's
body (here the gripper, the child side of the sensor) and its parent, expressed in the site
frame. The tool's static balance is ``w_parent + w_gravity + w_ext = 0``, so the external wrench
is the negated change of the reading once the payload's own weight is taken out; the payload
(gripper + held object) is known as mass and centre of mass, as on a UR teach pendant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from workcell.maths.spatial import cross3

GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class Payload:
    """What hangs below the sensor: mass (kg) and centre of mass in the sensor frame (m)."""

    mass: float
    com: np.ndarray


def payload_reading(payload: Payload, R_sensor: np.ndarray) -> np.ndarray:
    """The sensor reading (site frame) that the payload's weight alone produces at rest.

    At rest the parent holds the payload up: force ``−m g`` and its moment about the sensor.
    """
    f = -R_sensor.T @ (payload.mass * GRAVITY)
    return np.concatenate([f, cross3(payload.com, f)])


@dataclass
class WrenchZero:
    """Tare state: the residual reading (site frame) after the payload model was taken out."""

    payload: Payload
    offset: np.ndarray

    @staticmethod
    def tare(raw: np.ndarray, payload: Payload, R_sensor: np.ndarray) -> WrenchZero:
        """Zero the sensor now (free space, at rest); what the payload model misses goes here."""
        return WrenchZero(payload, raw - payload_reading(payload, R_sensor))

    def external_at(
        self, raw: np.ndarray, R_sensor: np.ndarray, p_sensor: np.ndarray, p_point: np.ndarray
    ) -> np.ndarray:
        """The external wrench on the tool in the base frame, moment about ``p_point``.

        In the site frame it is the reading's change, negated: ``w = −(raw − r_p(R) − offset)``
        with the payload's reading ``r_p = [f_p; c × f_p]``, ``f_p = −Rᵀ m g``
        (:func:`payload_reading`). In the base frame ``f = R w_f`` and
        ``τ = R w_τ + (p_sensor − p_point) × f``. Written out in Python floats: on 3-vectors
        numpy's cost per call dominates, and this runs at every 120 Hz tick (the gain is in
        ``bench/sim_throughput.py``'s figures).
        """
        r = R_sensor.ravel().tolist()  # row-major
        mg = -self.payload.mass * float(GRAVITY[2])  # a float: numpy scalars cost more
        fx, fy, fz = mg * r[6], mg * r[7], mg * r[8]  # f_p = −Rᵀ m g, g along −z
        cx, cy, cz = self.payload.com.tolist()
        o, w = self.offset.tolist(), raw.tolist()
        e = (
            fx + o[0] - w[0],
            fy + o[1] - w[1],
            fz + o[2] - w[2],
            cy * fz - cz * fy + o[3] - w[3],
            cz * fx - cx * fz + o[4] - w[4],
            cx * fy - cy * fx + o[5] - w[5],
        )
        f = [r[k] * e[0] + r[k + 1] * e[1] + r[k + 2] * e[2] for k in (0, 3, 6)]
        t = [r[k] * e[3] + r[k + 1] * e[4] + r[k + 2] * e[5] for k in (0, 3, 6)]
        (sx, sy, sz), (px, py, pz) = p_sensor.tolist(), p_point.tolist()
        dx, dy, dz = sx - px, sy - py, sz - pz
        return np.array(
            [
                f[0],
                f[1],
                f[2],
                t[0] + dy * f[2] - dz * f[1],
                t[1] + dz * f[0] - dx * f[2],
                t[2] + dx * f[1] - dy * f[0],
            ]
        )


def low_pass_gain(cutoff_hz: float, rate_hz: float) -> float:
    """The gain α of a first-order low-pass ``y ← y + α (x − y)`` sampled at ``rate_hz``: the
    RC filter ``τ ẏ = x − y``, ``τ = 1 / (2π f_c)``, discretised exactly for a held input,
    ``α = 1 − exp(−2π f_c / f_s)``."""
    if not 0.0 < cutoff_hz < rate_hz / 2.0:
        raise ValueError("the cut-off must lie between 0 and the Nyquist rate")
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz / rate_hz)


@dataclass
class WrenchWatch:
    """The wrench as the safety monitors and c4 read it: low-pass filtered at every controller
    tick (:func:`low_pass_gain`), with the largest filtered ``|f|`` and ``|τ|`` since the last
    :meth:`take_peak`, so that a policy step's check sees every tick of it, not one sample."""

    gain: float
    filtered: np.ndarray = field(default_factory=lambda: np.zeros(6))
    peak_force: float = 0.0
    peak_torque: float = 0.0

    def reset(self) -> None:
        """Back to a zeroed sensor at rest (after a tare)."""
        self.filtered = np.zeros(6)
        self.peak_force = self.peak_torque = 0.0

    def update(self, wrench: np.ndarray) -> None:
        """One controller tick's reading."""
        self.filtered = self.filtered + self.gain * (wrench - self.filtered)
        f = self.filtered.tolist()
        self.peak_force = max(self.peak_force, math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2))
        self.peak_torque = max(self.peak_torque, math.sqrt(f[3] ** 2 + f[4] ** 2 + f[5] ** 2))

    def take_peak(self) -> tuple[float, float]:
        """The largest filtered ``|f|`` (N) and ``|τ|`` (N·m) since the last call; starts anew."""
        peak = (self.peak_force, self.peak_torque)
        self.peak_force = self.peak_torque = 0.0
        return peak
