"""One recorded sample of the cell as a flat float vector, and the messages it stands for.

:class:`workcell.recording.telemetry.CellTelemetry` logs a sample at up to every 120 Hz controller
tick; building its four JSON messages in the controller's thread cost about as much as a fifth of a
tick. So the tick only copies the numbers (:func:`pack`), and the recording's writer process
makes the messages (:func:`messages`, the unpacker named by :data:`UNPACKER`): the MuJoCo state
(qpos, qvel, act) that lets a replay redraw the exact scene, the TCP, object and true board
poses as one ``foxglove.FrameTransforms``, the zeroed wrench and the controller's setpoint.
Light on purpose (numpy and MuJoCo's math only): the writer process imports it.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np

from recordings.schemas import timestamp
from workcell.maths.spatial import Pose, matrix_to_quat

if TYPE_CHECKING:  # not imported at run time: the writer process imports this module
    from workcell.controller import Setpoint
    from workcell.workcell import Workcell

UNPACKER = "workcell.recording.cell_sample:messages"
FRAMES = ("tcp", "object", "board")  # the order of ``Workcell.frame_sites``


def _xyz(v: Iterable[float]) -> dict[str, float]:
    x, y, z = (float(c) for c in v)
    return {"x": x, "y": y, "z": z}


def _xyzw(wxyz: Iterable[float]) -> dict[str, float]:
    w, x, y, z = (float(c) for c in wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def frame_transform(
    t: float, parent: str, child: str, pose: Pose, stamp: dict[str, int] | None = None
) -> dict[str, Any]:
    """A ``foxglove.FrameTransform``; ``stamp`` is ``timestamp(t)`` if the caller has it."""
    return _transform(stamp or timestamp(t), parent, child, pose.p, pose.quat)


def _transform(
    stamp: dict[str, int], parent: str, child: str, p: Iterable[float], wxyz: Iterable[float]
) -> dict[str, Any]:
    return {
        "timestamp": stamp,
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": _xyz(p),
        "rotation": _xyzw(wxyz),
    }


def pack(cell: Workcell, sp: Setpoint) -> np.ndarray:
    """The sample of ``cell`` (a :class:`~workcell.workcell.Workcell`) tracking setpoint
    ``sp``: sizes (nq, nv, na), qpos, qvel, act, the frames' positions and rotation matrices,
    the wrench, then X_d (position, matrix), F_d, K and B (NaN when the controller picks it)."""
    d, sites = cell.data, cell.frame_sites
    B = np.full(6, np.nan) if sp.B is None else sp.B
    sizes = (d.qpos.size, d.qvel.size, d.act.size)
    return np.concatenate(
        (
            sizes,
            d.qpos,
            d.qvel,
            d.act,
            d.site_xpos[sites].ravel(),
            d.site_xmat[sites].ravel(),
            cell.wrench(),
            sp.X_d.p,
            sp.X_d.R.ravel(),
            sp.F_d,
            sp.K,
            B,
        )
    )


def messages(t: float, v: np.ndarray) -> list[tuple[str, str, dict[str, Any]]]:
    """The ``/state``, ``/tf``, ``/wrench`` and ``/setpoint`` messages of a :func:`pack`ed
    sample taken at time ``t``."""
    nq, nv, na = (int(n) for n in v[:3])
    parts = np.split(v[3:], np.cumsum([nq, nv, na, 9, 27, 6, 3, 9, 6, 6]))
    qpos, qvel, act, pos, mats, F, p_d, R_d, F_d, K, B = parts
    stamp = timestamp(t)
    frames = zip(FRAMES, pos.reshape(3, 3), mats.reshape(3, 9), strict=True)
    transforms = [_transform(stamp, "world", name, p, matrix_to_quat(R)) for name, p, R in frames]
    return [
        (
            "/state",
            "cm4rasse.JointState",
            {"timestamp": stamp, "qpos": qpos, "qvel": qvel, "act": act},
        ),
        ("/tf", "foxglove.FrameTransforms", {"transforms": transforms}),
        (
            "/wrench",
            "cm4rasse.Wrench",
            {"timestamp": stamp, "frame_id": "tcp", "force": _xyz(F[:3]), "torque": _xyz(F[3:])},
        ),
        (
            "/setpoint",
            "cm4rasse.Setpoint",
            {
                "timestamp": stamp,
                "position": _xyz(p_d),
                "rotation": _xyzw(matrix_to_quat(R_d)),
                "wrench": F_d.tolist(),
                "stiffness": K.tolist(),
                "damping": None if np.isnan(B).all() else B.tolist(),
            },
        ),
    ]
