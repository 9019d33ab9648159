"""First-order system identification ``G(z) = b / (z - a)`` by least squares (paper 001, 2.3).

Around each node of the reference path the visual-servo loop is approximately linear and
time-invariant: ``y(k+1) = a * y(k) + b * u(k)`` per feature, with ``y`` the (normalised) feature
error and ``u`` the feature increment commanded to the visual mapping model. The paper fits this
model on feature 1 of a 300-step step experiment under a proportional controller (gain 0.1) and
finds ``0.174452 / (z - 0.9310876)``.

Closed-loop data under a pure proportional law are collinear (``u = -lambda * y``), so ``a`` and
``b`` are not separately identifiable from them; the step experiment of vitreo therefore adds a
small, seeded excitation to ``u`` (see ``vitreo.experiments.ibvs_sysid``) and this module reports
the condition number of the regression so that an unidentifiable data set is an error, not a
silently wrong answer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FirstOrderModel:
    """Per-feature discrete first-order models ``y(k+1) = a y(k) + b u(k)``.

    Attributes:
        a: (F,) poles.
        b: (F,) input gains.
        residual_rms: (F,) root-mean-square one-step prediction error of the fit.
        condition: (F,) condition number of each least-squares regression matrix.
    """

    a: FloatArray
    b: FloatArray
    residual_rms: FloatArray
    condition: FloatArray

    def predict(self, y0: ArrayLike, u: ArrayLike) -> FloatArray:
        """Simulate from ``y0`` (F,) under inputs ``u`` (T, F); returns ``y`` (T + 1, F)."""
        return simulate_first_order(self.a, self.b, y0, u)


def simulate_first_order(a: ArrayLike, b: ArrayLike, y0: ArrayLike, u: ArrayLike) -> FloatArray:
    """``y(k+1) = a y(k) + b u(k)``, elementwise per feature.

    Args:
        a, b: scalars or (F,) arrays.
        y0: (F,) or scalar initial output.
        u: (T, F) or (T,) inputs.

    Returns:
        (T + 1, F) outputs, ``y[0] = y0``.
    """
    U = np.asarray(u, dtype=float)
    if U.ndim == 1:
        U = U[:, None]
    y = np.empty((U.shape[0] + 1, U.shape[1]))
    y[0] = np.broadcast_to(np.asarray(y0, dtype=float), (U.shape[1],))
    a_ = np.broadcast_to(np.asarray(a, dtype=float), (U.shape[1],))
    b_ = np.broadcast_to(np.asarray(b, dtype=float), (U.shape[1],))
    for k in range(U.shape[0]):
        y[k + 1] = a_ * y[k] + b_ * U[k]
    return y


def fit_first_order(y: ArrayLike, u: ArrayLike, max_condition: float = 1e8) -> FirstOrderModel:
    """Least-squares fit of ``y(k+1) = a y(k) + b u(k)`` for each feature column.

    Args:
        y: (T + 1, F) or (T + 1,) outputs.
        u: (T, F) or (T,) inputs, ``u[k]`` applied between ``y[k]`` and ``y[k+1]``.
        max_condition: regressions worse conditioned than this (collinear ``y`` and ``u``, e.g.
            a pure proportional loop without excitation) raise ``ValueError``.

    Returns:
        The fitted :class:`FirstOrderModel`.
    """
    Y = np.asarray(y, dtype=float)
    U = np.asarray(u, dtype=float)
    if Y.ndim == 1:
        Y = Y[:, None]
    if U.ndim == 1:
        U = U[:, None]
    if Y.shape[0] != U.shape[0] + 1 or Y.shape[1] != U.shape[1]:
        raise ValueError(f"y must be (T+1, F) and u (T, F); got y {Y.shape}, u {U.shape}")
    if U.shape[0] < 2:
        raise ValueError(f"need at least 2 steps to fit a first-order model, got {U.shape[0]}")
    if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(U))):
        raise ValueError("system identification data contain NaN or inf")
    n_features = Y.shape[1]
    a = np.empty(n_features)
    b = np.empty(n_features)
    rms = np.empty(n_features)
    cond = np.empty(n_features)
    for f in range(n_features):
        A = np.column_stack([Y[:-1, f], U[:, f]])
        cond[f] = np.linalg.cond(A) if np.any(A) else np.inf
        if not np.isfinite(cond[f]) or cond[f] > max_condition:
            raise ValueError(
                f"feature {f}: regression is ill-conditioned (condition {cond[f]:.3g} > "
                f"{max_condition:.3g}); the input needs excitation independent of the output"
            )
        (a[f], b[f]), *_ = np.linalg.lstsq(A, Y[1:, f], rcond=None)
        rms[f] = float(np.sqrt(np.mean((A @ np.array([a[f], b[f]]) - Y[1:, f]) ** 2)))
    return FirstOrderModel(a=a, b=b, residual_rms=rms, condition=cond)
