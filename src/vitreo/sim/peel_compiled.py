"""Compiled (numba) simulation pieces of the peel trial: the 3 kHz haptic handle and the mini40.

:class:`CompiledHapticDevice` and :class:`CompiledMini40Sensor` are drop-in subclasses of the
pure-Python references :class:`~vitreo.sim.haptic.SimHapticDevice` and
:class:`~vitreo.sensing.force.Mini40Sensor`: same constructor, same interface, the same results
bit for bit (the kernels below repeat the references' arithmetic operation for operation, in the
same order, without fast-math; tested on random inputs in ``tests/test_peel_compiled.py``). They
are simulation, not product code: a lab replaces them by its Sigma.7 and its ATI sensor.

- The handle: all the sub-steps of one ``read`` (3 per 1 ms tick at 3 kHz) in one kernel call.
- The mini40: its noise is drawn from the same Generator, in the same blocks
  (``standard_normal((_NOISE_BLOCK, 3))``) and the same order as the reference's
  ``_NoiseStream``; the kernel reads the rows, updates the bias random walk and quantises.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from vitreo.control.teleop import HapticReading
from vitreo.sensing.force import _NOISE_BLOCK, Mini40Sensor, Mini40Spec, WrenchSample
from vitreo.sim.haptic import HapticDeviceConfig, ScriptedOperator, SimHapticDevice

FloatArray = NDArray[np.float64]

if _NOISE_BLOCK % 2:  # pragma: no cover - a constant; the mini40 takes its two rows per sample
    raise ImportError("the compiled mini40 needs an even noise block")

# haptic state st (12,): x (3), v (3), force (3), device time, sample index, last clamped index
H_X, H_V, H_F, H_T, H_I, H_J = 0, 3, 6, 9, 10, 11
# haptic parameters hp (4,): dt, mass, stiffness, damping
# mini40 state ms (6,): bias (3), last stamp, noise row, unused
M_B, M_STAMP, M_ROW = 0, 3, 4


def _advance_handle(st: FloatArray, X: FloatArray, hp: FloatArray, t_s: float) -> bool:
    """:meth:`SimHapticDevice.advance_to` on the state ``st`` with the hand samples ``X`` (n, 3);
    in place; True when at least one sub-step was taken."""
    dt, m, k, b = hp[0], hp[1], hp[2], hp[3]
    x0, x1, x2 = st[0], st[1], st[2]
    v0, v1, v2 = st[3], st[4], st[5]
    f0, f1, f2 = st[6], st[7], st[8]
    ts = st[9]
    i = int(st[10])
    n = X.shape[0]
    jp = int(st[11])
    p0, p1, p2 = X[jp, 0], X[jp, 1], X[jp, 2]
    stepped = False
    j = jp
    while ts + 0.5 * dt <= t_s:
        i += 1
        j = i if i < n else n - 1
        h0, h1, h2 = X[j, 0], X[j, 1], X[j, 2]
        v0 += (k * (h0 - x0) + b * ((h0 - p0) / dt - v0) + f0) / m * dt
        x0 += v0 * dt
        v1 += (k * (h1 - x1) + b * ((h1 - p1) / dt - v1) + f1) / m * dt
        x1 += v1 * dt
        v2 += (k * (h2 - x2) + b * ((h2 - p2) / dt - v2) + f2) / m * dt
        x2 += v2 * dt
        p0, p1, p2 = h0, h1, h2
        ts += dt
        stepped = True
    if stepped:
        st[0], st[1], st[2] = x0, x1, x2
        st[3], st[4], st[5] = v0, v1, v2
        st[9] = ts
        st[10] = float(i)
        st[11] = float(j)
    return stepped


def _mini40_sample(
    ms: FloatArray,
    noise: FloatArray,
    R: FloatArray,
    mp: FloatArray,
    lx: float,
    ly: float,
    lz: float,
    t_s: float,
) -> tuple[float, float, float, float]:
    """One new sample of :meth:`Mini40Sensor.read` (the caller checked that one is due and that
    two noise rows are left): returns (fx, fy, fz, stamp), updates the bias and the row in ``ms``.

    ``mp`` (9,): period (s), phantom weight (3, sensor frame, N), noise std (3, N), drift
    (N/sqrt(s)), quantum (N). ``noise`` (_NOISE_BLOCK, 3): the current standard-normal block."""
    period = mp[0]
    stamp = math.floor(t_s / period + 1e-9) * period
    ps0 = -(R[0, 0] * lx + R[1, 0] * ly + R[2, 0] * lz)
    ps1 = -(R[0, 1] * lx + R[1, 1] * ly + R[2, 1] * lz)
    ps2 = -(R[0, 2] * lx + R[1, 2] * ly + R[2, 2] * lz)
    last = ms[3]
    dt = period if math.isinf(last) else stamp - last
    row = int(ms[4])
    n0, n1, n2 = noise[row, 0], noise[row, 1], noise[row, 2]
    d0, d1, d2 = noise[row + 1, 0], noise[row + 1, 1], noise[row + 1, 2]
    sq = mp[7] * math.sqrt(max(dt, 0.0))
    q = mp[8]
    b0 = ms[0] + sq * d0
    b1 = ms[1] + sq * d1
    b2 = ms[2] + sq * d2
    ms[0], ms[1], ms[2] = b0, b1, b2
    m0 = round((ps0 + mp[1] + b0 + mp[4] * n0) / q) * q
    m1 = round((ps1 + mp[2] + b1 + mp[5] * n1) / q) * q
    m2 = round((ps2 + mp[3] + b2 + mp[6] * n2) / q) * q
    fx = -(R[0, 0] * m0 + R[0, 1] * m1 + R[0, 2] * m2)
    fy = -(R[1, 0] * m0 + R[1, 1] * m1 + R[1, 2] * m2)
    fz = -(R[2, 0] * m0 + R[2, 1] * m1 + R[2, 2] * m2)
    ms[3] = stamp
    ms[4] = float(row + 2)
    return fx, fy, fz, stamp


_jit = numba.njit(cache=True, fastmath=False, nogil=True)
advance_handle = _jit(_advance_handle)
"""The compiled :func:`_advance_handle`."""
mini40_sample = _jit(_mini40_sample)
"""The compiled :func:`_mini40_sample`."""


class CompiledHapticDevice(SimHapticDevice):
    """:class:`SimHapticDevice` with the handle's sub-steps compiled; same results bit for bit.

    The handle's state (position, velocity, commanded force, time, sample index) lives in one
    float64 array ``_st``; the reference's per-axis lists ``_x``, ``_v`` are not updated.
    """

    def __init__(self, operator: ScriptedOperator, config: HapticDeviceConfig | None = None):
        self._X = np.ascontiguousarray(operator.path.x_m, dtype=np.float64).reshape(-1, 3)
        self._st = np.zeros(12)
        super().__init__(operator, config)
        c = self.config
        self._hp = np.array(
            [self.dt, c.handle_mass_kg, c.hand_stiffness_N_per_m, c.hand_damping_Ns_per_m]
        )

    def reset(self) -> None:
        super().reset()
        st = self._st
        st[:] = 0.0
        st[0:3] = self._x  # hand sample 0; the last sample used (st[11]) is 0 as well

    def command_force(self, fx: float, fy: float, fz: float) -> None:
        super().command_force(fx, fy, fz)
        st, f = self._st, self._force
        st[6], st[7], st[8] = f[0], f[1], f[2]

    def advance_to(self, t_s: float) -> None:
        if advance_handle(self._st, self._X, self._hp, t_s):
            st = self._st
            j = int(st[11])
            op = self.operator
            self._g = op._g[j]
            self._c = op._c[j]
            self._i = int(st[10])
            self.t_s = float(st[9])

    def read(self, t_s: float) -> HapticReading:
        self.advance_to(t_s)
        x0, x1, x2, v0, v1, v2 = self._st[:6].tolist()
        return HapticReading(x0, x1, x2, v0, v1, v2, self._c, self._g, self.t_s)


class CompiledMini40Sensor(Mini40Sensor):
    """:class:`Mini40Sensor` with a new sample computed by a compiled kernel; the same noise
    draws from the same Generator, the same samples bit for bit."""

    def __init__(
        self,
        rng: np.random.Generator,
        T_robot_sensor: FloatArray | None = None,
        spec: Mini40Spec | None = None,
    ):
        super().__init__(rng, T_robot_sensor, spec)
        s = self.spec
        self._Rm = np.ascontiguousarray(self.R_robot_sensor, dtype=np.float64)
        w = self._weight_sensor
        self._mp = np.array(
            [
                self.sample_period_s,
                w[0],
                w[1],
                w[2],
                *s.noise_std_N,
                s.drift_N_per_sqrt_s,
                s.quantization_N,
            ]
        )
        self._ms = np.array([*self._bias, -math.inf, float(_NOISE_BLOCK), 0.0])
        self._block = np.zeros((_NOISE_BLOCK, 3))

    @property
    def true_bias_sensor_N(self) -> tuple[float, float, float]:
        ms = self._ms
        return (float(ms[0]), float(ms[1]), float(ms[2]))

    def read(self, t_s: float) -> WrenchSample:
        period = self.sample_period_s
        if t_s - self._last_stamp < period - 1e-12:
            return self._last
        ms = self._ms
        if ms[4] >= _NOISE_BLOCK:  # the reference's _NoiseStream refills here, from the same rng
            self._block = self._rng.standard_normal((_NOISE_BLOCK, 3))
            ms[4] = 0.0
        lx, ly, lz = self._load_robot
        fx, fy, fz, stamp = mini40_sample(ms, self._block, self._Rm, self._mp, lx, ly, lz, t_s)
        self._last_stamp = stamp
        self._last = WrenchSample(fx, fy, fz, stamp)
        return self._last


def warm_up() -> float:
    """Load both kernels (numba's cache, or compile) now; returns the seconds it took."""
    import time

    t0 = time.perf_counter()
    st = np.zeros(12)
    advance_handle(st, np.zeros((2, 3)), np.array([1e-3, 1.0, 1.0, 1.0]), 1e-3)
    mp = np.ones(9)
    mini40_sample(np.zeros(6), np.zeros((2, 3)), np.eye(3), mp, 0.0, 0.0, 0.0, 1.0)
    return time.perf_counter() - t0
