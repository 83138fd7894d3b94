"""Spin stage on synthetic sightings and on simulated flights with known ω."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spinscope.pipeline.flight import FlightModel
from spinscope.pipeline.spin import (
    SpinResult,
    alias_rates,
    axis_candidates,
    check_against_flight,
    choose_direction,
    fit_plane,
    flag_marker_smear,
    measure_spin,
    plane_angles,
    pole_signs,
    prefer_reading,
    rotate_about,
    wrap,
)
from spinscope.sim.physics import FlightParams, simulate_flight

FPS = 226.0


def _turning_dot(omega, latitude_deg, t):
    """The dot direction (N,3) at times ``t`` of a ball turning at ω, the dot
    ``latitude_deg`` above its spin plane."""
    rate = np.linalg.norm(omega)
    axis = omega / rate
    e1 = np.cross(axis, [0.3, 0.5, 0.8])
    e1 /= np.linalg.norm(e1)
    lat = math.radians(latitude_deg)
    u0 = math.sin(lat) * axis + math.cos(lat) * e1
    return rotate_about(u0, axis, rate * t)


def _sightings(omega, n_frames=60, latitude_deg=30.0, seed=0, noise_deg=0.0, mislabel=0.0,
               visible_frac=0.5):
    """Dot directions of a ball turning at ω, seen in some frames, some as the X."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / FPS
    u = _turning_dot(omega, latitude_deg, t)
    if noise_deg:
        u = u + rng.normal(scale=math.radians(noise_deg), size=u.shape)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
    keep = rng.random(n_frames) < visible_frac
    flip = rng.random(n_frames) < mislabel
    u = np.where(flip[:, None], -u, u)
    return t[keep], u[keep]


def _flight(omega, seconds=0.3):
    p = FlightParams(k_magnus=FlightParams().k_magnus * 1.1)  # not the pipeline's constant
    fl = simulate_flight([2.9, 0.76, 0.35], [-8.0, 0.0, 1.2], omega, p, t_max=seconds,
                         max_bounces=0)
    t = np.arange(0, min(seconds, fl.segments[0].t1), 1 / FPS)
    xyz = np.array([fl.state(tt)[0] for tt in t])
    return t, xyz


def test_plane_fit_of_exact_vectors_gives_the_axis():
    axis = np.array([0.2, -0.9, 0.3])
    axis /= np.linalg.norm(axis)
    _t, u = _sightings(axis * 400.0, visible_frac=1.0)
    pf = fit_plane(u)
    assert abs(abs(pf.normal @ axis) - 1) < 1e-10
    assert pf.well_conditioned


def test_sightings_on_one_side_are_ill_conditioned():
    axis = np.array([0.0, -1.0, 0.0])
    _t, u = _sightings(axis * 500.0, visible_frac=1.0)
    ang = plane_angles(u, axis)
    one_side = u[np.abs(wrap(ang - ang[0])) < 0.6]  # a 70° arc only
    assert len(one_side) >= 3
    assert not fit_plane(one_side).well_conditioned


def test_unsigned_axis_survives_mislabelled_kinds():
    axis = np.array([0.6, -0.8, 0.0])
    _t, u = _sightings(axis * 300.0, latitude_deg=40, mislabel=0.5, visible_frac=1.0, seed=3)
    n, lat_sin = axis_candidates(u, np.ones(len(u)), k=1)[0]
    assert abs(abs(n @ axis) - 1) < 1e-6
    assert lat_sin == pytest.approx(math.sin(math.radians(40)), abs=1e-6)


def test_two_strays_do_not_tilt_a_small_circle_near_the_axis():
    # Markers 13° from the axis (backspin seen along it) turn on a small circle;
    # two faint blobs read as markers far off it tilted a plain fit by 20°.
    axis = np.array([0.0, 1.0, 0.0])
    omega = 2 * math.pi * 90 * axis
    t_s, u_s = _sightings(omega, n_frames=100, latitude_deg=77, noise_deg=0.7, seed=5,
                          mislabel=0.4, visible_frac=1.0)
    rng = np.random.default_rng(6)
    strays = rng.normal(size=(2, 3))
    u = np.vstack([u_s, strays / np.linalg.norm(strays, axis=1, keepdims=True)])
    n, lat_sin = axis_candidates(u, np.ones(len(u)), k=1)[0]
    assert math.degrees(math.acos(min(abs(float(n @ axis)), 1.0))) < 1.0
    assert lat_sin == pytest.approx(math.sin(math.radians(77)), abs=0.01)
    t_f, xyz = _flight(omega)
    res = measure_spin(np.r_[t_s, t_s[:2] + 0.5 / FPS], u, np.ones(len(u)), t_f, xyz,
                       np.ones(len(t_f)), FPS, FlightModel(), "pre_bounce")
    assert res.omega_rad_s is not None, res.warnings
    got = res.omega_rad_s / np.linalg.norm(res.omega_rad_s)
    assert math.degrees(math.acos(np.clip(got @ axis, -1, 1))) < 2.0
    assert np.linalg.norm(res.omega_rad_s) / (2 * math.pi) == pytest.approx(90, rel=0.01)


def test_the_fitted_rotation_tells_each_sighting_s_kind_again():
    axis = np.array([0.0, -1.0, 0.0])
    omega = 2 * math.pi * 80 * axis
    t_s, u_true = _sightings(omega, latitude_deg=25, seed=9)
    _t, u_seen = _sightings(omega, latitude_deg=25, seed=9, mislabel=0.3)
    flipped = np.einsum("ij,ij->i", u_true, u_seen) < 0
    assert 3 < flipped.sum() < len(t_s) - 3
    t_f, xyz = _flight(omega)
    res = measure_spin(t_s, u_seen, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                       FlightModel(), "pre_bounce")
    assert res.rotation is not None
    signs = pole_signs(res.rotation, t_s, u_seen)
    assert np.array_equal(signs < 0, flipped)
    assert res.kinds_flipped == int(flipped.sum())


@pytest.mark.parametrize("rps, exposure_s, smeared", [
    (150.0, 3e-3, True),     # 162° per exposure: the hard tier
    (140.0, 1e-3, False),    # 50°: the clean tier's fastest serve
    (60.0, 3e-3, False),     # 65°
    (150.0, None, False),    # exposure not recorded: nothing to say
])
def test_markers_smeared_by_a_long_exposure_are_flagged(rps, exposure_s, smeared):
    res = SpinResult(np.array([0.0, -2 * math.pi * rps, 0.0]), 40, 3.0)
    flag_marker_smear(res, exposure_s, "pre_bounce")
    assert ("marker_smear" in res.flags) == smeared
    if smeared:
        assert "at most 1.7 ms" in res.warnings[0] and "162°" in res.warnings[0]


def test_alias_rates_include_the_opposite_sense():
    w = 2 * math.pi * 80
    rates = alias_rates(w, FPS, 2 * math.pi * 240)
    assert any(abs(r - w) < 1e-9 for r in rates)
    assert any(abs(r - (w - 2 * math.pi * FPS)) < 1e-9 for r in rates)


@pytest.mark.parametrize("rps, axis", [
    (20.0, [0.0, -1.0, 0.0]),     # topspin
    (80.0, [0.0, -1.0, 0.0]),
    (112.0, [0.0, -1.0, 0.0]),    # about half a turn per frame: only Magnus decides
    (140.0, [0.0, -1.0, 0.0]),    # above 113 rps: the alias is −86 rps
    (45.0, [0.0, 1.0, 0.0]),      # backspin
    (60.0, [0.0, -0.7071, 0.7071]),  # tilted side spin
])
def test_measure_spin_signed_on_simulated_flights(rps, axis):
    axis = np.asarray(axis) / np.linalg.norm(axis)
    omega = 2 * math.pi * rps * axis
    t_s, u_s = _sightings(omega, latitude_deg=25, noise_deg=2.0, mislabel=0.3, seed=int(rps))
    t_f, xyz = _flight(omega)
    xyz = xyz + np.random.default_rng(1).normal(scale=0.7e-3, size=xyz.shape)
    res = measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                       FlightModel(), "pre_bounce")
    assert res.omega_rad_s is not None, res.warnings
    got_rps = np.linalg.norm(res.omega_rad_s) / (2 * math.pi)
    got_axis = res.omega_rad_s / np.linalg.norm(res.omega_rad_s)
    assert got_rps == pytest.approx(rps, rel=0.01)
    assert math.degrees(math.acos(np.clip(got_axis @ axis, -1, 1))) < 2.0
    assert "magnus_ambiguous" not in res.flags


def test_exact_markers_give_exact_rate_and_axis():
    axis = np.array([0.1, -0.95, 0.2])
    axis /= np.linalg.norm(axis)
    omega = 2 * math.pi * 70 * axis
    t_s, u_s = _sightings(omega, latitude_deg=35, seed=2)
    t_f, xyz = _flight(omega)
    res = measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                       FlightModel(), "pre_bounce")
    assert np.linalg.norm(res.omega_rad_s - omega) / np.linalg.norm(omega) < 1e-6
    assert res.residual_deg < 1e-3


def test_few_markers_are_refused_not_guessed():
    omega = np.array([0, -500.0, 0])
    t_s, u_s = _sightings(omega, n_frames=8, visible_frac=0.5)
    t_f, xyz = _flight(omega)
    res = measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                       FlightModel(), "post_bounce")
    assert res.omega_rad_s is None and "few_markers" in res.flags and res.warnings


@pytest.mark.parametrize("rps", [60.0, -45.0])
def test_markers_on_a_great_circle_with_unknown_kinds(rps):
    # Dot and X run on (almost) one circle: kinds come from the phase, and the
    # half-frame alias (ω + π·fps) must be among the hypotheses the flight decides.
    axis = np.array([0.0, -1.0, 0.0])
    omega = 2 * math.pi * rps * axis
    t_s, u_s = _sightings(omega, n_frames=70, latitude_deg=4, noise_deg=1.5, mislabel=0.4,
                          seed=9, visible_frac=0.8)
    if len(t_s) % 2:
        t_s, u_s = t_s[1:], u_s[1:]  # an even count: the median falls between two samples
    t_f, xyz = _flight(omega)
    res = measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                       FlightModel(), "pre_bounce")
    assert res.omega_rad_s is not None, res.warnings
    assert np.linalg.norm(res.omega_rad_s - omega) / np.linalg.norm(omega) < 0.01


def test_markers_close_to_the_axis_are_flagged_when_their_phase_scatters():
    # 8° from the axis a 5° direction error is a ~35° phase error: flagged.
    # The same direction noise on markers 60° from the axis is not.
    axis = np.array([0.0, 1.0, 0.0])
    omega = 2 * math.pi * 45 * axis
    t_f, xyz = _flight(omega)
    flags = {}
    for lat in (82.0, 30.0):
        t_s, u_s = _sightings(omega, latitude_deg=lat, noise_deg=5.0, seed=4, visible_frac=0.8)
        res = measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                           FlightModel(), "pre_bounce")
        assert res.phase_residual_deg is not None
        flags[lat] = (res.flags, res.phase_residual_deg)
    assert "markers_near_axis" in flags[82.0][0], flags
    assert "markers_near_axis" not in flags[30.0][0] and flags[30.0][1] < 15, flags


def test_quarter_turn_per_frame_is_not_read_as_half_a_turn():
    # At fps/4 a marker near the equator shows four phases 90° apart (±a, ±b),
    # which also fit 45° circles about (a + b)/√2 at a half turn per frame.
    # Both readings must reach the flight model, which keeps the true one.
    axis = np.array([0.0, -1.0, 0.0])
    rps = FPS / 4
    omega = 2 * math.pi * rps * axis
    t_s, u_s = _sightings(omega, latitude_deg=10, noise_deg=1.5, mislabel=0.2, seed=11,
                          visible_frac=0.7)
    t_f, xyz = _flight(omega)
    res = measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                       FlightModel(), "post_bounce")
    assert res.omega_rad_s is not None, res.warnings
    assert np.linalg.norm(res.omega_rad_s) / (2 * math.pi) == pytest.approx(rps, rel=0.01)
    got = res.omega_rad_s / np.linalg.norm(res.omega_rad_s)
    assert math.degrees(math.acos(np.clip(got @ axis, -1, 1))) < 3.0
    assert len(axis_candidates(u_s, np.ones(len(u_s)))) >= 2


def _noisy_flight(omega, seed=0, noise_m=0.001):
    t, xyz = _flight(omega)
    return t, xyz + np.random.default_rng(seed).normal(scale=noise_m, size=xyz.shape)


@pytest.mark.parametrize("reading, flagged", [
    ((0.0, 110.0, 0.0), False),  # the right axis, the rate 10 % off: the flight cannot tell
    ((0.0, -100.0, 0.0), False),  # the sense is magnus_implausibility's to judge
    ((0.0, 0.0, 100.0), True),  # about the vertical: no topspin curve at all
    ((0.0, 70.7, 70.7), True),  # 45° off, across the flight
    # 45° off towards the velocity: that part of a spin pushes nowhere, so the
    # flight cannot see it (the check is blind along the flight, by physics).
    ((-70.7, 70.7, 0.0), False),
])
def test_the_flight_contradicts_a_reading_about_the_wrong_axis(reading, flagged):
    t, xyz = _noisy_flight(2 * math.pi * np.array([0.0, 100.0, 0.0]))
    omega = 2 * math.pi * np.array(reading)
    res = SpinResult(omega, 40, 2.0)
    check_against_flight(res, t, xyz, np.ones(len(t)), FlightModel(), "pre_bounce")
    assert ("flight_disagrees" in res.flags) == flagged
    assert res.omega_rad_s is not None
    if flagged:
        assert "contradicts" in res.warnings[-1]
    # The direction choice's own flight of the reading gives the same answer.
    rate = float(np.linalg.norm(omega))
    chosen = SpinResult(omega, 40, 2.0, candidates=choose_direction(
        t, xyz, np.ones(len(t)), omega / rate, [rate], FlightModel()))
    check_against_flight(chosen, t, xyz, np.ones(len(t)), FlightModel(), "pre_bounce")
    assert chosen.flags == res.flags and chosen.warnings == res.warnings


def _still(spread_deg=3.0):
    res = SpinResult(np.zeros(3), 40, spread_deg)
    res.flags.append("no_rotation")
    return res


def test_markers_that_did_not_move_on_a_curving_ball_measure_nothing():
    # Markers on the spin axis stay put while the ball spins at 150 rps: the
    # flight's curve says it spins, so "no rotation" would be a made-up number.
    t, xyz = _noisy_flight(2 * math.pi * np.array([30.0, 150.0, 0.0]))
    res = _still()
    check_against_flight(res, t, xyz, np.ones(len(t)), FlightModel(), "post_bounce")
    assert res.omega_rad_s is None and not res.measured
    assert res.flags == ["flight_disagrees"]
    assert "spin axis" in res.warnings[-1]


def test_a_ball_that_does_not_spin_keeps_its_no_rotation():
    t, xyz = _noisy_flight(np.zeros(3), seed=3)
    res = _still()
    check_against_flight(res, t, xyz, np.ones(len(t)), FlightModel(), "pre_bounce")
    assert res.flags == ["no_rotation"] and np.all(res.omega_rad_s == 0)


def test_a_short_arc_or_no_reading_is_not_checked():
    t, xyz = _noisy_flight(2 * math.pi * np.array([0.0, 100.0, 0.0]))
    res = SpinResult(2 * math.pi * np.array([0.0, 0.0, 100.0]), 40, 2.0)
    check_against_flight(res, t[:6], xyz[:6], np.ones(6), FlightModel(), "pre_bounce")
    assert res.flags == []
    none = SpinResult(None, 3, None)
    check_against_flight(none, t, xyz, np.ones(len(t)), FlightModel(), "pre_bounce")
    assert none.flags == [] and none.omega_rad_s is None


def _doubtful(omega, *flags, method="markers"):
    return SpinResult(2 * math.pi * np.asarray(omega, float), 20, 8.0, flags=list(flags),
                      method=method)


def test_the_flight_decides_between_two_doubtful_readings():
    t, xyz = _noisy_flight(2 * math.pi * np.array([0.0, 150.0, 0.0]))
    ones = np.ones(len(t))
    # The markers read a spin about the vertical (no topspin curve), the smeared
    # images the right one: the flight contradicts only the markers'.
    markers = _doubtful((0.0, 0.0, 2.0), "high_marker_residual")
    images = _doubtful((0.0, 151.0, 0.0), "low_marker_support", method="smear")
    got = prefer_reading(markers, images, t, xyz, ones, FlightModel(), "pre_bounce")
    assert got is images and got.flags == ["low_marker_support"]
    assert "contradicted by the ball's flight" in got.warnings[-1]
    # Round the other way the markers' reading stays.
    markers = _doubtful((0.0, 149.0, 0.0), "high_marker_residual")
    images = _doubtful((0.0, 0.0, 150.0), "smear_ambiguous", method="smear")
    got = prefer_reading(markers, images, t, xyz, ones, FlightModel(), "pre_bounce")
    assert got is markers and "flight_disagrees" not in got.flags
    assert "the markers' reading is kept" in got.warnings[-1]
    # Both contradicted, or the check turned off: the markers' reading stays.
    for check in (True, False):
        markers = _doubtful((0.0, 0.0, 2.0), "high_marker_residual")
        images = _doubtful((0.0, 0.0, 150.0), "smear_ambiguous", method="smear")
        got = prefer_reading(markers, images, t, xyz, ones, FlightModel(), "pre_bounce",
                             flight_check=check)
        assert got is markers
        assert ("flight_disagrees" in got.flags) == check


def test_a_confident_image_reading_or_no_marker_reading_takes_the_images():
    t, xyz = _noisy_flight(2 * math.pi * np.array([0.0, 150.0, 0.0]))
    ones = np.ones(len(t))
    images = _doubtful((0.0, 150.0, 0.0), method="smear")
    assert prefer_reading(_doubtful((0.0, 140.0, 0.0), "few_markers"), images, t, xyz, ones,
                          FlightModel(), "pre_bounce") is images
    images = _doubtful((0.0, 150.0, 0.0), "low_marker_support", method="smear")
    for markers in (SpinResult(None, 2, None, flags=["few_markers"]),
                    _doubtful((0.0, 20.0, 0.0), "marker_smear")):
        assert prefer_reading(markers, images, t, xyz, ones, FlightModel(),
                              "pre_bounce") is images


def test_the_flight_check_flags_once():
    t, xyz = _noisy_flight(2 * math.pi * np.array([0.0, 100.0, 0.0]))
    res = SpinResult(2 * math.pi * np.array([0.0, 0.0, 100.0]), 40, 2.0)
    for _ in range(2):
        check_against_flight(res, t, xyz, np.ones(len(t)), FlightModel(), "pre_bounce")
    assert res.flags == ["flight_disagrees"] and len(res.warnings) == 1


# --- aliases: the half-turn family, the images' dot/X labels, bounded lift ---

def _weak_lift_flight(omega, k_magnus=0.0008, seed=0, noise_m=0.7e-3):
    """A real ball's weak lift (SpinDOE's arcs: median 0.0015), 0.25 s of free flight."""
    p = FlightParams(k_magnus=k_magnus, lift_max=None)
    fl = simulate_flight([2.9, 0.76, 0.9], [-12.0, 0.0, 0.5], omega, p, t_max=0.25,
                         max_bounces=0)
    t = np.arange(0, min(0.25, fl.segments[0].t1), 1 / FPS)
    xyz = np.array([fl.state(tt)[0] for tt in t])
    return t, xyz + np.random.default_rng(seed).normal(scale=noise_m, size=xyz.shape)


LABEL_LOGIT = math.log(0.85 / 0.15)


def _labels(n):
    """Kind logits as a detector would give them: confident, whether right or not."""
    return np.full(n, LABEL_LOGIT)


def _half_turn_serve(**kw):
    """The issue's serve: 151 rps topspin after the bounce, markers near the
    equator (15 % of the detector's labels wrong), weak lift; read with ``kw``."""
    axis = np.array([0.0, -1.0, 0.0])
    omega = 2 * math.pi * 151.0 * axis
    t_s, u_s = _sightings(omega, n_frames=60, latitude_deg=3, noise_deg=1.5, mislabel=0.15,
                          seed=21, visible_frac=0.8)
    t_f, xyz = _weak_lift_flight(omega)
    if kw.pop("labels", False):
        kw["kind_logits"] = _labels(len(t_s))
    return axis, measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                              FlightModel(), "post_bounce", **kw)


def test_the_half_turn_alias_is_a_candidate_and_the_labels_pick_it():
    # ω − fps/2 = 38 rps with every other frame's kinds swapped fits the
    # markers alike and needs a lift near the default.
    axis, res = _half_turn_serve(labels=True)
    rates = sorted(round(c.spin_rps) for c in res.candidates)
    assert 38 in rates and 151 in rates, rates  # both families are candidates
    assert np.linalg.norm(res.omega_rad_s) / (2 * math.pi) == pytest.approx(151.0, rel=0.01)
    got = res.omega_rad_s / np.linalg.norm(res.omega_rad_s)
    assert math.degrees(math.acos(np.clip(got @ axis, -1, 1))) < 3.0
    assert res.alias_decided_by in ("images", "flight"), res.alias_decided_by
    assert "alias_ambiguous" not in res.flags, res.warnings
    alias = next(c for c in res.candidates if round(c.spin_rps) == 38)
    assert alias.ruled_out_by == "images"


def test_without_label_evidence_the_half_turn_choice_is_not_confident():
    # The same sightings with no dot/X evidence: only the lift's size could
    # choose between 151 and 38 rps, and that is no measurement.
    _, res = _half_turn_serve()
    assert "alias_ambiguous" in res.flags, (res.flags, res.warnings)
    assert res.alias_decided_by == "lift"
    assert res.runner_up is not None
    pair = sorted(round(x) for x in (np.linalg.norm(res.omega_rad_s) / (2 * math.pi),
                                     res.runner_up.spin_rps))
    assert pair in ([38, 151], [75, 151], [38, 188], [75, 188]), pair
    assert any("shorter exposure" in w for w in res.warnings)


def _topspin(rps, k_magnus, latitude_deg=30.0, seed=5, **kw):
    """Sightings of a topspin ``rps`` (detector labels confident) and a flight
    with lift ``k_magnus``, read with ``kw``: (axis, result)."""
    axis = np.array([0.0, -1.0, 0.0])
    omega = 2 * math.pi * rps * axis
    t_s, u_s = _sightings(omega, latitude_deg=latitude_deg, noise_deg=1.5, seed=seed)
    t_f, xyz = _weak_lift_flight(omega, k_magnus=k_magnus)
    return axis, measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                              FlightModel(), "pre_bounce", kind_logits=_labels(len(t_s)), **kw)


def test_a_sense_chosen_by_the_lift_alone_is_not_confident():
    # Lift near zero (the lift crisis): the flight cannot tell the sense of
    # rotation, and ω − 2π·fps is the other sense with the same markers.
    _, res = _topspin(60.0, 0.00003)
    assert "alias_ambiguous" in res.flags, res.flags
    assert res.runner_up is not None
    assert float(res.runner_up.omega_rad_s @ res.omega_rad_s) < 0  # the other sense


def test_normal_lift_decides_the_sense_by_the_flight():
    axis, res = _topspin(60.0, 0.004)
    assert not res.flags, res.warnings
    assert res.alias_decided_by == "flight"
    _assert_reads(res, 60.0, axis)


def test_a_weak_lift_is_no_reason_for_doubt_when_the_markers_decide():
    # Markers off the equator rule the half-turn family out; a ball with a
    # tenth of the default lift still shows its sense clearly at 12 m/s.
    axis, res = _topspin(120.0, 0.0006, latitude_deg=35, seed=8)
    assert not res.flags, res.warnings
    _assert_reads(res, 120.0, axis)


def _assert_reads(res, rps, axis, rel=0.01, axis_deg=2.0):
    assert res.omega_rad_s is not None, res.warnings
    assert np.linalg.norm(res.omega_rad_s) / (2 * math.pi) == pytest.approx(rps, rel=rel)
    got = res.omega_rad_s / np.linalg.norm(res.omega_rad_s)
    assert math.degrees(math.acos(np.clip(got @ axis, -1, 1))) < axis_deg


def _decaying_sightings(rps0, decay_per_s, axis, n_frames=57, latitude_deg=30.0, seed=0,
                        noise_deg=1.5):
    """Dot directions of a ball whose spin decays as ω₀·e^(−k t), and the mean rate."""
    rng = np.random.default_rng(seed)
    w0 = 2 * math.pi * rps0
    t = np.arange(n_frames) / FPS
    angle = w0 * (1 - np.exp(-decay_per_s * t)) / decay_per_s
    e1 = np.cross(axis, [0.3, 0.5, 0.8])
    e1 /= np.linalg.norm(e1)
    lat = math.radians(latitude_deg)
    u0 = math.sin(lat) * axis + math.cos(lat) * e1
    u = np.array([rotate_about(u0, axis, np.array([a]))[0] for a in angle])
    u = u + rng.normal(scale=math.radians(noise_deg), size=u.shape)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    keep = rng.random(n_frames) < 0.6
    return t[keep], u[keep], float(np.mean(rps0 * np.exp(-decay_per_s * t)))


@pytest.mark.parametrize("rps0, decay", [(160.0, 0.8), (90.0, 0.5), (200.0, 0.3)])
def test_a_spin_decaying_in_flight_is_read_at_its_mean_rate(rps0, decay):
    # A constant-rate phase model drifts by radians over an arc of a spin that
    # loses 10-20 % in flight; the rate fit follows the drift.
    axis = np.array([0.0, -1.0, 0.0])
    t_s, u_s, _ = _decaying_sightings(rps0, decay, axis, seed=int(rps0))
    t_f, xyz = _weak_lift_flight(2 * math.pi * rps0 * axis, k_magnus=0.003)
    mean_rps = float(np.mean(rps0 * np.exp(-decay * t_f)))  # over the segment's frames
    res = measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                       FlightModel(), "pre_bounce", kind_logits=_labels(len(t_s)))
    _assert_reads(res, mean_rps, axis, rel=0.005)
    assert "high_marker_residual" not in res.flags, res.warnings
    assert res.rotation.alpha_rad_s2 < 0  # the rate falls


def _judge_preferring(rps, calls):
    """A stand-in for the smeared images: explains a rotation near ``rps``
    twice as well as any other."""
    def judge(rotations):
        calls.append([np.linalg.norm(r.omega_rad_s) / (2 * math.pi) for r in rotations])
        return [1.0 if abs(np.linalg.norm(r.omega_rad_s) / (2 * math.pi) - rps) < 0.5 else 0.5
                for r in rotations]
    return judge


@pytest.mark.parametrize("exposure_s, asked", [(1e-3, True), (1e-4, False)])
def test_the_smeared_images_decide_what_the_flight_cannot(exposure_s, asked):
    # No lift: 60 rps and its other sense (166 rps) fly alike; at 1 ms their
    # markers' arcs are 22° and 60° long, which the images can tell; at
    # 0.1 ms (2° and 6°) they are not asked.
    calls = []
    axis, res = _topspin(60.0, 0.00003, exposure_s=exposure_s,
                         smear_judge=_judge_preferring(60.0, calls))
    assert bool(calls) == asked
    if asked:
        assert not res.flags and res.alias_decided_by == "smear", res.warnings
        _assert_reads(res, 60.0, axis)
        assert any(c.ruled_out_by == "smear" for c in res.candidates)
    else:
        assert "alias_ambiguous" in res.flags


def test_smeared_images_that_explain_both_alike_decide_nothing():
    _, res = _topspin(60.0, 0.00003, exposure_s=1e-3,
                      smear_judge=lambda rots: [0.3] * len(rots))
    assert "alias_ambiguous" in res.flags and res.alias_decided_by == "lift"


def test_rate_uncertainty_counts_independent_phases_not_frames():
    from spinscope.pipeline.spin.checks import rate_uncertainty_rad_s
    t = np.arange(82) / FPS  # 0.36 s, as a near-still serve's arc before the bounce
    slow = rate_uncertainty_rad_s(t, 2 * math.pi * 2.5, 12.5, 257)
    fast = rate_uncertainty_rad_s(t, 2 * math.pi * 60.0, 12.5, 257)
    # Under one turn: ~11 independent phases, not 257 sightings.
    assert 0.03 < slow / (2 * math.pi * 2.5) < 0.05
    assert fast / (2 * math.pi * 60.0) < 0.002
    assert rate_uncertainty_rad_s(t[:1], 1.0, 5.0, 1) == math.inf


def _biased_slow_sightings(rps, bias_deg, n_frames=82, seed=3):
    """Sightings of a spin whose detected phase is off by an error that holds
    while the marker sits at one place on the ball's image and changes as it
    turns (a new random offset every 30° of turn, blended between)."""
    rng = np.random.default_rng(seed)
    axis = np.array([0.0, -1.0, 0.0])
    e1 = np.array([1.0, 0.0, 0.0])
    lat = math.radians(25.0)
    u0 = math.sin(lat) * axis + math.cos(lat) * e1
    t = np.arange(n_frames) / FPS
    turn = 360.0 * rps * t
    knots = np.arange(0.0, turn[-1] + 60.0, 30.0)
    bias = np.interp(turn, knots, rng.normal(scale=bias_deg, size=len(knots)))
    phase = 2 * math.pi * rps * t + np.radians(bias)
    phase = phase + rng.normal(scale=math.radians(3.0), size=n_frames)
    u = np.array([rotate_about(u0, axis, np.array([p]))[0] for p in phase])
    return t, u, axis


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
@pytest.mark.parametrize("rps, flagged", [(2.5, True), (30.0, False)])
def test_a_slow_spin_seen_for_under_a_turn_is_not_confident(rps, flagged, seed):
    t_s, u_s, axis = _biased_slow_sightings(rps, bias_deg=6.0, seed=seed)
    omega = 2 * math.pi * rps * axis
    t_f, xyz = _flight(omega)
    res = measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                       FlightModel(), "pre_bounce")
    assert res.omega_rad_s is not None, res.warnings
    got = np.linalg.norm(res.omega_rad_s)
    assert res.rate_uncertainty_rad_s is not None
    assert ("rate_uncertain" in res.flags) is flagged, res.warnings
    assert not (set(res.flags) - {"rate_uncertain", "alias_ambiguous"}), res.warnings
    # The ± holds the truth: the bias moves a slow reading by a few %.
    assert abs(got - 2 * math.pi * rps) < 3 * res.rate_uncertainty_rad_s
    if flagged:
        assert any("± " in w and "turn" in w for w in res.warnings)


def test_the_compiled_rate_vote_scores_as_numpy_does_to_the_last_bit():
    """Speed may not move a reading: every hypothesis's score is numpy's sum
    (its pairwise rounding), so ties and near-ties break as before."""
    from spinscope.pipeline.spin.rate import _hypotheses, _vote, _vote_loop, _vote_scores
    from spinscope.pipeline.spin.sphere import wrap

    rng = np.random.default_rng(7)
    for trial in range(60):
        n = int(rng.integers(2, 1500))
        w = rng.uniform(-900, 900)
        dt = rng.integers(1, 12, n) / 226.0
        dpsi = wrap(w * dt + rng.normal(0, 0.05, n))
        if trial % 3 == 0:
            dpsi = np.round(dpsi, 1)  # many exact ties
        hyps = _hypotheses(dpsi, dt, 1500.0, 50)
        got = _vote_scores(dpsi, dt, hyps, 0.15)
        want = [np.sum(np.clip(1 - np.abs(wrap(dpsi - h * dt)) / 0.15, 0, None)) for h in hyps]
        assert np.array_equal(got, want)
        assert _vote(dpsi, dt, 1500.0, 0.15, 50) == _vote_loop(dpsi, dt, 1500.0, 0.15, 50)


def test_near_standstill_is_within_eight_degrees_of_a_whole_turn_per_frame():
    from spinscope.pipeline.spin.checks import near_standstill

    assert near_standstill(223.5, 226.0)  # 4.0° short of a turn: three Cycles serves read so
    assert near_standstill(228.0, 226.0)
    assert not near_standstill(220.0, 226.0)  # 9.6°: the fast tier's 220 rps serve
    assert not near_standstill(2.0, 226.0)  # slow spins are judged by their own checks
    assert not near_standstill(150.0, 226.0)


def test_a_reading_that_barely_moves_between_frames_is_never_confident():
    """224 rps at 226 fps turns the markers 3.2° short of a whole turn per frame:
    a highlight fixed on the ball's image reads the same (seen on path-traced
    footage as confident 223–229 rps readings of 30–60 rps serves)."""
    omega = 2 * math.pi * 224.0 * np.array([0.0, -1.0, 0.0])
    t_s, u_s = _sightings(omega, latitude_deg=30, noise_deg=1.0, seed=4, visible_frac=0.8)
    t_f, xyz = _flight(omega)
    res = measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                       FlightModel(), "post_bounce")
    assert res.omega_rad_s is not None, res.warnings
    rps = float(np.linalg.norm(res.omega_rad_s)) / (2 * math.pi)
    assert rps == pytest.approx(224.0, rel=0.01)  # read right, and
    assert "near_standstill" in res.flags, (rps, res.flags)  # never confident
    assert any("whole turn per frame" in w for w in res.warnings)


@pytest.mark.parametrize("weight, faint", [(1.0, False), (0.3, False), (0.05, True)])
def test_a_reading_of_spots_the_detector_doubted_is_not_confident(weight, faint):
    """The same right sightings, at the weights a sure and a doubting detector
    give them: only the doubted ones are flagged (their weights sum under 5)."""
    axis = np.array([0.1, -0.95, 0.2])
    axis /= np.linalg.norm(axis)
    omega = 2 * math.pi * 70 * axis
    t_s, u_s = _sightings(omega, latitude_deg=35, seed=2, n_frames=140)
    t_f, xyz = _flight(omega)
    res = measure_spin(t_s, u_s, np.full(len(t_s), weight), t_f, xyz, np.ones(len(t_f)),
                       FPS, FlightModel(), "pre_bounce")
    assert res.marker_weight == pytest.approx(weight * len(t_s))
    assert np.linalg.norm(res.omega_rad_s - omega) / np.linalg.norm(omega) < 1e-6
    assert ("faint_markers" in res.flags) == faint
    if faint:
        assert any("the detector doubted" in w for w in res.warnings)


def test_every_flag_the_pipeline_raises_has_words_for_the_coach():
    """A new flag without words would show the coach its bare name."""
    import pathlib
    import re

    from spinscope.coaching.confidence import FLAGS
    root = pathlib.Path(__file__).parents[1] / "backend" / "spinscope" / "pipeline"
    src = "".join(p.read_text() for p in root.rglob("*.py"))
    raised = set(re.findall(r'flags\.(?:append|insert)\((?:\d+, )?"([a-z_]+)"\)', src))
    assert {"faint_markers", "near_standstill", "alias_ambiguous"} <= raised
    assert raised - set(FLAGS) == set()


def _strobed(omega, keep_phases, n_frames=60, latitude_deg=15.0, noise_deg=1.0, seed=3):
    """Sightings of a spin near a third of the frame rate: the marker recurs at
    three phases (drifting slowly); only frames ``i % 3 in keep_phases`` show
    it (at the others neither marker faces the camera)."""
    rng = np.random.default_rng(seed)
    i = np.arange(n_frames)
    i = i[np.isin(i % 3, keep_phases)]
    t = i / FPS
    u = _turning_dot(omega, latitude_deg, t)
    u = u + rng.normal(scale=math.radians(noise_deg), size=u.shape)
    return t, u / np.linalg.norm(u, axis=1, keepdims=True)


def test_sightings_bunched_at_two_phases_leave_the_axis_uncertain():
    # 75.1 rps at 226 fps is 0.332 of a turn per frame: each marker shows at
    # the same three phases, and where one of them never faces a camera the
    # other two hold the rate but not the plane of the circle (clean tier,
    # draw 8: a 75 rps topspin read its axis 27.5° off, the rate right). The
    # plane check over all sightings passed it; over the agreeing ones it fails.
    omega = 2 * math.pi * 75.1 * np.array([0.0, -1.0, 0.0])
    t_f, xyz = _flight(omega)
    t_s, u_s = _strobed(omega, keep_phases=(0, 1))
    res = measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                       FlightModel(), "post_bounce")
    assert res.omega_rad_s is not None
    assert "axis_uncertain" in res.flags, res.flags
    assert any("1/3 of a turn per frame" in w for w in res.warnings), res.warnings
    # All three phases seen: the circle is held, no flag.
    t_s, u_s = _strobed(omega, keep_phases=(0, 1, 2))
    res = measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                       FlightModel(), "post_bounce")
    assert "axis_uncertain" not in res.flags, res.flags
    axis = res.omega_rad_s / np.linalg.norm(res.omega_rad_s)
    assert math.degrees(math.acos(min(abs(float(axis @ [0.0, -1.0, 0.0])), 1.0))) < 3.0
    # An ordinary spin seen all round: no flag either.
    omega = 2 * math.pi * 60.0 * np.array([0.1, -0.95, 0.2]) / np.linalg.norm([0.1, -0.95, 0.2])
    t_s, u_s = _sightings(omega, latitude_deg=35, seed=2, noise_deg=1.0)
    res = measure_spin(t_s, u_s, np.ones(len(t_s)), t_f, xyz, np.ones(len(t_f)), FPS,
                       FlightModel(), "pre_bounce")
    assert "axis_uncertain" not in res.flags, res.flags
