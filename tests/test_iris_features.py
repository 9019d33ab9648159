"""Iris features: the analytic conic against independent projections, the least-squares fit
against OpenCV-drawn ellipses, rendered against analytic features, and invalid cases."""

import math

import cv2
import numpy as np
import pytest

from vitreo.geometry.se3 import inverse, make_transform, se3_exp
from vitreo.sensing.eye_geometry import (
    EyeSceneConfig,
    T_eye_tip_site,
    T_world_eye,
    iris_centre_eye,
    iris_radius_m,
    marker_eye,
    tool_geometry,
)
from vitreo.sensing.iris import (
    N_FEATURES,
    analytic_features,
    analytic_features_batch,
    camera_features,
    ellipse_parameters,
    features_from_images,
    fit_conic,
    image_scaling,
)
from vitreo.sim.injection_path import reference_path

CFG = EyeSceneConfig()
W, H = 640, 480
#: Stated tolerance of rendered vs analytic features, in pixels / radians (see docs).
TOL_CENTRE_PX, TOL_AXIS_PX, TOL_THETA_RAD, TOL_TILT_RAD, TOL_MARKER_PX = 0.5, 0.5, 0.02, 0.01, 0.5


def _final_world() -> np.ndarray:
    return T_world_eye(CFG) @ T_eye_tip_site(CFG)


def _projected_iris(T_world_tip, eye_rotation=(0.0, 0.0, 0.0), k=0, n=200):
    """Independent projection with PinholeCamera.project_points of 3D iris-edge points."""
    geo = tool_geometry(CFG)
    T_world_cam = T_world_tip @ geo.T_tip_cams[k]
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = iris_radius_m(CFG)
    c = iris_centre_eye(CFG)
    p_eye = np.column_stack([r * np.cos(t), r * np.sin(t), np.full(n, c[2])])
    T_we = T_world_eye(CFG, eye_rotation)
    p_world = (T_we[:3, :3] @ p_eye.T).T + T_we[:3, 3]
    uv = geo.camera.project_points(inverse(T_world_cam), p_world)
    m_world = T_we[:3, :3] @ marker_eye(CFG) + T_we[:3, 3]
    uv_m = geo.camera.project_points(inverse(T_world_cam), m_world[None])[0]
    return uv, uv_m


@pytest.mark.parametrize("node", [0, 4, 8])
@pytest.mark.parametrize("k", [0, 1])
def test_analytic_conic_passes_through_independently_projected_iris_points(node, k):
    rot = np.radians([3.0, -2.0, 0.0])
    T = reference_path(CFG, rot).nodes[node]
    fv = analytic_features(CFG, T, rot)
    assert fv.valid
    c1, c2, c3, c4, c5 = fv.values[7 * k : 7 * k + 5]
    uv, uv_m = _projected_iris(T, rot, k)
    u0, v0, s = image_scaling(W, H)
    x, y = (uv[:, 0] - u0) / s, (uv[:, 1] - v0) / s
    resid = x * x + c1 * x * y + c2 * y * y + c3 * x + c4 * y + c5
    assert np.max(np.abs(resid)) < 1e-12
    # The LS fit of exact points recovers the conic.
    np.testing.assert_allclose(fit_conic(x, y), fv.values[7 * k : 7 * k + 5], rtol=1e-8, atol=1e-12)
    # Tilt and marker distance against OpenCV's ellipse centre of the projected points.
    (uc, vc), _, _ = cv2.fitEllipseDirect(uv.astype(np.float32))
    d = np.array([uc - uv_m[0], vc - uv_m[1]]) / s
    assert fv.values[7 * k + 5] == pytest.approx(math.atan2(d[1], d[0]), abs=1e-4)
    assert fv.values[7 * k + 6] == pytest.approx(np.hypot(*d), abs=1e-4)


def test_batch_equals_single_and_accepts_per_sample_rotations():
    path = reference_path(CFG)
    rots = np.radians(np.random.default_rng(0).uniform(-4, 4, (5, 3)))
    rots[:, 2] = 0.0
    T = path.dense[::40]
    vals, ok = analytic_features_batch(CFG, T, rots)
    for i in range(len(T)):
        fv = analytic_features(CFG, T[i], rots[i])
        assert fv.valid == ok[i]
        np.testing.assert_allclose(vals[i], fv.values, atol=1e-12)


def test_invalid_views_are_flagged_and_nan():
    T = _final_world()
    away = T @ make_transform(np.diag([1.0, -1.0, -1.0]), np.zeros(3))  # cameras turned away
    far = T.copy()
    far[:3, 3] -= T[:3, 2] * 2.0  # 2 m back: the iris shrinks below min_iris_px
    sideways = T @ se3_exp(np.array([0.0, 0.05, 0.0, 0.0, 0.0, 0.0]))  # iris out of the image
    vals, ok = analytic_features_batch(CFG, np.stack([T, away, far, sideways]))
    assert ok.tolist() == [True, False, False, False]
    assert np.all(np.isnan(vals[1:]))
    fv = analytic_features(CFG, far)
    assert not fv.valid and np.all(np.isnan(fv.values))
    assert fv.reason == "left: iris too small; right: iris too small"
    assert "iris out of view" in analytic_features(CFG, sideways).reason


def _draw_eye(centre, axes, angle_deg, marker_uv, ss=4):
    """Synthetic frame, independent of OpenCV's drawing: each pixel's colour is the coverage of
    the red iris ellipse, the blue pupil (half size) and a green marker disc (radius 5 px),
    estimated with ss x ss sub-samples (pixel centres at integer coordinates)."""
    off = (np.arange(ss) + 0.5) / ss - 0.5
    v, u = np.mgrid[0:H, 0:W].astype(float)
    th = math.radians(angle_deg)
    cover = {"iris": 0.0, "pupil": 0.0, "marker": 0.0}
    for dv in off:
        for du in off:
            x, y = u + du - centre[0], v + dv - centre[1]
            xr, yr = x * math.cos(th) + y * math.sin(th), -x * math.sin(th) + y * math.cos(th)
            q = (xr / axes[0]) ** 2 + (yr / axes[1]) ** 2
            cover["iris"] = cover["iris"] + (q <= 1.0)
            cover["pupil"] = cover["pupil"] + (q <= 0.25)
            cover["marker"] = cover["marker"] + (
                np.hypot(u + du - marker_uv[0], v + dv - marker_uv[1]) <= 5.0
            )
    n = ss * ss
    iris, pupil, marker = cover["iris"] / n, cover["pupil"] / n, cover["marker"] / n
    red, blue, green = iris - pupil, pupil, marker
    bg = np.clip(1.0 - red - blue - green, 0.0, 1.0)
    img = (
        bg[..., None] * np.array([235, 235, 235])
        + red[..., None] * np.array([220, 20, 20])
        + blue[..., None] * np.array([20, 30, 220])
        + green[..., None] * np.array([20, 200, 30])
    )
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def test_segmentation_and_fit_recover_an_opencv_drawn_ellipse():
    img = _draw_eye((300.25, 250.5), (70.0, 45.0), 20.0, (360.0, 330.0))
    cf = camera_features(CFG, img)
    assert cf.valid, cf.reason
    uc, vc, a, b, theta = ellipse_parameters(cf.values[:5], W, H)
    assert (uc, vc) == (pytest.approx(300.25, abs=0.3), pytest.approx(250.5, abs=0.3))
    assert (a, b) == (pytest.approx(70.0, abs=0.5), pytest.approx(45.0, abs=0.5))
    assert theta == pytest.approx(math.radians(20.0), abs=0.01)
    assert cf.values[5] == pytest.approx(math.atan2(250.5 - 330.0, 300.25 - 360.0), abs=0.01)


def test_cut_occluded_or_missing_iris_is_invalid():
    border = _draw_eye((40.0, 250.0), (70.0, 45.0), 0.0, (100.0, 330.0))
    assert camera_features(CFG, border).reason == "iris touches the image border"
    occluded = _draw_eye((300.0, 250.0), (70.0, 45.0), 0.0, (360.0, 330.0))
    occluded[200:260, 330:380] = 0  # a dark instrument over part of the iris
    res = camera_features(CFG, occluded)
    assert not res.valid and "occluded" in res.reason and np.all(np.isnan(res.values))
    blank = np.full((H, W, 3), 235, np.uint8)
    assert camera_features(CFG, blank).reason == "iris not found"
    no_marker = _draw_eye((300.0, 250.0), (70.0, 45.0), 0.0, (-100.0, -100.0))
    assert "marker" in camera_features(CFG, no_marker).reason
    fv = features_from_images(CFG, blank, no_marker)
    assert not fv.valid and "left" in fv.reason and "right" in fv.reason
    assert fv.values.shape == (N_FEATURES,) and np.all(np.isnan(fv.values))
    with pytest.raises(ValueError, match="RGB uint8"):
        camera_features(CFG, blank.astype(float))


@pytest.fixture(scope="module")
def rendered_scene():
    import mujoco

    from vitreo.sim.eye_scene import SceneRenderer, build_model, set_tool_pose

    model = build_model(CFG)
    data = mujoco.MjData(model)
    renderer = SceneRenderer(model, CFG)

    def render(T_world_tip, rot=(0.0, 0.0)):
        data.qpos[model.joint("eye_rx").qposadr[0]] = rot[0]
        data.qpos[model.joint("eye_ry").qposadr[0]] = rot[1]
        set_tool_pose(model, data, T_world_tip)
        mujoco.mj_forward(model, data)
        return renderer.render_pair(data)

    yield render
    renderer.close()


@pytest.mark.parametrize(("node", "rot_deg"), [(0, (0.0, 0.0)), (4, (0.0, 0.0)), (8, (5.0, 5.0))])
def test_rendered_features_agree_with_analytic_within_the_stated_tolerance(
    rendered_scene, node, rot_deg
):
    rot = np.radians([rot_deg[0], rot_deg[1], 0.0])
    T = reference_path(CFG, rot).nodes[node]
    left, right = rendered_scene(T, rot[:2])
    fr = features_from_images(CFG, left, right)
    fa = analytic_features(CFG, T, rot)
    assert fr.valid, fr.reason
    _, _, s = image_scaling(W, H)
    for k in (0, 7):
        er = ellipse_parameters(fr.values[k : k + 5], W, H)
        ea = ellipse_parameters(fa.values[k : k + 5], W, H)
        assert np.all(np.abs(er[:2] - ea[:2]) < TOL_CENTRE_PX)
        assert np.all(np.abs(er[2:4] - ea[2:4]) < TOL_AXIS_PX)
        assert abs(er[4] - ea[4]) < TOL_THETA_RAD
        assert abs(fr.values[k + 5] - fa.values[k + 5]) < TOL_TILT_RAD
        assert abs(fr.values[k + 6] - fa.values[k + 6]) * s < TOL_MARKER_PX


def test_rendered_view_without_the_eye_is_invalid(rendered_scene):
    T = _final_world() @ make_transform(np.diag([1.0, -1.0, -1.0]), np.zeros(3))
    fv = features_from_images(CFG, *rendered_scene(T))
    assert not fv.valid and np.all(np.isnan(fv.values))


def test_ellipsoid_eye_renders_and_agrees_with_its_analytic_model():
    import mujoco

    from vitreo.sim.eye_scene import SceneRenderer, build_model, set_tool_pose

    cfg = EyeSceneConfig.model_validate(
        {"eye": {"shape": "ellipsoid", "ellipsoid_mm": [25.0, 23.0, 22.0]}}
    )
    model = build_model(cfg)
    data = mujoco.MjData(model)
    T = T_world_eye(cfg) @ T_eye_tip_site(cfg)
    set_tool_pose(model, data, T)
    mujoco.mj_forward(model, data)
    renderer = SceneRenderer(model, cfg)
    try:
        fr = features_from_images(cfg, *renderer.render_pair(data))
    finally:
        renderer.close()
    fa = analytic_features(cfg, T)
    assert fr.valid and fa.valid
    for k in (0, 7):
        er = ellipse_parameters(fr.values[k : k + 5], W, H)
        ea = ellipse_parameters(fa.values[k : k + 5], W, H)
        assert np.all(np.abs(er[:4] - ea[:4]) < TOL_AXIS_PX)
        assert abs(fr.values[k + 5] - fa.values[k + 5]) < TOL_TILT_RAD
