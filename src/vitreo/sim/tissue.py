"""Eye phantom on the F/T sensor (paper 000, Fig. 2(c)): fundus, ILM membrane, needle puncture.

Everything is in the robot frame, SI units. :meth:`EyePhantom.step` takes the tool tip position and
the forceps jaw opening each tick and returns the force the tissue exerts on the tool (N); this is
the ground truth fed to the sensor models and used to count threshold violations.

Models (parameters and literature in docs/compliance.md):

- **Fundus**: the inner surface of a sphere (radius 12 mm) centred at ``eye_center_m``. With the
  indentation ``d = |p - c| - R`` (> 0 in contact) and the outward normal ``n``, the normal force is
  exponential-stiffening (a soft retina, ~20 kPa, over the stiff sclera, ~MPa)::

      f_el = F0 (exp(d / d0) - 1),   k(d) = (f_el + F0) / d0,   f_n = max(0, f_el + tau k(d) d')

  (a Kelvin-Voigt damper with relaxation time ``tau`` scaled by the local stiffness), plus a
  regularised Coulomb friction ``mu f_n tanh(|v_t| / v0)`` against the tangential velocity.
- **ILM membrane** (forceps): adhered at ``flap_site``; grasped when the jaws close within
  ``grasp_radius`` of the flap edge while touching the surface. The grasped flap is an elastic strip
  of axial stiffness ``EA / (L0 + s)`` (s: peeled length) anchored at the peel front; its tension
  pulls the tip toward the front. Tension above the local peel force ``F_peel(s) (1 + s' / v_c)``
  (a seeded, spatially varying adhesion, rate-dependent) advances the front; tension above
  ``tear_force`` tears the membrane (tension drops to 0). Opening the jaws releases it.
- **Needle** (needle tool): inside ``puncture_radius`` of ``puncture_site`` the surface is the
  fundus until the normal force exceeds ``puncture_force``; then the needle is in: friction
  ``F_fr tanh(d' / v0)`` along the normal, a lateral spring holding it at the entry point, and the
  deeper layer (sclera) as the same exponential law beyond ``layer_thickness``.
"""

from __future__ import annotations

import math
from enum import StrEnum

import numpy as np
from pydantic import Field

from vitreo.config import StrictModel

Vec3 = tuple[float, float, float]


class MembraneState(StrEnum):
    ADHERED = "adhered"
    GRASPED = "grasped"
    TORN = "torn"
    RELEASED = "released"
    DETACHED = "detached"


class TissueConfig(StrictModel):
    """Parameters of the eye phantom (SI units). See docs/compliance.md for their sources."""

    eye_center_m: tuple[float, float, float] = (0.0, 0.0, 0.004)
    fundus_radius_m: float = Field(0.012, gt=0.0)
    contact_F0_N: float = Field(0.004, gt=0.0, description="exponential-law force scale")
    contact_d0_m: float = Field(80e-6, gt=0.0, description="exponential-law length scale")
    relaxation_time_s: float = Field(0.005, ge=0.0, description="Kelvin-Voigt tau")
    friction_coefficient: float = Field(0.1, ge=0.0)
    friction_speed_m_per_s: float = Field(5e-4, gt=0.0, description="tanh regularisation v0")
    # ILM membrane
    flap_direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    grasp_radius_m: float = Field(3e-4, gt=0.0)
    grasp_max_gap_m: float = Field(5e-5, ge=0.0, description="tip within this of the surface")
    jaw_closed_rad: float = Field(0.05, ge=0.0)
    jaw_open_rad: float = Field(0.2, gt=0.0)
    membrane_EA_N: float = Field(0.05, gt=0.0, description="E t w of the ILM strip (N)")
    membrane_initial_length_m: float = Field(2.5e-4, gt=0.0)
    peel_force_N: float = Field(0.012, gt=0.0)
    peel_force_variation: float = Field(0.3, ge=0.0, lt=1.0)
    peel_rate_scale_m_per_s: float = Field(2e-3, gt=0.0, description="v_c of the rate term")
    tear_force_N: float = Field(0.035, gt=0.0)
    membrane_length_m: float = Field(4e-3, gt=0.0, description="fully peeled beyond this")
    # needle insertion
    puncture_direction: tuple[float, float, float] = (0.05, 0.0, 1.0)
    puncture_radius_m: float = Field(3e-4, gt=0.0)
    puncture_force_N: float = Field(0.020, gt=0.0)
    layer_thickness_m: float = Field(2.5e-4, gt=0.0)
    needle_friction_N: float = Field(0.002, ge=0.0)
    needle_lateral_stiffness_N_per_m: float = Field(200.0, ge=0.0)


def _unit(v: tuple[float, float, float]) -> Vec3:
    n = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    if not n > 0:
        raise ValueError(f"direction {v} has zero length")
    return (v[0] / n, v[1] / n, v[2] / n)


class EyePhantom:
    """The eye phantom's tissue: ``step(dt, p_tip, jaw_rad, tool) -> force on the tool (N)``.

    Args:
        config: tissue parameters.
        rng: seeds the spatial variation of the membrane's adhesion (one draw at construction).
    """

    def __init__(self, config: TissueConfig | None = None, rng: np.random.Generator | None = None):
        self.config = c = config if config is not None else TissueConfig()
        rng = rng if rng is not None else np.random.default_rng(0)
        self._c = c.eye_center_m
        R = c.fundus_radius_m
        fd = _unit(c.flap_direction)
        pd = _unit(c.puncture_direction)
        cx, cy, cz = self._c
        self.flap_site: Vec3 = (cx + R * fd[0], cy + R * fd[1], cz + R * fd[2])
        self.puncture_site: Vec3 = (cx + R * pd[0], cy + R * pd[1], cz + R * pd[2])
        # adhesion profile: F_peel(s) = F_peel (1 + a * xi(s)), xi in [-1, 1], 3 random harmonics
        self._waves = [
            (
                float(rng.uniform(0.3, 1.0)),
                float(rng.uniform(1.5e3, 6e3)),
                float(rng.uniform(0, 6.3)),
            )
            for _ in range(3)
        ]
        wsum = sum(w[0] for w in self._waves)
        self._waves = [(a / wsum, k, ph) for a, k, ph in self._waves]
        self.reset()

    def reset(self) -> None:
        self.membrane = MembraneState.ADHERED
        self.peeled_m = 0.0
        self.tension_N = 0.0
        self.punctured = False
        self.max_tension_N = 0.0
        self._entry: Vec3 = self.puncture_site
        self._prev_d: float | None = None
        self._prev_p: Vec3 | None = None
        self._prev_jaw = 1.0
        self._jaw_was_open = False
        self.last_force: Vec3 = (0.0, 0.0, 0.0)

    def indentation(self, p: Vec3) -> float:
        """d = |p - c| - R (m): > 0 when the tip presses into the fundus."""
        c = self._c
        return (
            math.sqrt((p[0] - c[0]) ** 2 + (p[1] - c[1]) ** 2 + (p[2] - c[2]) ** 2)
            - self.config.fundus_radius_m
        )

    def local_peel_force(self, s: float) -> float:
        """F_peel(s) (N) at peeled length s (m), before the rate term."""
        xi = 0.0
        for a, k, ph in self._waves:
            xi += a * math.sin(k * s + ph)
        return self.config.peel_force_N * (1.0 + self.config.peel_force_variation * xi)

    def elastic_normal_force(self, d: float) -> float:
        """Static normal force (N) of the fundus at indentation d (m): F0 (exp(d/d0) - 1)."""
        c = self.config
        if d <= 0.0:
            return 0.0
        return c.contact_F0_N * (math.exp(d / c.contact_d0_m) - 1.0)

    def step(self, dt: float, p: Vec3, jaw_rad: float = 0.0, tool: str = "forceps") -> Vec3:
        """Force (N) the tissue exerts on the tool whose tip is at ``p`` (m), robot frame."""
        c = self.config
        cx, cy, cz = self._c
        rx, ry, rz = p[0] - cx, p[1] - cy, p[2] - cz
        r = math.sqrt(rx * rx + ry * ry + rz * rz)
        if not r > 0.0:
            raise ValueError("tool tip at the eye centre: no surface normal")
        nx, ny, nz = rx / r, ry / r, rz / r
        d = r - c.fundus_radius_m
        dd = 0.0 if self._prev_d is None else (d - self._prev_d) / dt
        if self._prev_p is None:
            vx = vy = vz = 0.0
        else:
            q = self._prev_p
            vx, vy, vz = (p[0] - q[0]) / dt, (p[1] - q[1]) / dt, (p[2] - q[2]) / dt
        self._prev_d = d
        self._prev_p = (p[0], p[1], p[2])
        fx = fy = fz = 0.0
        F0 = c.contact_F0_N
        d0 = c.contact_d0_m

        at_puncture = False
        if tool == "needle":
            s = self.puncture_site
            lx, ly, lz = p[0] - s[0], p[1] - s[1], p[2] - s[2]
            ln = lx * nx + ly * ny + lz * nz
            lat2 = lx * lx + ly * ly + lz * lz - ln * ln
            at_puncture = self.punctured or lat2 <= c.puncture_radius_m**2

        if at_puncture and self.punctured:
            fn = 0.0
            if d > 0.0:
                fn = c.needle_friction_N * math.tanh(dd / c.friction_speed_m_per_s)
                dl = d - c.layer_thickness_m
                if dl > 0.0:
                    el = F0 * (math.exp(dl / d0) - 1.0)
                    fn += max(0.0, el + c.relaxation_time_s * (el + F0) / d0 * dd)
                e = self._entry
                ex, ey, ez = p[0] - e[0], p[1] - e[1], p[2] - e[2]
                en = ex * nx + ey * ny + ez * nz
                kl = c.needle_lateral_stiffness_N_per_m
                fx -= kl * (ex - en * nx)
                fy -= kl * (ey - en * ny)
                fz -= kl * (ez - en * nz)
            fx -= fn * nx
            fy -= fn * ny
            fz -= fn * nz
        elif d > 0.0:
            el = F0 * (math.exp(d / d0) - 1.0)
            fn = el + c.relaxation_time_s * (el + F0) / d0 * dd
            if fn < 0.0:
                fn = 0.0
            if at_puncture and fn > c.puncture_force_N:
                self.punctured = True
                self._entry = (p[0], p[1], p[2])
                fn = c.needle_friction_N
            fx -= fn * nx
            fy -= fn * ny
            fz -= fn * nz
            vn = vx * nx + vy * ny + vz * nz
            tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
            vt = math.sqrt(tx * tx + ty * ty + tz * tz)
            if vt > 0.0 and c.friction_coefficient > 0.0:
                ft = c.friction_coefficient * fn * math.tanh(vt / c.friction_speed_m_per_s) / vt
                fx -= ft * tx
                fy -= ft * ty
                fz -= ft * tz

        if tool == "forceps":
            mx, my, mz = self._membrane(dt, p, d, jaw_rad)
            fx += mx
            fy += my
            fz += mz
        self.last_force = (fx, fy, fz)
        return self.last_force

    def _membrane(self, dt: float, p: Vec3, d: float, jaw: float) -> Vec3:
        c = self.config
        if jaw >= c.jaw_open_rad:
            self._jaw_was_open = True
        state = self.membrane
        if state is MembraneState.ADHERED:
            s = self.flap_site
            near = (p[0] - s[0]) ** 2 + (p[1] - s[1]) ** 2 + (
                p[2] - s[2]
            ) ** 2 <= c.grasp_radius_m**2
            if self._jaw_was_open and jaw <= c.jaw_closed_rad and near and d >= -c.grasp_max_gap_m:
                self.membrane = MembraneState.GRASPED
                self._front = (s[0], s[1], s[2])
                self._grip = (p[0], p[1], p[2])
            return (0.0, 0.0, 0.0)
        if state is not MembraneState.GRASPED:
            self.tension_N = 0.0
            return (0.0, 0.0, 0.0)
        if jaw >= c.jaw_open_rad:
            self.membrane = MembraneState.RELEASED
            self.tension_N = 0.0
            return (0.0, 0.0, 0.0)
        # strip from the front to the tip; its rest length grows with the peeled length
        f = self._front
        ux, uy, uz = p[0] - f[0], p[1] - f[1], p[2] - f[2]
        L = math.sqrt(ux * ux + uy * uy + uz * uz)
        g = self._grip
        L_rest = math.sqrt((g[0] - f[0]) ** 2 + (g[1] - f[1]) ** 2 + (g[2] - f[2]) ** 2)
        L_rest += self.peeled_m
        k = c.membrane_EA_N / (c.membrane_initial_length_m + self.peeled_m)
        ten = k * (L - L_rest)
        if ten < 0.0:
            ten = 0.0
        f_peel = self.local_peel_force(self.peeled_m)
        if ten > f_peel:
            # the front advances by ds so that the remaining tension equals the rate-dependent
            # peel force: k (L - L_rest - ds) = f_peel (1 + ds / (dt v_c))
            ds = (ten - f_peel) / (k + f_peel / (dt * c.peel_rate_scale_m_per_s))
            ten = ten - k * ds
            if ten > c.tear_force_N:
                self.membrane = MembraneState.TORN
                self.tension_N = 0.0
                return (0.0, 0.0, 0.0)
            self.peeled_m += ds
            if self.peeled_m >= c.membrane_length_m:
                self.membrane = MembraneState.DETACHED
                self.tension_N = 0.0
                return (0.0, 0.0, 0.0)
        self.tension_N = ten
        if ten > self.max_tension_N:
            self.max_tension_N = ten
        if L <= 0.0:
            return (0.0, 0.0, 0.0)
        s = -ten / L
        return (s * ux, s * uy, s * uz)
