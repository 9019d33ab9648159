"""Admittance controller (paper 000, eq. 1-2, 4-5): the law against closed forms, every state,
transition, bound and fault."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from vitreo.config import ConfigError, validate_model
from vitreo.control.admittance import (
    AdmittanceCommand,
    AdmittanceConfig,
    AdmittanceController,
    Mode,
    joint_reference,
)
from vitreo.kinematics.omsr import OmsrKinematics
from vitreo.sensing.force import ForceEstimate

DT = 1e-3
P0 = (0.0, 0.0, 0.015)


def force(fx: float = 0.0, fy: float = 0.0, fz: float = 0.0) -> ForceEstimate:
    return ForceEstimate(fx, fy, fz, math.sqrt(fx * fx + fy * fy + fz * fz), True, "", 0.0)


def started(config: AdmittanceConfig | None = None, enabled: bool = True) -> AdmittanceController:
    c = AdmittanceController(config, enabled)
    c.reset(P0)
    c.step(DT, P0, force())  # leaves INIT
    return c


@pytest.mark.parametrize(
    ("update", "field"),
    [
        ({"mass_kg": (0.04, 0.0, 0.04)}, "mass_kg"),
        ({"damping_Ns_per_m": (20.0, -1.0, 20.0)}, "damping_Ns_per_m"),
        ({"stiffness_N_per_m": (0.0, 1.0, 1.0)}, "stiffness_N_per_m"),
        ({"desired_force_N": 0.07}, "threshold_force_N"),
        ({"release_force_N": 0.06}, "release_force_N"),
        ({"contact_on_N": 0.05}, "contact_on_N"),
        ({"workspace_min_m": (0.0, 0.0, 0.1)}, "workspace_min_m"),
    ],
)
def test_invalid_parameters_are_rejected_with_the_field_named(update, field):
    with pytest.raises(ConfigError, match=field):
        validate_model(AdmittanceConfig, update, "test")


def test_init_holds_until_the_pipeline_has_tared():
    c = AdmittanceController()
    c.reset(P0)
    taring = ForceEstimate(0.0, 0.0, 0.0, 0.0, False, "taring", 0.0)
    cmd = c.step(DT, (0.0, 0.0, 0.016), taring)
    assert cmd.mode is Mode.INIT and cmd.p_setpoint == P0 and not cmd.master_connected


def test_free_space_is_the_position_loop_alone():
    c = started()
    for k in range(200):
        p_ref = (1e-6 * k, -5e-7 * k, 0.015 + 2e-7 * k)  # 1 mm/s, well under the speed bound
        cmd = c.step(DT, p_ref, force())
        assert cmd.mode is Mode.FREE and cmd.master_connected and not cmd.alert
        assert cmd.p_setpoint == pytest.approx(p_ref, abs=1e-15)


def test_step_response_matches_the_closed_form_mass_spring_damper():
    """Constant contact force F < F_d: eq. (1) with K(F) = K0 (1 - F / F_d) is a linear MSD;
    the offset follows x(t) = x_ss (1 + (s2 e^{s1 t} - s1 e^{s2 t}) / (s1 - s2))."""
    cfg = AdmittanceConfig(approach_limit_force_N=0.05)  # keep the approach limit out of the way
    c = started(cfg)
    F = 0.02
    m, b, k0 = 0.04, 20.0, 2000.0
    k = k0 * (1.0 - F / 0.04)
    s1, s2 = np.roots([m, b, k])
    x_ss = F / k
    dt = 1e-5
    xs, ts = [], []
    for i in range(1, 20001):
        cmd = c.step(dt, P0, force(fz=-F))  # tissue pushes the tool toward -z
        xs.append(cmd.offset[2])
        ts.append(i * dt)
    t = np.array(ts)
    exact = -x_ss * (1 + (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s1 - s2))
    assert c.mode is Mode.CONTACT
    np.testing.assert_allclose(xs, exact, atol=0.02 * x_ss)
    assert xs[-1] == pytest.approx(-x_ss, rel=1e-3)


def test_variable_stiffness_schedule():
    c = AdmittanceController()
    assert c.stiffness_scale(0.0) == 1.0
    assert c.stiffness_scale(0.02) == pytest.approx(0.5)
    assert c.stiffness_scale(0.04) == 0.0 and c.stiffness_scale(0.05) == 0.0


def test_static_force_against_a_spring_is_the_closed_form_equilibrium_and_capped_at_Fd():
    """Tissue as a linear spring k_e, master commanding a depth d: the equilibrium solves
    F / k_e + F / K(F) = d (closed form of eq. 1 at rest), always below F_d."""
    k_e = 500.0
    k0 = 2000.0
    for d in (20e-6, 60e-6, 0.6e-3):  # below max_offset (1 mm), beyond it the backstop acts
        c = started()
        surface = 0.015
        p_ref = (0.0, 0.0, surface + d)
        f_now = 0.0
        for _ in range(6000):
            sp = c.p_setpoint
            f_now = max(0.0, k_e * (sp[2] - surface))
            c.step(DT, p_ref, force(fz=-f_now))
        expected = brentq(lambda f, d=d: f / k_e + f / (k0 * (1 - f / 0.04)) - d, 0.0, 0.04 - 1e-12)
        assert f_now == pytest.approx(expected, rel=2e-3, abs=2e-6)
        assert f_now < 0.04


def test_contact_hysteresis_between_free_and_contact():
    c = started()
    assert c.step(DT, P0, force(fz=-0.0035)).mode is Mode.FREE  # below contact_on (4 mN)
    assert c.step(DT, P0, force(fz=-0.0045)).mode is Mode.CONTACT
    assert c.step(DT, P0, force(fz=-0.0035)).mode is Mode.CONTACT  # above contact_off (3 mN)
    assert c.step(DT, P0, force(fz=-0.0025)).mode is Mode.FREE


def test_over_threshold_disconnects_the_master_retreats_and_returns_below_hysteresis():
    c = started()
    c.step(DT, P0, force(fz=-0.02))
    before = c.p_setpoint.copy()
    cmds: list[AdmittanceCommand] = []
    for k in range(20):  # master keeps pushing deeper: ignored
        cmds.append(c.step(DT, (0.0, 0.0, 0.016 + 1e-4 * k), force(fx=0.042, fz=-0.056)))
    assert all(x.mode is Mode.OVER_THRESHOLD and x.alert and not x.master_connected for x in cmds)
    # retreat along the force direction (0.6, 0, -0.8) at 2 mm/s
    moved = np.array(cmds[-1].p_setpoint) - np.array(before)
    np.testing.assert_allclose(moved, 20 * DT * 0.002 * np.array([0.6, 0.0, -0.8]), atol=1e-12)
    # 35 mN is below the threshold but above the release level (30 mN): still over
    assert c.step(DT, P0, force(fz=-0.035)).mode is Mode.OVER_THRESHOLD
    held = tuple(c.p_setpoint)
    back = c.step(DT, (0.0, 0.0, 0.0162), force(fz=-0.025))
    assert back.mode is Mode.CONTACT and back.master_connected and not back.alert
    # continuous: the setpoint moves by at most the bounded step, no jump to the master
    assert np.max(np.abs(np.array(back.p_setpoint) - np.array(held))) < 1e-5


@pytest.mark.parametrize(
    "bad",
    [
        ForceEstimate(0.0, 0.0, 0.0, 0.0, False, "nan", 0.0),
        ForceEstimate(0.0, 0.0, 0.0, 0.0, False, "stale", 0.0),
    ],
)
def test_nan_or_stale_force_holds_position_and_latches_a_fault(bad):
    c = started()
    c.step(DT, (0.0, 0.0, 0.0151), force(fz=-0.01))
    held = tuple(c.p_setpoint)
    cmd = c.step(DT, (0.0, 0.0, 0.017), bad)
    assert cmd.mode is Mode.FAULT and cmd.fault == bad.fault and cmd.p_setpoint == held
    assert cmd.v_setpoint == (0.0, 0.0, 0.0) and not cmd.master_connected
    # good samples do not clear a latched fault: the robot never moves on its own
    for _ in range(10):
        cmd = c.step(DT, (0.0, 0.0, 0.017), force())
        assert cmd.mode is Mode.FAULT and cmd.p_setpoint == held
    c.clear_fault()
    cmd = c.step(DT, (0.0, 0.0, 0.017), force())
    assert cmd.mode is Mode.FREE
    assert np.max(np.abs(np.array(cmd.p_setpoint) - np.array(held))) < 1e-5


def test_nan_reference_is_a_fault_too():
    c = started()
    cmd = c.step(DT, (math.nan, 0.0, 0.015), force())
    assert cmd.mode is Mode.FAULT and "reference" in cmd.fault and cmd.p_setpoint == P0


def test_outputs_are_bounded():
    cfg = AdmittanceConfig(workspace_max_m=(0.03, 0.03, 0.0152))
    c = started(cfg)
    for _ in range(2000):  # 50 mN (above F_d, below the threshold): the offset grows to its bound
        cmd = c.step(DT, (0.0, 0.0, 0.0150), force(fz=0.05))
        assert abs(cmd.offset[2]) <= cfg.max_offset_m + 1e-15
    prev = np.array(c.p_setpoint)
    cmd = c.step(DT, (0.01, -0.01, 0.03), force())  # a 1 cm jump of the master
    step = np.abs(np.array(cmd.p_setpoint) - prev)
    assert np.all(step <= cfg.max_setpoint_speed_m_per_s * DT + 1e-15)
    for _ in range(3000):
        cmd = c.step(DT, (0.01, -0.01, 0.03), force())
    assert cmd.p_setpoint[2] == pytest.approx(0.0152)  # workspace box


def test_approach_speed_into_the_tissue_is_limited_in_firm_contact():
    c = started()
    start = np.array(c.p_setpoint)
    for k in range(100):  # master dives at 5 mm/s while the tissue pushes back with 25 mN
        c.step(DT, (0.0, 0.0, 0.015 + 5e-6 * (k + 1)), force(fz=-0.025))
    advance = c.p_setpoint[2] - start[2]
    assert advance <= 100 * DT * 5e-4 + 1e-12


def test_compliance_off_is_the_position_loop_without_force_loop():
    c = started(enabled=False)
    for _ in range(50):
        cmd = c.step(DT, (0.0, 0.0, 0.0151), force(fz=-0.5))
    assert cmd.mode is Mode.FREE and not cmd.alert
    assert cmd.p_setpoint == pytest.approx((0.0, 0.0, 0.0151))
    assert c.step(DT, P0, ForceEstimate(0, 0, 0, 0, False, "nan", 0)).mode is Mode.FREE


def test_joint_reference_is_eq4_eq5_against_finite_differences():
    kin = OmsrKinematics()
    w = 2 * math.pi * 2.0

    def p(t: float) -> np.ndarray:
        return np.array([1e-3 * math.sin(w * t), 5e-4 * math.cos(w * t), 0.015 + 1e-3 * t])

    def v(t: float) -> np.ndarray:
        return np.array([1e-3 * w * math.cos(w * t), -5e-4 * w * math.sin(w * t), 1e-3])

    def a(t: float) -> np.ndarray:
        return np.array([-1e-3 * w * w * math.sin(w * t), -5e-4 * w * w * math.cos(w * t), 0.0])

    t, h = 0.13, 1e-5
    cmd = AdmittanceCommand(
        tuple(p(t)), tuple(v(t)), tuple(a(t)), (0.0, 0.0, 0.0), Mode.FREE, False, True, ""
    )
    q, qd, qdd = joint_reference(kin, cmd)
    qm, q0, qp = (kin.inverse(p(t + s)) for s in (-h, 0.0, h))
    np.testing.assert_allclose(q, q0, atol=1e-12)
    np.testing.assert_allclose(qd, (qp - qm) / (2 * h), rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(qdd, (qp - 2 * q0 + qm) / h**2, rtol=1e-3, atol=1e-5)
