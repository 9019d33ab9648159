"""The compiled haptic handle, mini40 and eye phantom against their pure-Python references, bit
for bit, on random inputs (and, for the phantom, on paths that visit every membrane state)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vitreo.kinematics.omsr import KinematicsError, OmsrGeometry, OmsrKinematics
from vitreo.sensing.force import Mini40Sensor, Mini40Spec
from vitreo.sim.haptic import HapticDeviceConfig, OperatorPath, ScriptedOperator, SimHapticDevice
from vitreo.sim.omsr_drives import default_drive_params
from vitreo.sim.omsr_robot import MotionErrorModel, OmsrRobot, PlantErrors
from vitreo.sim.peel_compiled import (
    CompiledEyePhantom,
    CompiledHapticDevice,
    CompiledMini40Sensor,
    CompiledOmsrRobot,
    ContactStep,
)
from vitreo.sim.tissue import EyePhantom, MembraneState, TissueConfig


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


# ---------------------------------------------------------------------------------- tissue
_STATE = ("membrane", "peeled_m", "tension_N", "punctured", "max_tension_N", "last_force")


def _replay(inputs, cfg=None, seed: int = 4) -> set[str]:
    """Feed the same (dt, p, jaw, tool) sequence to both phantoms; compare every force and the
    public state after every step; return the membrane states visited."""
    ref = EyePhantom(cfg, np.random.default_rng(seed))
    fast = CompiledEyePhantom(cfg, np.random.default_rng(seed))
    seen = set()
    for k, (dt, p, jaw, tool) in enumerate(inputs):
        a = ref.step(dt, p, jaw, tool)
        b = fast.step(dt, p, jaw, tool)
        assert a == b, k
        for name in _STATE:
            assert getattr(ref, name) == getattr(fast, name), (k, name)
        seen.add(str(ref.membrane) + ("+punctured" if ref.punctured else ""))
    return seen


def _grasp_and_pull(rng: np.random.Generator, ph: EyePhantom, speed: float) -> list:
    """Jaws open above the flap, close on it, pull away along a random direction at ``speed``
    (m/s) with a small random walk, then reopen."""
    s = np.asarray(ph.flap_site)
    n = s - np.asarray(ph.config.eye_center_m)
    n /= np.linalg.norm(n)
    out = []
    p = s - 20e-6 * n
    for k in range(30):
        out.append((1e-3, tuple(p.tolist()), 0.3 if k < 10 else 0.0, "forceps"))
    u = -n + rng.normal(0.0, 0.3, 3)
    u /= np.linalg.norm(u)
    for _ in range(900):
        p = p + speed * 1e-3 * u + rng.normal(0.0, 2e-7, 3)
        out.append((1e-3, tuple(p.tolist()), 0.0, "forceps"))
    out.append((1e-3, tuple(p.tolist()), 0.3, "forceps"))
    return out


def _needle_in(ph: EyePhantom, depth_m: float) -> list:
    """The needle pushed along the normal at the puncture site to ``depth_m``, then back out."""
    s = np.asarray(ph.puncture_site)
    n = s - np.asarray(ph.config.eye_center_m)
    n /= np.linalg.norm(n)
    d = np.concatenate([np.linspace(-1e-4, depth_m, 600), np.linspace(depth_m, -1e-4, 300)])
    return [(1e-3, tuple((s + di * n).tolist()), 0.0, "needle") for di in d]


def test_compiled_phantom_equals_the_reference_bit_for_bit():
    rng = np.random.default_rng(9)
    ph = EyePhantom(None, np.random.default_rng(4))
    seen: set[str] = set()
    # slow pulls peel (and may detach), fast ones tear; then the needle punctures and goes deep
    for speed in (0.5e-3, 2e-3, 8e-3, 30e-3):
        seen |= _replay(_grasp_and_pull(rng, ph, speed))
    seen |= _replay(_needle_in(ph, 6e-4))
    # random tips near the fundus with random jaws and tools (contact, friction, other tools)
    c = np.asarray(ph.config.eye_center_m)
    dirs = rng.normal(size=(800, 3)) * [0.2, 0.2, 1.0] + [0.0, 0.0, 3.0]
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    radii = ph.config.fundus_radius_m + rng.normal(0.0, 1e-4, 800)
    tools = rng.choice(["forceps", "needle", "scissors"], 800)
    inputs = [
        (float(rng.choice([1e-3, 5e-4])), tuple((c + r * u).tolist()), float(j), str(t))
        for u, r, j, t in zip(dirs, radii, rng.uniform(0.0, 0.4, 800), tools, strict=True)
    ]
    seen |= _replay(inputs, TissueConfig(friction_coefficient=0.3), seed=6)
    for state in ("grasped", "torn", "released", "adhered+punctured"):
        assert state in seen, seen  # the branches were exercised


def test_compiled_phantom_reset_and_errors_match():
    fast = CompiledEyePhantom(None, np.random.default_rng(1))
    ref = EyePhantom(None, np.random.default_rng(1))
    for ph in (ref, fast):
        ph.step(1e-3, ph.puncture_site, 0.0, "needle")
        ph.reset()
    for name in _STATE:
        assert getattr(ref, name) == getattr(fast, name), name
    assert fast.membrane is MembraneState.ADHERED and not fast.punctured
    with pytest.raises(ValueError, match="eye centre"):
        fast.step(1e-3, fast.config.eye_center_m)


# ---------------------------------------------------------------------------------- robot tip
def test_compiled_robot_tip_equals_the_reference_bit_for_bit():
    rng = np.random.default_rng(13)
    drives = default_drive_params()
    kin = OmsrKinematics(OmsrGeometry())
    for trial in range(3):
        errors = PlantErrors.draw(OmsrGeometry(), MotionErrorModel(), drives, rng)
        p0 = np.array([0.0, 0.0, 0.011]) + rng.normal(0.0, 1e-3, 3)
        q0 = [*kin.inverse_actuated(p0).tolist(), float(rng.uniform(-1, 1)), 0.1]
        ref = OmsrRobot(errors, q0, drives)
        fast = CompiledOmsrRobot(errors, q0, drives)
        sp = list(q0)
        for k in range(700):
            if k % 50 == 0:  # new setpoints: the drives move (backlash, roll, jaws)
                step = rng.normal(0.0, 1.0, 5) * [5e-4, 0.1, 5e-4, 0.5, 0.1]
                sp = (np.asarray(q0) + step).tolist()
            f = tuple(rng.normal(0.0, 0.05, 3).tolist()) if k % 7 else (0.0, 0.0, 0.0)
            for robot in (ref, fast):
                robot.servo_jp(sp)
                robot.step()
                robot.apply_external_force(f)
            tip = fast.true_tip_xyz()
            assert tip == ref.true_tip_xyz(), (trial, k)
            assert fast.true_jaw_rad() == ref.true_jaw_rad()
        # and the same floats as the reference's full pose path
        assert tip == tuple(fast.true_tool_state().T_robot_tool[:3, 3].tolist())
        fast.reset(q0)
        ref.reset(q0)
        assert fast.true_tip_xyz() == ref.true_tip_xyz()  # unloaded again after reset
    # where the linkage cannot close both raise the reference's error
    for robot in (ref, fast):
        robot.drives._S[2, 0] = 1.0  # the LOAD row: an impossible push-rod elongation
        with pytest.raises(KinematicsError, match="linkage"):
            robot.true_tip_xyz()


def test_fused_contact_step_equals_the_reference_sequence():
    """tip -> tissue force with the true jaw -> force applied, against the reference objects."""
    rng = np.random.default_rng(21)
    drives = default_drive_params()
    kin = OmsrKinematics(OmsrGeometry())
    errors = PlantErrors.draw(OmsrGeometry(), MotionErrorModel(), drives, rng)
    ph_ref = EyePhantom(None, np.random.default_rng(2))
    # start just above the fundus under the flap site, then move through it in random steps
    site = np.asarray(ph_ref.flap_site) - [0.0, 0.0, 1e-4]
    q0 = [*kin.inverse_actuated(site).tolist(), 0.0, 0.3]
    ref, fast = OmsrRobot(errors, q0, drives), CompiledOmsrRobot(errors, q0, drives)
    ph_fast = CompiledEyePhantom(None, np.random.default_rng(2))
    fused = ContactStep(fast, ph_fast)
    p = site.copy()
    forces = 0
    for k in range(1500):
        if k % 10 == 0:
            p = p + rng.normal(0.0, 2e-5, 3) + [0.0, 0.0, 4e-6 if k < 700 else -4e-6]
            jaw = 0.3 if (k // 100) % 3 == 0 else 0.0  # open, then close on the flap
            sp = [*kin.inverse_actuated(p).tolist(), 0.0, jaw]
        tool = "forceps" if k < 1200 else "needle"
        ref.servo_jp(sp)
        fast.servo_jp(sp)
        ref.step()
        fast.step()
        tip = ref.true_tip_xyz()
        f = ph_ref.step(1e-3, tip, ref.true_jaw_rad(), tool)
        ref.apply_external_force(f)
        assert fused.step(1e-3, tool) == (tip, f), k
        assert (fast._force, fast._loaded) == (ref._force, ref._loaded)
        assert ph_fast.membrane == ph_ref.membrane and ph_fast.tension_N == ph_ref.tension_N
        forces += f != (0.0, 0.0, 0.0)
    assert forces > 100  # the tissue pushed back
    assert fast.true_tip_xyz() == ref.true_tip_xyz()  # the applied force deflects both alike
