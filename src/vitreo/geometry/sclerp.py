"""Screw linear interpolation (ScLERP) of poses with unit dual quaternions.

Thin over pytransform3d (``dual_quaternion_from_transform``, ``dual_quaternion_sclerp``), which is
what paper 001 uses for its reference path (Sec. 2.1, 20 points between neighbouring nodes).
Quaternions in vitreo are scalar first, ``[w, x, y, z]``, as in pytransform3d.
"""

from __future__ import annotations

import numpy as np
import pytransform3d.transformations as pt
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def sclerp(T_start: ArrayLike, T_end: ArrayLike, s: float) -> FloatArray:
    """Pose a fraction ``s`` in [0, 1] of the screw motion from ``T_start`` to ``T_end``.

    Shapes (4, 4), (4, 4) -> (4, 4). ``s`` outside [0, 1] raises ``ValueError``.
    """
    if not 0.0 <= s <= 1.0 or not np.isfinite(s):
        raise ValueError(f"sclerp fraction s must lie in [0, 1], got {s}")
    dq_a = pt.dual_quaternion_from_transform(np.asarray(T_start, dtype=float))
    dq_b = pt.dual_quaternion_from_transform(np.asarray(T_end, dtype=float))
    # Take the shorter way round: q and -q are the same rotation.
    if float(np.dot(dq_a[:4], dq_b[:4])) < 0.0:
        dq_b = -dq_b
    return pt.transform_from_dual_quaternion(pt.dual_quaternion_sclerp(dq_a, dq_b, s))


def sample_sclerp_path(waypoints: ArrayLike, points_between: int = 20) -> FloatArray:
    """Densify a path through SE(3) waypoints with ScLERP.

    Args:
        waypoints: (M, 4, 4) poses, M >= 2.
        points_between: poses inserted strictly between each pair of neighbours (paper 001: 20).

    Returns:
        (K, 4, 4) poses with ``K = (M - 1) * (points_between + 1) + 1``; the waypoints are
        included, in order.
    """
    W = np.asarray(waypoints, dtype=float)
    if W.ndim != 3 or W.shape[1:] != (4, 4) or W.shape[0] < 2:
        raise ValueError(f"waypoints must have shape (M>=2, 4, 4), got {W.shape}")
    if points_between < 0:
        raise ValueError(f"points_between must be >= 0, got {points_between}")
    fractions = np.linspace(0.0, 1.0, points_between + 2)[:-1]
    out = [sclerp(W[i], W[i + 1], float(s)) for i in range(len(W) - 1) for s in fractions]
    out.append(W[-1].copy())
    return np.stack(out)


def quaternion_from_matrix(R: ArrayLike) -> FloatArray:
    """Unit quaternion ``[w, x, y, z]`` with ``w >= 0`` of a rotation matrix. (3, 3) -> (4,)."""
    import pytransform3d.rotations as pr

    q = pr.quaternion_from_matrix(np.asarray(R, dtype=float))
    return q if q[0] >= 0.0 else -q


def matrix_from_quaternion(q: ArrayLike) -> FloatArray:
    """Rotation matrix of a quaternion ``[w, x, y, z]`` (normalised first). (4,) -> (3, 3)."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion must be finite and non-zero, got {q}")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_angle(q_a: ArrayLike, q_b: ArrayLike) -> float:
    """Angle (rad, in [0, pi]) of the rotation between two unit quaternions."""
    a = np.asarray(q_a, dtype=float)
    b = np.asarray(q_b, dtype=float)
    d = abs(float(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return 2.0 * float(np.arccos(min(1.0, d)))
