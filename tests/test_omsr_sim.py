"""Simulated OmSR plant and ideal microscope: ground truth, compliance, history, rate/latency, zoom."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vitreo.camera import PinholeCamera
from vitreo.devices.protocols import Microscope, ToolState
from vitreo.kinematics.omsr import OmsrGeometry, OmsrKinematics
from vitreo.sim.microscope_scene import load_microscope_scene
from vitreo.sim.omsr_drives import default_drive_params
from vitreo.sim.omsr_microscope import IdealMicroscope
from vitreo.sim.omsr_robot import MotionErrorModel, OmsrRobot, PlantErrors

KIN = OmsrKinematics()


def home(p=(0.0, 0.0, 0.011), theta: float = 0.0) -> list[float]:
    q = KIN.inverse_actuated(p)
    return [q[0], q[1], q[2], theta, 0.0]


def test_perfect_plant_reproduces_the_nominal_kinematics() -> None:
    robot = OmsrRobot(
        PlantErrors.none(OmsrGeometry(), default_drive_params()), home((1e-3, 2e-3, 0.0105), 0.4)
    )
    T = robot.true_tool_state().T_robot_tool
    q = home((1e-3, 2e-3, 0.0105), 0.4)
    assert np.allclose(T, KIN.tool_pose([KIN.psi_from_rod(q[0]), q[1], q[2], 0.4]), atol=1e-15)
    assert np.allclose(robot.true_tip(), [1e-3, 2e-3, 0.0105], atol=1e-15)


def test_drawn_errors_are_seeded_and_move_the_tip() -> None:
    drives = default_drive_params()
    a = PlantErrors.draw(OmsrGeometry(), MotionErrorModel(), drives, np.random.default_rng(4))
    b = PlantErrors.draw(OmsrGeometry(), MotionErrorModel(), drives, np.random.default_rng(4))
    assert a.geometry == b.geometry and a.backlash == b.backlash
    assert a.geometry.l7_m != OmsrGeometry().l7_m
    robot = OmsrRobot(a, home())
    err = np.linalg.norm(robot.true_tip() - [0.0, 0.0, 0.011])
    assert 1e-7 < err < 2e-4


def test_external_force_deflects_the_tip_through_the_compliance() -> None:
    errors = PlantErrors.draw(
        OmsrGeometry(), MotionErrorModel(), default_drive_params(), np.random.default_rng(1)
    )
    robot = OmsrRobot(errors, home(theta=0.3))
    p0 = robot.true_tip()
    f = np.array([0.02, -0.01, 0.04])  # N
    robot.apply_external_force(f)
    R = robot.true_tool_state().T_robot_tool[:3, :3]
    expected = R @ errors.compliance_tool @ R.T @ f  # closed form, tool-frame compliance
    assert np.allclose(robot.true_tip() - p0, expected, atol=1e-15)
    with pytest.raises(ValueError, match="finite"):
        robot.apply_external_force([math.nan, 0, 0])


def test_tool_state_looks_back_in_time() -> None:
    robot = OmsrRobot(PlantErrors.none(OmsrGeometry(), default_drive_params()), home())
    robot.servo_jp(home((1e-3, 0.0, 0.011)))
    tips = []
    for _ in range(300):
        robot.step()
        tips.append(robot.true_tip())
    assert np.allclose(robot.tool_state(0.1).p_tip, tips[99], atol=1e-15)
    assert np.allclose(robot.tool_state(10.0).p_tip, tips[-1], atol=1e-15)


def test_encoder_log_looks_back_in_time() -> None:
    """``measured_jp_at`` returns the encoder readings of a past tick, also across a stretch
    skipped at rest, and needs the log switched on."""
    robot = OmsrRobot(
        PlantErrors.none(OmsrGeometry(), default_drive_params()), home(), record_encoders=True
    )
    robot.servo_jp(home((1e-3, 0.0, 0.011)))
    readings = []
    for _ in range(400):
        robot.step()
        readings.append(robot.measured_jp)
    assert robot.measured_jp_at(0.1) == readings[99]
    assert readings[99] != readings[-1]  # the robot was moving then
    assert robot.measured_jp_at(robot.t_s) == robot.measured_jp
    while not robot.at_rest():
        robot.step()
    t_rest = robot.t_s
    robot.advance_at_rest(50)
    assert robot.measured_jp_at(t_rest + 0.02) == robot.measured_jp
    assert robot.measured_jp_at(-1.0) == robot.measured_jp_at(robot.t_s - robot.HISTORY_S)
    with pytest.raises(RuntimeError, match="record_encoders"):
        OmsrRobot(PlantErrors.none(OmsrGeometry(), default_drive_params()), home()).measured_jp_at(
            0.0
        )


class StillTool:
    def __init__(self, p: np.ndarray) -> None:
        self.T = np.eye(4)
        self.T[:3, 3] = p
        self.calls: list[float] = []

    def __call__(self, t: float) -> ToolState:
        self.calls.append(t)
        return ToolState(self.T)


def test_ideal_microscope_rate_latency_projection_and_zoom() -> None:
    scene = load_microscope_scene("paper")
    cam, T = scene.camera(), scene.T_cam_robot()
    tool = StillTool(np.array([0.5e-3, -1e-3, 0.0112]))
    mic = IdealMicroscope(cam, T, tool, rate_hz=50.0, latency_s=0.03, pixel_noise_px=0.0)
    assert isinstance(mic, Microscope)
    got = [(t, mic.poll(t)) for t in np.arange(0.0, 0.2, 0.001)]
    frames = [(t, o) for t, o in got if o is not None]
    # frame k (exposed at k/50 s) becomes available 30 ms later, once
    assert [round(o.stamp_s, 6) for _, o in frames] == [
        0.0,
        0.02,
        0.04,
        0.06,
        0.08,
        0.1,
        0.12,
        0.14,
        0.16,
    ]
    for t, o in frames:
        assert t >= o.stamp_s + 0.03 - 1e-9 and t < o.stamp_s + 0.031
    expected = cam.project(T[:3, :3] @ tool.T[:3, 3] + T[:3, 3])
    assert np.allclose(frames[0][1].uv, expected, atol=1e-9)
    # zoom: frames exposed after the change use (and carry) the new intrinsics
    zoomed = cam.with_zoom(1.5)
    mic.set_camera(zoomed)
    later = [o for o in (mic.poll(t) for t in np.arange(0.2, 0.3, 0.001)) if o is not None]
    assert later[-1].camera is zoomed
    assert np.allclose(
        later[-1].uv, zoomed.project(T[:3, :3] @ tool.T[:3, 3] + T[:3, 3]), atol=1e-9
    )
    assert not np.allclose(later[-1].uv, expected, atol=1.0)


def test_ideal_microscope_noise_and_lost_tip() -> None:
    scene = load_microscope_scene("paper")
    cam, T = scene.camera(), scene.T_cam_robot()
    tool = StillTool(np.array([0.0, 0.0, 0.011]))
    mic = IdealMicroscope(
        cam, T, tool, latency_s=0.0, pixel_noise_px=0.5, rng=np.random.default_rng(0)
    )
    uv = np.array(
        [o.uv for o in (mic.poll(t) for t in np.arange(0, 20.0, 1 / 60)) if o is not None]
    )
    true = cam.project(T[:3, :3] @ tool.T[:3, 3] + T[:3, 3])
    assert np.std(uv - true, axis=0) == pytest.approx([0.5, 0.5], rel=0.1)
    far = StillTool(np.array([0.0, 0.02, 0.011]))  # 2 cm aside (robot y): outside the image
    obs = IdealMicroscope(cam, T, far, latency_s=0.0).poll(0.0)
    assert obs is not None and not obs.ok and np.all(np.isnan(obs.uv))
    with pytest.raises(ValueError, match="finite"):
        mic.poll(math.nan)
    with pytest.raises(ValueError, match="rate_hz"):
        IdealMicroscope(cam, T, tool, rate_hz=0.0)
    assert isinstance(cam, PinholeCamera)
