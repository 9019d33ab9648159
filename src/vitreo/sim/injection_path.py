"""The injection site, the final needle pose and the reference path (paper 001, Sec. 2.1).

The path is a handful of needle-tip poses (nodes) designed in the eye frame and densified by
ScLERP (20 poses between neighbouring nodes, as in the paper). It follows the five rules of
Sec. 2.1:

1. *nearer the site, nearer the eye*: node ``i`` sits at distance ``distances_mm[i]`` from the site,
   a strictly decreasing list ending at 0, on a ray leaving the sclera at the site;
2. *approach from inferotemporal, clear of the bulging cornea*: the ray is the outward normal at
   the site tilted by ``approach_tilt_deg * d / d_0`` towards the horizontal inferotemporal
   direction (away from the cornea), so the far nodes come in low from the side and the last ones
   along the normal; :func:`path_clearance_m` measures the clearance to eyeball and cornea;
3. *denser near the site*: the default distances shrink geometrically (40, 28, 19, 12, 7, 4, 2, 1,
   0 mm) and every segment gets the same 20 ScLERP poses;
4. *features near the image centres*: the needle aims at the site at every node and the cameras
   are mounted to look at the iris from the final pose (:class:`CameraConfig`), so the iris stays
   near the middle of both views; :func:`path_features` lets tests check it is visible throughout;
5. *short*: a single straight-ish approach of ~40 mm.

The path is fixed to the eye: :func:`reference_path` with an eye rotation returns the same
eye-frame poses mapped through the rotated eye (the "jump" of the paper's Fig. 7).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field, field_validator

from vitreo.config import StrictModel
from vitreo.geometry.sclerp import sample_sclerp_path
from vitreo.sensing.eye_geometry import (
    EyeSceneConfig,
    T_eye_tip_inserted,
    T_eye_tip_site,
    T_world_eye,
    cornea_centre_eye,
    ellipsoid_level,
    outward_normal,
    site_eye,
    tip_frame_at,
)

FloatArray = NDArray[np.float64]


class PathConfig(StrictModel):
    """Design of the reference path (see the module docstring for the rules)."""

    distances_mm: tuple[float, ...] = (40.0, 28.0, 19.0, 12.0, 7.0, 4.0, 2.0, 1.0, 0.0)
    approach_tilt_deg: float = Field(25.0, ge=0.0, le=60.0)
    points_between: int = Field(20, ge=0, le=200)

    @field_validator("distances_mm")
    @classmethod
    def _decreasing_to_zero(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if len(v) < 2 or v[-1] != 0.0 or any(b >= a for a, b in itertools.pairwise(v)):
            raise ValueError(
                f"distances_mm must be >= 2 strictly decreasing distances ending at 0, got {v}"
            )
        return v


@dataclass(frozen=True)
class ReferencePath:
    """A reference path of needle-tip (end-effector) poses.

    Attributes:
        nodes: (M, 4, 4) designed poses in the world frame, start first, final pose last.
        dense: (K, 4, 4) ScLERP densification, ``K = (M-1) * (points_between+1) + 1``.
        nodes_eye, dense_eye: the same in the eye frame (independent of the eye rotation).
        node_index: (M,) index of each node in ``dense``.
        eye_rotation: (3,) rad, the eye rotation the world poses were computed for.
        T_world_insertion: (4, 4) needle pose after the 12 mm insertion.
    """

    nodes: FloatArray
    dense: FloatArray
    nodes_eye: FloatArray
    dense_eye: FloatArray
    node_index: NDArray[np.int_]
    eye_rotation: FloatArray
    T_world_insertion: FloatArray

    @property
    def start(self) -> FloatArray:
        """(4, 4) first pose of the path (world)."""
        return self.nodes[0]

    @property
    def final(self) -> FloatArray:
        """(4, 4) final needle pose: tip at the site, perpendicular to the sclera (world)."""
        return self.nodes[-1]


def approach_direction(config: EyeSceneConfig, tilt_rad: float) -> FloatArray:
    """Unit ray (eye frame) leaving the site: the outward normal rotated by ``tilt_rad`` towards
    the horizontal inferotemporal direction of the site's azimuth. (3,)."""
    s = site_eye(config)
    n = outward_normal(config, s)
    az = math.radians(config.eye.site_angle_deg)
    h = np.array([math.cos(az), math.sin(az), 0.0])
    h = h - np.dot(h, n) * n
    h /= np.linalg.norm(h)
    return math.cos(tilt_rad) * n + math.sin(tilt_rad) * h


def path_nodes_eye(config: EyeSceneConfig, path: PathConfig | None = None) -> FloatArray:
    """(M, 4, 4) node poses in the eye frame; the last one is :func:`T_eye_tip_site`."""
    path = path or PathConfig()
    s = site_eye(config)
    d0 = path.distances_mm[0]
    nodes = []
    for d_mm in path.distances_mm:
        a = approach_direction(config, math.radians(path.approach_tilt_deg) * d_mm / d0)
        nodes.append(tip_frame_at(config, s + a * d_mm / 1000.0, -a))
    nodes[-1] = T_eye_tip_site(config)
    return np.stack(nodes)


def reference_path(
    config: EyeSceneConfig,
    eye_rotation: ArrayLike = (0.0, 0.0, 0.0),
    path: PathConfig | None = None,
) -> ReferencePath:
    """The reference path for the eye rotated by ``eye_rotation`` (3,) rad."""
    path = path or PathConfig()
    rot = np.asarray(eye_rotation, dtype=float)
    nodes_eye = path_nodes_eye(config, path)
    dense_eye = sample_sclerp_path(nodes_eye, path.points_between)
    T_we = T_world_eye(config, rot)
    return ReferencePath(
        nodes=np.einsum("ij,njk->nik", T_we, nodes_eye),
        dense=np.einsum("ij,njk->nik", T_we, dense_eye),
        nodes_eye=nodes_eye,
        dense_eye=dense_eye,
        node_index=np.arange(len(nodes_eye)) * (path.points_between + 1),
        eye_rotation=rot,
        T_world_insertion=T_we @ T_eye_tip_inserted(config),
    )


def path_clearance_m(config: EyeSceneConfig, T_eye_tips: ArrayLike) -> FloatArray:
    """Approximate clearance (m) of tip positions (eye frame, from (N, 4, 4) poses) to the eyeball
    and the cornea: distance from the eyeball's level set (scaled by the mean radius) and from the
    corneal sphere, the smaller of the two. Negative inside. (N,)."""
    T = np.asarray(T_eye_tips, dtype=float)
    p = T[:, :3, 3]
    r_mean = float(np.mean(config.eye.semi_axes_m))
    d_eye = (np.sqrt(ellipsoid_level(config, p)) - 1.0) * r_mean
    d_cornea = (
        np.linalg.norm(p - cornea_centre_eye(config), axis=1) - config.eye.cornea_radius_mm / 1e3
    )
    return np.minimum(d_eye, d_cornea)
