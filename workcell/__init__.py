"""The MuJoCo world and nothing else: scene, task geometry, compliance controller, cameras.

Public API for the other packages: :class:`Workcell`, :class:`WorkcellConfig`, the configs of
``scene`` and ``controller``, :class:`Pose`.
"""

import os

# Offscreen rendering on a machine without a display: EGL (Mesa llvmpipe on the CPU). Must be
# chosen before mujoco is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")
