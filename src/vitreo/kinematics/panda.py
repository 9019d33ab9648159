"""Franka Emika Panda kinematics: forward kinematics, geometric Jacobian and damped-least-squares
inverse kinematics with joint limits.

Parameters are Franka's published modified (Craig) Denavit-Hartenberg table and joint limits
(Franka Control Interface documentation, "Robot and interface specifications"): for joint i the
link transform is ``Rot_x(alpha_{i-1}) Trans_x(a_{i-1}) Rot_z(theta_i) Trans_z(d_i)``, and the
flange sits ``d = 0.107 m`` beyond joint 7.

The IK never clips silently: :func:`solve_ik` iterates damped least squares, projecting each
iterate into the joint limits, with a null-space pull towards the middle of the joint ranges; it
returns an :class:`IKResult` whose ``ok`` is False (and ``reason`` says why) when the target is
not reached within tolerance, e.g. because it is out of reach or needs a joint past its limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vitreo.geometry.se3 import so3_log

FloatArray = NDArray[np.float64]

#: Modified DH parameters (a_{i-1} m, d_i m, alpha_{i-1} rad) of joints 1..7 and the flange.
DH_A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088, 0.0])
DH_D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0, 0.107])
DH_ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2, 0.0])

#: Joint position limits (rad), Franka datasheet.
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
#: Franka's "ready" configuration (rad).
Q_READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
N_JOINTS = 7


def _check_q(q: ArrayLike) -> FloatArray:
    q = np.asarray(q, dtype=float)
    if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q must be 7 finite joint angles (rad), got {q}")
    return q


def _dh(a: float, d: float, alpha: float, theta: float) -> FloatArray:
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -d * sa],
            [st * sa, ct * sa, ca, d * ca],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def joint_frames(q: ArrayLike) -> FloatArray:
    """Poses (8, 4, 4) in the base frame of joint frames 1..7 and of the flange."""
    q = _check_q(q)
    thetas = np.append(q, 0.0)
    T = np.eye(4)
    out = np.empty((8, 4, 4))
    for i in range(8):
        T = T @ _dh(DH_A[i], DH_D[i], DH_ALPHA[i], thetas[i])
        out[i] = T
    return out


def forward_kinematics(q: ArrayLike) -> FloatArray:
    """``T_base_flange`` (4, 4) of joint angles ``q`` (7,) rad."""
    return joint_frames(q)[-1]


def jacobian(q: ArrayLike) -> FloatArray:
    """Geometric Jacobian (6, 7) of the flange in the base frame: rows ``[v; omega]``, so that
    ``[v; omega] = J @ dq`` with ``v`` the flange-origin velocity (m/s) and ``omega`` (rad/s)."""
    frames = joint_frames(q)
    p_e = frames[-1][:3, 3]
    J = np.empty((6, N_JOINTS))
    for i in range(N_JOINTS):
        z = frames[i][:3, 2]
        J[:3, i] = np.cross(z, p_e - frames[i][:3, 3])
        J[3:, i] = z
    return J


def pose_error(T_current: FloatArray, T_target: FloatArray) -> FloatArray:
    """``[dp; dphi]`` (6,) base frame: position error (m) and rotation vector of
    ``R_target R_current^T`` (rad)."""
    dp = T_target[:3, 3] - T_current[:3, 3]
    dphi = so3_log(T_target[:3, :3] @ T_current[:3, :3].T)
    return np.concatenate([dp, dphi])


def within_limits(q: ArrayLike, tol: float = 0.0) -> bool:
    """True when every joint lies in ``[Q_MIN - tol, Q_MAX + tol]``."""
    q = _check_q(q)
    return bool(np.all(q >= Q_MIN - tol) and np.all(q <= Q_MAX + tol))


@dataclass(frozen=True)
class IKResult:
    """Outcome of :func:`solve_ik`.

    Attributes:
        q: (7,) final joint angles (inside the limits). When ``ok`` is False, this is the best
            iterate found and must not be commanded.
        ok: True when the target was reached within tolerance.
        position_error_m, rotation_error_rad: remaining errors at ``q``.
        iterations: iterations used.
        reason: empty when ok; else why not (unreachable, joints at their limits).
    """

    q: FloatArray
    ok: bool
    position_error_m: float
    rotation_error_rad: float
    iterations: int
    reason: str = ""


def solve_ik(
    T_target: ArrayLike,
    q_start: ArrayLike,
    *,
    damping: float = 0.01,
    max_iterations: int = 100,
    position_tol_m: float = 1e-6,
    rotation_tol_rad: float = 1e-5,
    null_space_gain: float = 0.05,
    max_joint_step_rad: float = 0.2,
) -> IKResult:
    """Damped-least-squares IK of the flange pose ``T_target`` (4, 4), from ``q_start`` (7,).

    Each iteration: ``dq = J^T (J J^T + damping^2 I)^-1 e + (I - J^+ J) k (q_mid - q)``, step
    limited to ``max_joint_step_rad``, then projected into the joint limits. Joints that end on a
    limit while the error remains are named in ``reason``.
    """
    T_target = np.asarray(T_target, dtype=float)
    if T_target.shape != (4, 4) or not np.all(np.isfinite(T_target)):
        raise ValueError("T_target must be a finite (4, 4) pose")
    q = np.clip(_check_q(q_start), Q_MIN, Q_MAX)
    q_mid = 0.5 * (Q_MIN + Q_MAX)
    lam2 = damping * damping
    e = pose_error(forward_kinematics(q), T_target)
    it = 0
    for it in range(1, max_iterations + 1):
        if np.linalg.norm(e[:3]) < position_tol_m and np.linalg.norm(e[3:]) < rotation_tol_rad:
            it -= 1
            break
        J = jacobian(q)
        JJt = J @ J.T
        dq = J.T @ np.linalg.solve(JJt + lam2 * np.eye(6), e)
        J_pinv = J.T @ np.linalg.inv(JJt + 1e-9 * np.eye(6))
        dq += (np.eye(N_JOINTS) - J_pinv @ J) @ (null_space_gain * (q_mid - q))
        step = np.max(np.abs(dq))
        if step > max_joint_step_rad:
            dq *= max_joint_step_rad / step
        q = np.clip(q + dq, Q_MIN, Q_MAX)
        e = pose_error(forward_kinematics(q), T_target)
    pos_err, rot_err = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
    ok = pos_err < position_tol_m * 10 and rot_err < rotation_tol_rad * 10
    reason = ""
    if not ok:
        at_limit = [
            f"joint {i + 1}"
            for i in range(N_JOINTS)
            if q[i] <= Q_MIN[i] + 1e-9 or q[i] >= Q_MAX[i] - 1e-9
        ]
        reason = (
            f"target not reached (position error {pos_err * 1e3:.3g} mm, rotation error "
            f"{rot_err:.3g} rad)"
            + (f"; at joint limit: {', '.join(at_limit)}" if at_limit else "; out of reach")
        )
    return IKResult(q, ok, pos_err, rot_err, it, reason)
