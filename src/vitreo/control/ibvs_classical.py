"""The calibrated peer: classical image-based visual servoing on the 14 iris features.

Done the way ViSP's ``vpServo`` or Corke's ``IBVS`` would do it for features without a textbook
interaction matrix:

* the interaction matrix ``L = ds/dxi`` (14, 6) is *estimated numerically from the scene model*
  (:func:`numerical_interaction_matrix`, central differences of a calibrated feature model under
  needle-tip-frame twists ``xi = [rho, phi]``, ``T <- T exp(xi^)``), at each desired pose of the
  reference path (ViSP's ``DESIRED`` interaction matrix) — the peer is *calibrated*: it knows the
  camera intrinsics, the hand-eye mounting and the eye model;
* the control law is ``v = -lambda(|e|) L^+ e`` with ``e = W (s - s*)``, ``L`` likewise scaled by
  ``W = diag(1 / feature_scale)`` (feature normalisation: each feature divided by its spread along
  the reference path, so the conic's ``c2`` does not drown the tilt angle), and ViSP's adaptive gain
  ``lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf`` (``vpAdaptiveGain``);
* the desired features step through the reference-path nodes: the target moves to the next node
  once ``|e|`` is below ``switch_error``, the last node is held.

Safety: the output twist is bounded (``max_speed_m_s``, ``max_rate_rad_s``, scaled as a whole so
its direction is kept); invalid, NaN or stale measurements (older than ``max_age_s``) give a zero
twist (hold), counted in ``held_steps``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field

from vitreo.config import StrictModel
from vitreo.geometry.se3 import se3_exp
from vitreo.sensing.iris import FeatureMeasurement

FloatArray = NDArray[np.float64]

#: A batched calibrated feature model: (N, 4, 4) tip poses -> ((N, 14) features, (N,) valid).
FeatureModel = Callable[[FloatArray], tuple[FloatArray, NDArray[np.bool_]]]


def numerical_interaction_matrix(
    feature_model: FeatureModel, T_world_tip: ArrayLike, step: float = 1e-4
) -> FloatArray:
    """``L[i, j] = d s_i / d xi_j`` (14, 6) at ``T_world_tip`` (4, 4) by central differences of
    ``s(T exp(xi^))``; ``step`` is in m for ``rho`` and rad for ``phi``."""
    T = np.asarray(T_world_tip, dtype=float)
    poses = []
    for j in range(6):
        for sign in (1.0, -1.0):
            xi = np.zeros(6)
            xi[j] = sign * step
            poses.append(T @ se3_exp(xi))
    values, valid = feature_model(np.stack(poses))
    if not np.all(valid):
        raise ValueError("feature model invalid near the pose: cannot estimate L there")
    plus, minus = values[0::2], values[1::2]
    return ((plus - minus) / (2 * step)).T


class ClassicalIBVSConfig(StrictModel):
    """Gains and bounds of the classical servo (units: 1/s for gains)."""

    gain_at_zero: float = Field(15.0, gt=0.0, le=50.0, description="lambda(0), 1/s")
    gain_at_infinity: float = Field(5.0, gt=0.0, le=50.0, description="lambda(inf), 1/s")
    gain_slope: float = Field(30.0, gt=0.0, le=1e4, description="lambda'(0), 1/s")
    switch_error: float = Field(0.5, gt=0.0, description="scaled |e| to go on to the next node")
    max_speed_m_s: float = Field(0.05, gt=0.0, le=0.5)
    max_rate_rad_s: float = Field(1.0, gt=0.0, le=5.0)
    max_age_s: float = Field(0.1, gt=0.0, description="older measurements are stale")


def adaptive_gain(config: ClassicalIBVSConfig, error_norm: float) -> float:
    """ViSP's adaptive gain (1/s) at error norm ``error_norm``."""
    l0, linf = config.gain_at_zero, config.gain_at_infinity
    if l0 == linf:
        return l0
    return (l0 - linf) * math.exp(-config.gain_slope * error_norm / (l0 - linf)) + linf


def bound_twist(twist: FloatArray, max_speed: float, max_rate: float) -> FloatArray:
    """Scale the twist ``[v, omega]`` (6,) down (as a whole) so that ``|v| <= max_speed`` and
    ``|omega| <= max_rate``."""
    scale = 1.0
    v, w = np.linalg.norm(twist[:3]), np.linalg.norm(twist[3:])
    if v > max_speed:
        scale = min(scale, max_speed / v)
    if w > max_rate:
        scale = min(scale, max_rate / w)
    return twist * scale


class ClassicalIBVS:
    """Classical IBVS through a sequence of desired feature vectors.

    Args:
        config: gains and bounds.
        targets: (M, 14) desired features of the reference-path nodes, start to final.
        interaction_matrices: (M, 14, 6) ``L`` at each node's desired pose.
        feature_scale: (14,) positive scale of each feature; errors and ``L`` are divided by it
            (feature normalisation, so that no feature dominates the least-squares solution).
            Default: ones.
        first_node: the node targeted after ``reset()`` (the one the needle starts near).
    """

    def __init__(
        self,
        config: ClassicalIBVSConfig,
        targets: ArrayLike,
        interaction_matrices: ArrayLike,
        feature_scale: ArrayLike | None = None,
        first_node: int = 0,
    ) -> None:
        self.config = config
        self.targets = np.asarray(targets, dtype=float)
        L = np.asarray(interaction_matrices, dtype=float)
        if self.targets.ndim != 2 or L.shape != (*self.targets.shape, 6):
            raise ValueError(
                f"targets (M, n) and interaction matrices (M, n, 6) disagree: "
                f"{self.targets.shape} vs {L.shape}"
            )
        if not (np.all(np.isfinite(self.targets)) and np.all(np.isfinite(L))):
            raise ValueError("targets and interaction matrices must be finite")
        n = self.targets.shape[1]
        scale = np.ones(n) if feature_scale is None else np.asarray(feature_scale, dtype=float)
        if scale.shape != (n,) or not np.all(scale > 0) or not np.all(np.isfinite(scale)):
            raise ValueError(f"feature_scale must be ({n},) positive finite values")
        self.feature_scale = scale
        if not 0 <= first_node < len(self.targets):
            raise ValueError(f"first_node must be in [0, {len(self.targets)}), got {first_node}")
        self.first_node = first_node
        self._L_pinv = np.linalg.pinv(L / scale[None, :, None])
        self.reset()

    def reset(self) -> None:
        self.node = self.first_node
        self.time_s = 0.0
        self.held_steps = 0
        self.last_error = np.full(self.targets.shape[1], np.nan)

    def step(self, dt: float, measurement: FeatureMeasurement) -> FloatArray:
        """Tip-frame twist ``[v (m/s), omega (rad/s)]`` (6,) for the next ``dt`` seconds."""
        if not dt > 0.0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.time_s += dt
        s = measurement.features.values
        stale = self.time_s - measurement.stamp_s > self.config.max_age_s + dt
        if not measurement.features.valid or not np.all(np.isfinite(s)) or stale:
            self.held_steps += 1
            return np.zeros(6)
        e = (s - self.targets[self.node]) / self.feature_scale
        while self.node < len(self.targets) - 1 and np.linalg.norm(e) < self.config.switch_error:
            self.node += 1
            e = (s - self.targets[self.node]) / self.feature_scale
        self.last_error = e
        lam = adaptive_gain(self.config, float(np.linalg.norm(e)))
        twist = -lam * (self._L_pinv[self.node] @ e)
        return bound_twist(twist, self.config.max_speed_m_s, self.config.max_rate_rad_s)
