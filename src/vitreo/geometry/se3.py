"""SO(3) and SE(3): exponential and logarithm maps, hat/vee, inverse, adjoint, left perturbation.

Conventions (see ``docs/conventions.md``):

* A twist is ``xi = [rho, phi]`` (shape (6,)): translation part ``rho`` first, rotation part ``phi``
  second, as in the paper 000, eq. (16). pytransform3d orders exponential coordinates the other way
  round (``[omega, v]``); the tests check both against each other.
* ``T_a_b`` (shape (4, 4)) maps a point from frame ``b`` into frame ``a``: ``p_a = T_a_b @ p_b``.
* The left perturbation ``T <- exp(delta_xi^) @ T`` is the update of the paper's LM (eq. 19).

Closed forms are written out here rather than calling scipy, because they sit inside 1 kHz
control ticks where a scipy ``Rotation`` object costs tens of microseconds.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

_SMALL_ANGLE = 1e-8


def _as_vector(x: ArrayLike, size: int, name: str) -> FloatArray:
    v = np.asarray(x, dtype=float)
    if v.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} contains non-finite values: {v}")
    return v


def _as_matrix(x: ArrayLike, shape: tuple[int, int], name: str) -> FloatArray:
    m = np.asarray(x, dtype=float)
    if m.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} contains non-finite values")
    return m


def hat3(w: ArrayLike) -> FloatArray:
    """Skew-symmetric matrix of a 3-vector: ``hat3(a) @ b == cross(a, b)``. (3,) -> (3, 3)."""
    x, y, z = np.asarray(w, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee3(W: ArrayLike) -> FloatArray:
    """Inverse of :func:`hat3`. (3, 3) -> (3,)."""
    W = np.asarray(W, dtype=float)
    return np.array([W[2, 1], W[0, 2], W[1, 0]])


def hat6(xi: ArrayLike) -> FloatArray:
    """The se(3) matrix ``xi^`` of a twist ``[rho, phi]``. (6,) -> (4, 4)."""
    xi = np.asarray(xi, dtype=float)
    M = np.zeros((4, 4))
    M[:3, :3] = hat3(xi[3:])
    M[:3, 3] = xi[:3]
    return M


def vee6(M: ArrayLike) -> FloatArray:
    """Inverse of :func:`hat6`. (4, 4) -> (6,) as ``[rho, phi]``."""
    M = np.asarray(M, dtype=float)
    return np.concatenate([M[:3, 3], vee3(M[:3, :3])])


def so3_exp(phi: ArrayLike) -> FloatArray:
    """Rotation matrix of the rotation vector ``phi`` (rad, axis * angle). (3,) -> (3, 3)."""
    phi = np.asarray(phi, dtype=float)
    theta = math.sqrt(float(phi @ phi))
    W = hat3(phi)
    if theta < _SMALL_ANGLE:
        return np.eye(3) + W + 0.5 * W @ W
    a = math.sin(theta) / theta
    b = (1.0 - math.cos(theta)) / (theta * theta)
    return np.eye(3) + a * W + b * (W @ W)


def so3_log(R: ArrayLike) -> FloatArray:
    """Rotation vector (rad) of a rotation matrix, angle in [0, pi]. (3, 3) -> (3,)."""
    R = np.asarray(R, dtype=float)
    cos_theta = max(-1.0, min(1.0, 0.5 * (np.trace(R) - 1.0)))
    theta = math.acos(cos_theta)
    if theta < 1e-6:
        # log(R) ~ vee(R - R^T) / 2 with a second-order correction.
        return vee3(R - R.T) * (0.5 + theta * theta / 12.0)
    if math.pi - theta < 1e-3:
        # Near pi the antisymmetric part vanishes; the symmetric part is (1 - cos) a a^T exactly.
        B = 0.5 * (R + R.T) - cos_theta * np.eye(3)
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / np.linalg.norm(B[:, k])
        # The sign comes from the (small) antisymmetric part, 2 sin(theta) a.
        if float(vee3(R - R.T) @ axis) < 0.0:
            axis = -axis
        return axis * theta
    return vee3(R - R.T) * (theta / (2.0 * math.sin(theta)))


def so3_left_jacobian(phi: ArrayLike) -> FloatArray:
    """Left Jacobian ``V`` of SO(3), so that ``exp([rho, phi]^)`` has translation ``V @ rho``."""
    phi = np.asarray(phi, dtype=float)
    theta = math.sqrt(float(phi @ phi))
    W = hat3(phi)
    if theta < 1e-5:
        return np.eye(3) + 0.5 * W + (W @ W) / 6.0
    t2 = theta * theta
    a = (1.0 - math.cos(theta)) / t2
    b = (theta - math.sin(theta)) / (t2 * theta)
    return np.eye(3) + a * W + b * (W @ W)


def so3_left_jacobian_inverse(phi: ArrayLike) -> FloatArray:
    """Inverse of :func:`so3_left_jacobian`."""
    phi = np.asarray(phi, dtype=float)
    theta = math.sqrt(float(phi @ phi))
    W = hat3(phi)
    if theta < 1e-5:
        return np.eye(3) - 0.5 * W + (W @ W) / 12.0
    half = 0.5 * theta
    c = (1.0 - half * math.cos(half) / math.sin(half)) / (theta * theta)
    return np.eye(3) - 0.5 * W + c * (W @ W)


def se3_exp(xi: ArrayLike) -> FloatArray:
    """Homogeneous transform ``exp(xi^)`` of a twist ``xi = [rho, phi]``. (6,) -> (4, 4)."""
    xi = np.asarray(xi, dtype=float)
    if xi.shape != (6,):
        raise ValueError(f"twist xi must have shape (6,), got {xi.shape}")
    T = np.eye(4)
    T[:3, :3] = so3_exp(xi[3:])
    T[:3, 3] = so3_left_jacobian(xi[3:]) @ xi[:3]
    return T


def se3_log(T: ArrayLike) -> FloatArray:
    """Twist ``[rho, phi]`` with ``exp(xi^) == T``. (4, 4) -> (6,)."""
    T = np.asarray(T, dtype=float)
    phi = so3_log(T[:3, :3])
    rho = so3_left_jacobian_inverse(phi) @ T[:3, 3]
    return np.concatenate([rho, phi])


def make_transform(R: ArrayLike, t: ArrayLike) -> FloatArray:
    """Homogeneous transform from a rotation (3, 3) and a translation (3,). -> (4, 4)."""
    T = np.eye(4)
    T[:3, :3] = _as_matrix(R, (3, 3), "R")
    T[:3, 3] = _as_vector(t, 3, "t")
    return T


def inverse(T: ArrayLike) -> FloatArray:
    """Inverse of a rigid transform: ``T_b_a`` from ``T_a_b``. (4, 4) -> (4, 4)."""
    T = np.asarray(T, dtype=float)
    R = T[:3, :3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ T[:3, 3]
    return Ti


def compose(*transforms: ArrayLike) -> FloatArray:
    """Product of transforms, left to right: ``compose(T_a_b, T_b_c) == T_a_c``."""
    if not transforms:
        return np.eye(4)
    out = np.asarray(transforms[0], dtype=float)
    for T in transforms[1:]:
        out = out @ np.asarray(T, dtype=float)
    return out


def transform_points(T_a_b: ArrayLike, p_b: ArrayLike) -> FloatArray:
    """Apply ``T_a_b`` to points: (4, 4), (N, 3) or (3,) -> same shape as ``p_b``."""
    T = np.asarray(T_a_b, dtype=float)
    p = np.asarray(p_b, dtype=float)
    return p @ T[:3, :3].T + T[:3, 3]


def left_perturb(T: ArrayLike, delta_xi: ArrayLike) -> FloatArray:
    """The left-perturbation update ``exp(delta_xi^) @ T`` (paper 000, eq. 19)."""
    return se3_exp(delta_xi) @ np.asarray(T, dtype=float)


def adjoint(T: ArrayLike) -> FloatArray:
    """Adjoint of ``T`` acting on twists ``[rho, phi]``: ``T exp(xi^) T^-1 = exp((Ad_T xi)^)``.

    Shape (4, 4) -> (6, 6); with translation first, ``Ad = [[R, t^ R], [0, R]]``.
    """
    T = np.asarray(T, dtype=float)
    R = T[:3, :3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[3:, 3:] = R
    A[:3, 3:] = hat3(T[:3, 3]) @ R
    return A


def orthonormalize(R: ArrayLike) -> FloatArray:
    """Nearest rotation matrix (Frobenius norm) to a nearly orthonormal 3x3 matrix, via SVD."""
    R = _as_matrix(R, (3, 3), "R")
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def rotation_angle(R: ArrayLike) -> float:
    """Angle (rad) of a rotation matrix, in [0, pi]."""
    R = np.asarray(R, dtype=float)
    return math.acos(max(-1.0, min(1.0, 0.5 * (np.trace(R) - 1.0))))


def rotation_distance(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Geodesic angle (rad) between two rotation matrices."""
    return rotation_angle(np.asarray(R_a, dtype=float).T @ np.asarray(R_b, dtype=float))


def is_rotation(R: ArrayLike, tol: float = 1e-6) -> bool:
    """True when ``R`` is orthonormal with determinant +1 within ``tol``."""
    R = np.asarray(R, dtype=float)
    return (
        R.shape == (3, 3)
        and bool(np.all(np.isfinite(R)))
        and bool(np.allclose(R.T @ R, np.eye(3), atol=tol))
        and abs(np.linalg.det(R) - 1.0) < tol
    )
