"""Simulated OmSR joint drives: per joint a cascaded PID (position -> speed -> torque, paper 000
Fig. 2(b)) at 1 kHz over a motor + gear + load model.

Each joint is modelled in its own joint units ``u`` (m for the push rod dl_d and the insertion R,
rad for Phi, Theta, gamma), referred through the gear:

- motor side: inertia ``inertia`` (kg or kg m^2 referred to the joint), viscous friction, Coulomb
  friction with stiction, driven by ``force_per_amp * i`` (N/A or N m/A referred to the joint);
- current loop: faster than the 1 kHz tick, modelled as a first-order lag ``current_tau_s`` with
  the current limit ``current_limit_A``;
- speed loop: PI on the filtered encoder speed, output the current command (with anti-windup);
- position loop: P on the encoder position, output the speed setpoint, clamped at
  ``velocity_limit``;
- encoder on the motor shaft (as on the OmSR, Sec. II-B), quantised to ``encoder_resolution``;
- gear backlash: the load (output) follows the motor only after it has crossed a dead band of
  width ``backlash``; the encoder cannot see it.

The loop gains are derived from the requested bandwidths (speed loop ``velocity_bandwidth_hz``,
position loop ``position_bandwidth_hz``) and the inertia, as ros2_control derives damping from
mass and stiffness. Everything is plain Python floats on preallocated lists: one 1 kHz step of a
moving drive is a couple of microseconds of CPython, and a drive at rest on its setpoint (the
exact fixed point of its update) is skipped, which changes no result.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pydantic import Field

from vitreo.config import StrictModel
from vitreo.sim import omsr_drives_kernel as kernel


class DriveParams(StrictModel):
    """One joint drive (units: ``u`` = m for linear joints, rad for rotary ones)."""

    name: str
    inertia: float = Field(gt=0.0, description="referred inertia (kg or kg m^2)")
    force_per_amp: float = Field(gt=0.0, description="referred torque constant (N/A or N m/A)")
    current_limit_A: float = Field(gt=0.0)
    current_tau_s: float = Field(2e-4, gt=0.0, le=0.01)
    viscous: float = Field(ge=0.0, description="viscous friction (N s/u)")
    coulomb: float = Field(ge=0.0, description="Coulomb friction (N or N m)")
    encoder_resolution: float = Field(gt=0.0, description="one encoder count (u)")
    velocity_limit: float = Field(gt=0.0, description="speed limit (u/s)")
    velocity_bandwidth_hz: float = Field(40.0, gt=0.0, le=200.0)
    position_bandwidth_hz: float = Field(8.0, gt=0.0, le=50.0)
    velocity_filter_hz: float = Field(150.0, gt=0.0, le=500.0)
    backlash: float = Field(ge=0.0, description="gear dead band (u), full width")
    limits: tuple[float, float] = Field(description="travel limits (u)")


def default_drive_params() -> list[DriveParams]:
    """Plausible drives of a bench-top RCM eye robot, actuated order [dl_d, Phi, R, Theta, gamma].

    The backlash values are the nominal, specified dead bands (the plant draws its actual values
    around them); they and the encoder resolutions are the physical parameters that set the
    open-loop error of the Sec. III-B experiment (``docs/omsr.md`` says how).
    """
    return [
        DriveParams(
            name="dl_d", inertia=0.4, force_per_amp=60.0, current_limit_A=2.0, viscous=20.0,
            coulomb=0.02, encoder_resolution=0.1e-6, velocity_limit=0.02, backlash=10e-6,
            limits=(0.0, 0.025),
        ),
        DriveParams(
            name="Phi", inertia=2e-4, force_per_amp=0.3, current_limit_A=2.0, viscous=2e-3,
            coulomb=2e-4, encoder_resolution=2 * math.pi / (4096 * 4 * 100), velocity_limit=1.0,
            backlash=0.35e-3, limits=(math.radians(-35.0), math.radians(35.0)),
        ),
        DriveParams(
            name="R", inertia=0.3, force_per_amp=60.0, current_limit_A=2.0, viscous=20.0,
            coulomb=0.02, encoder_resolution=0.1e-6, velocity_limit=0.02, backlash=30e-6,
            limits=(0.004, 0.020),
        ),
        DriveParams(
            name="Theta", inertia=5e-5, force_per_amp=0.05, current_limit_A=1.0, viscous=1e-3,
            coulomb=5e-4, encoder_resolution=2 * math.pi / (4096 * 4 * 20), velocity_limit=3.0,
            backlash=1e-3, limits=(-math.pi, math.pi),
        ),
        DriveParams(
            name="gamma", inertia=2e-5, force_per_amp=0.05, current_limit_A=1.0, viscous=1e-3,
            coulomb=5e-4, encoder_resolution=2 * math.pi / (4096 * 4 * 20), velocity_limit=2.0,
            backlash=1e-3, limits=(0.0, math.radians(40.0)),
        ),
    ]  # fmt: skip


class ReferenceJointDrives:
    """A bank of simulated joint drives stepped together at ``dt`` (default 1 ms), in plain Python.

    The pure-Python reference of the compiled :class:`JointDrives` (same API, same results bit for
    bit; ``tests/test_omsr_drives.py`` compares them on random setpoint sequences).

    CRTK signals: :meth:`servo_jp` sets the position setpoints, :attr:`measured_jp` /
    :attr:`measured_jv` are what the encoders report (motor side); :attr:`load_jp` is the true
    output position after the backlash (simulation only, for the plant's forward kinematics).

    Args:
        params: one :class:`DriveParams` per joint.
        backlash: actual dead band per joint (defaults to the nominal ``params[i].backlash``).
        q0: initial joint positions (u); the drive starts at rest there with the load centred in
            its dead band.
        dt: control period (s).
    """

    def __init__(
        self,
        params: Sequence[DriveParams],
        q0: Sequence[float],
        *,
        backlash: Sequence[float] | None = None,
        dt: float = 1e-3,
    ) -> None:
        if len(q0) != len(params):
            raise ValueError(f"q0 has {len(q0)} entries for {len(params)} drives")
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.params = list(params)
        self.dt = dt
        n = len(params)
        self.n = n
        bl = [p.backlash for p in params] if backlash is None else list(backlash)
        if len(bl) != n or any(not b >= 0 for b in bl):
            raise ValueError(f"backlash must be {n} values >= 0, got {bl}")
        self._half_bl = [0.5 * b for b in bl]
        # precomputed discrete-time coefficients
        self._res = [p.encoder_resolution for p in params]
        self._kp = [2 * math.pi * p.position_bandwidth_hz for p in params]
        wv = [2 * math.pi * p.velocity_bandwidth_hz for p in params]
        self._kv = [p.inertia * w / p.force_per_amp for p, w in zip(params, wv, strict=True)]
        self._ki_dt = [kv * w / 4.0 * dt for kv, w in zip(self._kv, wv, strict=True)]
        self._imax = [p.current_limit_A for p in params]
        self._vmax = [p.velocity_limit for p in params]
        self._cur_a = [1.0 - math.exp(-dt / p.current_tau_s) for p in params]
        self._vf_a = [1.0 - math.exp(-dt * 2 * math.pi * p.velocity_filter_hz) for p in params]
        self._acc_dt = [dt / p.inertia for p in params]
        self._visc = [p.viscous / p.inertia * dt for p in params]
        self._coul = [p.coulomb for p in params]
        self._kt = [p.force_per_amp for p in params]
        self.reset(q0)

    def reset(self, q0: Sequence[float]) -> None:
        """Put every drive at rest at ``q0`` (u), setpoints there, load centred in its dead band."""
        if len(q0) != self.n or not all(math.isfinite(float(x)) for x in q0):
            raise ValueError(f"q0 must be {self.n} finite values, got {list(q0)}")
        res = self._res
        self._xm = [float(x) for x in q0]
        self._vm = [0.0] * self.n
        self._load = [float(x) for x in q0]
        self._enc = [round(x / r) * r for x, r in zip(self._xm, res, strict=True)]
        self._vest = [0.0] * self.n
        self._integ = [0.0] * self.n
        self._cur = [0.0] * self.n
        self._sp = list(self._enc)
        self._rest = [True] * self.n

    # ------------------------------------------------------------------ CRTK signals
    def servo_jp(self, setpoint: Sequence[float]) -> None:
        """New position setpoints (u), one per joint. Non-finite values raise ValueError."""
        sp = self._sp
        if type(setpoint) is list and setpoint == sp:  # unchanged (NaN never equals itself)
            return
        rest = self._rest
        for i in range(self.n):
            s = setpoint[i]
            if s != sp[i]:  # NaN compares unequal, so it is checked here
                if not math.isfinite(s):
                    raise ValueError(f"servo_jp[{i}] ({self.params[i].name}) = {s}: not finite")
                sp[i] = s
                rest[i] = False

    @property
    def measured_jp(self) -> list[float]:
        """Encoder positions (u), quantised, motor side."""
        return list(self._enc)

    @property
    def measured_jv(self) -> list[float]:
        """Filtered encoder speeds (u/s)."""
        return list(self._vest)

    @property
    def load_jp(self) -> list[float]:
        """True output positions after the backlash (u); the simulation's ground truth."""
        return list(self._load)

    def load_tuple(self) -> tuple[float, ...]:
        """:attr:`load_jp` as a tuple (u)."""
        return tuple(self._load)

    @property
    def setpoint_jp(self) -> list[float]:
        return list(self._sp)

    def at_rest(self) -> bool:
        """True when every drive sits still on its setpoint (its update is the identity)."""
        return all(self._rest)

    # ------------------------------------------------------------------ simulation
    def step(self) -> None:
        """Advance every drive by one period ``dt``."""
        dt = self.dt
        xm, vm, load, enc, vest = self._xm, self._vm, self._load, self._enc, self._vest
        integ, cur, sp, rest = self._integ, self._cur, self._sp, self._rest
        RES, KP, VMAX, KI, KV, IMAX = (
            self._res,
            self._kp,
            self._vmax,
            self._ki_dt,
            self._kv,
            self._imax,
        )
        CA, KT, COUL, ACC, VISC, HB, VFA = (
            self._cur_a,
            self._kt,
            self._coul,
            self._acc_dt,
            self._visc,
            self._half_bl,
            self._vf_a,
        )
        for i in range(self.n):
            if rest[i]:
                continue
            r = RES[i]
            w = 2.0 * r
            # position loop (P, in-position window of two counts) -> speed setpoint
            e = sp[i] - enc[i]
            vmax = VMAX[i]
            vsp = 0.0 if -w <= e <= w else KP[i] * e
            if vsp > vmax:
                vsp = vmax
            elif vsp < -vmax:
                vsp = -vmax
            # speed loop (PI, anti-windup) -> current command
            ev = vsp - vest[i]
            it = integ[i] + KI[i] * ev
            ic = KV[i] * ev + it
            imax = IMAX[i]
            if ic > imax:
                ic = imax
            elif ic < -imax:
                ic = -imax
            else:
                integ[i] = it
            # current loop (first-order lag)
            c = cur[i] + CA[i] * (ic - cur[i])
            # mechanics with Coulomb friction and stiction (semi-implicit Euler)
            v = vm[i]
            drive = KT[i] * c
            fc = COUL[i]
            if not (v == 0.0 and -fc <= drive <= fc):
                fric = fc if (v > 0.0 or (v == 0.0 and drive > 0.0)) else -fc
                v_new = v + (drive - fric) * ACC[i] - VISC[i] * v
                v = 0.0 if (v != 0.0 and (v_new > 0.0) != (v > 0.0)) else v_new
            vm[i] = v
            x = xm[i] + v * dt
            xm[i] = x
            # backlash: the load moves only when pushed by an end of the dead band
            hb = HB[i]
            if load[i] < x - hb:
                load[i] = x - hb
            elif load[i] > x + hb:
                load[i] = x + hb
            # encoder and speed estimate
            en = round(x / r) * r
            ve = vest[i] + VFA[i] * ((en - enc[i]) / dt - vest[i])
            enc[i] = en
            # at rest: still, inside the window, residual current held by stiction, filter and
            # current lag settled (values below 1e-9 of their range are snapped): from here the
            # update is the identity, so the drive is skipped until a new setpoint arrives.
            if (
                v == 0.0
                and -w <= sp[i] - en <= w
                and -1e-9 * vmax < ve < 1e-9 * vmax
                and -1e-9 * imax < c - ic < 1e-9 * imax
                and -fc <= KT[i] * ic <= fc
            ):
                ve = 0.0
                c = ic
                rest[i] = True
            vest[i] = ve
            cur[i] = c


class JointDrives(ReferenceJointDrives):
    """The drives of :class:`ReferenceJointDrives` with the per-period update compiled
    (:mod:`vitreo.sim.omsr_drives_kernel`, numba): same constructor, CRTK signals and results bit
    for bit, about ten times cheaper per moving period.

    The state lives in one float64 array (``omsr_drives_kernel.N_STATE`` x n); the setpoints are
    mirrored in a Python list so that an unchanged ``servo_jp`` costs one list comparison.
    """

    def reset(self, q0: Sequence[float]) -> None:
        """Put every drive at rest at ``q0`` (u), setpoints there, load centred in its dead band."""
        if len(q0) != self.n or not all(math.isfinite(float(x)) for x in q0):
            raise ValueError(f"q0 must be {self.n} finite values, got {list(q0)}")
        xm = [float(x) for x in q0]
        enc = [round(x / r) * r for x, r in zip(xm, self._res, strict=True)]
        self._sp = list(enc)
        P = np.empty((kernel.N_COEF, self.n))
        for row, values in (
            (kernel.RES, self._res),
            (kernel.KP, self._kp),
            (kernel.VMAX, self._vmax),
            (kernel.KI, self._ki_dt),
            (kernel.KV, self._kv),
            (kernel.IMAX, self._imax),
            (kernel.CA, self._cur_a),
            (kernel.KT, self._kt),
            (kernel.COUL, self._coul),
            (kernel.ACC, self._acc_dt),
            (kernel.VISC, self._visc),
            (kernel.HB, self._half_bl),
            (kernel.VFA, self._vf_a),
        ):
            P[row] = values
        S = np.zeros((kernel.N_STATE, self.n))
        S[kernel.XM] = xm
        S[kernel.LOAD] = xm
        S[kernel.ENC] = enc
        S[kernel.SP] = enc
        S[kernel.REST] = 1.0
        self._P = P
        self._S = S
        self._sp_row = S[kernel.SP]
        self._rest_row = S[kernel.REST]
        self._all_rest = True

    def servo_jp(self, setpoint: Sequence[float]) -> None:
        """New position setpoints (u), one per joint. Non-finite values raise ValueError."""
        sp = self._sp
        if type(setpoint) is list and setpoint == sp:  # unchanged (NaN never equals itself)
            return
        sp_row, rest_row = self._sp_row, self._rest_row
        for i in range(self.n):
            s = setpoint[i]
            if s != sp[i]:  # NaN compares unequal, so it is checked here
                if not math.isfinite(s):
                    raise ValueError(f"servo_jp[{i}] ({self.params[i].name}) = {s}: not finite")
                s = float(s)
                sp[i] = s
                sp_row[i] = s
                rest_row[i] = 0.0
                self._all_rest = False

    @property
    def _xm(self) -> list[float]:
        """Motor positions (u), simulation only (the reference's list, as a copy)."""
        return self._S[kernel.XM].tolist()

    @property
    def measured_jp(self) -> list[float]:
        """Encoder positions (u), quantised, motor side."""
        return self._S[kernel.ENC].tolist()

    @property
    def measured_jv(self) -> list[float]:
        """Filtered encoder speeds (u/s)."""
        return self._S[kernel.VEST].tolist()

    @property
    def load_jp(self) -> list[float]:
        """True output positions after the backlash (u); the simulation's ground truth."""
        return self._S[kernel.LOAD].tolist()

    def load_tuple(self) -> tuple[float, ...]:
        """:attr:`load_jp` as a tuple (u)."""
        return tuple(self._S[kernel.LOAD].tolist())

    def at_rest(self) -> bool:
        """True when every drive sits still on its setpoint (its update is the identity)."""
        return self._all_rest

    def step(self) -> None:
        """Advance every drive by one period ``dt`` (compiled)."""
        if not self._all_rest:
            self._all_rest = kernel.step_drives(self._S, self._P, self.dt)
