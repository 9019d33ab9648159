"""Kinematics of the OmSR, the 5-DOF remote-centre-of-motion eye robot of paper 000 (Sec. II-A).

Joints ``Q = [Psi, Phi, R, Theta, gamma]``: Psi and Phi rotate the tool about the RCM point (the
robot-frame origin), R is the translation of the tool tip along the shaft (distance from the RCM),
Theta the roll of the forceps about its shaft and gamma the jaw opening. The actuated coordinates
are ``[dl_d, Phi, R, Theta, gamma]``: Psi is driven by a linear push rod whose elongation ``dl_d``
(m) maps to Psi through the four-bar linkage of eq. (7). Only Psi, Phi and R move the tip.

Forward kinematics, two forms (``form="exact"`` is the default):

- ``"exact"``: ``P = R [-cos Psi cos Phi, sin Phi, -sin Psi cos Phi]``. A true RCM mechanism keeps
  the tip at distance R from the RCM point (|P| = R), and this form does; it equals eq. (3) at
  Phi = 0.
- ``"printed"``: eq. (3) as printed, ``P = R [-cos Psi, sin Phi, -sin Psi cos Phi]``, for which
  ``|P| = R sqrt(1 + sin^2 Phi cos^2 Psi)`` (see ``shared/seeds/README.md``): R is then not the
  distance from the RCM. Eqs. (11)-(12) of the paper are this form's derivatives.

Departures from the paper, all checked numerically in ``tests/test_omsr_kinematics.py``:

- eqs. (8) and (10) are derivatives with respect to the push-rod elongation (chain rule through
  eq. 7), and ``sqrt(4 - beta^2)`` reads ``sqrt(4 - 4 beta^2)``:
  ``dPsi/d dl_d = -(dl_d + l11) / (l7 l12 sqrt(1 - beta^2))``;
- eq. (13) is replaced by ``dJ/dt = sum_i dJ/dq_i qdot_i``;
- eq. (7) yields an angle in ``[a, a + pi]`` with ``a = asin(l5 sin(alpha) / l12) > 0``, where
  ``sin Psi > 0`` and so ``p_z < 0``: the Sec. III-B workspace (``p_z`` in [10, 12] mm) is then out
  of reach. The figure that fixes the orientation of the linkage's reference line is in the
  authors' earlier paper, not in this one, so we add a mounting offset ``psi_offset_rad``
  (default pi) between the linkage angle of eq. (7) and the Psi of eq. (3).

Units: m and rad. Hot-path functions take and return plain floats (one call is a few microseconds
of CPython); array helpers wrap them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field, model_validator

from vitreo.config import StrictModel

FloatArray = NDArray[np.float64]
FkForm = Literal["exact", "printed"]

TWO_PI = 2.0 * math.pi


class KinematicsError(ValueError):
    """A pose or joint value outside the reachable set or at a singularity (message says which)."""


class OmsrGeometry(StrictModel):
    """Link lengths, mounting offset and joint limits of the OmSR (SI units).

    The link lengths of eq. (7) are not given in paper 000 (they come from the authors' earlier
    paper). The defaults are plausible for a bench-top RCM linkage a few centimetres in size and
    were chosen so that the whole Sec. III-B volume ({x, y} in [-3, 3] mm, z in [10, 12] mm, Psi in
    about [253, 287] deg) needs push-rod elongations of about 7.4-21 mm, inside a 25 mm stroke with
    margin on both ends (see ``docs/omsr.md``).
    """

    l4_m: float = Field(0.030, gt=0.0, le=1.0, description="link l4 (m)")
    l5_m: float = Field(0.015, gt=0.0, le=1.0, description="link l5 (m)")
    l7_m: float = Field(0.040, gt=0.0, le=1.0, description="link l7 (m)")
    l11_m: float = Field(0.050, gt=0.0, le=1.0, description="rod length at dl_d = 0 (m)")
    alpha_rad: float = Field(math.radians(60.0), gt=0.0, lt=math.pi, description="angle alpha")
    psi_offset_rad: float = Field(math.pi, ge=-TWO_PI, le=TWO_PI, description="eq.(7) -> Psi")
    rod_stroke_m: tuple[float, float] = (0.0, 0.025)
    phi_limits_rad: tuple[float, float] = (math.radians(-35.0), math.radians(35.0))
    r_limits_m: tuple[float, float] = (0.004, 0.020)
    theta_limits_rad: tuple[float, float] = (-math.pi, math.pi)
    gamma_limits_rad: tuple[float, float] = (0.0, math.radians(40.0))

    @model_validator(mode="after")
    def _check(self) -> OmsrGeometry:
        for name in ("rod_stroke_m", "phi_limits_rad", "r_limits_m"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name} = ({lo}, {hi}): lower limit must be below the upper")
        lo, hi = self.phi_limits_rad
        if lo <= -math.pi / 2 or hi >= math.pi / 2:
            raise ValueError(
                f"phi_limits_rad = {self.phi_limits_rad}: must lie inside (-90, 90) deg"
            )
        if self.r_limits_m[0] <= 0.0:
            raise ValueError(f"r_limits_m = {self.r_limits_m}: R must stay positive")
        return self


@dataclass(frozen=True, slots=True)
class IkSolution:
    """Result of :meth:`OmsrKinematics.inverse_clamped`.

    Attributes:
        q: (3,) [Psi, Phi, R] (rad, rad, m) inside the joint limits.
        rod_m: push-rod elongation dl_d for that Psi (m).
        clamped: True when the requested point was outside the limits and ``q`` was clamped.
    """

    q: FloatArray
    rod_m: float
    clamped: bool


class OmsrKinematics:
    """Closed-form kinematics of one OmSR geometry (immutable; all floats precomputed).

    Args:
        geometry: link lengths and limits (defaults: :class:`OmsrGeometry`).
        form: ``"exact"`` (|P| = R, default) or ``"printed"`` (eq. 3 as printed).
    """

    def __init__(self, geometry: OmsrGeometry | None = None, form: FkForm = "exact") -> None:
        g = geometry or OmsrGeometry()
        if form not in ("exact", "printed"):
            raise ValueError(f"form = {form!r}: must be 'exact' or 'printed'")
        self.geometry = g
        self.form: FkForm = form
        self._exact = form == "exact"
        self.l7 = g.l7_m
        self.l11 = g.l11_m
        self.l12 = math.sqrt(g.l4_m**2 + 2.0 * g.l4_m * g.l5_m * math.cos(g.alpha_rad) + g.l5_m**2)
        self.a = math.asin(g.l5_m * math.sin(g.alpha_rad) / self.l12)
        self.psi_offset = g.psi_offset_rad
        self._c = self.l12**2 + self.l7**2
        self._k = 2.0 * self.l7 * self.l12
        self.rod_min, self.rod_max = g.rod_stroke_m
        p0, p1 = self.psi_from_rod(self.rod_min), self.psi_from_rod(self.rod_max)
        self.psi_min, self.psi_max = min(p0, p1), max(p0, p1)
        self.phi_min, self.phi_max = g.phi_limits_rad
        self.r_min, self.r_max = g.r_limits_m

    # ------------------------------------------------------------------ linkage, eq. (7)
    def _beta(self, rod_m: float) -> float:
        s = rod_m + self.l11
        return (self._c - s * s) / self._k

    def psi_from_rod(self, rod_m: float) -> float:
        """Psi (rad) for push-rod elongation ``rod_m`` (m): eq. (7) plus the mounting offset.

        Raises KinematicsError when the linkage cannot close (|beta| >= 1).
        """
        beta = self._beta(rod_m)
        if not -1.0 < beta < 1.0 or not math.isfinite(beta):
            raise KinematicsError(f"rod_m = {rod_m}: linkage cannot close (beta = {beta})")
        return self.a + math.pi - math.acos(beta) + self.psi_offset

    def rod_from_psi(self, psi_rad: float) -> float:
        """Push-rod elongation dl_d (m) for Psi (rad): eq. (7) inverted. Raises KinematicsError."""
        acos_beta = self.a + math.pi + self.psi_offset - psi_rad
        acos_beta = (acos_beta + math.pi) % TWO_PI - math.pi  # wrap to (-pi, pi]
        if not 0.0 < acos_beta < math.pi:
            raise KinematicsError(f"psi_rad = {psi_rad}: not reachable by the linkage")
        s2 = self._c - self._k * math.cos(acos_beta)
        return math.sqrt(s2) - self.l11

    def dpsi_drod(self, rod_m: float) -> float:
        """dPsi/d dl_d (rad/m), corrected eqs. (8)-(10): -(dl_d + l11)/(l7 l12 sqrt(1 - beta^2))."""
        beta = self._beta(rod_m)
        if not -1.0 < beta < 1.0:
            raise KinematicsError(f"rod_m = {rod_m}: linkage singular (beta = {beta})")
        return -(rod_m + self.l11) / (self.l7 * self.l12 * math.sqrt(1.0 - beta * beta))

    def d2psi_drod2(self, rod_m: float) -> float:
        """d^2 Psi / d dl_d^2 (rad/m^2)."""
        s = rod_m + self.l11
        beta = self._beta(rod_m)
        if not -1.0 < beta < 1.0:
            raise KinematicsError(f"rod_m = {rod_m}: linkage singular (beta = {beta})")
        db = -s / (self.l7 * self.l12)
        d2b = -1.0 / (self.l7 * self.l12)
        w = 1.0 - beta * beta
        return d2b / math.sqrt(w) + db * db * beta / (w * math.sqrt(w))

    # ------------------------------------------------------------------ forward kinematics
    def forward3(self, psi: float, phi: float, r: float) -> tuple[float, float, float]:
        """Tip position (x, y, z) in m for [Psi, Phi, R] (floats; hot path)."""
        cps, sps, cph, sph = math.cos(psi), math.sin(psi), math.cos(phi), math.sin(phi)
        if self._exact:
            return (-r * cps * cph, r * sph, -r * sps * cph)
        return (-r * cps, r * sph, -r * sps * cph)

    def forward(self, q: ArrayLike) -> FloatArray:
        """(3,) tip position (m) for q = [Psi, Phi, R, ...] (extra joints ignored)."""
        qa = np.asarray(q, dtype=float)
        return np.array(self.forward3(float(qa[0]), float(qa[1]), float(qa[2])))

    def forward_actuated(self, a: ArrayLike) -> FloatArray:
        """(3,) tip position (m) for actuated [dl_d, Phi, R, ...]."""
        aa = np.asarray(a, dtype=float)
        return np.array(self.forward3(self.psi_from_rod(float(aa[0])), float(aa[1]), float(aa[2])))

    def tool_pose(self, q: ArrayLike) -> FloatArray:
        """(4, 4) T_robot_tool for Q = [Psi, Phi, R, Theta(, gamma)]: origin at the tip, +z along
        the shaft toward the RCM, +x in the jaw plane (rolled by Theta)."""
        qa = np.asarray(q, dtype=float)
        p = self.forward(qa)
        z = -p / np.linalg.norm(p)
        ref = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x0 = ref - z * (ref @ z)
        x0 /= np.linalg.norm(x0)
        y0 = np.cross(z, x0)
        th = float(qa[3]) if qa.size > 3 else 0.0
        x = math.cos(th) * x0 + math.sin(th) * y0
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, p
        return T

    # ------------------------------------------------------------------ inverse kinematics
    def _wrap_psi(self, psi: float) -> float:
        """The representative of psi (mod 2 pi) closest to the middle of the linkage's range."""
        mid = 0.5 * (self.psi_min + self.psi_max)
        return mid + ((psi - mid + math.pi) % TWO_PI - math.pi)

    def inverse3(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """[Psi, Phi, R] for a tip position (m), closed form, without limit checks (hot path).

        Raises KinematicsError at the singularities (the RCM point itself, cos Phi = 0).
        """
        if not math.isfinite(x + y + z):
            raise KinematicsError(f"p = ({x}, {y}, {z}): not a finite position")
        if self._exact:
            r = math.sqrt(x * x + y * y + z * z)
            if not r > 1e-9:
                raise KinematicsError(f"p = ({x}, {y}, {z}): the RCM point is singular")
            rho = math.sqrt(x * x + z * z)
            if not rho > 1e-9 * r:
                raise KinematicsError(f"p = ({x}, {y}, {z}): cos(Phi) = 0 is singular")
            phi = math.atan2(y, rho)
            psi = math.atan2(-z, -x)
        else:
            s = x * x + y * y + z * z
            disc = s * s - 4.0 * x * x * y * y
            r2 = 0.5 * (s + math.sqrt(max(disc, 0.0)))
            if not r2 > 1e-18:
                raise KinematicsError(f"p = ({x}, {y}, {z}): the RCM point is singular")
            r = math.sqrt(r2)
            sph = y / r
            cph = math.sqrt(max(1.0 - sph * sph, 0.0))
            if not cph > 1e-9:
                raise KinematicsError(f"p = ({x}, {y}, {z}): cos(Phi) = 0 is singular")
            phi = math.asin(sph)
            psi = math.atan2(-z / cph, -x)
        if not math.isfinite(psi + phi + r):
            raise KinematicsError(f"p = ({x}, {y}, {z}): not a finite position")
        return self._wrap_psi(psi), phi, r

    def within_limits(self, psi: float, phi: float, r: float) -> bool:
        """True when [Psi, Phi, R] respects the stroke and joint limits."""
        return (
            self.psi_min <= psi <= self.psi_max
            and self.phi_min <= phi <= self.phi_max
            and self.r_min <= r <= self.r_max
        )

    def inverse(self, p: ArrayLike) -> FloatArray:
        """(3,) [Psi, Phi, R] for tip position ``p`` (3,) m. KinematicsError outside the limits."""
        pa = np.asarray(p, dtype=float).reshape(3)
        psi, phi, r = self.inverse3(float(pa[0]), float(pa[1]), float(pa[2]))
        if not self.within_limits(psi, phi, r):
            raise KinematicsError(
                f"p = {pa.tolist()} m needs [Psi, Phi, R] = [{psi:.4f}, {phi:.4f}, {r:.5f}], "
                f"outside Psi [{self.psi_min:.4f}, {self.psi_max:.4f}], "
                f"Phi [{self.phi_min:.4f}, {self.phi_max:.4f}], R [{self.r_min}, {self.r_max}]"
            )
        return np.array([psi, phi, r])

    def inverse_actuated(self, p: ArrayLike) -> FloatArray:
        """(3,) [dl_d, Phi, R] for tip position ``p`` (m). KinematicsError outside the limits."""
        q = self.inverse(p)
        return np.array([self.rod_from_psi(float(q[0])), q[1], q[2]])

    def inverse_clamped(self, p: ArrayLike) -> IkSolution:
        """Like :meth:`inverse` but clamps into the limits and flags it (never raises for a finite,
        non-singular point; the singular RCM point and non-finite input still raise)."""
        pa = np.asarray(p, dtype=float).reshape(3)
        psi, phi, r = self.inverse3(float(pa[0]), float(pa[1]), float(pa[2]))
        cpsi = min(max(psi, self.psi_min), self.psi_max)
        cphi = min(max(phi, self.phi_min), self.phi_max)
        cr = min(max(r, self.r_min), self.r_max)
        clamped = (cpsi, cphi, cr) != (psi, phi, r)
        return IkSolution(np.array([cpsi, cphi, cr]), self.rod_from_psi(cpsi), clamped)

    # ------------------------------------------------------------------ differential kinematics
    def jacobian(self, q: ArrayLike) -> FloatArray:
        """(3, 3) dP/d[Psi, Phi, R] (eq. 6; exact or printed form)."""
        qa = np.asarray(q, dtype=float)
        psi, phi, r = float(qa[0]), float(qa[1]), float(qa[2])
        cps, sps, cph, sph = math.cos(psi), math.sin(psi), math.cos(phi), math.sin(phi)
        if self._exact:
            return np.array(
                [
                    [r * sps * cph, r * cps * sph, -cps * cph],
                    [0.0, r * cph, sph],
                    [-r * cps * cph, r * sps * sph, -sps * cph],
                ]
            )
        return np.array(
            [
                [r * sps, 0.0, -cps],
                [0.0, r * cph, sph],
                [-r * cps * cph, r * sps * sph, -sps * cph],
            ]
        )

    def jacobian_derivatives(self, q: ArrayLike) -> FloatArray:
        """(3, 3, 3) H with H[:, :, i] = dJ/dq_i, q = [Psi, Phi, R]."""
        qa = np.asarray(q, dtype=float)
        psi, phi, r = float(qa[0]), float(qa[1]), float(qa[2])
        cps, sps, cph, sph = math.cos(psi), math.sin(psi), math.cos(phi), math.sin(phi)
        H = np.zeros((3, 3, 3))
        if self._exact:
            # P = r [-cps cph, sph, -sps cph]
            H[:, :, 0] = [
                [r * cps * cph, -r * sps * sph, sps * cph],
                [0.0, 0.0, 0.0],
                [r * sps * cph, r * cps * sph, -cps * cph],
            ]
            H[:, :, 1] = [
                [-r * sps * sph, r * cps * cph, cps * sph],
                [0.0, -r * sph, cph],
                [r * cps * sph, r * sps * cph, sps * sph],
            ]
            H[:, :, 2] = [
                [sps * cph, cps * sph, 0.0],
                [0.0, cph, 0.0],
                [-cps * cph, sps * sph, 0.0],
            ]
        else:
            # P = r [-cps, sph, -sps cph]
            H[:, :, 0] = [
                [r * cps, 0.0, sps],
                [0.0, 0.0, 0.0],
                [r * sps * cph, r * cps * sph, -cps * cph],
            ]
            H[:, :, 1] = [
                [0.0, 0.0, 0.0],
                [0.0, -r * sph, cph],
                [r * cps * sph, r * sps * cph, sps * sph],
            ]
            H[:, :, 2] = [
                [sps, 0.0, 0.0],
                [0.0, cph, 0.0],
                [-cps * cph, sps * sph, 0.0],
            ]
        return H

    def jacobian_dot(self, q: ArrayLike, qdot: ArrayLike) -> FloatArray:
        """(3, 3) dJ/dt = sum_i dJ/dq_i qdot_i (the usable form of eq. 13)."""
        return self.jacobian_derivatives(q) @ np.asarray(qdot, dtype=float)[:3]

    def jacobian_actuated(self, a: ArrayLike) -> FloatArray:
        """(3, 3) dP/d[dl_d, Phi, R] at actuated coordinates ``a``."""
        aa = np.asarray(a, dtype=float)
        rod = float(aa[0])
        J = self.jacobian([self.psi_from_rod(rod), aa[1], aa[2]])
        J[:, 0] *= self.dpsi_drod(rod)
        return J

    def jacobian_actuated_dot(self, a: ArrayLike, adot: ArrayLike) -> FloatArray:
        """(3, 3) d/dt of :meth:`jacobian_actuated` for actuated rates ``adot``."""
        aa = np.asarray(a, dtype=float)
        ad = np.asarray(adot, dtype=float)
        rod = float(aa[0])
        g1, g2 = self.dpsi_drod(rod), self.d2psi_drod2(rod)
        q = np.array([self.psi_from_rod(rod), aa[1], aa[2]])
        qdot = np.array([g1 * ad[0], ad[1], ad[2]])
        J = self.jacobian(q)
        Jd = self.jacobian_dot(q, qdot)
        Jd[:, 0] = Jd[:, 0] * g1 + J[:, 0] * g2 * ad[0]
        return Jd

    def joint_acceleration(
        self, q: ArrayLike, qdot: ArrayLike, p_ddot: ArrayLike, min_sigma: float = 1e-6
    ) -> FloatArray:
        """(3,) [Psi, Phi, R] accelerations for a Cartesian tip acceleration (eq. 5):
        ``qdd = J^-1 (p_ddot - dJ/dt qdot)``.

        Raises KinematicsError when the smallest singular value of J is below ``min_sigma`` (near a
        singularity J^-1 would amplify without bound).
        """
        J = self.jacobian(q)
        sigma = np.linalg.svd(J, compute_uv=False)
        if not sigma[-1] >= min_sigma:
            raise KinematicsError(f"q = {np.asarray(q)[:3].tolist()}: J is singular ({sigma[-1]})")
        rhs = np.asarray(p_ddot, dtype=float) - self.jacobian_dot(q, qdot) @ np.asarray(qdot)[:3]
        return np.linalg.solve(J, rhs)
