"""Trajectory stage: outliers, bounce, smoothing, the pipeline's flight model."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from spinscope.pipeline.flight import (
    FlightModel,
    fit_flight,
    fit_free_spin,
    propagate,
    propagate_numpy,
)
from spinscope.pipeline.trajectory import find_bounce, knn_outliers, local_outliers, smooth_arc
from spinscope.sim import machine
from spinscope.sim.physics import FlightParams, simulate_flight

FPS = 226.0


@pytest.fixture(scope="module")
def bouncing():
    p = FlightParams()
    launch = machine.launch(6, 3, 0, p, bounce_x=0.7)
    fl = simulate_flight(launch.position, launch.velocity, launch.omega_rad_s, p, t_max=0.9,
                         max_bounces=1)
    assert fl.bounces and fl.bounces[0][1][0] < 1.37
    t = np.arange(0, fl.t_end, 1 / FPS)
    return fl, t, np.array([fl.state(tt)[0] for tt in t])


def test_planted_outliers_are_removed(bouncing, rng):
    fl, t, xyz = bouncing
    arc = t < fl.bounces[0][0]  # the pipeline tests each arc on its own
    t, xyz = t[arc], xyz[arc]
    noisy = xyz + rng.normal(scale=0.8e-3, size=xyz.shape)
    planted = [10, 40, 41, 60]
    noisy[planted] += rng.normal(scale=0.3, size=(4, 3))
    bad = knn_outliers(noisy)
    assert set(np.nonzero(bad)[0]) & set(planted) and bad.sum() <= 6  # no good point lost
    keep = ~bad
    # Two adjacent outliers can shield each other from KNN; the local test gets them.
    bad2 = local_outliers(t[keep], noisy[keep])
    kept_idx = np.nonzero(keep)[0][~bad2]
    assert not set(planted) & set(kept_idx)
    assert len(kept_idx) >= len(t) - 8


def test_bounce_is_found_to_a_fraction_of_a_frame(bouncing, rng):
    fl, t, xyz = bouncing
    noisy = xyz + rng.normal(scale=0.5e-3, size=xyz.shape)
    b = find_bounce(t, noisy, 0.02)
    t_true, p_true = fl.bounces[0]
    assert b is not None
    assert abs(b.t - t_true) * FPS < 0.15
    assert np.linalg.norm(b.xyz_world - p_true) < 0.01


def test_no_bounce_when_the_ball_never_comes_down(rng):
    t = np.arange(0, 0.3, 1 / FPS)
    xyz = np.stack([2.5 - 8 * t, 0.7 + 0 * t, 0.4 + 0.2 * t - 4.9 * t * t], axis=1)
    assert find_bounce(t, xyz, 0.02) is None


def test_smoothing_beats_the_raw_points(bouncing, rng):
    fl, t, xyz = bouncing
    tb = fl.bounces[0][0]
    sel = t < tb - 0.002
    noisy = xyz[sel] + rng.normal(scale=1.5e-3, size=xyz[sel].shape)
    cov = np.repeat(np.eye(3)[None] * (1.5e-3) ** 2, sel.sum(), axis=0)
    arc = smooth_arc(t[sel], noisy, cov, FlightModel())
    raw = np.linalg.norm(noisy - xyz[sel], axis=1).mean()
    smooth = np.linalg.norm(arc.xyz_world - xyz[sel], axis=1).mean()
    assert smooth < 0.6 * raw


def test_the_compiled_integrator_is_the_numpy_one_bit_for_bit(rng):
    """Speed may not move a result: the same arithmetic in the same order, on
    batches with per-flight constants, scalar constants, uneven frame times
    and one spin for all."""
    B = 7
    p0, v0 = rng.normal(size=(B, 3)), rng.normal(size=(B, 3)) * 6
    w = rng.normal(size=(B, 3)) * 400
    t = np.cumsum(np.r_[0.0, rng.uniform(0.5, 2.5, 40) / FPS])
    kd, km = rng.uniform(0, 0.2, B), rng.uniform(0, 0.006, B)
    for args in ((p0, v0, w, t, kd, km, 9.81, 2.5e-3), (p0, v0, w[0], t, 0.126, km, 9.81),
                 (p0, v0, w, t[::-1], kd, 0.005, 9.7, 1e-3)):
        P, V = propagate(*args)
        Pn, Vn = propagate_numpy(*args)
        assert P.shape == Pn.shape == (B, len(t), 3)
        assert np.array_equal(P, Pn) and np.array_equal(V, Vn)


def test_flight_fit_recovers_the_constants_of_a_known_flight():
    FlightModel(k_drag=0.15, k_magnus=0.006)
    omega = np.array([0.0, -500.0, 30.0])
    t = np.arange(0, 0.3, 1 / FPS)
    P, _ = propagate(np.array([2.9, 0.7, 0.3]), np.array([-8.0, 0.2, 1.0]), omega, t,
                     0.15, 0.006, 9.81)
    fit = fit_flight(t, P[0], omega, FlightModel(), fit_drag=True, fit_magnus=True)
    assert fit.k_drag == pytest.approx(0.15, rel=1e-3)
    assert fit.k_magnus == pytest.approx(0.006, rel=1e-3)
    assert fit.rms_m < 1e-6


def test_the_free_spin_fit_finds_the_spin_across_the_flight():
    # The model's own constants, so the fit can be exact: the spin's part
    # across the velocity is found; the part along it pushes (almost) nothing.
    omega = np.array([0.0, -500.0, 30.0])
    v0 = np.array([-8.0, 0.2, 1.0])
    t = np.arange(0, 0.3, 1 / FPS)
    P, _ = propagate(np.array([2.9, 0.7, 0.3]), v0, omega, t, 0.126, 0.005, 9.81)
    fit = fit_free_spin(t, P[0], FlightModel())
    assert fit.rms_m < 1e-5
    along = (P[0, -1] - P[0, 0]) / np.linalg.norm(P[0, -1] - P[0, 0])

    def across(w):
        return w - (w @ along) * along

    assert np.allclose(across(fit.omega_rad_s), across(omega), rtol=0.02, atol=5.0)


def test_the_spin_axis_across_the_flight_holds_in_a_hall_with_another_magnus_constant():
    # Half the model's Magnus constant: the free fit flies half the rate, yet
    # the direction of the spin across the velocity is the ball's. A spin
    # tilted 30° towards the flight keeps only its across part.
    v0 = np.array([-8.0, 0.2, 1.0])
    along = v0 / np.linalg.norm(v0)
    side = np.cross(along, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    omega = 2 * np.pi * 120.0 * (np.cos(np.radians(30)) * side + np.sin(np.radians(30)) * along)
    t = np.arange(0, 0.3, 1 / FPS)
    P, _ = propagate(np.array([2.9, 0.7, 0.3]), v0, omega, t, 0.126, 0.0025, 9.81)
    fit = fit_free_spin(t, P[0], FlightModel())
    axis = fit.spin_axis_across()
    assert axis is not None and np.linalg.norm(axis) == pytest.approx(1.0)
    assert np.degrees(np.arccos(np.clip(axis @ side, -1, 1))) < 2.0
    assert abs(axis @ (fit.v0 / np.linalg.norm(fit.v0))) < 1e-9
    assert replace(fit, omega_rad_s=None).spin_axis_across() is None
    assert replace(fit, omega_rad_s=3.0 * fit.v0).spin_axis_across() is None


def test_a_spin_no_ball_has_does_not_make_the_flight_fit_blow_up():
    # Candidate spins far from the truth (a wrong reading, an alias) go
    # through the fit too: its trial steps that fly the ball to infinity are
    # not taken, quietly, and the fit stays finite.
    import warnings

    t = np.arange(0, 0.2, 1 / FPS)
    P, _ = propagate(np.array([2.9, 0.7, 0.3]), np.array([-8.0, 0.2, 1.0]),
                     np.array([0.0, -500.0, 30.0]), t, 0.15, 0.006, 9.81)
    for axis in np.random.default_rng(1).normal(size=(10, 3)):
        omega = axis / np.linalg.norm(axis) * 2 * np.pi * 20000.0
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            fit = fit_flight(t, P[0], omega, FlightModel(), fit_drag=True, fit_magnus=True)
        assert np.isfinite(fit.rms_m) and np.all(np.isfinite(fit.v0))


def test_flight_model_against_the_simulators_independent_integrator():
    # Oracle: two integrators written separately agree on the same (linear) physics.
    p = FlightParams(lift_max=None)
    omega = np.array([0.0, -400.0, 50.0])
    fl = simulate_flight([2.9, 0.7, 0.4], [-7.0, 0.1, 1.0], omega, p, t_max=0.15, max_bounces=0)
    t = np.linspace(0, 0.12, 20)
    P, _ = propagate(np.array([2.9, 0.7, 0.4]), np.array([-7.0, 0.1, 1.0]), omega, t,
                     p.k_drag, p.k_magnus, p.gravity, max_step=2e-4)
    ref = np.array([fl.state(tt)[0] for tt in t])
    assert np.abs(P[0] - ref).max() < 1e-7


def test_the_smoother_s_compiled_motion_model_is_the_numpy_one_bit_for_bit(rng):
    from spinscope.pipeline.trajectory import _fx, _fx_numpy

    model = FlightModel(k_drag=0.14, gravity=9.79)
    for _ in range(300):
        x = rng.normal(size=9) * [1, 1, 1, 6, 6, 6, 3, 3, 3]
        dt = float(rng.uniform(-0.012, 0.012))
        assert np.array_equal(_fx(x, dt, model), _fx_numpy(x, dt, model))
