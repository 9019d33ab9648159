"""3D geometry of a 25 G intra-ocular forceps (paper 000, Sec. II-C: 0.5 mm shaft), for rendering.

The forceps is a union of truncated cones in the tool frame of :class:`vitreo.devices.protocols.
ToolState` (origin at the closed tip, +z along the shaft toward the RCM, +x in the jaws' opening
plane):

* the shaft (tube): radius 0.25 mm, from the jaw hinge at ``z = jaw_length`` up the +z axis;
* two jaws, each a half cone (semicircular cross-section, flat grasping face in the tool's y-z
  plane) tapering from radius ``r_b`` at the hinge (on the axis at ``z = jaw_length``) to ``r_t``
  at the tip (``z = 0``): closed, they form one round taper whose point is the origin. The seam
  between them is drawn as a thin dark line. Opening ``gamma`` rotates each jaw by ``gamma / 2``
  about the tool y axis through the hinge, away from the other, so the tool-frame origin stays the
  *closed* tip (the ToSF of the kinematics); with open jaws it is the empty point between the jaw
  tips, ``L (1 - cos(gamma/2))`` beyond their midpoint.

Rotation about the shaft (Theta) is the tool frame's own rotation about z: it turns the opening
plane. Lengths are SI (m); the defaults are those of a typical 25 G ILM forceps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Cone:
    """A truncated cone from ``p0`` (radius ``r0``) to ``p1`` (radius ``r1``); points (3,) in m.

    With ``half_dir`` (3,) set, only the half on that side of the axis (a half cone: a jaw).
    """

    p0: FloatArray
    p1: FloatArray
    r0: float
    r1: float
    half_dir: FloatArray | None = None


@dataclass(frozen=True)
class ForcepsGeometry:
    """Dimensions (m) of the rendered forceps; see the module doc for the layout."""

    shaft_radius_m: float = 0.25e-3
    shaft_length_m: float = 6.0e-3
    jaw_length_m: float = 1.0e-3
    jaw_base_radius_m: float = 0.17e-3
    jaw_tip_radius_m: float = 0.02e-3

    def __post_init__(self) -> None:
        for name in ("shaft_radius_m", "shaft_length_m", "jaw_length_m", "jaw_base_radius_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"forceps {name} must be positive, got {value}")
        if not 0 < self.jaw_tip_radius_m < self.jaw_base_radius_m:
            raise ValueError(
                f"forceps jaw_tip_radius_m must be in (0, jaw_base_radius_m), "
                f"got {self.jaw_tip_radius_m}"
            )

    def cones(self, jaw_opening_rad: float, shaft_length_m: float | None = None) -> list[Cone]:
        """The shaft and the two jaws (tool frame) for the opening ``gamma`` (rad)."""
        if not np.isfinite(jaw_opening_rad) or not 0 <= jaw_opening_rad < np.pi / 2:
            raise ValueError(f"jaw opening must be in [0, pi/2) rad, got {jaw_opening_rad}")
        L = self.jaw_length_m
        length = self.shaft_length_m if shaft_length_m is None else shaft_length_m
        cones = [
            Cone(
                np.array([0.0, 0.0, L]),
                np.array([0.0, 0.0, L + length]),
                self.shaft_radius_m,
                self.shaft_radius_m,
            )
        ]
        rb, rt = self.jaw_base_radius_m, self.jaw_tip_radius_m
        hinge = np.array([0.0, 0.0, L])
        for s in (-1.0, 1.0):
            theta = -s * jaw_opening_rad / 2.0
            c, sn = np.cos(theta), np.sin(theta)
            rot = np.array([[c, 0.0, sn], [0.0, 1.0, 0.0], [-sn, 0.0, c]])
            tip = hinge + rot @ np.array([0.0, 0.0, -L])
            cones.append(Cone(hinge, tip, rb, rt, rot @ np.array([s, 0.0, 0.0])))
        return cones

    def jaw_tips(self, jaw_opening_rad: float) -> FloatArray:
        """(2, 3) centres of the two jaw tips (tool frame, m)."""
        return np.array([c.p1 for c in self.cones(jaw_opening_rad)[1:]])
