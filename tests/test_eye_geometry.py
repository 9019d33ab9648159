"""Injection geometry (paper 001, Sec. 2.1) and the reference path: site, final pose, the five
path rules, and the path moving with the eye."""

import math

import numpy as np
import pytest

from vitreo.config import ConfigError, validate_model
from vitreo.geometry.se3 import inverse
from vitreo.sensing.eye_geometry import (
    EyeSceneConfig,
    T_eye_tip_inserted,
    T_eye_tip_site,
    T_world_eye,
    ellipsoid_level,
    iris_centre_eye,
    limbus_point,
    marker_eye,
    outward_normal,
    site_eye,
    tool_geometry,
)
from vitreo.sensing.iris import analytic_features_batch
from vitreo.sim.injection_measures import needle_collides
from vitreo.sim.injection_path import PathConfig, path_clearance_m, reference_path

CFG = EyeSceneConfig()


def test_site_is_inferotemporal_on_the_sclera_at_the_chord_distance_from_the_limbus():
    s = site_eye(CFG)
    assert np.linalg.norm(s) == pytest.approx(0.012, abs=1e-12)  # on the 24 mm sphere
    assert s[0] > 0 and s[1] < 0  # temporal (+x) and inferior (-y)
    assert math.degrees(math.atan2(s[1], s[0])) == pytest.approx(-45.0, abs=1e-9)
    d = np.linalg.norm(s - limbus_point(CFG, math.radians(-45.0)))
    assert d == pytest.approx(0.00375, abs=1e-9)


def test_limbus_circle_lies_on_the_sphere_and_has_the_iris_diameter():
    p = limbus_point(CFG, 0.3)
    assert np.linalg.norm(p) == pytest.approx(0.012, abs=1e-12)
    assert np.hypot(p[0], p[1]) == pytest.approx(0.006, abs=1e-12)
    m = marker_eye(CFG)
    assert np.linalg.norm(m) == pytest.approx(0.012, abs=1e-12)
    assert math.degrees(math.atan2(m[1], m[0])) == pytest.approx(-45.0, abs=1e-9)


def test_final_pose_is_perpendicular_to_the_sclera_and_insertion_is_12_mm_deep():
    T = T_eye_tip_site(CFG)
    n = outward_normal(CFG, T[:3, 3])
    np.testing.assert_allclose(T[:3, 2], -n, atol=1e-12)  # needle along the inward normal
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    Ti = T_eye_tip_inserted(CFG)
    assert np.linalg.norm(Ti[:3, 3] - T[:3, 3]) == pytest.approx(0.012, abs=1e-12)
    # 12 mm along the inward normal of a 12 mm sphere ends at the centre.
    np.testing.assert_allclose(Ti[:3, 3], 0.0, atol=1e-12)


def test_ellipsoid_option_keeps_the_site_on_the_surface():
    cfg = validate_model(
        EyeSceneConfig, {"eye": {"shape": "ellipsoid", "ellipsoid_mm": [25.0, 23.0, 24.0]}}
    )
    assert ellipsoid_level(cfg, site_eye(cfg)) == pytest.approx(1.0, abs=1e-9)
    assert ellipsoid_level(cfg, marker_eye(cfg)) == pytest.approx(1.0, abs=1e-9)
    assert iris_centre_eye(cfg)[2] < 0.012


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"eye": {"shape": "ellipsoid", "ellipsoid_mm": [30.0, 24.0, 24.0]}}, "transverse"),
        ({"eye": {"site_from_limbus_mm": 3.0}}, "site_from_limbus_mm"),
        ({"eye": {"pupil_fraction": 0.9}}, "pupil_fraction"),
        ({"camera": {"focal_px": -1.0}}, "focal_px"),
    ],
)
def test_bad_configuration_names_the_field(data, field):
    with pytest.raises(ConfigError, match=field):
        validate_model(EyeSceneConfig, data)


def test_cameras_look_at_the_iris_centre_from_the_final_pose():
    geo = tool_geometry(CFG)
    T_eye_tip = T_eye_tip_site(CFG)
    c = np.append(iris_centre_eye(CFG), 1.0)
    for T_tip_cam in geo.T_tip_cams:
        p_cam = (inverse(T_eye_tip @ T_tip_cam) @ c)[:3]
        uv = geo.camera.project(p_cam)
        np.testing.assert_allclose(uv, [319.5, 239.5], atol=1e-6)


def test_reference_path_shape_and_the_five_rules():
    path = reference_path(CFG)
    pc = PathConfig()
    M = len(pc.distances_mm)
    assert path.nodes.shape == (M, 4, 4)
    assert path.dense.shape == ((M - 1) * 21 + 1, 4, 4)
    np.testing.assert_allclose(path.dense[path.node_index], path.nodes, atol=1e-12)
    site_w = (T_world_eye(CFG) @ np.append(site_eye(CFG), 1.0))[:3]
    np.testing.assert_allclose(path.final[:3, 3], site_w, atol=1e-12)
    # Rule 1: distance to the site and clearance to the eye shrink together along the path.
    d_site = np.linalg.norm(path.dense_eye[:, :3, 3] - site_eye(CFG), axis=1)
    clearance = path_clearance_m(CFG, path.dense_eye)
    assert np.all(np.diff(d_site) < 0)
    assert np.all(np.diff(clearance[path.node_index]) < 0)
    # Rule 2: clear of eyeball and cornea everywhere but at the site.
    assert np.all(clearance[:-1] > 0)
    assert not any(needle_collides(CFG, T) for T in path.dense_eye)
    # Rule 3: denser near the site: the ScLERP step length shrinks towards the site.
    steps = np.linalg.norm(np.diff(path.dense_eye[:, :3, 3], axis=0), axis=1)
    seg = steps.reshape(M - 1, 21).mean(axis=1)
    assert np.all(np.diff(seg) < 0)
    # Rule 4: the iris is fully visible in both cameras all along the path.
    _, valid = analytic_features_batch(CFG, path.dense)
    assert valid.all()
    # Rule 5: short: under 50 mm of tip travel.
    assert steps.sum() < 0.05


def test_reference_path_moves_with_the_eye():
    rot = np.radians([5.0, 5.0, 0.0])
    p0, p1 = reference_path(CFG), reference_path(CFG, rot)
    np.testing.assert_allclose(p1.nodes_eye, p0.nodes_eye, atol=1e-15)
    np.testing.assert_allclose(
        p1.dense, np.einsum("ij,njk->nik", T_world_eye(CFG, rot), p0.dense_eye), atol=1e-12
    )
    assert np.linalg.norm(p1.final[:3, 3] - p0.final[:3, 3]) > 1e-3
    # Features depend on the needle relative to the eye only: identical along both paths.
    f0, _ = analytic_features_batch(CFG, p0.dense)
    f1, _ = analytic_features_batch(CFG, p1.dense, rot)
    np.testing.assert_allclose(f1, f0, atol=1e-9)


def test_path_config_rejects_non_decreasing_distances():
    with pytest.raises(ConfigError, match="distances_mm"):
        validate_model(PathConfig, {"distances_mm": [10.0, 12.0, 0.0]})
