"""The residual methods compared in the paper (§V-A), as data: what each policy sees and whether
the base policy moves underneath.

- ``ours``: attention crop + wrench + R_p, base policy on;
- ``b3``: the same observation, no base policy (pure RL in the contact region);
- ``b4``: wrench + R_p only (force-based residual, no image);
- ``b5``: the raw, uncropped eye-in-hand image + wrench + R_p.
"""

from __future__ import annotations

from dataclasses import dataclass

from policy.residual.observation import ImageInput
from workcell.errors import ConfigError


@dataclass(frozen=True)
class Method:
    name: str
    image: ImageInput
    base: bool
    description: str


METHODS = {
    m.name: m
    for m in (
        Method("ours", ImageInput.ATTENTION, True, "attention crop + force residual on the base"),
        Method("b3", ImageInput.ATTENTION, False, "pure RL in the contact region, no base policy"),
        Method("b4", ImageInput.NONE, True, "force-only residual, no image"),
        Method("b5", ImageInput.RAW, True, "residual on the raw, uncropped eye-in-hand image"),
    )
}


def method(name: str) -> Method:
    if name not in METHODS:
        raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {name!r}")
    return METHODS[name]
