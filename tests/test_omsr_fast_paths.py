"""The simulation's float fast paths (true tip, past tip, microscope) against the pose path."""

from __future__ import annotations

import numpy as np

from vitreo.kinematics.omsr import OmsrGeometry, OmsrKinematics
from vitreo.sim.microscope_scene import load_microscope_scene
from vitreo.sim.omsr_drives import default_drive_params
from vitreo.sim.omsr_microscope import IdealMicroscope
from vitreo.sim.omsr_robot import MotionErrorModel, OmsrRobot, PlantErrors

KIN = OmsrKinematics()


def _robot(seed: int, theta: float) -> tuple[OmsrRobot, PlantErrors]:
    errors = PlantErrors.draw(
        OmsrGeometry(), MotionErrorModel(), default_drive_params(), np.random.default_rng(seed)
    )
    q = KIN.inverse_actuated((0.5e-3, -0.4e-3, 0.011))
    return OmsrRobot(errors, [q[0], q[1], q[2], theta, 0.1]), errors


def test_float_tip_paths_equal_the_pose_and_the_closed_form_deflection() -> None:
    robot, errors = _robot(5, 0.7)
    q = KIN.inverse_actuated((1.5e-3, 0.8e-3, 0.0118))
    robot.servo_jp([q[0], q[1], q[2], -0.4, 0.2])
    for _ in range(120):
        robot.step()
    unloaded = np.array(robot.true_tip_xyz())
    assert np.array_equal(unloaded, robot.true_tip())
    f = np.array([0.03, -0.02, 0.05])  # N, robot frame
    robot.apply_external_force(tuple(f.tolist()))
    R = robot.true_tool_state().T_robot_tool[:3, :3]
    expected = R @ errors.compliance_tool @ R.T @ f  # numpy, tool-frame compliance
    assert np.allclose(np.array(robot.true_tip_xyz()) - unloaded, expected, rtol=0, atol=1e-17)
    assert robot.true_jaw_rad() == robot.true_tool_state().jaw_opening_rad
    # the past tip (what the microscope exposes) equals the pose path at every look-back time
    for t in (0.0, 0.031, 0.0605, robot.t_s):
        assert robot.tip_at(t) == tuple(robot.tool_state(t).p_tip.tolist())


def test_microscope_with_the_tip_shortcut_sees_the_same_pixels() -> None:
    scene = load_microscope_scene("paper")
    robots = [_robot(2, 0.2)[0] for _ in range(2)]
    mics = [
        IdealMicroscope(
            scene.camera(),
            scene.T_cam_robot(),
            r.tool_state,
            tip_position=r.tip_at if i else None,
            rng=np.random.default_rng(9),
        )
        for i, r in enumerate(robots)
    ]
    q = KIN.inverse_actuated((1e-3, 1e-3, 0.0112))
    frames = 0
    for r in robots:
        r.servo_jp([q[0], q[1], q[2], 0.2, 0.1])
    for _ in range(300):
        obs = [m.poll(r.t_s) for m, r in zip(mics, robots, strict=True)]
        if obs[0] is not None:
            frames += 1
            assert obs[1] is not None and obs[0].ok and obs[1].ok
            assert np.array_equal(obs[0].uv, obs[1].uv) and obs[0].stamp_s == obs[1].stamp_s
        else:
            assert obs[1] is None
        for r in robots:
            r.step()
    assert frames >= 15
