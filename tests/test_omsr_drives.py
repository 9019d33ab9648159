"""Simulated joint drives: limits, settling, encoder quantisation, backlash, fixed point."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vitreo.sim.omsr_drives import JointDrives, default_drive_params

Q0 = [0.012, 0.0, 0.011, 0.0, 0.0]


def run(d: JointDrives, sp: list[float], ticks: int) -> np.ndarray:
    d.servo_jp(sp)
    out = []
    for _ in range(ticks):
        d.step()
        out.append(d._xm.copy())
    return np.array(out)


def test_step_settles_on_setpoint_within_the_in_position_window() -> None:
    d = JointDrives(default_drive_params(), Q0)
    sp = [0.0125, 0.03, 0.0108, 0.2, 0.1]
    run(d, sp, 800)
    for i, p in enumerate(d.params):
        assert abs(d.measured_jp[i] - sp[i]) <= 2.5 * p.encoder_resolution, p.name
    assert d.at_rest()


def test_cruise_speed_is_the_velocity_limit_and_acceleration_is_current_limited() -> None:
    params = default_drive_params()
    d = JointDrives(params, Q0)
    traj = run(d, [0.022, 0.0, 0.011, 0.0, 0.0], 1500)
    v = np.diff(traj[:, 0]) / d.dt
    p = params[0]
    assert v.max() <= p.velocity_limit * 1.02
    assert v.max() >= p.velocity_limit * 0.98  # a 10 mm move reaches the limit
    a_max = p.force_per_amp * p.current_limit_A / p.inertia
    assert np.abs(np.diff(v) / d.dt).max() <= a_max * 1.001
    # time to cover 10 mm at the speed limit, closed form d / v (+ the short ramps)
    t_cross = np.argmax(traj[:, 0] >= 0.012 + 0.009) * d.dt
    assert 0.009 / p.velocity_limit <= t_cross <= 0.009 / p.velocity_limit + 0.1


def test_encoder_is_quantised_and_backlash_is_invisible_to_it() -> None:
    params = default_drive_params()
    bl = [20e-6, 0.0, 0.0, 0.0, 0.0]
    d = JointDrives(params, Q0, backlash=bl)
    res = params[0].encoder_resolution
    run(d, [0.0121, 0.0, 0.011, 0.0, 0.0], 600)
    enc = d.measured_jp[0]
    assert math.isclose(enc / res, round(enc / res), abs_tol=1e-6)
    # moving up: the load trails the motor by half the dead band
    assert d.load_jp[0] == pytest.approx(d._xm[0] - 10e-6, abs=1e-12)
    run(d, [0.0120, 0.0, 0.011, 0.0, 0.0], 600)
    assert d.load_jp[0] == pytest.approx(d._xm[0] + 10e-6, abs=1e-12)


def test_rest_is_an_exact_fixed_point_and_bad_setpoints_raise() -> None:
    d = JointDrives(default_drive_params(), Q0)
    run(d, [0.0122, 0.01, 0.0111, 0.0, 0.0], 800)
    assert d.at_rest()
    before = (d.measured_jp, d.load_jp, d.measured_jv)
    run(d, d.setpoint_jp, 50)
    assert (d.measured_jp, d.load_jp, d.measured_jv) == before
    with pytest.raises(ValueError, match="servo_jp"):
        d.servo_jp([math.nan, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="q0"):
        JointDrives(default_drive_params(), [0.0, 0.0])


def test_drives_and_robot_implement_the_joint_drives_protocol() -> None:
    from vitreo.devices.protocols import JointDrives as JointDrivesProtocol
    from vitreo.kinematics.omsr import OmsrGeometry
    from vitreo.sim.omsr_robot import OmsrRobot, PlantErrors

    d = JointDrives(default_drive_params(), Q0)
    robot = OmsrRobot(PlantErrors.none(OmsrGeometry(), default_drive_params()), Q0)
    assert isinstance(d, JointDrivesProtocol) and isinstance(robot, JointDrivesProtocol)
