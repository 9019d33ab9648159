"""Procedural fundus background for rendered microscope images (seeded, no data set).

The retina seen through the surgical microscope is modelled as a plane perpendicular to the optical
axis: an orange-red base with a slow colour gradient (darker toward the macula), a bright optic
disc, branching vessels that leave the disc and thin out, and a choroidal mottle. The texture is
generated once per camera at a quarter of the image resolution (vessels are >= 5 px wide there)
and sampled per pixel with bilinear interpolation plus a static per-pixel grain, so that any
window of the image can be produced without building the whole frame (region-of-interest
rendering): :meth:`FundusTexture.window` of a window equals that window of the full frame.

Colours are BGR (OpenCV order), float32 in [0, 255].
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

Float32Array = NDArray[np.float32]

#: The texture is drawn at 1/DOWNSAMPLE of the image resolution and interpolated.
DOWNSAMPLE = 4

_BASE_BGR = np.array([38.0, 72.0, 178.0], dtype=np.float32)
_DISC_BGR = np.array([120.0, 200.0, 235.0], dtype=np.float32)
_VESSEL_BGR = np.array([22.0, 30.0, 120.0], dtype=np.float32)


def hash_uniform(seed: int, xs: NDArray[np.int64], ys: NDArray[np.int64]) -> Float32Array:
    """Deterministic uniform numbers in [-1, 1) from integer pixel coordinates and a seed.

    A counter-based generator (integer mixing as in splitmix/xxhash): the value at a pixel depends
    only on ``(seed, x, y)``, so a window and the full frame get the same noise. Shapes broadcast.
    """
    with np.errstate(over="ignore"):
        h = (
            xs.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
            ^ ys.astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
            ^ np.uint64((seed * 0x165667B19E3779F9) & 0xFFFFFFFFFFFFFFFF)
        )
        h ^= h >> np.uint64(31)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(29)
        h *= np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(32)
    return ((h >> np.uint64(40)).astype(np.float32) / np.float32(2**23)) - np.float32(1.0)


class FundusTexture:
    """A seeded fundus image for a ``width`` x ``height`` camera (see module doc).

    Args:
        width, height: image size (px).
        px_per_mm: image scale on the fundus plane (px per mm): sets vessel widths and the disc.
        rng: generator for the layout (disc position, vessel paths).
        grain: amplitude of the static per-pixel grain (grey levels).
    """

    def __init__(
        self,
        width: int,
        height: int,
        px_per_mm: float,
        rng: np.random.Generator,
        grain: float = 4.0,
    ) -> None:
        if width <= 0 or height <= 0 or not px_per_mm > 0:
            raise ValueError(
                f"fundus texture needs a positive size and scale, got {width}x{height}"
            )
        self.width, self.height = int(width), int(height)
        self.grain = float(grain)
        self._grain_seed = int(rng.integers(0, 2**31))
        self._low = self._draw(rng, px_per_mm / DOWNSAMPLE)

    def _draw(self, rng: np.random.Generator, px_per_mm: float) -> Float32Array:
        w = self.width // DOWNSAMPLE + 2
        h = self.height // DOWNSAMPLE + 2
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        img = np.empty((h, w, 3), np.float32)
        img[:] = _BASE_BGR
        # slow gradient: darker toward a macula placed on one side of the field
        mx, my = rng.uniform(0.2, 0.8) * w, rng.uniform(0.2, 0.8) * h
        r_mac = np.hypot(xx - mx, yy - my) / max(w, h)
        img *= (0.78 + 0.3 * np.clip(r_mac, 0, 1))[..., None]
        # choroidal mottle: smoothed noise at two scales
        for scale_mm, amp in ((0.35, 0.10), (0.12, 0.05)):
            sigma = max(scale_mm * px_per_mm, 0.7)
            noise = rng.standard_normal((h, w)).astype(np.float32)
            noise = cv2.GaussianBlur(noise, (0, 0), sigma)
            noise /= noise.std() + 1e-9
            img *= (1.0 + amp * noise)[..., None]
        # optic disc, near an edge of the field (diameter ~1.8 mm)
        side = rng.integers(0, 4)
        t = rng.uniform(0.15, 0.85)
        disc = {
            0: (t * w, 0.1 * h),
            1: (0.9 * w, t * h),
            2: (t * w, 0.9 * h),
            3: (0.1 * w, t * h),
        }[int(side)]
        r_disc = 0.9 * px_per_mm
        d = np.hypot(xx - disc[0], yy - disc[1]) / r_disc
        disc_w = np.clip(1.2 - d, 0.0, 1.0)[..., None] ** 1.5
        img = img * (1 - disc_w) + _DISC_BGR * disc_w
        # vessels: random walks leaving the disc, width 120 um thinning to 30 um
        vessels = np.zeros((h, w), np.float32)
        for _ in range(int(rng.integers(7, 11))):
            self._vessel(vessels, rng, disc, px_per_mm, 0.12, max(w, h) * 1.2, depth=0)
        vessels = cv2.GaussianBlur(vessels, (0, 0), 0.8)
        v = np.clip(vessels, 0, 1)[..., None]
        img = img * (1 - 0.75 * v) + _VESSEL_BGR * (0.75 * v)
        return np.clip(img, 0, 255).astype(np.float32)

    def _vessel(
        self,
        canvas: Float32Array,
        rng: np.random.Generator,
        start: tuple[float, float],
        px_per_mm: float,
        width_mm: float,
        length_px: float,
        depth: int,
    ) -> None:
        x, y = start
        angle = rng.uniform(0, 2 * math.pi)
        step = max(0.15 * px_per_mm, 1.0)
        n = int(length_px / step)
        pts = [(x, y)]
        for i in range(n):
            angle += rng.normal(0, 0.18)
            x += step * math.cos(angle)
            y += step * math.sin(angle)
            pts.append((x, y))
            if depth < 2 and i > 4 and rng.random() < 0.04:
                self._vessel(
                    canvas, rng, (x, y), px_per_mm, width_mm * 0.7, length_px * 0.5, depth + 1
                )
        for i in range(len(pts) - 1):
            frac = i / max(len(pts) - 1, 1)
            width_px = max(width_mm * (1 - 0.6 * frac) * px_per_mm, 1.0)
            p0 = (int(pts[i][0] * 16), int(pts[i][1] * 16))
            p1 = (int(pts[i + 1][0] * 16), int(pts[i + 1][1] * 16))
            cv2.line(canvas, p0, p1, 1.0, round(width_px), cv2.LINE_AA, shift=4)

    def window(self, x0: int, y0: int, w: int, h: int) -> Float32Array:
        """(h, w, 3) float32 BGR background of the image window at column x0, row y0."""
        xs = np.arange(x0, x0 + w, dtype=np.float32)
        ys = np.arange(y0, y0 + h, dtype=np.float32)
        map_x = np.broadcast_to(((xs + 0.5) / DOWNSAMPLE - 0.5)[None, :], (h, w))
        map_y = np.broadcast_to(((ys + 0.5) / DOWNSAMPLE - 0.5)[:, None], (h, w))
        out = cv2.remap(
            self._low,
            np.ascontiguousarray(map_x),
            np.ascontiguousarray(map_y),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        if self.grain > 0:
            gx = np.arange(x0, x0 + w, dtype=np.int64)[None, :]
            gy = np.arange(y0, y0 + h, dtype=np.int64)[:, None]
            out += (self.grain * hash_uniform(self._grain_seed, gx, gy))[..., None]
        return out
