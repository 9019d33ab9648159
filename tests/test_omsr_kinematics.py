"""OmSR kinematics: FK o IK round trips, Jacobians and dJ/dt against finite differences, the
linkage derivative against the corrected eqs. (8)-(10)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vitreo.config import ConfigError, validate_model
from vitreo.kinematics.omsr import KinematicsError, OmsrGeometry, OmsrKinematics

RNG = np.random.default_rng(3)


def workspace_points(n: int) -> np.ndarray:
    """Points of the Sec. III-B volume (m), plus its corners."""
    lo, hi = np.array([-3e-3, -3e-3, 10e-3]), np.array([3e-3, 3e-3, 12e-3])
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    return np.vstack([corners, lo + (hi - lo) * RNG.random((n, 3))])


@pytest.mark.parametrize("form", ["exact", "printed"])
def test_fk_ik_round_trip_over_workspace(form: str) -> None:
    kin = OmsrKinematics(form=form)
    for p in workspace_points(300):
        q = kin.inverse(p)
        assert np.allclose(kin.forward(q), p, atol=1e-12)
        rod = kin.rod_from_psi(q[0])
        assert kin.rod_min <= rod <= kin.rod_max
        assert np.allclose(kin.forward_actuated([rod, q[1], q[2]]), p, atol=1e-12)


def test_exact_form_keeps_tip_at_distance_r_and_printed_does_not() -> None:
    exact, printed = OmsrKinematics(form="exact"), OmsrKinematics(form="printed")
    q = np.array([4.5, 0.2, 0.011])
    assert math.isclose(np.linalg.norm(exact.forward(q)), 0.011, rel_tol=1e-14)
    expected = 0.011 * math.sqrt(1 + math.sin(0.2) ** 2 * math.cos(4.5) ** 2)
    assert math.isclose(np.linalg.norm(printed.forward(q)), expected, rel_tol=1e-14)
    assert np.allclose(exact.forward([4.5, 0.0, 0.011]), printed.forward([4.5, 0.0, 0.011]))


def test_linkage_round_trip_and_eq7_as_printed() -> None:
    kin = OmsrKinematics()
    g = kin.geometry
    for rod in np.linspace(kin.rod_min, kin.rod_max, 25):
        psi = kin.psi_from_rod(rod)
        assert math.isclose(kin.rod_from_psi(psi), rod, abs_tol=1e-12)
        l12 = math.sqrt(g.l4_m**2 + 2 * g.l4_m * g.l5_m * math.cos(g.alpha_rad) + g.l5_m**2)
        beta = (l12**2 + g.l7_m**2 - (rod + g.l11_m) ** 2) / (2 * g.l7_m * l12)
        eq7 = math.asin(g.l5_m * math.sin(g.alpha_rad) / l12) + math.pi - math.acos(beta)
        assert math.isclose(psi, eq7 + g.psi_offset_rad, abs_tol=1e-12)


def test_linkage_derivative_matches_corrected_eq_8_10_and_finite_differences() -> None:
    kin = OmsrKinematics()
    g = kin.geometry
    l12 = kin.l12
    for rod in np.linspace(0.002, 0.023, 9):
        h = 1e-7
        fd = (kin.psi_from_rod(rod + h) - kin.psi_from_rod(rod - h)) / (2 * h)
        assert math.isclose(kin.dpsi_drod(rod), fd, rel_tol=1e-6)
        fd2 = (kin.dpsi_drod(rod + h) - kin.dpsi_drod(rod - h)) / (2 * h)
        assert math.isclose(kin.d2psi_drod2(rod), fd2, rel_tol=1e-5)
        # corrected eqs. (8) and (10): dp_x/d dl_d and dp_z/d dl_d for the printed FK (eq. 3)
        r = 0.011
        beta = (l12**2 + g.l7_m**2 - (rod + g.l11_m) ** 2) / (2 * g.l7_m * l12)
        psi_l = math.acos(beta) - math.asin(g.l5_m * math.sin(g.alpha_rad) / l12)
        common = 2 * r * (rod + g.l11_m) / (g.l7_m * l12 * math.sqrt(4 - 4 * beta**2))
        # the printed sin/cos refer to the linkage angle; with the mounting offset psi = pi - psi_l
        # + offset, so -cos(psi) and -sin(psi) pick up the offset's sign.
        s = math.cos(g.psi_offset_rad)
        eq8 = -common * math.sin(psi_l) * s
        eq10 = -common * math.cos(psi_l) * s
        printed = OmsrKinematics(form="printed")
        J = printed.jacobian_actuated([rod, 0.0, r])
        assert math.isclose(J[0, 0], eq8, rel_tol=1e-9)
        assert math.isclose(J[2, 0], eq10, rel_tol=1e-9)
        assert J[1, 0] == 0.0  # eq. (9)


@pytest.mark.parametrize("form", ["exact", "printed"])
def test_jacobians_and_their_time_derivatives_against_finite_differences(form: str) -> None:
    kin = OmsrKinematics(form=form)
    h = 1e-7
    for _ in range(20):
        q = np.array([RNG.uniform(4.4, 5.0), RNG.uniform(-0.3, 0.3), RNG.uniform(0.009, 0.013)])
        J = kin.jacobian(q)
        fd = np.column_stack(
            [(kin.forward(q + h * e) - kin.forward(q - h * e)) / (2 * h) for e in np.eye(3)]
        )
        assert np.allclose(J, fd, atol=1e-7)
        qdot = RNG.normal(size=3) * [0.1, 0.1, 0.001]
        Jdot_fd = (kin.jacobian(q + h * qdot) - kin.jacobian(q - h * qdot)) / (2 * h)
        assert np.allclose(kin.jacobian_dot(q, qdot), Jdot_fd, atol=1e-8)
        a = np.array([kin.rod_from_psi(q[0]), q[1], q[2]])
        Ja = kin.jacobian_actuated(a)
        fd_a = np.column_stack(
            [
                (kin.forward_actuated(a + h * e) - kin.forward_actuated(a - h * e)) / (2 * h)
                for e in np.eye(3)
            ]
        )
        assert np.allclose(Ja, fd_a, atol=1e-6)
        adot = RNG.normal(size=3) * [0.001, 0.1, 0.001]
        Jad_fd = (kin.jacobian_actuated(a + h * adot) - kin.jacobian_actuated(a - h * adot)) / (
            2 * h
        )
        assert np.allclose(kin.jacobian_actuated_dot(a, adot), Jad_fd, atol=1e-6)


def test_joint_acceleration_reproduces_the_cartesian_acceleration() -> None:
    """eq. (5) against a finite-difference second derivative of P(q(t)) along a joint path."""
    kin = OmsrKinematics()
    q0, qd, qdd = (
        np.array([4.7, 0.1, 0.011]),
        np.array([0.2, -0.1, 0.002]),
        np.array([1.0, 0.5, 0.01]),
    )

    def p_of_t(t: float) -> np.ndarray:
        return kin.forward(q0 + qd * t + 0.5 * qdd * t * t)

    h = 1e-4
    p_ddot = (p_of_t(h) - 2 * p_of_t(0.0) + p_of_t(-h)) / h**2
    assert np.allclose(kin.joint_acceleration(q0, qd, p_ddot), qdd, rtol=1e-4, atol=1e-6)


def test_limits_and_singularities_raise_or_clamp_never_nan() -> None:
    kin = OmsrKinematics()
    with pytest.raises(KinematicsError, match="RCM point"):
        kin.inverse([0.0, 0.0, 0.0])
    with pytest.raises(KinematicsError, match="outside"):
        kin.inverse([0.0, 0.0, -0.011])  # behind: Psi out of the linkage range
    with pytest.raises(KinematicsError, match="outside"):
        kin.inverse([0.0, 0.0, 0.030])  # R beyond its limit
    with pytest.raises(KinematicsError, match="cos"):
        kin.inverse([0.0, 0.011, 0.0])
    with pytest.raises(KinematicsError, match="linkage"):
        kin.psi_from_rod(1.0)
    with pytest.raises(KinematicsError, match="singular"):
        kin.joint_acceleration([4.7, math.pi / 2, 0.011], np.zeros(3), np.zeros(3))
    sol = kin.inverse_clamped([0.0, 0.0, 0.030])
    assert sol.clamped and sol.q[2] == kin.r_max and np.all(np.isfinite(sol.q))
    ok = kin.inverse_clamped([0.001, 0.0, 0.011])
    assert not ok.clamped
    with pytest.raises(KinematicsError, match="finite"):
        kin.inverse([math.nan, 0.0, 0.011])


def test_tool_pose_axes_follow_the_protocol_convention() -> None:
    kin = OmsrKinematics()
    q = np.array([4.6, 0.15, 0.011, 0.3])
    T = kin.tool_pose(q)
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(T[:3, :3]), 1.0)
    assert np.allclose(T[:3, 3], kin.forward(q))
    assert np.allclose(T[:3, 2], -T[:3, 3] / np.linalg.norm(T[:3, 3]))  # +z toward the RCM


def test_geometry_is_validated_with_named_fields() -> None:
    with pytest.raises(ConfigError, match="l7_m"):
        validate_model(OmsrGeometry, {"l7_m": -1.0})
    with pytest.raises(ConfigError, match="phi_limits_rad"):
        validate_model(OmsrGeometry, {"phi_limits_rad": (-2.0, 2.0)})
