"""The compiled drive update against its pure-Python reference, bit for bit."""

from __future__ import annotations

import numpy as np

from vitreo.sim import omsr_drives_kernel as kernel
from vitreo.sim.omsr_drives import JointDrives, ReferenceJointDrives, default_drive_params

Q0 = [0.012, 0.0, 0.011, 0.0, 0.1]


def _random_setpoints(rng: np.random.Generator, ticks: int) -> list[list[float]]:
    """Setpoint sequences with jumps, ramps, tiny steps (inside the in-position window), holds
    long enough to come to rest, and repeats of the same list."""
    sp = list(Q0)
    out = []
    for k in range(ticks):
        r = rng.random() if k % 1500 < 300 else 1.0  # then held: the drives come to rest
        if r < 0.01:
            sp = (np.asarray(Q0) + rng.uniform(-1, 1, 5) * [2e-3, 0.2, 2e-3, 0.5, 0.1]).tolist()
        elif r < 0.3 and k % 100 < 50:
            sp = (np.asarray(sp) + rng.normal(0, 1, 5) * [2e-6, 1e-4, 2e-6, 1e-4, 1e-4]).tolist()
        elif r < 0.32:
            i = int(rng.integers(5))
            sp = list(sp)
            sp[i] += float(rng.choice([-1.0, 1.0])) * 1e-7  # one encoder count
        out.append(list(sp))
    return out


def test_compiled_drives_equal_the_reference_bit_for_bit_on_random_sequences() -> None:
    rng = np.random.default_rng(7)
    for trial in range(3):
        params = [
            p.model_copy(
                update={
                    "inertia": p.inertia * rng.uniform(0.5, 2.0),
                    "coulomb": p.coulomb * rng.uniform(0.0, 3.0),
                    "viscous": p.viscous * rng.uniform(0.5, 2.0),
                }
            )
            for p in default_drive_params()
        ]
        bl = [p.backlash * rng.uniform(0.0, 1.5) for p in params]
        ref = ReferenceJointDrives(params, Q0, backlash=bl)
        fast = JointDrives(params, Q0, backlash=bl)
        rests = 0
        for sp in _random_setpoints(rng, 4500):
            ref.servo_jp(sp)
            fast.servo_jp(sp)
            ref.step()
            fast.step()
            assert fast.measured_jp == ref.measured_jp
            assert fast.measured_jv == ref.measured_jv
            assert fast.load_jp == ref.load_jp
            assert fast._xm == ref._xm
            assert fast.at_rest() == ref.at_rest()
            rests += ref.at_rest()
        assert 0 < rests < 4500, trial  # both regimes were exercised


def test_kernel_equals_its_python_source_on_random_states() -> None:
    rng = np.random.default_rng(3)
    d = JointDrives(default_drive_params(), Q0)
    for _ in range(200):
        S = np.empty((kernel.N_STATE, 5))
        S[kernel.XM] = np.asarray(Q0) + rng.normal(0, 1e-4, 5)
        S[kernel.VM] = rng.normal(0, 1e-3, 5) * (rng.random(5) < 0.7)
        S[kernel.LOAD] = S[kernel.XM] + rng.uniform(-1, 1, 5) * d._P[kernel.HB]
        S[kernel.ENC] = np.rint(S[kernel.XM] / d._P[kernel.RES]) * d._P[kernel.RES]
        S[kernel.VEST] = rng.normal(0, 1e-3, 5)
        S[kernel.INTEG] = rng.normal(0, 0.5, 5)
        S[kernel.CUR] = rng.normal(0, 0.5, 5)
        S[kernel.SP] = S[kernel.ENC] + rng.normal(0, 1e-5, 5) * (rng.random(5) < 0.8)
        S[kernel.REST] = (rng.random(5) < 0.2).astype(float)
        S_py, S_nb = S.copy(), S.copy()
        rest_py = kernel.step_drives.py_func(S_py, d._P, 1e-3)
        rest_nb = kernel.step_drives(S_nb, d._P, 1e-3)
        assert rest_py == rest_nb
        assert np.array_equal(S_py, S_nb)
