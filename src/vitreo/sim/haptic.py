"""A simulated Sigma.7-like haptic master at 3 kHz, held by a scripted, seeded operator.

:class:`SimHapticDevice` implements the ``HapticDevice`` Protocol: ``read(t_s)`` gives the handle
position, velocity and buttons (:class:`~vitreo.control.teleop.HapticReading`), and
``command_force`` sets the force the device renders (clipped to its limit). The handle is a mass
held by the hand through the hand's impedance (a spring-damper from the hand's position), so a
rendered force really pushes the handle, and the hand, back::

    m x'' = k_h (x_hand - x) + b_h (x_hand' - x') + F_device      (integrated at 3 kHz)

:class:`ScriptedOperator` is the hand: a planned path (robot-frame intention mapped to the master
by the motion scale), physiological tremor (a sum of sinusoids in 8-12 Hz, about 100 um at the
hand), and occasional pushes deeper than is safe (raised-cosine bumps into the tissue). Its whole
trajectory is sampled at the device rate once, with numpy, so the 3 kHz loop only reads floats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from vitreo.config import StrictModel
from vitreo.control.teleop import HapticReading

FloatArray = NDArray[np.float64]


class HapticDeviceConfig(StrictModel):
    """A Sigma.7-like master (Force Dimension): 3 kHz, 20 N peak force; hand impedance."""

    rate_hz: float = Field(3000.0, gt=0.0)
    max_force_N: float = Field(20.0, gt=0.0)
    handle_mass_kg: float = Field(0.1, gt=0.0, description="handle + hand effective mass")
    hand_stiffness_N_per_m: float = Field(1000.0, gt=0.0, description="precision-grip stiffness")
    hand_damping_Ns_per_m: float = Field(10.0, ge=0.0)


@dataclass
class OperatorPath:
    """The operator's plan, sampled at the device rate (all arrays have the same length n).

    Attributes:
        t_s: (n,) sample times. x_m: (n, 3) hand position, master frame (m), tremor and pushes
        included. gripper_rad: (n,) gripper angle. clutch: (n,) bool.
        tool: (n,) tool name per sample ("forceps" or "needle"). push_mask: (n,) bool, True while
        an unsafe push is under way.
    """

    t_s: FloatArray
    x_m: FloatArray
    gripper_rad: FloatArray
    clutch: NDArray[np.bool_]
    tool: list[str]
    push_mask: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])


class ScriptedOperator:
    """Plays an :class:`OperatorPath`: ``hand(i)`` is sample ``i`` (device tick)."""

    def __init__(self, path: OperatorPath):
        self.path = path
        self._x = path.x_m.tolist()
        self._g = path.gripper_rad.tolist()
        self._c = path.clutch.tolist()
        self.n = len(self._x)

    def hand(self, i: int) -> tuple[list[float], float, bool]:
        j = i if i < self.n else self.n - 1
        return self._x[j], self._g[j], self._c[j]


class SimHapticDevice:
    """Sigma.7-like master: handle dynamics at ``rate_hz`` driven by the operator's hand.

    ``advance_to(t_s)`` integrates the handle up to ``t_s`` with the force last commanded;
    ``read(t_s)`` advances and reports; ``command_force(fx, fy, fz)`` (N, master frame) is clipped
    to ``max_force_N``.
    """

    def __init__(self, operator: ScriptedOperator, config: HapticDeviceConfig | None = None):
        self.config = config if config is not None else HapticDeviceConfig()
        self.operator = operator
        self.dt = 1.0 / self.config.rate_hz
        self.reset()

    def reset(self) -> None:
        x, g, c = self.operator.hand(0)
        self._x = list(x)
        self._v = [0.0, 0.0, 0.0]
        self._xh_prev = list(x)
        self._force = [0.0, 0.0, 0.0]
        self._i = 0
        self._g = g
        self._c = c
        self.t_s = 0.0

    def command_force(self, fx: float, fy: float, fz: float) -> None:
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
            fx = fy = fz = 0.0
        m = math.sqrt(fx * fx + fy * fy + fz * fz)
        lim = self.config.max_force_N
        if m > lim:
            k = lim / m
            fx, fy, fz = fx * k, fy * k, fz * k
        self._force = [fx, fy, fz]

    @property
    def rendered_force(self) -> tuple[float, float, float]:
        f = self._force
        return (f[0], f[1], f[2])

    def advance_to(self, t_s: float) -> None:
        c = self.config
        dt = self.dt
        m, k, b = c.handle_mass_kg, c.hand_stiffness_N_per_m, c.hand_damping_Ns_per_m
        x, v, f = self._x, self._v, self._force
        f0, f1, f2 = f
        x0, x1, x2 = x
        v0, v1, v2 = v
        op = self.operator
        op_x, op_g, op_c, op_n = op._x, op._g, op._c, op.n
        i = self._i
        ts = self.t_s
        xp = self._xh_prev
        stepped = False
        # per axis: a = (k (x_hand - x) + b (v_hand - v) + f) / m, semi-implicit Euler
        while ts + 0.5 * dt <= t_s:
            i += 1
            j = i if i < op_n else op_n - 1
            xh = op_x[j]
            h0, h1, h2 = xh
            p0, p1, p2 = xp
            v0 += (k * (h0 - x0) + b * ((h0 - p0) / dt - v0) + f0) / m * dt
            x0 += v0 * dt
            v1 += (k * (h1 - x1) + b * ((h1 - p1) / dt - v1) + f1) / m * dt
            x1 += v1 * dt
            v2 += (k * (h2 - x2) + b * ((h2 - p2) / dt - v2) + f2) / m * dt
            x2 += v2 * dt
            xp = xh
            ts += dt
            stepped = True
        if stepped:
            x[0], x[1], x[2] = x0, x1, x2
            v[0], v[1], v[2] = v0, v1, v2
            self._xh_prev = xp
            self._g = op_g[j]
            self._c = op_c[j]
            self._i = i
            self.t_s = ts

    def read(self, t_s: float) -> HapticReading:
        self.advance_to(t_s)
        x, v = self._x, self._v
        return HapticReading(x[0], x[1], x[2], v[0], v[1], v[2], self._c, self._g, self.t_s)


def tremor(
    t_s: FloatArray, rng: np.random.Generator, amplitude_m: float, freq_hz: float
) -> FloatArray:
    """(n, 3) physiological tremor: per axis 3 sinusoids at freq_hz * U(0.8, 1.2) with random
    phases, scaled so the peak-to-centre amplitude of each axis is about ``amplitude_m``."""
    out = np.zeros((t_s.size, 3))
    for ax in range(3):
        for _ in range(3):
            f = freq_hz * rng.uniform(0.8, 1.2)
            out[:, ax] += rng.uniform(0.5, 1.0) * np.sin(
                2 * np.pi * f * t_s + rng.uniform(0, 2 * np.pi)
            )
        peak = np.max(np.abs(out[:, ax]))
        if peak > 0:
            out[:, ax] *= amplitude_m / peak
    return out


def raised_cosine_bump(t_s: FloatArray, t0: float, duration: float) -> FloatArray:
    """(n,) 0 -> 1 -> 0 over [t0, t0 + duration] (raised cosine), 0 elsewhere."""
    u = (t_s - t0) / duration
    inside = (u >= 0) & (u <= 1)
    return np.where(inside, 0.5 - 0.5 * np.cos(2 * np.pi * np.clip(u, 0, 1)), 0.0)
