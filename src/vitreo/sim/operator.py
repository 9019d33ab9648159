"""The scripted, seeded surgeon of the Sec. III-C experiment: an ILM peel, then a needle insertion.

:func:`peel_and_insertion_path` plans the hand's path on the master for one trial. The plan is
made in the robot frame (what the surgeon wants the tip to do, relative to the tissue) and mapped
to the master by the inverse of the motion scale; tremor (about 100 um at about 10 Hz, at the
hand) and the unsafe pushes (deeper than is safe, into the tissue) are added on the master side,
where they physically happen.

Peel (forceps): hover 0.8 mm above the flap, descend and press ``press_depth`` into the fundus,
close the jaws (grasp), pull along a random tangent while lifting (the peel), open the jaws,
withdraw. Insertion (needle): hover over the puncture site, insert to ``insertion_depth`` (the
puncture happens on the way), hold, withdraw. With probability ``push_probability_*`` the hand
pushes ``push_depth`` deeper along the surface normal during the contact phase.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from vitreo.config import StrictModel
from vitreo.sim.haptic import OperatorPath, raised_cosine_bump, tremor
from vitreo.sim.tissue import EyePhantom

FloatArray = NDArray[np.float64]


class OperatorConfig(StrictModel):
    """The surgeon's plan (robot-frame distances in m unless named ``*_master``)."""

    rate_hz: float = Field(3000.0, gt=0.0)
    hover_height_m: float = Field(0.8e-3, gt=0.0)
    press_depth_m: tuple[float, float] = (60e-6, 140e-6)
    pull_length_m: tuple[float, float] = (1.5e-3, 2.5e-3)
    pull_duration_s: float = Field(3.0, gt=0.0)
    lift_m: float = Field(0.3e-3, ge=0.0)
    insertion_depth_m: tuple[float, float] = (300e-6, 450e-6)
    push_probability_peel: float = Field(0.85, ge=0.0, le=1.0)
    push_probability_insertion: float = Field(0.5, ge=0.0, le=1.0)
    push_depth_m: tuple[float, float] = (150e-6, 400e-6)
    push_duration_s: tuple[float, float] = (0.3, 0.6)
    tremor_amplitude_master_m: float = Field(100e-6, ge=0.0)
    tremor_frequency_hz: float = Field(10.0, gt=0.0)
    gripper_open_rad: float = Field(0.4, ge=0.0)


def _normal_and_tangent(
    phantom: EyePhantom, site: tuple[float, float, float], rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    c = np.asarray(phantom.config.eye_center_m)
    n = np.asarray(site) - c
    n /= np.linalg.norm(n)
    a = rng.normal(size=3)
    t = a - n * (a @ n)
    t /= np.linalg.norm(t)
    return n, t


def _ease(u: FloatArray) -> FloatArray:
    return u * u * (3.0 - 2.0 * u)


def _sample(
    keys: list[tuple[float, FloatArray, float]], t: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Positions (n, 3) and gripper (n,) between keyframes (time, p, gripper), eased."""
    kt = np.array([k[0] for k in keys])
    kp = np.array([k[1] for k in keys])
    kg = np.array([k[2] for k in keys])
    i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 2)
    span = kt[i + 1] - kt[i]
    u = _ease(np.clip((t - kt[i]) / np.where(span > 0, span, 1.0), 0.0, 1.0))
    p = kp[i] + (kp[i + 1] - kp[i]) * u[:, None]
    g = kg[i] + (kg[i + 1] - kg[i]) * u
    return p, g


def peel_and_insertion_path(
    rng: np.random.Generator,
    phantom: EyePhantom,
    motion_scale: float,
    config: OperatorConfig | None = None,
) -> tuple[OperatorPath, FloatArray, float]:
    """One trial's hand path.

    Returns ``(path, p_robot_start, t_tool_change_s)``: the master path starts at the origin of
    the master frame, which maps to ``p_robot_start`` (hover over the flap, m); the forceps is
    exchanged for the needle at ``t_tool_change_s`` (in free space).
    """
    c = config if config is not None else OperatorConfig()
    if not motion_scale > 0:
        raise ValueError(f"motion_scale must be positive, got {motion_scale}")
    flap = np.asarray(phantom.flap_site)
    punct = np.asarray(phantom.puncture_site)
    n1, t1 = _normal_and_tangent(phantom, phantom.flap_site, rng)
    n2, _ = _normal_and_tangent(phantom, phantom.puncture_site, rng)
    h = c.hover_height_m
    d_press = rng.uniform(*c.press_depth_m)
    pull = rng.uniform(*c.pull_length_m)
    d_ins = rng.uniform(*c.insertion_depth_m)
    g_open = c.gripper_open_rad
    hover1 = flap - h * n1
    press = flap + d_press * n1
    peeled = press + pull * t1 - (d_press + c.lift_m) * n1
    hover2 = punct - h * n2
    inserted = punct + d_ins * n2
    T = c.pull_duration_s
    keys = [
        (0.0, hover1, g_open),
        (0.4, hover1, g_open),
        (1.6, press, g_open),  # descend and press
        (1.9, press, 0.0),  # close the jaws: grasp
        (2.2, press, 0.0),
        (2.2 + T, peeled, 0.0),  # peel
        (2.5 + T, peeled, g_open),  # release
        (3.3 + T, peeled - h * n1, g_open),  # withdraw
        (4.3 + T, hover2, 0.0),  # tool change on the way, to the puncture site
        (5.8 + T, inserted, 0.0),  # insert
        (6.6 + T, inserted, 0.0),  # hold (inject)
        (7.6 + T, hover2, 0.0),  # withdraw
    ]
    t_change = 3.3 + T + 0.5
    duration = keys[-1][0] + 0.2
    t = np.arange(0.0, duration, 1.0 / c.rate_hz)
    p_robot, grip = _sample(keys, t)
    # unsafe pushes (robot-frame depth along the local normal)
    push_mask = np.zeros(t.size, bool)
    if rng.uniform() < c.push_probability_peel:
        dur = rng.uniform(*c.push_duration_s)
        t0 = rng.uniform(1.5, 2.2 + 0.5 * T - dur)
        bump = raised_cosine_bump(t, t0, dur) * rng.uniform(*c.push_depth_m)
        p_robot += bump[:, None] * n1
        push_mask |= bump > 0
    if rng.uniform() < c.push_probability_insertion:
        dur = rng.uniform(*c.push_duration_s)
        t0 = rng.uniform(5.8 + T - 0.3, 6.6 + T - dur + 0.2)
        bump = raised_cosine_bump(t, t0, dur) * rng.uniform(*c.push_depth_m)
        p_robot += bump[:, None] * n2
        push_mask |= bump > 0
    x_master = (p_robot - hover1) / motion_scale
    x_master += tremor(t, rng, c.tremor_amplitude_master_m, c.tremor_frequency_hz)
    tool = ["forceps" if ti < t_change else "needle" for ti in t.tolist()]
    path = OperatorPath(t, x_master, grip, np.zeros(t.size, bool), tool, push_mask)
    return path, hover1, t_change
