"""A simulated OmSR with real motion error: perturbed kinematics over simulated joint drives.

The controller's model uses the nominal :class:`~vitreo.kinematics.omsr.OmsrGeometry`; this plant
uses values drawn once from a seeded generator around it. Motion-error sources, each a physical
parameter with a documented default (:class:`MotionErrorModel`):

- link-length tolerances on l4, l5, l7, l11 and the angle alpha of the eq. (7) linkage;
- joint zero offsets (homing accuracy) of the push rod, Phi and R;
- RCM offsets: the tool shaft misses the mechanism's RCM point sideways, and the tool length
  (the R zero) differs from nominal;
- gear backlash: each drive's actual dead band is its nominal one times a drawn factor
  (:mod:`vitreo.sim.omsr_drives`);
- structural compliance: a tip force (N, robot frame; the tissue force) deflects the tip through
  a compliance matrix given in the tool frame.

Time advances only through :meth:`OmsrRobot.step` (one drive period); the tool pose at any past
time of the last second is available (:meth:`OmsrRobot.tool_state`) so that microscopes with
latency can look back at the instant they exposed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from vitreo.config import StrictModel
from vitreo.devices.protocols import ToolState
from vitreo.kinematics.omsr import OmsrGeometry, OmsrKinematics
from vitreo.kinematics.omsr_model import tool_axes
from vitreo.sim.omsr_drives import DriveParams, JointDrives, default_drive_params

FloatArray = NDArray[np.float64]


class MotionErrorModel(StrictModel):
    """Tolerances (1-sigma unless stated) from which a plant's actual errors are drawn.

    Defaults: machining tolerances of a few micrometres on the linkage, homing to an index pulse
    (a few encoder counts), a tool mounted to +-10 um, gear dead bands within +-20 % of their
    specification, and a stiff frame (compliance 20 um/N sideways, 5 um/N along the shaft).
    How they set the open-loop error of Sec. III-B is in ``docs/omsr.md``.
    """

    link_length_sigma_m: float = Field(3e-6, ge=0.0, le=1e-3)
    alpha_sigma_rad: float = Field(0.1e-3, ge=0.0, le=0.1)
    rod_zero_sigma_m: float = Field(2e-6, ge=0.0, le=1e-3)
    phi_zero_sigma_rad: float = Field(20e-6, ge=0.0, le=0.1)
    tool_length_sigma_m: float = Field(10e-6, ge=0.0, le=1e-3)
    shaft_offset_sigma_m: float = Field(10e-6, ge=0.0, le=1e-3)
    backlash_spread: float = Field(0.2, ge=0.0, lt=1.0, description="uniform +- fraction")
    backlash_scale: float = Field(1.0, ge=0.0, le=10.0, description="x the nominal dead bands")
    compliance_lateral_m_per_N: float = Field(20e-6, ge=0.0, le=1e-2)
    compliance_axial_m_per_N: float = Field(5e-6, ge=0.0, le=1e-2)


@dataclass(frozen=True)
class PlantErrors:
    """The actual errors of one simulated robot (drawn by :meth:`draw`)."""

    geometry: OmsrGeometry
    rod_zero_m: float
    phi_zero_rad: float
    tool_length_m: float
    shaft_offset_m: tuple[float, float]
    backlash: tuple[float, ...]
    compliance_tool: FloatArray

    @staticmethod
    def draw(
        nominal: OmsrGeometry,
        model: MotionErrorModel,
        drives: Sequence[DriveParams],
        rng: np.random.Generator,
    ) -> PlantErrors:
        """Perturbed geometry and offsets around ``nominal`` from ``rng``."""
        s = model.link_length_sigma_m
        geometry = nominal.model_copy(
            update={
                "l4_m": nominal.l4_m + rng.normal(0.0, s),
                "l5_m": nominal.l5_m + rng.normal(0.0, s),
                "l7_m": nominal.l7_m + rng.normal(0.0, s),
                "l11_m": nominal.l11_m + rng.normal(0.0, s),
                "alpha_rad": nominal.alpha_rad + rng.normal(0.0, model.alpha_sigma_rad),
            }
        )
        spread = model.backlash_spread
        scale = model.backlash_scale
        backlash = tuple(p.backlash * scale * (1.0 + rng.uniform(-spread, spread)) for p in drives)
        return PlantErrors(
            geometry=geometry,
            rod_zero_m=float(rng.normal(0.0, model.rod_zero_sigma_m)),
            phi_zero_rad=float(rng.normal(0.0, model.phi_zero_sigma_rad)),
            tool_length_m=float(rng.normal(0.0, model.tool_length_sigma_m)),
            shaft_offset_m=(
                float(rng.normal(0.0, model.shaft_offset_sigma_m)),
                float(rng.normal(0.0, model.shaft_offset_sigma_m)),
            ),
            backlash=backlash,
            compliance_tool=np.diag(
                [
                    model.compliance_lateral_m_per_N,
                    model.compliance_lateral_m_per_N,
                    model.compliance_axial_m_per_N,
                ]
            ),
        )

    @staticmethod
    def none(nominal: OmsrGeometry, drives: Sequence[DriveParams]) -> PlantErrors:
        """A perfect robot (nominal geometry, no offsets, no backlash, rigid)."""
        return PlantErrors(
            nominal, 0.0, 0.0, 0.0, (0.0, 0.0), (0.0,) * len(drives), np.zeros((3, 3))
        )


class OmsrRobot:
    """The simulated OmSR: five :class:`JointDrives` (actuated [dl_d, Phi, R, Theta, gamma]) and
    the true kinematics with its errors.

    Args:
        errors: the plant's actual errors (:meth:`PlantErrors.draw` or :meth:`PlantErrors.none`).
        q0_actuated: initial actuated position (5,) in m / rad (motor-side coordinates).
        drives: drive parameters (default :func:`default_drive_params`).
        dt: drive period (s), default 1 ms (the paper's 1 kHz joint communication).
        record_encoders: keep the encoder readings of the last :attr:`HISTORY_S` seconds too, for
            :meth:`measured_jp_at` (what a lab logs with timestamps to match camera frames).
    """

    HISTORY_S = 1.0

    def __init__(
        self,
        errors: PlantErrors,
        q0_actuated: Sequence[float],
        drives: Sequence[DriveParams] | None = None,
        dt: float = 1e-3,
        record_encoders: bool = False,
    ) -> None:
        params = list(drives) if drives is not None else default_drive_params()
        self._record_encoders = record_encoders
        self._enc_hist: list[tuple[float, ...]] | None = None
        self.errors = errors
        self.kinematics = OmsrKinematics(errors.geometry, "exact")
        self.drives = JointDrives(params, q0_actuated, backlash=errors.backlash, dt=dt)
        self.dt = dt
        self._force = (0.0, 0.0, 0.0)
        self._loaded = False
        self._C = errors.compliance_tool.tolist()
        self._n_hist = round(self.HISTORY_S / dt) + 1
        self.reset(q0_actuated)

    def reset(self, q0_actuated: Sequence[float]) -> None:
        """Drives at rest at ``q0_actuated``; time 0; no external force; history cleared."""
        self.drives.reset(q0_actuated)
        self.t_s = 0.0
        self._k = 0
        self._force = (0.0, 0.0, 0.0)
        self._loaded = False
        load = self.drives.load_jp
        self._hist: list[tuple[float, ...]] = [tuple(load)] * self._n_hist
        if self._record_encoders:
            self._enc_hist = [tuple(self.drives.measured_jp)] * self._n_hist

    # ------------------------------------------------------------------ CRTK-style interface
    def servo_jp(self, setpoint: Sequence[float]) -> None:
        """Actuated position setpoints (5,) [dl_d, Phi, R, Theta, gamma] (m / rad)."""
        self.drives.servo_jp(setpoint)

    @property
    def measured_jp(self) -> list[float]:
        """Encoder readings (5,), actuated coordinates (m / rad)."""
        return self.drives.measured_jp

    @property
    def measured_jv(self) -> list[float]:
        return self.drives.measured_jv

    def apply_external_force(self, f_robot_N: Sequence[float]) -> None:
        """External force on the tip (3,) N in the robot frame (the tissue's reaction); it deflects
        the tip through the structural compliance until changed."""
        if type(f_robot_N) is tuple and len(f_robot_N) == 3:
            fx, fy, fz = float(f_robot_N[0]), float(f_robot_N[1]), float(f_robot_N[2])
        else:
            fx, fy, fz = np.asarray(f_robot_N, dtype=float).reshape(3).tolist()
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
            raise ValueError(f"external force must be finite, got {[fx, fy, fz]}")
        self._force = (fx, fy, fz)
        self._loaded = fx != 0.0 or fy != 0.0 or fz != 0.0

    def step(self) -> None:
        """Advance one drive period."""
        drives = self.drives
        k = self._k + 1
        self._k = k
        self.t_s = k * self.dt
        n = self._n_hist
        if drives.at_rest():
            # at rest the drives' update is the identity and the load does not move: the
            # previous history entry (the same tuple) is reused
            self._hist[k % n] = self._hist[(k - 1) % n]
            if self._enc_hist is not None:
                self._enc_hist[k % n] = self._enc_hist[(k - 1) % n]
        else:
            drives.step()
            self._hist[k % n] = drives.load_tuple()
            if self._enc_hist is not None:
                self._enc_hist[k % n] = tuple(drives.measured_jp)

    def advance_at_rest(self, n: int) -> None:
        """Exactly ``n`` calls of :meth:`step` while every drive is at rest on an unchanged
        setpoint (the drives' update is then the identity), in one call."""
        if not self.drives.at_rest():
            raise RuntimeError("advance_at_rest needs every drive at rest")
        load = self.drives.load_tuple()
        enc = tuple(self.drives.measured_jp)
        for _ in range(n):
            self._k += 1
            self._hist[self._k % self._n_hist] = load
            if self._enc_hist is not None:
                self._enc_hist[self._k % self._n_hist] = enc
        self.t_s = self._k * self.dt

    def measured_jp_at(self, t_s: float) -> list[float]:
        """The encoder readings (5,) at a past time ``t_s`` (nearest drive tick; clamped to the
        last :attr:`HISTORY_S` seconds and to now); needs ``record_encoders``."""
        if self._enc_hist is None:
            raise RuntimeError("measured_jp_at needs OmsrRobot(..., record_encoders=True)")
        k = round(t_s / self.dt)
        k = min(max(k, self._k - self._n_hist + 1, 0), self._k)
        return list(self._enc_hist[k % self._n_hist])

    # ------------------------------------------------------------------ ground truth
    def true_joints(self, load: Sequence[float] | None = None) -> tuple[float, float, float, float]:
        """True [Psi, Phi, R, Theta] of the output side (after backlash and zero offsets)."""
        ld = self.drives.load_tuple() if load is None else load
        e = self.errors
        psi = self.kinematics.psi_from_rod(ld[0] + e.rod_zero_m)
        return psi, ld[1] + e.phi_zero_rad, ld[2] + e.tool_length_m, ld[3]

    def _pose_from_load(
        self, load: Sequence[float]
    ) -> tuple[Sequence[float], Sequence[float], tuple[float, float, float], tuple[float, ...]]:
        """Tool axes x, y, z and tip position (robot frame, m) for output positions ``load``,
        with the structural deflection ``R C R^T f`` of the external force; plain floats."""
        psi, phi, r, theta = self.true_joints(load)
        x, y, z = self.kinematics.forward3(psi, phi, r)
        ax, bx = tool_axes(x, y, z, theta)
        n = math.sqrt(x * x + y * y + z * z)
        zx, zy, zz = -x / n, -y / n, -z / n
        ox, oy = self.errors.shaft_offset_m
        px = x + ox * ax[0] + oy * bx[0]
        py = y + ox * ax[1] + oy * bx[1]
        pz = z + ox * ax[2] + oy * bx[2]
        if self._loaded:
            fx, fy, fz = self._force
            # force in the tool frame (R^T f), through the compliance, back (R ...)
            g0 = ax[0] * fx + ax[1] * fy + ax[2] * fz
            g1 = bx[0] * fx + bx[1] * fy + bx[2] * fz
            g2 = zx * fx + zy * fy + zz * fz
            C = self._C
            h0 = C[0][0] * g0 + C[0][1] * g1 + C[0][2] * g2
            h1 = C[1][0] * g0 + C[1][1] * g1 + C[1][2] * g2
            h2 = C[2][0] * g0 + C[2][1] * g1 + C[2][2] * g2
            px += ax[0] * h0 + bx[0] * h1 + zx * h2
            py += ax[1] * h0 + bx[1] * h1 + zy * h2
            pz += ax[2] * h0 + bx[2] * h1 + zz * h2
        return ax, bx, (zx, zy, zz), (px, py, pz)

    def _tool_from_load(self, load: Sequence[float]) -> ToolState:
        ax, bx, az, p = self._pose_from_load(load)
        T = np.array(
            [
                [ax[0], bx[0], az[0], p[0]],
                [ax[1], bx[1], az[1], p[1]],
                [ax[2], bx[2], az[2], p[2]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        return ToolState(T, float(load[4]))

    def true_tip_xyz(self) -> tuple[float, ...]:
        """The true tip position now (m, robot frame) as floats: ``true_tip()`` without the pose."""
        return self._pose_from_load(self.drives.load_tuple())[3]

    def true_jaw_rad(self) -> float:
        """The true jaw opening now (rad)."""
        return self.drives.load_tuple()[4]

    def true_tool_state(self) -> ToolState:
        """The tool's true pose now (ground truth)."""
        return self._tool_from_load(self.drives.load_tuple())

    def true_tip(self) -> FloatArray:
        """(3,) true tip position now (m, robot frame)."""
        return self.true_tool_state().p_tip

    def tool_state(self, t_s: float) -> ToolState:
        """The true tool pose at a past time ``t_s`` (nearest drive tick; clamped to the last
        :attr:`HISTORY_S` seconds and to now). This is what a microscope exposes."""
        k = round(t_s / self.dt)
        k = min(max(k, self._k - self._n_hist + 1, 0), self._k)
        return self._tool_from_load(self._hist[k % self._n_hist])

    def tip_at(self, t_s: float) -> tuple[float, ...]:
        """The true tip position (m, robot frame) at a past time ``t_s``, as
        ``tool_state(t_s).p_tip`` (the same floats) without building the pose."""
        k = round(t_s / self.dt)
        k = min(max(k, self._k - self._n_hist + 1, 0), self._k)
        return self._pose_from_load(self._hist[k % self._n_hist])[3]

    def at_rest(self) -> bool:
        return self.drives.at_rest()

    def joint_limits(self) -> list[tuple[float, float]]:
        return [p.limits for p in self.drives.params]
