"""Fast unit tests of the pure maths: poses, bore geometry, eq. 1, wrench frames."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from workcell.controller import (
    ComplianceController,
    ControllerConfig,
    Setpoint,
    admittance_update,
    damped_pinv_solve,
    limit_joint_speed,
)
from workcell.errors import ConfigError
from workcell.maths.spatial import (
    Pose,
    matrix_to_quat,
    matrix_to_rotvec,
    quat_to_matrix,
    rotvec_to_matrix,
)
from workcell.maths.wrench import (
    Payload,
    WrenchWatch,
    WrenchZero,
    low_pass_gain,
    payload_reading,
)
from workcell.task_geometry import Box, FitGeometry, bore, chamfer_boxes, ring_boxes

vec3 = st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3).map(np.array)


@given(vec3)
def test_rotvec_round_trip(w: np.ndarray) -> None:
    R = rotvec_to_matrix(w)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rotvec_to_matrix(matrix_to_rotvec(R)), R, atol=1e-9)


@given(vec3)
def test_quaternion_round_trip(w: np.ndarray) -> None:
    R = rotvec_to_matrix(w)
    np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-12)


@given(vec3, vec3, vec3, vec3)
@settings(max_examples=50)
def test_pose_algebra(p1, w1, p2, w2) -> None:
    a, b = Pose(p1, rotvec_to_matrix(w1)), Pose(p2, rotvec_to_matrix(w2))
    np.testing.assert_allclose((a @ a.inverse()).matrix(), np.eye(4), atol=1e-12)
    np.testing.assert_allclose((a @ b).matrix(), a.matrix() @ b.matrix(), atol=1e-12)
    np.testing.assert_allclose(Pose.from_xyzrpy(a.to_xyzrpy()).matrix(), a.matrix(), atol=1e-9)
    e = a.error_to(b)
    np.testing.assert_allclose(rotvec_to_matrix(e[3:]) @ a.R, b.R, atol=1e-9)


def _inside(box: Box, pts: np.ndarray) -> np.ndarray:
    R = quat_to_matrix(np.array(box.quat))
    local = (pts - np.array(box.pos)) @ R
    return np.all(np.abs(local) <= np.array(box.half) + 1e-12, axis=1)


def _solid(boxes: list[Box], pts: np.ndarray) -> np.ndarray:
    return np.any([_inside(b, pts) for b in boxes], axis=0)


def test_bore_is_round_with_the_specified_clearance() -> None:
    """Points on a peg-sized circle are free at every height; the wall starts at the n-gon."""
    fit = FitGeometry()
    boxes = bore(fit, r_outer=0.012, z_entry=0.0, length=0.02, entry_up=True).boxes
    a = np.linspace(0, 2 * math.pi, 360, endpoint=False)
    for z in np.linspace(-0.0199, -0.0001, 25):
        peg = np.stack(
            [fit.peg_radius * np.cos(a), fit.peg_radius * np.sin(a), np.full_like(a, z)], 1
        )
        assert not _solid(boxes, peg).any()
        corner = fit.hole_radius / math.cos(math.pi / fit.facets) + 1e-6
        wall = np.stack([corner * np.cos(a), corner * np.sin(a), np.full_like(a, z)], 1)
        if z < -fit.chamfer - 1e-4:
            assert _solid(boxes, wall).all()
    # The entrance is chamfered: at the top face the opening is wider by the chamfer.
    top = -1e-5
    r = fit.hole_radius + fit.chamfer - 2e-5
    ring = np.stack([r * np.cos(a), r * np.sin(a), np.full_like(a, top)], 1)
    assert not _solid(boxes, ring).any()
    assert _solid(boxes, np.array([[fit.hole_radius + fit.chamfer + 0.0005, 0.0, top]])).all()


def test_chamfer_never_enters_the_bore_nor_rises_above_the_face() -> None:
    fit = FitGeometry()
    for up in (True, False):
        for b in chamfer_boxes(fit.hole_radius, fit.chamfer, 0.0, fit.facets, opens_up=up):
            R = quat_to_matrix(np.array(b.quat))
            corners = np.array(
                [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
            ) * np.array(b.half) @ R.T + np.array(b.pos)
            r = np.linalg.norm(corners[:, :2], axis=1)
            assert r.min() >= fit.hole_radius * math.cos(math.pi / fit.facets) - 1e-9
            z = corners[:, 2]
            if up:
                assert z.max() <= fit.chamfer + 1e-9 and z.min() >= -2 * fit.chamfer
            else:
                assert z.min() >= -fit.chamfer - 1e-9


def test_ring_boxes_have_no_gap_at_the_outer_radius() -> None:
    boxes = ring_boxes(0.004, 0.012, 0.0, 0.01, 24)
    a = np.linspace(0, 2 * math.pi, 720, endpoint=False)
    for r in (0.0041, 0.008, 0.0119):
        pts = np.stack([r * np.cos(a), r * np.sin(a), np.full_like(a, 0.005)], 1)
        assert _solid(boxes, pts).all()


def test_fit_rejects_impossible_geometry() -> None:
    with pytest.raises(ConfigError, match="smaller"):
        FitGeometry(hole_diameter=0.008, peg_diameter=0.0081)
    with pytest.raises(ConfigError, match="depth"):
        FitGeometry(depth=0.01)
    assert FitGeometry().gap == pytest.approx(0.000114)


def test_admittance_converges_to_u_over_b_without_overshoot() -> None:
    cfg = ControllerConfig()
    B, u = np.full(6, 300.0), np.arange(6.0)
    v = np.zeros(6)
    for _ in range(500):
        v_next = admittance_update(v, u, B, cfg)
        assert np.all(np.abs(v_next) >= np.abs(v) - 1e-15)  # monotone first-order response
        v = v_next
    np.testing.assert_allclose(v, u / B, rtol=1e-9)


def test_controller_static_balance_is_a_spring_of_stiffness_k() -> None:
    """At rest (zero twist is a fixed point) exactly when F = F_d + K (X − X_d)."""
    ctl = ComplianceController()
    X = Pose(np.array([0.4, 0.0, 0.2]), np.eye(3))
    sp = Setpoint(
        Pose(X.p - np.array([0.0, 0.0, 0.01]), X.R),
        F_d=np.array([0, 0, 2.0, 0, 0, 0]),
        K=np.full(6, 500.0),
    )
    F = sp.F_d + sp.K * (-X.error_to(sp.X_d))
    assert np.allclose(ctl.step(X, np.eye(6), F, sp), 0.0)


def test_damped_least_squares_matches_inverse_and_stays_bounded() -> None:
    rng = np.random.default_rng(0)
    J = rng.normal(size=(6, 6))
    v = rng.normal(size=6)
    np.testing.assert_allclose(damped_pinv_solve(J, v, 1e-8), np.linalg.solve(J, v), rtol=1e-5)
    J_sing = J.copy()
    J_sing[:, 5] = J_sing[:, 4]
    assert np.linalg.norm(damped_pinv_solve(J_sing, v, 0.01)) < 1e3


def test_joint_speed_limit_keeps_direction() -> None:
    q = np.array([1.0, -8.0, 2.0, 0.0, 0.0, 4.0])
    limited = limit_joint_speed(q, math.pi)
    assert np.max(np.abs(limited)) == pytest.approx(math.pi)
    np.testing.assert_allclose(limited / np.linalg.norm(limited), q / np.linalg.norm(q))


def test_setpoint_validation() -> None:
    with pytest.raises(ConfigError, match="6 components"):
        Setpoint(Pose.identity(), K=np.ones(5))
    with pytest.raises(ConfigError, match="non-negative"):
        Setpoint(Pose.identity(), K=-np.ones(6))


@given(vec3, st.floats(0.1, 3.0), vec3)
@settings(max_examples=50)
def test_payload_is_cancelled_at_any_orientation(w, mass, com) -> None:
    """Zeroed at one orientation, the payload's weight reads as zero at every other one."""
    payload = Payload(mass, com * 0.05)
    R0, R1 = rotvec_to_matrix(w), rotvec_to_matrix(w[::-1])
    bias = np.array([0.3, -0.2, 0.1, 0.01, 0.0, -0.02])
    zero = WrenchZero.tare(payload_reading(payload, R0) + bias, payload, R0)
    p = np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(
        zero.external_at(payload_reading(payload, R1) + bias, R1, p, p), 0.0, atol=1e-9
    )


def test_the_moment_is_taken_about_the_point() -> None:
    no_payload = WrenchZero(Payload(0.0, np.zeros(3)), np.zeros(6))
    raw = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0])  # the reading of 10 N pushing down
    out = no_payload.external_at(raw, np.eye(3), np.array([0.1, 0.0, 0.0]), np.zeros(3))
    np.testing.assert_allclose(out, [0, 0, -10.0, 0, 1.0, 0])


@given(vec3, vec3, st.floats(0.1, 3.0), vec3, vec3)
@settings(max_examples=50)
def test_external_wrench_is_the_negated_change_rotated_and_shifted(w, raw_f, mass, com, d):
    """The scalar form equals the vector equations it writes out."""
    payload, R = Payload(mass, com * 0.05), rotvec_to_matrix(w)
    zero = WrenchZero(payload, np.array([0.3, -0.2, 0.1, 0.01, 0.0, -0.02]))
    raw = np.concatenate([raw_f, raw_f[::-1] * 0.1])
    site = -(raw - payload_reading(payload, R) - zero.offset)
    f = R @ site[:3]
    tau = R @ site[3:] + np.cross(d * 0.1, f)
    p_point = np.array([0.4, 0.1, 0.3])
    out = zero.external_at(raw, R, p_point + d * 0.1, p_point)
    np.testing.assert_allclose(out, np.concatenate([f, tau]), atol=1e-9)


def test_pose_toward_is_rate_limited_and_reaches_the_target() -> None:
    a = Pose(np.zeros(3), np.eye(3))
    b = Pose(np.array([0.1, 0.0, 0.0]), rotvec_to_matrix(np.array([0.0, 0.0, 1.0])))
    step = a.toward(b, max_dp=0.01, max_dr=0.1)
    dp, dr = a.distance(step)
    assert abs(dp - 0.01) < 1e-12 and abs(dr - 0.1) < 1e-12
    np.testing.assert_allclose(step.p, [0.01, 0.0, 0.0], atol=1e-12)
    x = a
    for _ in range(20):
        x = x.toward(b, 0.01, 0.1)
    np.testing.assert_allclose(x.matrix(), b.matrix(), atol=1e-12)


def test_low_pass_gain_is_the_exact_rc_step() -> None:
    a = low_pass_gain(5.0, 120.0)
    assert a == pytest.approx(1.0 - math.exp(-2.0 * math.pi * 5.0 / 120.0))
    with pytest.raises(ValueError):
        low_pass_gain(60.0, 120.0)  # at Nyquist: no longer a low-pass


def _ringing_seat(ticks: int = 120, push: float = 4.5, amplitude: float = 12.0) -> np.ndarray:
    """A stiff seat as baseline 1 presses it (``bench/wrench_filter.py``): F_z ringing at
    15 Hz about the spring's push, −4 … 26 N from one 120 Hz tick to the next, dying out."""
    t = np.arange(ticks) / 120.0
    fz = push + amplitude * np.sin(2.0 * math.pi * 15.0 * t) * np.exp(-t / 0.3)
    return np.stack([np.zeros(ticks), np.zeros(ticks), fz, *np.zeros((3, ticks))], axis=1)


def test_wrench_watch_reads_a_ringing_seat_by_its_push_not_by_the_phase_of_one_sample() -> None:
    watch = WrenchWatch(low_pass_gain(5.0, 120.0))
    wrenches = _ringing_seat()
    peaks = []
    for step in range(0, len(wrenches), 24):  # five policy steps of 24 ticks
        for w in wrenches[step : step + 24]:
            watch.update(w)
        peaks.append(watch.take_peak()[0])
    assert max(peaks) < 0.6 * wrenches[:, 2].max()  # the ringing is a third of itself
    assert watch.filtered[2] == pytest.approx(4.5, abs=0.5)  # the push, whatever the phase
    assert watch.take_peak() == (0.0, 0.0)  # taken: starts anew


def test_wrench_watch_catches_a_spike_between_two_policy_samples() -> None:
    """A 10-tick 100 N blow that ends before the policy step does still trips a 40 N limit."""
    watch = WrenchWatch(low_pass_gain(5.0, 120.0))
    blow = np.array([0.0, 0.0, 100.0, 0.0, 0.0, 0.0])
    for k in range(24):
        watch.update(blow if 5 <= k < 15 else np.zeros(6))
    assert abs(watch.filtered[2]) < 40.0  # what one sample at the step's end reads
    assert watch.take_peak()[0] > 40.0


def test_wrench_watch_reads_a_held_force_within_a_policy_step() -> None:
    watch = WrenchWatch(low_pass_gain(5.0, 120.0))
    for _ in range(24):
        watch.update(np.array([0.0, 0.0, 10.0, 0.0, 0.3, 0.0]))
    assert watch.filtered[2] == pytest.approx(10.0, rel=0.002)
    assert watch.take_peak()[1] == pytest.approx(0.3, rel=0.002)
