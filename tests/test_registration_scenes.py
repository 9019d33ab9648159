"""The microscope scenes load, validate and see what they claim to see."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from vitreo.config import ConfigError
from vitreo.geometry.se3 import is_rotation
from vitreo.paper import omsr_figures
from vitreo.sim.microscope_scene import load_microscope_scene


def _corners_cam(scene) -> np.ndarray:
    T = scene.T_cam_robot()
    corners = np.array(list(itertools.product(*scene.workspace_bounds_m())))
    return corners @ T[:3, :3].T + T[:3, 3]


def test_paper_scene_is_eq25_and_sees_whole_workspace() -> None:
    scene = load_microscope_scene("paper")
    T = scene.T_cam_robot()
    fig = omsr_figures()
    assert is_rotation(T[:3, :3], 1e-12)
    np.testing.assert_allclose(T[:3, :3], fig["registration_R"], atol=5e-4)
    np.testing.assert_allclose(T[:3, 3], np.array(fig["registration_t_mm"]) * 1e-3, rtol=0, atol=0)
    cam = scene.camera()
    # 3 um per pixel at 10 mm
    np.testing.assert_allclose(cam.pixel_footprint(0.010), (3e-6, 3e-6), rtol=1e-12)
    p_cam = _corners_cam(scene)
    # depths 7-13 mm (13.4 at the far corner of the box)
    assert 0.0065 < p_cam[:, 2].min() < 0.0075
    assert 0.0125 < p_cam[:, 2].max() < 0.0135
    # a dense grid over the box (not just corners) projects inside the image
    g = np.stack(
        np.meshgrid(*[np.linspace(lo, hi, 9) for lo, hi in scene.workspace_bounds_m()]), -1
    ).reshape(-1, 3)
    assert cam.in_image(cam.project_points(T, g)).all()


def test_far_scene_is_nearly_orthographic_and_centred() -> None:
    scene = load_microscope_scene("far")
    cam = scene.camera()
    assert cam.fx == pytest.approx(66666.67, rel=1e-6)
    assert (cam.width, cam.height) == (1920, 1080)
    T = scene.T_cam_robot()
    c_cam = T[:3, :3] @ scene.workspace_center_m() + T[:3, 3]
    np.testing.assert_allclose(c_cam, [0.0, 0.0, 0.2], atol=1e-12)
    p_cam = _corners_cam(scene)
    assert p_cam[:, 2].min() > 0.19 and p_cam[:, 2].max() < 0.21


@pytest.mark.parametrize("name", ["paper", "far"])
def test_sampled_points_are_in_workspace_and_image(name: str) -> None:
    scene = load_microscope_scene(name)
    p = scene.sample_points(50, np.random.default_rng(1))
    b = scene.workspace_bounds_m()
    assert p.shape == (50, 3)
    assert np.all((p >= b[:, 0]) & (p <= b[:, 1]))
    cam = scene.camera()
    assert cam.in_image(cam.project_points(scene.T_cam_robot(), p), 10.0).all()


def test_scene_from_path_and_bad_values(tmp_path: Path) -> None:
    good = Path(__file__).parents[1] / "src/vitreo/configs/scenes/paper.toml"
    text = good.read_text()
    f = tmp_path / "mine.toml"
    f.write_text(text.replace('name = "paper"', 'name = "mine"'))
    assert load_microscope_scene(str(f)).name == "mine"
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("pixel_size_um = 3.0", "pixel_size_um = -3.0"))
    with pytest.raises(ConfigError, match="pixel_size_um"):
        load_microscope_scene(bad)
    skew = tmp_path / "skew.toml"
    skew.write_text(text.replace("[0.265, 0.4668, -0.8436]", "[0.5, 0.4668, -0.8436]"))
    with pytest.raises(ConfigError, match="rotation"):
        load_microscope_scene(skew)
    with pytest.raises(ConfigError, match="unknown microscope scene"):
        load_microscope_scene("nowhere")
