"""Eye phantom tissue: fundus contact law, friction, ILM grasp/peel/tear/release, needle
puncture, against the closed forms of the model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vitreo.sim.tissue import EyePhantom, MembraneState, TissueConfig

DT = 1e-3


def point_at(ph: EyePhantom, site: tuple[float, float, float], depth: float) -> tuple:
    c = np.asarray(ph.config.eye_center_m)
    n = np.asarray(site) - c
    n /= np.linalg.norm(n)
    return tuple(np.asarray(site) + depth * n), n


def test_no_force_out_of_contact_and_exponential_law_in_contact():
    ph = EyePhantom(TissueConfig(relaxation_time_s=0.0, friction_coefficient=0.0))
    p, n = point_at(ph, ph.flap_site, -50e-6)
    assert ph.step(DT, p, 0.0, "forceps") == (0.0, 0.0, 0.0)
    for d in (20e-6, 100e-6, 200e-6):
        ph.reset()
        p, n = point_at(ph, ph.flap_site, d)
        f = np.array(ph.step(DT, p, 0.3, "forceps"))
        expected = 0.004 * (math.exp(d / 80e-6) - 1.0)
        np.testing.assert_allclose(f, -expected * n, rtol=1e-9, atol=1e-15)
    # Fig. 6 range: about 10 mN at 100 um, about 60 mN near 220 um
    assert ph.elastic_normal_force(100e-6) == pytest.approx(0.0100, rel=0.01)
    assert 0.055 < ph.elastic_normal_force(220e-6) < 0.065


def test_damping_adds_tau_times_local_stiffness_times_indentation_rate():
    cfg = TissueConfig(friction_coefficient=0.0)
    ph = EyePhantom(cfg)
    d0, v = 100e-6, 1e-3  # 1 mm/s inward
    ph.step(DT, point_at(ph, ph.flap_site, d0 - v * DT)[0], 0.3)
    f = np.linalg.norm(ph.step(DT, point_at(ph, ph.flap_site, d0)[0], 0.3))
    el = 0.004 * (math.exp(d0 / 80e-6) - 1)
    assert f == pytest.approx(el + cfg.relaxation_time_s * (el + 0.004) / 80e-6 * v, rel=1e-6)


def test_friction_opposes_sliding():
    cfg = TissueConfig(relaxation_time_s=0.0, friction_coefficient=0.1)
    ph = EyePhantom(cfg)
    p0, n = point_at(ph, ph.puncture_site, 100e-6)
    t = np.cross(n, [0.0, 1.0, 0.0])
    t /= np.linalg.norm(t)
    ph.step(DT, p0, 0.0, "forceps")
    p1 = tuple(np.asarray(p0) + 2e-3 * DT * t)  # 2 mm/s tangential
    f = np.array(ph.step(DT, p1, 0.0, "forceps"))
    fn = -f @ n
    ft = f - (f @ n) * n
    assert ft @ t < 0
    assert np.linalg.norm(ft) == pytest.approx(0.1 * fn * math.tanh(4.0), rel=5e-3)  # curvature


def grasp(ph: EyePhantom) -> np.ndarray:
    p, n = point_at(ph, ph.flap_site, 10e-6)
    ph.step(DT, p, 0.4, "forceps")  # open, at the flap
    ph.step(DT, p, 0.0, "forceps")  # close
    assert ph.membrane is MembraneState.GRASPED
    return n


def test_membrane_needs_open_then_closed_jaws_at_the_flap():
    ph = EyePhantom()
    far, _ = point_at(ph, ph.puncture_site, 10e-6)
    ph.step(DT, far, 0.4)
    ph.step(DT, far, 0.0)
    assert ph.membrane is MembraneState.ADHERED
    ph.reset()
    p, _ = point_at(ph, ph.flap_site, 10e-6)
    ph.step(DT, p, 0.0)  # closed from the start: nothing grasped
    assert ph.membrane is MembraneState.ADHERED
    grasp(ph)


def pull(
    ph: EyePhantom, n: np.ndarray, speed: float, seconds: float
) -> tuple[list[float], list[float]]:
    t = np.cross(n, [1.0, 0.0, 0.0])
    t /= np.linalg.norm(t)
    start = np.asarray(point_at(ph, ph.flap_site, -20e-6)[0])
    tensions, peeled = [], []
    for k in range(int(seconds / DT)):
        ph.step(DT, tuple(start + speed * k * DT * t - 1e-6 * k * n), 0.0)
        tensions.append(ph.tension_N)
        peeled.append(ph.peeled_m)
        if ph.membrane is not MembraneState.GRASPED:
            break
    return tensions, peeled


def test_slow_pull_peels_at_the_local_peel_force():
    ph = EyePhantom()
    n = grasp(ph)
    tensions, peeled = pull(ph, n, 0.5e-3, 3.0)
    assert ph.membrane is MembraneState.GRASPED and ph.peeled_m > 0.3e-3
    # quasi-static: tension = F_peel(s) (1 + s'/v_c) with the measured peel rate s'
    rate = (peeled[-1] - peeled[-2]) / DT
    expected = ph.local_peel_force(peeled[-2]) * (1 + rate / ph.config.peel_rate_scale_m_per_s)
    assert tensions[-1] == pytest.approx(expected, rel=1e-6)
    assert 0.005 < tensions[-1] < 0.025
    assert max(tensions) < ph.config.tear_force_N


def test_fast_pull_tears_and_open_jaws_release():
    ph = EyePhantom()
    n = grasp(ph)
    pull(ph, n, 20e-3, 0.5)
    assert ph.membrane is MembraneState.TORN and ph.tension_N == 0.0
    ph.reset()
    n = grasp(ph)
    pull(ph, n, 0.5e-3, 0.3)
    p, _ = point_at(ph, ph.flap_site, -0.2e-3)
    ph.step(DT, p, 0.4)
    assert ph.membrane is MembraneState.RELEASED and ph.tension_N == 0.0


def test_needle_punctures_above_the_puncture_force_then_slides_with_friction():
    cfg = TissueConfig(relaxation_time_s=0.0)
    ph = EyePhantom(cfg)
    forces = []
    for k in range(800):  # 0.5 mm/s inward at the puncture site, to 380 um
        p, _ = point_at(ph, ph.puncture_site, -20e-6 + 0.5e-3 * k * DT)
        forces.append(np.linalg.norm(ph.step(DT, p, 0.0, "needle")))
    assert ph.punctured
    peak = max(forces)
    assert peak == pytest.approx(cfg.puncture_force_N, rel=0.1)
    i = int(np.argmax(forces))
    assert forces[i + 1] < 0.3 * peak  # the drop after the puncture
    # the deeper layer resists again beyond the retina's thickness
    assert forces[-1] > forces[i + 1]


def test_forceps_do_not_puncture():
    ph = EyePhantom(TissueConfig(relaxation_time_s=0.0))
    p, _ = point_at(ph, ph.puncture_site, 200e-6)
    f = np.linalg.norm(ph.step(DT, p, 0.0, "forceps"))
    assert f > ph.config.puncture_force_N and not ph.punctured
