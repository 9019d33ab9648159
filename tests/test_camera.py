"""Pinhole camera: projection round trips and every Jacobian against central finite differences."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vitreo import geometry as g
from vitreo.camera import PinholeCamera


@pytest.fixture
def cam() -> PinholeCamera:
    return PinholeCamera.from_intrinsics(3333.3, 3100.0, 960.0, 540.0, 1920, 1080)


def _points(rng: np.random.Generator, n: int = 30) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(-3e-3, 3e-3, n), rng.uniform(-3e-3, 3e-3, n), rng.uniform(7e-3, 13e-3, n)]
    )


def _fd(f, x: np.ndarray, eps: float) -> np.ndarray:
    cols = []
    for i in range(len(x)):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.column_stack(cols)


def test_footprint_constructor(cam: PinholeCamera) -> None:
    c = PinholeCamera.from_pixel_footprint(3e-6, 10e-3, 1920, 1080)
    assert c.fx == pytest.approx(3333.333, rel=1e-6)
    assert c.pixel_footprint(10e-3)[0] == pytest.approx(3e-6)
    # One pixel step at 10 mm depth moves 3 um.
    p = c.backproject(np.array([[100.0, 50.0], [101.0, 50.0]]), 10e-3)
    assert np.linalg.norm(p[1] - p[0]) == pytest.approx(3e-6, rel=1e-9)


def test_project_backproject_round_trip(cam: PinholeCamera) -> None:
    rng = np.random.default_rng(0)
    p = _points(rng)
    uv = cam.project(p)
    np.testing.assert_allclose(cam.backproject(uv, p[:, 2]), p, atol=1e-15)
    rays = cam.ray(uv)
    np.testing.assert_allclose(rays, p / np.linalg.norm(p, axis=1, keepdims=True), atol=1e-12)
    assert cam.project(p[0]).shape == (2,)


def test_project_points_matches_opencv(cam: PinholeCamera) -> None:
    import cv2

    rng = np.random.default_rng(1)
    R = Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix()
    T = g.make_transform(R, [1e-3, -2e-3, 10e-3])
    p = 1e-3 * rng.uniform(-2, 2, (20, 3))
    uv_cv, _ = cv2.projectPoints(p, cv2.Rodrigues(R)[0], T[:3, 3], cam.K, None)
    np.testing.assert_allclose(cam.project_points(T, p), uv_cv.reshape(-1, 2), atol=1e-8)


def test_jacobian_p_cam_finite_differences(cam: PinholeCamera) -> None:
    rng = np.random.default_rng(2)
    for p in _points(rng, 20):
        np.testing.assert_allclose(
            cam.jacobian_p_cam(p), _fd(cam.project, p, 1e-8), rtol=1e-5, atol=1e-3
        )


def test_jacobian_pose_finite_differences_and_eq22_entries(cam: PinholeCamera) -> None:
    rng = np.random.default_rng(3)
    T = g.make_transform(Rotation.from_rotvec([0.3, 0.1, -0.2]).as_matrix(), [0.5e-3, -1e-3, 10e-3])
    for pw in 1e-3 * rng.uniform(-2, 2, (15, 3)):
        p_cam = g.transform_points(T, pw)
        J = cam.jacobian_pose(p_cam)

        def f(d: np.ndarray, pw=pw) -> np.ndarray:
            return cam.project_points(g.left_perturb(T, d), pw)

        np.testing.assert_allclose(J, _fd(f, np.zeros(6), 1e-7), rtol=1e-5, atol=1e-2)
        x, y, z = p_cam
        # The corrected entries of eq. (22) (1-based (1,5) and (2,4)).
        assert J[0, 4] == pytest.approx(cam.fx + cam.fx * x**2 / z**2)
        assert J[1, 3] == pytest.approx(-cam.fy - cam.fy * y**2 / z**2)


def test_jacobian_p_world_finite_differences(cam: PinholeCamera) -> None:
    rng = np.random.default_rng(4)
    T = g.make_transform(Rotation.from_rotvec([-0.2, 0.4, 0.1]).as_matrix(), [1e-3, 0.0, 11e-3])
    for pw in 1e-3 * rng.uniform(-2, 2, (15, 3)):
        np.testing.assert_allclose(
            cam.jacobian_p_world(T, pw),
            _fd(lambda q: cam.project_points(T, q), pw, 1e-9),
            rtol=1e-5,
            atol=1e-2,
        )
    # Batched shape.
    assert cam.jacobian_p_world(T, 1e-3 * rng.uniform(-1, 1, (4, 3))).shape == (4, 2, 3)


def test_bad_inputs_raise_clear_errors(cam: PinholeCamera) -> None:
    with pytest.raises(ValueError, match="behind the camera"):
        cam.project(np.array([[0.0, 0.0, 0.01], [0.0, 0.0, -0.01]]))
    with pytest.raises(ValueError, match="point 1"):
        cam.project(np.array([[0.0, 0.0, 0.01], [0.0, 0.0, -0.01]]))
    with pytest.raises(ValueError, match="non-finite"):
        cam.project(np.array([0.0, np.nan, 0.01]))
    with pytest.raises(ValueError, match="singular"):
        PinholeCamera(np.diag([0.0, 1.0, 1.0]), 10, 10)
    with pytest.raises(ValueError, match="non-finite"):
        PinholeCamera(np.array([[np.inf, 0, 1], [0, 1, 1], [0, 0, 1]]), 10, 10)
    with pytest.raises(ValueError, match="depth"):
        cam.backproject([10.0, 10.0], -1.0)
    with pytest.raises(ValueError, match="shape"):
        cam.project(np.zeros((3, 2)))


def test_zoom_changes_focal_only(cam: PinholeCamera) -> None:
    z = cam.with_zoom(1.5)
    assert z.fx == pytest.approx(1.5 * cam.fx) and z.cx == cam.cx
    assert z.in_image([[0.0, 0.0], [-5.0, 0.0]]).tolist() == [True, False]
