"""Hand-eye-task calibration by least squares (eq. 10–12), localisation (eq. 3–4), and the
choice of images to ask a person to label. Pure functions of arrays: no files, no simulator.

Eye-to-hand: the board lies on the table at a constrained height, so each target moves in a
plane and a pinhole camera maps that plane to pixels by a homography; over a workspace seen
from above it is affine to well under a pixel (exact for our camera, which looks straight
down). ``cTr`` (eq. 10) maps the board's placement ``(x, y)`` to the pixel of its origin,
``rTc`` (eq. 11) maps that pixel back. A feature structure sits at a fixed offset ``f`` in the
board frame, at ``(x, y) + R(rz) f``, and at another height, where the camera scales the plane
by another factor ``s``: its pixel is ``s A (x, y) + A R(rz) g + t`` with ``A`` the linear part
of ``cTr`` and ``g = s f`` — affine in ``(x, y, cos rz, sin rz)``, but with 5 unknowns per
feature instead of 10, so that 8 labels average the clicks' noise well. Eye-in-hand: ``J``
(eq. 12) maps the offset ``[Δx, Δy, Δz, 1]`` around the bottleneck to the ROI box's corners
``(u0, v0, u1, v1)`` — its last column holds the corners at zero offset, so the rows give the
corners' displacement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import overload

import numpy as np
from numpy.typing import ArrayLike

from perception.errors import CalibrationError

#: Smallest ratio of the design matrix's singular values (inputs centred and scaled) accepted.
MIN_CONDITION = 1e-6
#: Iterations of the joint localisation: the model is nearly linear, 3 reach 1e-12 px.
GAUSS_NEWTON_STEPS = 4


@dataclass(frozen=True)
class AffineMap:
    """``y = M [x; 1]`` with ``M`` of shape ``(m, d + 1)``."""

    matrix: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "matrix", np.atleast_2d(np.asarray(self.matrix, dtype=float)))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return x @ self.matrix[:, :-1].T + self.matrix[:, -1]

    @property
    def linear(self) -> np.ndarray:
        return self.matrix[:, :-1]


def _solve(design: np.ndarray, y: np.ndarray, what: str) -> np.ndarray:
    """Least squares ``design @ c ≈ y`` with scaled columns; refuses a rank-deficient design."""
    n, d = design.shape
    if n < d:
        raise CalibrationError(f"{what}: {n} equations cannot fix {d} unknowns")
    scale = np.linalg.norm(design, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    s = np.linalg.svd(design / scale, compute_uv=False)
    if s[-1] < MIN_CONDITION * s[0]:
        raise CalibrationError(
            f"{what}: the labelled inputs are degenerate (collinear or repeated); "
            "label images spread over the workspace"
        )
    coef = np.linalg.lstsq(design / scale, y, rcond=None)[0]
    return (coef.T / scale).T


def fit_affine(x: np.ndarray, y: np.ndarray, what: str) -> AffineMap:
    """Least-squares ``M`` minimising ``Σ‖M [x_i; 1] − y_i‖²`` (eq. 10, 11, 12).

    Refuses, naming ``what``, when there are fewer samples than unknowns per output, or when
    the inputs are degenerate (all on a line, a plane, or one point), so that some direction of
    the map is not determined. Inputs are centred and scaled before solving.
    """
    x, y = np.atleast_2d(np.asarray(x, float)), np.atleast_2d(np.asarray(y, float))
    n, d = x.shape
    if n != len(y):
        raise CalibrationError(f"{what}: {n} inputs but {len(y)} outputs")
    if n < d + 1:
        raise CalibrationError(f"{what}: {n} labels cannot fix {d + 1} unknowns; need ≥ {d + 1}")
    mu, scale = x.mean(axis=0), x.std(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    coef = _solve(np.column_stack([(x - mu) / scale, np.ones(n)]), y, what)
    linear = coef[:d].T / scale
    return AffineMap(np.column_stack([linear, coef[d] - linear @ mu]))


def rms(residuals: np.ndarray) -> float:
    """Root mean square over all coordinates: the fit's standard deviation of Table I."""
    r = np.asarray(residuals, dtype=float)
    return float(np.sqrt(np.mean(r * r))) if r.size else math.nan


@overload
def wrap_angle(a: float) -> float: ...
@overload
def wrap_angle(a: np.ndarray) -> np.ndarray: ...
def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) in ``(−π, π]``."""
    return np.pi - np.mod(np.pi - np.asarray(a), 2 * np.pi)


def feature_inputs(placements: np.ndarray) -> np.ndarray:
    """``(x, y, cos rz, sin rz)`` of placements ``(x, y, rz)``: a feature's pixel is affine in
    these, since the feature lies at ``(x, y) + R(rz) f``."""
    p = np.atleast_2d(np.asarray(placements, dtype=float))
    return np.column_stack([p[:, 0], p[:, 1], np.cos(p[:, 2]), np.sin(p[:, 2])])


def baseline_angle(p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """Direction of the line from feature 1 to feature 2 (robot-frame points ``(N, 2)``)."""
    d = np.atleast_2d(p2) - np.atleast_2d(p1)
    return np.arctan2(d[:, 1], d[:, 0])


def board_rz(p1: np.ndarray, p2: np.ndarray, baseline: float) -> np.ndarray:
    """Eq. 4: ``rz = atan2(y2 − y1, x2 − x1)``, less the line's direction in the board frame."""
    return wrap_angle(baseline_angle(p1, p2) - baseline)


def circular_mean(angles: np.ndarray) -> float:
    a = np.asarray(angles, dtype=float)
    return float(np.arctan2(np.sin(a).mean(), np.cos(a).mean()))


@dataclass(frozen=True)
class EyeToHandCalibration:
    """``cTr``, ``rTc`` (eq. 10, 11), the two feature maps, and the features' baseline angle."""

    cTr: AffineMap
    rTc: AffineMap
    features: dict[str, AffineMap]
    baseline: float  # direction of feature_1 → feature_2 in the board frame (rad)

    def pixels(self, placements: np.ndarray) -> dict[str, np.ndarray]:
        """Where each target appears for placements ``(N, 3)``: the auto-labels' centres."""
        p = np.atleast_2d(np.asarray(placements, dtype=float))
        out = {"board_origin": self.cTr(p[:, :2])}
        return out | {n: f(feature_inputs(p)) for n, f in self.features.items()}

    def localise(self, origin: np.ndarray, f1: np.ndarray, f2: np.ndarray) -> np.ndarray:
        """Eq. 3–4: the board's ``(x, y, rz)`` from the pixels of its origin and features."""
        xy = self.rTc(np.atleast_2d(origin))
        rz = board_rz(self.rTc(np.atleast_2d(f1)), self.rTc(np.atleast_2d(f2)), self.baseline)
        return np.column_stack([xy, rz])

    def target_map(self, name: str) -> np.ndarray:
        """Target ``name``'s pixel as the 2 × 5 map of ``(x, y, cos rz, sin rz, 1)``."""
        if name == "board_origin":
            M = self.cTr.matrix
            return np.column_stack([M[:, :2], np.zeros((2, 2)), M[:, 2]])
        return self.features[name].matrix

    def localise_joint(self, found: dict[str, np.ndarray]) -> tuple[np.ndarray, float] | None:
        """The board's ``(x, y, rz)`` that best explains every target found, and the fit's RMS
        pixel residual; ``None`` with fewer than two targets.

        Beyond eq. 3–4, which takes ``(x, y)`` from the origin alone and rz from the features
        alone: all the found pixels at once, by least squares over the forward maps
        (:meth:`target_map`). Any two targets fix the pose (four equations, three unknowns), so
        a board whose origin box or one feature box was missed is still found, and three
        average each other's noise. Linear in ``(x, y, cos rz, sin rz)``: that solution starts
        Gauss-Newton on ``(x, y, rz)``.
        """
        if len(found) < 2:
            return None
        M = np.vstack([self.target_map(n) for n in found])
        uv = np.concatenate([np.asarray(found[n], dtype=float).reshape(2) for n in found])
        z, _, rank, _ = np.linalg.lstsq(M[:, :4], uv - M[:, 4], rcond=None)
        if rank < 4:
            return None
        x = np.array([z[0], z[1], math.atan2(z[3], z[2])])
        for _ in range(GAUSS_NEWTON_STEPS):
            c, sn = math.cos(x[2]), math.sin(x[2])
            r = M[:, :4] @ [x[0], x[1], c, sn] + M[:, 4] - uv
            J = np.column_stack([M[:, 0], M[:, 1], M[:, 3] * c - M[:, 2] * sn])
            x = x - np.linalg.lstsq(J, r, rcond=None)[0]
        r = M[:, :4] @ [x[0], x[1], math.cos(x[2]), math.sin(x[2])] + M[:, 4] - uv
        return np.array([x[0], x[1], float(wrap_angle(float(x[2])))]), rms(r)


def fit_feature(A: np.ndarray, placements: np.ndarray, uv: np.ndarray, what: str) -> AffineMap:
    """A feature's map ``(x, y, cos rz, sin rz) → pixel``: ``s A (x, y) + A R(rz) g + t``.

    ``A`` is the linear part of ``cTr``; the unknowns ``(s, g, t)`` enter linearly, two
    equations per labelled image. Returned as the equivalent 2 × 5 affine map.
    """
    p = np.atleast_2d(np.asarray(placements, dtype=float))
    if len(p) < 3:
        raise CalibrationError(f"{what}: {len(p)} labels cannot fix 5 unknowns; need ≥ 3")
    c, sn = np.cos(p[:, 2]), np.sin(p[:, 2])
    cols = [p[:, :2] @ A.T, np.column_stack([c, sn]) @ A.T, np.column_stack([-sn, c]) @ A.T]
    eye = np.broadcast_to(np.eye(2), (len(p), 2, 2))
    design = np.concatenate([np.stack(cols, axis=2), eye], axis=2).reshape(-1, 5)
    s, g1, g2, t1, t2 = _solve(design, np.asarray(uv, dtype=float).reshape(-1), what)
    g = np.array([g1, g2])
    return AffineMap(np.column_stack([s * A, A @ g, A @ [-g2, g1], [t1, t2]]))


def fit_eye_to_hand(placements: np.ndarray, pixels: dict[str, np.ndarray]) -> EyeToHandCalibration:
    """Fit eq. 10–11 and the feature maps from labelled pixels (NaN rows: occluded).

    ``placements`` ``(N, 3)`` are the commanded ``(x, y, rz)``; ``pixels`` maps each of
    ``board_origin``, ``feature_1``, ``feature_2`` to ``(N, 2)``.
    """
    p = np.atleast_2d(np.asarray(placements, dtype=float))
    seen = {n: np.all(np.isfinite(uv), axis=1) for n, uv in pixels.items()}
    o, uv0 = seen["board_origin"], pixels["board_origin"]
    cTr = fit_affine(p[o, :2], uv0[o], "cTr (eq. 10)")
    rTc = fit_affine(uv0[o], p[o, :2], "rTc (eq. 11)")
    features = {
        n: fit_feature(cTr.linear, p[seen[n]], pixels[n][seen[n]], f"{n} (eq. 10 with rz)")
        for n in ("feature_1", "feature_2")
    }
    both = seen["feature_1"] & seen["feature_2"]
    if not both.any():
        raise CalibrationError("eq. 4: no labelled image shows both features")
    line = baseline_angle(rTc(pixels["feature_1"][both]), rTc(pixels["feature_2"][both]))
    return EyeToHandCalibration(cTr, rTc, features, circular_mean(line - p[both, 2]))


def fit_eye_in_hand(offsets: np.ndarray, boxes: np.ndarray) -> AffineMap:
    """Eq. 12: the 4 × 4 ``J`` from offsets ``(N, 3)`` and labelled ROI boxes ``(N, 4)``."""
    return fit_affine(offsets, boxes, "J (eq. 12)")


#: Refinement drops a point whose residual (its length) exceeds this many times the RMS
#: length (and ``REJECT_FLOOR_PX``): a distractor taken for the board, or the wrong feature.
REJECT_SIGMAS, REJECT_FLOOR_PX = 3.0, 2.0


def _inliers(residual: np.ndarray, finite: np.ndarray) -> np.ndarray:
    """Rows of ``residual`` ``(N, d)`` within the rejection bound (False where not finite)."""
    r = np.linalg.norm(np.where(finite[:, None], residual, 0.0), axis=1)
    bound = max(REJECT_FLOOR_PX, REJECT_SIGMAS * rms(r[finite]))
    return finite & (r <= bound)


def refine_eye_to_hand(
    placements: np.ndarray, pixels: dict[str, np.ndarray]
) -> tuple[EyeToHandCalibration, dict[str, int]]:
    """Eq. 10–11 and the feature maps refitted on *many* detected points (a detector's box
    centres on every image of a dataset) instead of a person's k clicks.

    The fit averages the detections' independent errors over N images rather than the clicks'
    over k, and it is consistent with what localisation later reads (box centres, not the
    points a person clicks). One fit, then a refit without the points beyond
    ``REJECT_SIGMAS``× its RMS (wrong detections); returns the calibration and how many
    points of each target were rejected.
    """
    p = np.atleast_2d(np.asarray(placements, dtype=float))
    first = fit_eye_to_hand(p, pixels)
    predicted = first.pixels(p)
    kept: dict[str, np.ndarray] = {}
    rejected: dict[str, int] = {}
    for n, uv in pixels.items():
        finite = np.all(np.isfinite(uv), axis=1)
        ok = _inliers(np.asarray(uv, dtype=float) - predicted[n], finite)
        kept[n] = np.where(ok[:, None], uv, np.nan)
        rejected[n] = int(finite.sum() - ok.sum())
    return fit_eye_to_hand(p, kept), rejected


def refine_eye_in_hand(offsets: ArrayLike, boxes: ArrayLike) -> tuple[AffineMap, int]:
    """Eq. 12 refitted on detected ROI boxes ``(N, 4)`` (NaN rows: not found), with the same
    one-step outlier rejection; returns ``J`` and the number of boxes rejected."""
    x, y = np.asarray(offsets, dtype=float), np.asarray(boxes, dtype=float)
    finite = np.all(np.isfinite(y), axis=1)
    first = fit_eye_in_hand(x[finite], y[finite])
    ok = _inliers(y - first(x), finite)
    return fit_eye_in_hand(x[ok], y[ok]), int(finite.sum() - ok.sum())


def farthest_point_order(points: np.ndarray, k: int) -> list[int]:
    """Indices of ``k`` points spread over their range, for a person to label.

    Greedy farthest-point sampling on the points scaled to unit range per column: first the
    point farthest from the mean (a corner of the workspace), then each time the point farthest
    from all chosen so far. Repeated points (several samples at one placement) come last.
    """
    x = np.atleast_2d(np.asarray(points, dtype=float))
    if not 0 < k <= len(x):
        raise CalibrationError(f"cannot choose {k} of {len(x)} images")
    span = np.ptp(x, axis=0)
    x = (x - x.mean(axis=0)) / np.where(span > 0, span, 1.0)
    chosen = [int(np.argmax(np.linalg.norm(x, axis=1)))]
    dist = np.linalg.norm(x - x[chosen[0]], axis=1)
    while len(chosen) < k:
        dist[chosen] = -np.inf
        i = int(np.argmax(dist))
        chosen.append(i)
        dist = np.minimum(dist, np.linalg.norm(x - x[i], axis=1))
    return chosen
