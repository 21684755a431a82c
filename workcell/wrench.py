"""Wrist force/torque sensing: frames, gravity compensation and zeroing (pure math).

MuJoCo's ``force``/``torque`` sensors at a site report the interaction wrench between the site's
body (here the gripper, the child side of the sensor) and its parent, expressed in the site
frame. The tool's static balance is ``w_parent + w_gravity + w_ext = 0``, so the external wrench
is the negated change of the reading once the payload's own weight is taken out; the payload
(gripper + held object) is known as mass and centre of mass, as on a UR teach pendant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workcell.spatial import cross3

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


def shift_to_point(
    wrench: np.ndarray, R_sensor: np.ndarray, p_sensor: np.ndarray, p_point: np.ndarray
) -> np.ndarray:
    """Express a site-frame wrench in the base frame, with the moment taken about ``p_point``."""
    f = R_sensor @ wrench[:3]
    tau = R_sensor @ wrench[3:] + cross3(p_sensor - p_point, f)
    return np.concatenate([f, tau])


@dataclass
class WrenchZero:
    """Tare state: the residual reading (site frame) after the payload model was taken out."""

    payload: Payload
    offset: np.ndarray

    @staticmethod
    def tare(raw: np.ndarray, payload: Payload, R_sensor: np.ndarray) -> WrenchZero:
        """Zero the sensor now (free space, at rest); what the payload model misses goes here."""
        return WrenchZero(payload, raw - payload_reading(payload, R_sensor))

    def external(self, raw: np.ndarray, R_sensor: np.ndarray) -> np.ndarray:
        """External wrench on the tool in the site frame: the reading's change, negated."""
        return -(raw - payload_reading(self.payload, R_sensor) - self.offset)
