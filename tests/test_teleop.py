"""Teleoperation: master-to-robot mapping, clutch, tremor filter, force feedback, the simulated
Sigma.7-like master and the scripted operator, against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from vitreo.config import ConfigError, validate_model
from vitreo.control.teleop import HapticReading, TeleopConfig, TeleopMapping
from vitreo.geometry.se3 import so3_exp
from vitreo.sim.haptic import (
    HapticDeviceConfig,
    OperatorPath,
    ScriptedOperator,
    SimHapticDevice,
    tremor,
)
from vitreo.sim.operator import OperatorConfig, peel_and_insertion_path
from vitreo.sim.tissue import EyePhantom

DT = 1e-3


def reading(x: float, y: float, z: float, t: float, clutch: bool = False) -> HapticReading:
    return HapticReading(x, y, z, clutch=clutch, stamp_s=t)


def test_scaled_rotated_mapping():
    R = so3_exp(np.array([0.0, 0.0, math.pi / 2]))
    m = TeleopMapping(TeleopConfig(motion_scale=0.2), R)
    m.reset(reading(0.1, 0.2, 0.3, 0.0), (0.0, 0.0, 0.015))
    p = (0.0, 0.0, 0.0)
    for k in range(3000):
        p, _ = m.step(k * DT, reading(0.1 + 0.01, 0.2, 0.3, k * DT))
    np.testing.assert_allclose(p, np.array([0, 0, 0.015]) + 0.2 * R @ [0.01, 0, 0], atol=1e-9)


def test_clutch_freezes_the_robot_and_reanchors_without_a_jump():
    m = TeleopMapping(TeleopConfig(motion_scale=0.5))
    m.reset(reading(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.01))
    p = (0.0, 0.0, 0.0)
    for k in range(2000):
        p, _ = m.step(k * DT, reading(0.002, 0.0, 0.0, k * DT))
    assert p[0] == pytest.approx(0.001, abs=1e-9)
    for k in range(2000, 4000):  # clutched: the hand moves 5 cm, the robot does not
        p, _ = m.step(k * DT, reading(0.052, 0.0, 0.0, k * DT, clutch=True))
    assert p[0] == pytest.approx(0.001, abs=1e-9)
    m.step(4000 * DT, reading(0.052, 0.0, 0.0, 4000 * DT))  # released where the hand is
    for k in range(4001, 6000):  # then 2 mm more of hand -> 1 mm more of robot
        p, _ = m.step(k * DT, reading(0.054, 0.0, 0.0, k * DT))
    assert p[0] == pytest.approx(0.002, abs=1e-9)


def test_tremor_filter_attenuates_10Hz_as_designed():
    cfg = TeleopConfig(motion_scale=1.0)
    m = TeleopMapping(cfg)
    m.reset(reading(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    amp = 100e-6
    out = []
    for k in range(4000):
        t = k * DT
        p, _ = m.step(t, reading(amp * math.sin(2 * math.pi * 10.0 * t), 0.0, 0.0, t))
        out.append(p[0])
    gain = np.max(np.abs(out[2000:])) / amp
    sos = signal.butter(cfg.tremor_order, cfg.tremor_cutoff_hz, fs=1000.0, output="sos")
    _, h = signal.sosfreqz(sos, worN=[10.0], fs=1000.0)
    assert gain == pytest.approx(abs(h[0]), rel=0.02)
    assert gain < 0.1  # more than 20 dB at the tremor frequency


def test_stale_or_nan_master_reading_freezes_the_reference():
    m = TeleopMapping()
    m.reset(reading(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.01))
    for k in range(500):
        m.step(k * DT, reading(0.0, 0.0, 0.0, k * DT))
    p, _ = m.step(0.6, reading(0.01, 0.0, 0.0, 0.5))  # 100 ms old
    assert m.stale and p == pytest.approx((0.0, 0.0, 0.01), abs=1e-12)
    p, _ = m.step(0.601, reading(math.nan, 0.0, 0.0, 0.601))
    assert m.stale and p == pytest.approx((0.0, 0.0, 0.01), abs=1e-12)


def test_force_feedback_gain_alert_and_bound():
    m = TeleopMapping(TeleopConfig(force_feedback_gain=10.0, alert_force_N=1.5, max_force_N=3.0))
    assert m.feedback_force((0.0, 0.0, -0.02), False) == pytest.approx((0.0, 0.0, -0.2))
    # over threshold: 10 * 0.07 + 1.5 N along the force = 2.2 N
    assert m.feedback_force((0.0, 0.0, -0.07), True) == pytest.approx((0.0, 0.0, -2.2))
    big = m.feedback_force((0.3, 0.4, 0.0), True)
    assert math.hypot(*big) == pytest.approx(3.0)
    assert m.feedback_force((math.nan, 0.0, 0.0), True) == (0.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="alert_force_N"):
        validate_model(TeleopConfig, {"alert_force_N": 5.0, "max_force_N": 3.0})
    with pytest.raises(ConfigError, match="Nyquist"):
        validate_model(TeleopConfig, {"tremor_cutoff_hz": 600.0})


def constant_path(x: float, n: int = 9000) -> OperatorPath:
    t = np.arange(n) / 3000.0
    xs = np.tile([x, 0.0, 0.0], (n, 1))
    return OperatorPath(t, xs, np.zeros(n), np.zeros(n, bool), ["forceps"] * n)


def test_haptic_handle_settles_at_hand_plus_force_over_hand_stiffness():
    cfg = HapticDeviceConfig()
    dev = SimHapticDevice(ScriptedOperator(constant_path(0.01)), cfg)
    dev.command_force(1.5, 0.0, 0.0)
    r = dev.read(2.0)
    assert r.x == pytest.approx(0.01 + 1.5 / cfg.hand_stiffness_N_per_m, rel=1e-4)
    assert r.stamp_s == pytest.approx(2.0, abs=1 / 3000)
    dev.command_force(100.0, 0.0, 0.0)  # clipped to the device's 20 N
    assert dev.rendered_force == pytest.approx((20.0, 0.0, 0.0))


def test_tremor_is_about_100um_at_about_10Hz():
    rng = np.random.default_rng(0)
    t = np.arange(0, 10, 1 / 3000)
    x = tremor(t, rng, 100e-6, 10.0)
    assert np.max(np.abs(x), axis=0) == pytest.approx([100e-6] * 3)
    spec = np.abs(np.fft.rfft(x[:, 0]))
    f = np.fft.rfftfreq(t.size, 1 / 3000)
    assert 8.0 <= f[np.argmax(spec)] <= 12.0


def test_operator_path_peels_then_inserts_with_pushes_into_the_tissue():
    phantom = EyePhantom()
    cfg = OperatorConfig(push_probability_peel=1.0, push_probability_insertion=1.0)
    path, p0, t_change = peel_and_insertion_path(np.random.default_rng(1), phantom, 0.2, cfg)
    assert path.tool[0] == "forceps" and path.tool[-1] == "needle"
    assert path.t_s[np.argmax(np.array(path.tool) == "needle")] == pytest.approx(t_change, abs=1e-3)
    assert phantom.indentation(tuple(p0)) == pytest.approx(-cfg.hover_height_m, abs=1e-9)
    assert path.push_mask.any()
    # the hand's deepest point (robot scale) is beyond the planned press depth: a push
    deepest = max(phantom.indentation(tuple(p0 + 0.2 * x)) for x in path.x_m[path.push_mask][::50])
    assert deepest > cfg.press_depth_m[0] + cfg.push_depth_m[0] * 0.5
