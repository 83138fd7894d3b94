"""Simulator physics: flight invariants, analytic case, rebound model."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from spinscope.sim.physics import (
    FlightParams,
    acceleration,
    drag_constant,
    magnus_constant,
    rebound,
    simulate_flight,
)

P0 = np.array([2.9, 0.76, 0.3])
V0 = np.array([-7.0, 0.0, 1.0])


def _pos(flight, t):
    return flight.state(t)[0]


def test_constants_for_a_40mm_2_7g_ball():
    assert drag_constant() == pytest.approx(0.1396, rel=1e-3)
    assert magnus_constant() == pytest.approx(0.005585, rel=1e-3)


def test_no_drag_no_spin_matches_the_parabola():
    p = FlightParams(k_drag=0.0, k_magnus=0.0)
    fl = simulate_flight(P0, V0, np.zeros(3), p, t_max=0.2)
    for t in np.linspace(0, 0.2, 9):
        expect = P0 + V0 * t + 0.5 * np.array([0, 0, -p.gravity]) * t * t
        assert np.linalg.norm(_pos(fl, t) - expect) < 1e-9


def test_no_spin_means_no_sideways_deviation():
    fl = simulate_flight(P0, V0, np.zeros(3), FlightParams(), t_max=0.3)
    ys = [_pos(fl, t)[1] for t in np.linspace(0, 0.3, 20)]
    assert max(abs(y - P0[1]) for y in ys) < 1e-12


def test_topspin_dips_faster_and_backspin_floats():
    p = FlightParams()
    axis_top = np.cross([0, 0, 1.0], V0 / np.linalg.norm(V0))  # z × d
    axis_top /= np.linalg.norm(axis_top)
    z = {}
    for name, w in (("top", 400.0), ("none", 0.0), ("back", -400.0)):
        fl = simulate_flight(P0, V0, w * axis_top, p, t_max=0.12)
        z[name] = _pos(fl, 0.12)[2]
    assert z["top"] < z["none"] < z["back"]


def test_side_spin_curves_sideways():
    fl = simulate_flight(P0, V0, np.array([0, 0, 300.0]), FlightParams(), t_max=0.2)
    # ω = +z with v = −x: ω × v = −y.
    assert _pos(fl, 0.2)[1] < P0[1] - 0.01


def test_bounce_reverses_vertical_velocity_with_the_restitution():
    p = FlightParams(restitution=0.85)
    fl = simulate_flight([1.0, 0.7, 0.5], [0.0, 0.0, 0.0], np.zeros(3), p, t_max=1.0)
    first = fl.segments[0]
    assert first.ended_by == "bounce"
    v_before = fl.state(first.t1 - 1e-9)[1]
    v_after = fl.state(first.t1 + 1e-6)[1]
    assert v_after[2] == pytest.approx(-0.85 * v_before[2], rel=1e-3)


def test_floor_ends_the_flight_and_balls_off_the_table_do_not_bounce():
    fl = simulate_flight([-0.5, 0.7, 0.5], [0.0, 0, 0], np.zeros(3), FlightParams(), t_max=2)
    assert [s.ended_by for s in fl.segments] == ["floor"]
    assert _pos(fl, fl.t_end)[2] == pytest.approx(0.02 - 0.76, abs=1e-6)


def test_a_low_ball_hits_the_net():
    fl = simulate_flight([2.0, 0.7, 0.09], [-8.0, 0, 0], np.zeros(3),
                         FlightParams(k_drag=0, k_magnus=0), t_max=1.0)
    assert fl.segments[0].ended_by == "net"
    assert _pos(fl, fl.t_end)[0] > 1.3


@pytest.mark.parametrize("spin", [0.0, 200.0, -200.0, 600.0])
def test_rebound_conserves_angular_momentum_about_the_contact_point(spin):
    # Friction acts at the contact point, so L about it is conserved (thin shell).
    p = FlightParams()
    v = np.array([-6.0, 0.5, -3.0])
    w = np.array([10.0, spin, -20.0])
    v2, w2 = rebound(v, w, p)
    r, I = p.radius_m, 2.0 / 3.0 * p.radius_m**2  # per unit mass
    rc = np.array([0, 0, r])  # centre relative to the contact point
    L1 = np.cross(rc, v) + I * w
    L2 = np.cross(rc, v2) + I * w2
    assert np.allclose(L1[:2], L2[:2], atol=1e-9)
    assert v2[2] == pytest.approx(3.0 * p.restitution)


def test_rebound_rolls_when_friction_is_large():
    p = replace(FlightParams(), friction=5.0)
    v2, w2 = rebound(np.array([-5.0, 0, -3.0]), np.zeros(3), p)
    contact = v2 + np.cross(w2, [0, 0, -p.radius_m])
    assert np.allclose(contact[:2], 0, atol=1e-9)


def test_lift_saturates_at_high_spin_parameter():
    p = FlightParams(k_drag=0.0, gravity=0.0)
    v = np.array([-5.0, 0, 0])
    low = np.linalg.norm(acceleration(v, np.array([0, -20.0, 0]), p)) / 20.0
    high = np.linalg.norm(acceleration(v, np.array([0, -900.0, 0]), p)) / 900.0
    assert low == pytest.approx(p.k_magnus * 5.0, rel=0.15)
    assert high < 0.5 * low
    linear = FlightParams(k_drag=0.0, gravity=0.0, lift_max=None)
    assert np.linalg.norm(acceleration(v, np.array([0, -900.0, 0]), linear)) == pytest.approx(
        p.k_magnus * 900 * 5)


def test_magnus_force_is_perpendicular_to_velocity_and_spin():
    v = np.array([-7.0, 1.0, 0.5])
    w = np.array([30.0, -400.0, 20.0])
    p = FlightParams(k_drag=0.0, gravity=0.0)
    a = acceleration(v, w, p)
    assert abs(a @ v) < 1e-9 and abs(a @ w) < 1e-6


def test_spin_decay_reduces_the_rate_but_keeps_the_axis():
    p = FlightParams(spin_decay_per_s=0.5)
    w0 = np.array([0.0, -500.0, 100.0])
    fl = simulate_flight(P0, V0, w0, p, t_max=0.3)
    assert fl.segments[0].t1 > 0.05
    w = fl.state(0.05)[2]
    assert np.linalg.norm(w) == pytest.approx(np.linalg.norm(w0) * math.exp(-0.025), rel=1e-9)
    assert np.allclose(w / np.linalg.norm(w), w0 / np.linalg.norm(w0))


def test_orientation_turns_at_the_spin_rate():
    w0 = np.array([0.0, 0.0, 2 * math.pi * 50])
    fl = simulate_flight(P0, V0, w0, FlightParams(), t_max=0.1)
    r1, r2 = fl.state(0.010)[3], fl.state(0.015)[3]
    dq = r2 * r1.inv()
    assert np.allclose(dq.as_rotvec(), w0 * 0.005, atol=1e-9)


def test_the_lift_crisis_takes_the_lift_away_near_spin_parameter_one_half():
    from spinscope.sim.physics import acceleration

    v = np.array([8.0, 0.0, 0.0])
    base = FlightParams(lift_max=None)
    valley = replace(base, lift_crisis_depth=0.9)
    g = np.array([0.0, 0.0, -base.gravity])

    def lift(p, rps):
        w = np.array([0.0, -2 * np.pi * rps, 0.0])
        a = acceleration(v, w, p) - g
        return a[2]  # topspin pushes down: the Magnus part alone is along z

    at_half = 0.5 * 8.0 / (0.020 * 2 * np.pi)  # SP = rω/v = 0.5
    assert lift(valley, at_half) == pytest.approx(0.1 * lift(base, at_half), rel=1e-6)
    far = 3 * at_half  # SP = 1.5: out of the valley
    assert lift(valley, far) == pytest.approx(lift(base, far), rel=1e-3)


def test_draw_lift_spans_a_real_ball_s_range():
    from spinscope.sim.physics import LIFT_RANGE, draw_lift

    rng = np.random.default_rng(3)
    draws = [draw_lift(rng) for _ in range(200)]
    k = np.array([d.k_magnus for d in draws])
    assert LIFT_RANGE[0] <= k.min() and k.max() <= LIFT_RANGE[1]
    assert k.min() < 0.0008 and k.max() > 0.005  # weak and strong lift both drawn
    deep = [d.lift_crisis_depth for d in draws]
    assert 0.3 < np.mean(np.array(deep) > 0) < 0.7


def test_the_written_out_cross_product_is_numpy_s_to_the_bit():
    # acceleration() writes ω × v out by hand (np.cross's set-up cost most of a
    # flight's integration): the same products, the same differences.
    rng = np.random.default_rng(3)
    p = FlightParams(lift_max=None)  # the lift's own scaling is not what changed
    for _ in range(200):
        v, w = rng.normal(scale=8.0, size=3), rng.normal(scale=600.0, size=3)
        want = p.k_magnus * np.cross(w, v) - p.k_drag * float(np.linalg.norm(v)) * v \
            - np.array([0.0, 0.0, p.gravity])
        assert np.array_equal(acceleration(v, w, p), want)


@pytest.mark.parametrize("omega", [np.array([0.0, -600.0, 40.0]), np.zeros(3)])
def test_poses_are_state_s_one_by_one(omega):
    # The renderer's batch of time samples: the same centres and orientations,
    # bit for bit, as state gives one by one, across the bounce and without
    # spin; position and spin are state's parts.
    from scipy.spatial.transform import Rotation

    params = replace(FlightParams(), spin_decay_per_s=0.4)
    fl = simulate_flight(P0, V0, omega, params, rot0=Rotation.random(random_state=2),
                         t_max=0.9)
    assert len(fl.segments) >= 2
    ts = np.concatenate([np.linspace(0, fl.t_end, 41), [fl.segments[0].t1]])
    pos, rots = fl.poses(ts)
    assert pos.shape == (len(ts), 3) and len(rots) == len(ts)
    for j, t in enumerate(ts):
        p, _v, w, rot = fl.state(t)
        assert np.array_equal(pos[j], p) and np.array_equal(fl.position(t), p)
        assert np.array_equal(fl.spin(t), w)
        assert np.array_equal(rots[j].as_quat(), rot.as_quat()), t
    empty, none = fl.poses(np.zeros(0))
    assert empty.shape == (0, 3) and len(none) == 0
