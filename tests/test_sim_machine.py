"""The serve machine model: level limits, calibration to the thesis, axes."""

from __future__ import annotations

import numpy as np
import pytest

from spinscope.sim import machine
from spinscope.sim.physics import FlightParams, simulate_flight


@pytest.mark.parametrize(
    "top, bottom, angle, ok",
    [(8, 2, 0, True), (9.9, 4, 45, True), (2, 9.9, -45, True), (5, 3.5, 0, True),
     (4, 4, 0, True), (8, 6, 0, False), (10, 2, 0, False), (-0.1, 2, 0, False),
     (8, 2, 46, False), (5, 5, 0, False), (float("nan"), 2, 0, False)],
)
def test_level_limits(top, bottom, angle, ok):
    if ok:
        machine.validate_settings(top, bottom, angle)
    else:
        with pytest.raises(machine.SettingsError):
            machine.validate_settings(top, bottom, angle)


def test_pre_bounce_spin_follows_the_thesis_table():
    wm = machine.wheel_model()
    errors = []
    for r in machine.thesis_rows():
        model = abs(wm.spin_rps(r["top"], r["bottom"]))
        errors.append(abs(model - r["pre_rps"]) / r["pre_rps"])
    errors = np.array(errors)
    # The thesis measured each setting once at 0° and once at 45°; the two
    # disagree by up to 2× at the smallest rates (e.g. (3,3): 4.1 vs 8.4 rps).
    assert np.median(errors) < 0.08
    assert np.mean(errors < 0.15) >= 0.85


def test_spin_sign_follows_the_wheels():
    wm = machine.wheel_model()
    assert wm.spin_rps(8, 2) > 50
    assert wm.spin_rps(2, 8) < -15
    assert wm.spin_rps(9, 3) > wm.spin_rps(6, 3) > wm.spin_rps(5, 2) > 0


def test_axes_topspin_backspin_and_tilted():
    d = np.array([-1.0, 0.0, 0.0])
    assert np.allclose(machine.spin_axis_world(d, 0), [0, -1, 0])  # topspin towards −x
    tilted = machine.spin_axis_world(d, 45)
    assert tilted[2] == pytest.approx(np.sin(np.radians(45)))
    assert np.dot(tilted, d) == pytest.approx(0)


@pytest.mark.parametrize("top, bottom, angle", [(8, 2, 0), (2, 8, 0), (6, 3, 45), (3, 3, 0)])
def test_launch_lands_on_the_receivers_half_once(top, bottom, angle):
    p = FlightParams()
    L = machine.launch(top, bottom, angle, p, bounce_x=0.7)
    fl = simulate_flight(L.position, L.velocity, L.omega_rad_s, p)
    assert fl.segments[0].ended_by == "bounce"
    x_b = fl.bounces[0][1][0]
    assert 0.2 < x_b < 1.37
    assert fl.segments[-1].ended_by == "floor"
    # Topspin dips: ω · (ẑ × v) has the sign of (top − bottom).
    v = L.velocity
    s = np.dot(L.omega_rad_s, np.cross([0, 0, 1], v))
    assert np.sign(s) == np.sign(machine.wheel_model().spin_rps(top, bottom))


def test_a_long_serve_never_touches_the_table():
    p = FlightParams()
    L = machine.launch(8, 2, 0, p, bounce_x=-0.3)
    fl = simulate_flight(L.position, L.velocity, L.omega_rad_s, p)
    assert not fl.bounces and fl.segments[-1].ended_by == "floor"


def _eager_elevation(pos, speed, yaw, spin, angle_deg, params, bounce_x):
    """The elevation scan as it was: every grid step flown first."""
    import math

    from scipy.optimize import brentq

    def first_contact_x(elev_deg):
        e = math.radians(elev_deg)
        d = np.array([math.cos(e) * math.cos(yaw), math.cos(e) * math.sin(yaw), math.sin(e)])
        fl = machine.simulate_flight(pos, speed * d, 2 * math.pi * spin *
                                     machine.spin_axis_world(d, angle_deg), params,
                                     t_max=1.6, max_bounces=0)
        if fl.bounces:
            return float(fl.bounces[0][1][0])
        return machine.TABLE_LENGTH_M / 2 if fl.segments[0].ended_by == "net" else -1.0

    grid = np.linspace(-25.0, 45.0, 47)
    xs = [first_contact_x(g) for g in grid]
    pairs = list(zip(grid[:-1], grid[1:], xs[:-1], xs[1:], strict=True))
    if bounce_x < 0:
        for g0, g1, x0, x1 in pairs:
            if 0 <= x0 < machine.TABLE_LENGTH_M and x1 < 0:
                return brentq(lambda g: first_contact_x(g) + 0.5, g0, g1, xtol=1e-3) + 1.0, \
                    bounce_x
        return None, bounce_x
    for target in sorted(np.arange(0.25, 1.30, 0.05), key=lambda x: abs(x - bounce_x)):
        for g0, g1, x0, x1 in pairs:
            if (x0 - target) * (x1 - target) <= 0 and x0 != x1:
                g = brentq(lambda g, tx=target: first_contact_x(g) - tx, g0, g1, xtol=1e-4)
                if abs(first_contact_x(g) - target) < 0.01:
                    return float(g), float(target)
    return None, bounce_x


@pytest.mark.parametrize("top, bottom, bounce_x", [(8, 2, 0.7), (2, 9, 0.5), (7, 4, -0.3)])
def test_the_elevation_scan_flies_only_what_it_reads(monkeypatch, top, bottom, bounce_x):
    # The head elevation is found on a 47-step grid, each step a flight; the
    # scan flies a step only when it reaches it, and lands where the scan that
    # flew every step first did, to the bit.
    flown = []
    real_flight = machine.simulate_flight

    def counting(*args, **kwargs):
        flown.append(1)
        return real_flight(*args, **kwargs)

    p = FlightParams()
    monkeypatch.setattr(machine, "simulate_flight", counting)
    lazy = machine.launch(top, bottom, 0, p, bounce_x=bounce_x)
    assert len(flown) < 47
    monkeypatch.setattr(machine, "_solve_elevation", _eager_elevation)
    full = machine.launch(top, bottom, 0, p, bounce_x=bounce_x)
    assert lazy.elevation_deg == full.elevation_deg
    assert lazy.target_bounce_x == full.target_bounce_x
    assert np.array_equal(lazy.velocity, full.velocity)
    assert np.array_equal(lazy.omega_rad_s, full.omega_rad_s)
