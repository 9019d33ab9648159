"""The compiled haptic handle and mini40 against their pure-Python references, bit for bit."""

from __future__ import annotations

import math

import numpy as np

from vitreo.sensing.force import Mini40Sensor, Mini40Spec
from vitreo.sim.haptic import HapticDeviceConfig, OperatorPath, ScriptedOperator, SimHapticDevice
from vitreo.sim.peel_compiled import CompiledHapticDevice, CompiledMini40Sensor


def _random_path(rng: np.random.Generator, n: int) -> OperatorPath:
    t = np.arange(n) / 3000.0
    x = np.cumsum(rng.normal(0.0, 2e-5, (n, 3)), axis=0) + np.array([0.01, -0.02, 0.03])
    return OperatorPath(
        t_s=t,
        x_m=x,
        gripper_rad=rng.uniform(0.0, 0.4, n),
        clutch=rng.random(n) < 0.2,
        tool=["forceps"] * n,
    )


def test_compiled_handle_equals_the_reference_bit_for_bit():
    rng = np.random.default_rng(11)
    for trial in range(3):
        cfg = HapticDeviceConfig(
            rate_hz=float(rng.choice([3000.0, 2500.0])),
            handle_mass_kg=float(rng.uniform(0.05, 0.2)),
            hand_stiffness_N_per_m=float(rng.uniform(500.0, 2000.0)),
            hand_damping_Ns_per_m=float(rng.uniform(0.0, 20.0)),
            max_force_N=float(rng.uniform(0.5, 20.0)),
        )
        path = _random_path(rng, 1200)  # shorter than the run: the last sample is held
        ref = SimHapticDevice(ScriptedOperator(path), cfg)
        fast = CompiledHapticDevice(ScriptedOperator(path), cfg)
        t = 0.0
        for k in range(1600):
            # irregular read times (several or no sub-steps per read) and random forces
            t += float(rng.choice([1e-3, 3e-4, 0.0, 2.7e-3]))
            a, b = ref.read(t), fast.read(t)
            assert a == b, (trial, k)
            f = rng.normal(0.0, 3.0, 3).tolist()
            if k % 97 == 0:
                f[1] = math.nan  # non-finite commands render zero force in both
            ref.command_force(*f)
            fast.command_force(*f)
            assert ref.rendered_force == fast.rendered_force
        assert ref._i == fast._i > 1200 and ref.t_s == fast.t_s
        ref.reset()
        fast.reset()
        assert ref.read(0.01) == fast.read(0.01)


def test_compiled_mini40_equals_the_reference_bit_for_bit():
    rng = np.random.default_rng(5)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    T = np.eye(4)
    T[:3, :3] = R
    for spec in (Mini40Spec(), Mini40Spec(sample_rate_hz=700.0, quantization_N=1e-4)):
        ref = Mini40Sensor(np.random.default_rng(3), T, spec)
        fast = CompiledMini40Sensor(np.random.default_rng(3), T, spec)
        t = 0.0
        stamps = set()
        for _ in range(2600):  # more than one noise block of samples
            t += float(rng.choice([1e-3, 4e-4, 2e-3]))
            load = rng.normal(0.0, 0.05, 3).tolist()
            ref.set_load(*load)
            fast.set_load(*load)
            a, b = ref.read(t), fast.read(t)
            assert a == b
            assert ref.true_bias_sensor_N == fast.true_bias_sensor_N
            stamps.add(a.stamp_s)
        # new samples beyond two noise blocks (512 samples each): the refills were exercised
        assert len(stamps) > 1100
