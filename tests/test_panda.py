"""Franka Panda kinematics: FK against closed-form configurations, Jacobian against finite
differences, DLS IK round trips and reported failures."""

import numpy as np
import pytest

from vitreo.geometry.se3 import so3_log
from vitreo.kinematics.panda import (
    Q_MAX,
    Q_MIN,
    Q_READY,
    forward_kinematics,
    jacobian,
    solve_ik,
    within_limits,
)


def test_fk_zero_configuration_is_the_sum_of_the_dh_offsets():
    # q = 0: the arm stands straight up with the a-offsets 0.0825 - 0.0825 + 0.088 along x and
    # the flange pointing down (x along base x, z down).
    T = forward_kinematics(np.zeros(7))
    np.testing.assert_allclose(T[:3, 3], [0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)


def test_fk_ready_pose_matches_franka_reference():
    # Franka's "ready" pose: flange at (0.3069, 0, 0.5903) m (0.4869 m at the hand TCP, which is
    # 0.1034 m further down), pointing down, rotated by q7 - q1 = pi/4 about z.
    T = forward_kinematics(Q_READY)
    np.testing.assert_allclose(T[:3, 3], [0.3069, 0.0, 0.5903], atol=1e-4)
    np.testing.assert_allclose(T[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)
    c = np.cos(np.pi / 4)
    np.testing.assert_allclose(T[:2, 0], [c, -c], atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(Q_MIN, Q_MAX)
    J = jacobian(q)
    T0 = forward_kinematics(q)
    h = 1e-6
    J_fd = np.empty((6, 7))
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        Tp, Tm = forward_kinematics(q + dq), forward_kinematics(q - dq)
        J_fd[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        J_fd[3:, i] = (so3_log(Tp[:3, :3] @ T0[:3, :3].T) - so3_log(Tm[:3, :3] @ T0[:3, :3].T)) / (
            2 * h
        )
    np.testing.assert_allclose(J, J_fd, atol=1e-7)


def test_ik_round_trip_from_a_nearby_seed():
    rng = np.random.default_rng(3)
    q_true = np.clip(Q_READY + rng.uniform(-0.4, 0.4, 7), Q_MIN + 0.1, Q_MAX - 0.1)
    T = forward_kinematics(q_true)
    res = solve_ik(T, Q_READY, max_iterations=300)
    assert res.ok, res.reason
    assert within_limits(res.q)
    np.testing.assert_allclose(forward_kinematics(res.q), T, atol=1e-5)


def test_ik_reports_an_unreachable_pose():
    T = np.eye(4)
    T[:3, 3] = [1.5, 0.0, 0.5]  # beyond the 0.855 m reach
    res = solve_ik(T, Q_READY)
    assert not res.ok
    assert "out of reach" in res.reason or "limit" in res.reason
    assert within_limits(res.q)  # never outside the limits, but not to be commanded
    assert res.position_error_m > 0.5


def test_ik_reports_a_pose_that_needs_a_joint_past_its_limit():
    # A pose built with the elbow bent the wrong way (q4 = 1.229 rad > -0.0698 rad): the DLS IK
    # from the ready pose ends against a limit and says so instead of returning a clipped pose.
    q_wrong = np.array([0.794, -0.812, -2.66, 1.229, 1.815, 3.424, 0.618])
    assert not within_limits(q_wrong)
    T = forward_kinematics(q_wrong)
    res = solve_ik(T, Q_READY, max_iterations=300)
    assert not res.ok
    assert "joint limit" in res.reason
    assert within_limits(res.q)
    assert np.linalg.norm(forward_kinematics(res.q)[:3, 3] - T[:3, 3]) == pytest.approx(
        res.position_error_m, abs=1e-12
    )


def test_ik_rejects_bad_input():
    with pytest.raises(ValueError, match="q must be 7"):
        solve_ik(np.eye(4), np.zeros(6))
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="T_target"):
        solve_ik(bad, Q_READY)
