"""EPnP: the O(n) non-iterative Perspective-n-Point solution of Lepetit, Moreno-Noguer and Fua
(IJCV 81, 2009), the initialisation of the microscope registration (paper 000, Sec. II-D, ref. 20).

Our own NumPy implementation, following the paper and the structure of OpenCV's ``epnp.cpp``:

1. four control points: the centroid of the robot-side points and the centroid plus each
   principal axis scaled by its RMS extent;
2. barycentric coordinates ``alpha`` (N, 4) of every point w.r.t. the control points;
3. the (2N, 12) system ``M x = 0`` in normalised image coordinates (``K^-1 [u, v, 1]``), whose
   kernel (the four eigenvectors of ``M^T M`` with the smallest eigenvalues) spans the camera-frame
   control points;
4. the kernel weights ``beta`` from the six inter-control-point distances, by the three linearised
   approximations (kernel dimension 1, 2, 3), each refined by Gauss-Newton on the distance
   constraints;
5. ``R, t`` by absolute orientation (SVD) between the robot-side and camera-side points; the
   candidate with the smallest reprojection error wins.

Why our own rather than OpenCV's: it runs on the normalised rays, so it has no fixed pixel
tolerances, and it is a pure function we can test piece by piece; OpenCV's EPnP is the independent
check in the tests. Its inputs are validated by the caller (:mod:`vitreo.estimation.registration`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from vitreo.camera import PinholeCamera

FloatArray = NDArray[np.float64]

#: Index pairs of the control points whose distances constrain the kernel weights.
_PAIRS = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
_PA = np.array([a for a, _ in _PAIRS])
_PB = np.array([b for _, b in _PAIRS])
#: Columns of L (order B11 B12 B22 B13 B23 B33 B14 B24 B34 B44) used by each approximation.
_APPROX_COLUMNS = {1: [0, 1, 3, 6], 2: [0, 1, 2], 3: [0, 1, 2, 3, 4]}


def _padded_systems() -> tuple[NDArray[np.int_], NDArray[np.int_], FloatArray, NDArray[np.int_]]:
    """Index arrays that gather the three approximations' normal equations into one (3, 5, 5).

    They index a 12 x 12 matrix ``P`` holding ``L^T L`` in ``[:10, :10]``, a 1 at ``[10, 10]``
    and a 0 at ``[11, 11]``: a system with m < 5 unknowns is padded with identity rows and
    columns, so one batched solve gives all three solutions (the padding unknowns are 0).
    Returns row index (3, 5, 5), column index (3, 5, 5), mask of the real diagonal (3, 5, 5)
    and the right-hand-side index (3, 5) into ``[L^T rho, 0]``.
    """
    rows = np.full((3, 5, 5), 11)
    cols = np.full((3, 5, 5), 11)
    real = np.zeros((3, 5, 5))
    rhs = np.full((3, 5), 10)
    for s, c in enumerate(_APPROX_COLUMNS.values()):
        m = len(c)
        for i in range(5):
            rows[s, i, i] = cols[s, i, i] = 10  # padding diagonal -> 1
        for i in range(m):
            rhs[s, i] = c[i]
            real[s, i, i] = 1.0
            for j in range(m):
                rows[s, i, j], cols[s, i, j] = c[i], c[j]
    return rows, cols, real, rhs


_PAD_I, _PAD_J, _PAD_REAL, _PAD_RHS = _padded_systems()
_RIDGE4 = 1e-18 * np.eye(4)


def control_points(p_world: FloatArray) -> FloatArray:
    """(4, 3) control points: centroid, then centroid + sqrt(eigenvalue / N) * principal axis."""
    return _control_frame(p_world)[0]


def barycentric(p_world: FloatArray, ctrl: FloatArray) -> FloatArray:
    """(N, 4) weights ``alpha`` with ``p = alpha @ ctrl`` and each row summing to 1."""
    C = (ctrl[1:] - ctrl[0]).T  # (3, 3), columns c_i - c_0
    a123 = np.linalg.solve(C, (p_world - ctrl[0]).T).T
    return np.column_stack([1.0 - a123.sum(axis=1), a123])


def _control_frame(p_world: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Control points (4, 3) and barycentric weights (N, 4), largest principal axis first.

    The axes ``c_j - c_0 = k_j e_j`` are orthogonal, so the barycentric weights need no solve:
    ``alpha_j = e_j . (p - c_0) / k_j`` (equal to :func:`barycentric`, tested).
    """
    n = len(p_world)
    c0 = p_world.sum(axis=0) * (1.0 / n)
    d = p_world - c0
    evals, evecs = np.linalg.eigh(d.T @ d)  # ascending
    E = evecs[:, ::-1]
    k = np.sqrt(np.maximum(evals[::-1], 1e-300) / n)
    ctrl = np.empty((4, 3))
    ctrl[0] = c0
    ctrl[1:] = c0 + (E * k).T
    alpha = np.empty((n, 4))
    alpha[:, 1:] = (d @ E) / k
    alpha[:, 0] = 1.0 - alpha[:, 1:].sum(axis=1)
    return ctrl, alpha


def _kernel(alpha: FloatArray, xy_n: FloatArray) -> FloatArray:
    """(4, 12) kernel basis of M, smallest eigenvalue first."""
    n = len(alpha)
    M = np.zeros((2 * n, 12))
    M[0::2, 0::3] = alpha
    M[0::2, 2::3] = -alpha * xy_n[:, :1]
    M[1::2, 1::3] = alpha
    M[1::2, 2::3] = -alpha * xy_n[:, 1:]
    _, vecs = np.linalg.eigh(M.T @ M)
    return vecs[:, :4].T


#: (row, column) kernel-vector index pairs of the ten L columns B11 B12 B22 B13 B23 B33 B14 ...
_BI = np.array([0, 0, 1, 0, 1, 2, 0, 1, 2, 3])
_BJ = np.array([0, 1, 1, 2, 2, 2, 3, 3, 3, 3])
_BFACTOR = np.where(_BI == _BJ, 1.0, 2.0)


def _l_6x10(kernel: FloatArray) -> FloatArray:
    """(6, 10) matrix with ``L @ b10 = squared control-point distances`` for the kernel weights."""
    v = kernel.reshape(4, 4, 3)  # (kernel vector, control point, xyz)
    dv = v[:, _PA] - v[:, _PB]  # (4, 6, 3)
    dot = (dv[_BI] * dv[_BJ]).sum(axis=2)  # (10, 6)
    return (dot * _BFACTOR[:, None]).T


def _approx_betas(L: FloatArray, rho: FloatArray) -> FloatArray:
    """(3, 4) linearised kernel weights for kernel dimensions 1, 2, 3 (Lepetit et al., Sec. 3.3).

    Each solves ``L[:, cols] b = rho`` in least squares (normal equations with a tiny ridge) for
    the products of the weights, then reads the weights off those products as OpenCV does.
    """
    P = np.zeros((12, 12))
    P[:10, :10] = L.T @ L
    P[10, 10] = 1.0
    q = np.zeros(11)
    q[:10] = L.T @ rho
    A = P[_PAD_I, _PAD_J]  # (3, 5, 5): the three normal-equation systems, identity-padded
    A += (1e-14 * float(np.trace(P[:10, :10]))) * _PAD_REAL
    sol = np.linalg.solve(A, q[_PAD_RHS][..., None])[..., 0].tolist()
    out = np.zeros((3, 4))
    # dim 1: [B11, B12, B13, B14]
    b = sol[0]
    s = math.sqrt(abs(b[0]))
    if s > 0:
        sign = -1.0 if b[0] < 0 else 1.0
        out[0] = [s, sign * b[1] / s, sign * b[2] / s, sign * b[3] / s]
    # dim 2 and 3: [B11, B12, B22, (B13, B23)]
    for row, b in ((1, sol[1]), (2, sol[2])):
        if b[0] < 0:
            b0 = math.sqrt(-b[0])
            b1 = math.sqrt(-b[2]) if b[2] < 0 else 0.0
        else:
            b0 = math.sqrt(b[0])
            b1 = math.sqrt(b[2]) if b[2] > 0 else 0.0
        if b[1] < 0:
            b0 = -b0
        out[row, 0], out[row, 1] = b0, b1
        if row == 2 and b0 != 0.0:
            out[row, 2] = b[3] / b0
    return out


def _b10(b: FloatArray) -> FloatArray:
    """(..., 10) products ``[b0 b0, b0 b1, b1 b1, b0 b2, b1 b2, b2 b2, b0 b3, ...]`` of (..., 4)."""
    return b[..., _BI] * b[..., _BJ]


#: d(b10)/d(beta): ``_DB10[col, k, m]`` is the coefficient of beta_m in d(b10[col])/d(beta_k).
_DB10 = np.zeros((10, 4, 4))
_DB10[np.arange(10), _BI, _BJ] += 1.0
_DB10[np.arange(10), _BJ, _BI] += 1.0


def _gauss_newton_betas(
    L: FloatArray, rho: FloatArray, betas: FloatArray, iterations: int = 5
) -> FloatArray:
    """Refine kernel weights on the six distance constraints ``L b10(beta) = rho``.

    ``betas`` is (C, 4): C candidates refined at once (batched normal equations).
    """
    b = betas.copy()
    C = len(b)
    # d(L b10)/d(beta_k) at row p = sum_m G[m, p, k] beta_m
    G = np.tensordot(_DB10, L, axes=([0], [1])).transpose(1, 2, 0).reshape(4, 24)
    ridge = _RIDGE4
    for _ in range(iterations):
        A = (b @ G).reshape(C, 6, 4)
        e = rho - _b10(b) @ L.T  # (C, 6)
        At = A.transpose(0, 2, 1)
        step = np.linalg.solve(At @ A + ridge, At @ e[..., None])[..., 0]
        b = b + step
        if np.abs(step).max() <= 1e-8 * np.abs(b).max():
            break
    return b


def absolute_orientation(p_world: FloatArray, p_cam: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``R, t`` minimising ``sum |p_cam - (R p_world + t)|^2`` (SVD, proper rotation)."""
    cw, cc = p_world.mean(axis=0), p_cam.mean(axis=0)
    U, _, Vt = np.linalg.svd((p_cam - cc).T @ (p_world - cw))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return R, cc - R @ cw


def solve_epnp(p_world: FloatArray, uv: FloatArray, camera: PinholeCamera) -> FloatArray:
    """``T_cam_world`` (4, 4) from N >= 4 non-coplanar correspondences, by EPnP.

    Args:
        p_world: (N, 3) points (m) in the world (robot) frame.
        uv: (N, 2) their pixels.
        camera: intrinsics.

    The candidate (kernel dimension 1, 2 or 3) with the smallest RMS reprojection error on the
    normalised image plane is returned; its sign is chosen so that the points lie in front.
    """
    Ki = camera.K_inv
    xy_n = uv @ Ki[:2, :2].T + Ki[:2, 2]
    ctrl, alpha = _control_frame(p_world)
    kernel = _kernel(alpha, xy_n)
    L = _l_6x10(kernel)
    rho = ((ctrl[_PA] - ctrl[_PB]) ** 2).sum(axis=1)
    betas = _gauss_newton_betas(L, rho, _approx_betas(L, rho))
    p_cam = np.matmul(alpha, (betas @ kernel).reshape(3, 4, 3))  # (3 candidates, N, 3)
    p_cam *= np.sign(p_cam[:, :, 2].sum(axis=1))[:, None, None]
    # absolute orientation for the three candidates at once
    cw = ctrl[0]
    cc = p_cam.sum(axis=1) * (1.0 / len(p_world))  # (3, 3)
    U, _, Vt = np.linalg.svd((p_cam - cc[:, None, :]).transpose(0, 2, 1) @ (p_world - cw))
    flip = np.linalg.det(U @ Vt) < 0
    U[flip, :, 2] *= -1.0
    R = U @ Vt
    t = cc - R @ cw
    q = p_world @ R.transpose(0, 2, 1) + t[:, None, :]
    z = q[:, :, 2]
    front = (z > 0).all(axis=1)
    d = q[:, :, :2] / np.where(z > 0, z, 1.0)[:, :, None] - xy_n
    err = np.where(front, (d * d).sum(axis=(1, 2)), np.inf)
    c = int(np.argmin(err))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R[c], t[c]
    return T
