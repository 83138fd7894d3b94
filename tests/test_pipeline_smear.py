"""Spin from smeared marker images, on balls rendered here with a known spin.

The renderer below is this test's own (a lit sphere with a dot and, opposite
it, a second disc, averaged over sub-exposure instants while it flies): it
shares nothing with the simulator or with the pipeline's forward model.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from spinscope.pipeline.analyze import _smear_worth_fitting
from spinscope.pipeline.flight import FlightModel
from spinscope.pipeline.smear import (
    _EDGE,
    _N_LAT,
    _N_LON,
    MIN_MARGIN,
    BallViews,
    SmearFit,
    SmearMeasurement,
    _coverage_jacobian_per_view,
    _coverage_per_view,
    _frame_map_stack,
    _solve_darkness,
    _solve_darkness_columns,
    _sphere_coords,
    _tanh_edge,
    _with_mirror,
    coarse_search,
    darkening,
    fit_near,
    images_rule_out,
    measure_smear,
    reference_filter,
    refine,
    sample_ball_views,
    smear_axes,
    spin_from_smear,
    surface_normals,
)
from spinscope.pipeline.smear.search import (
    _HARMONICS,
    _best_cells,
    _correlation_harmonics,
    _covered,
    _harmonic_phasors,
    _median,
)
from spinscope.pipeline.spin import Candidate, SpinResult, rotate_about
from spinscope.rig import project, rays_world
from spinscope.sim.physics import FlightParams, simulate_flight

FPS = 226.0
P0 = np.array([1.2, 0.76, 0.40])
V0 = np.array([-7.0, 0.05, 0.6])


def _centre_at(t):
    t = np.asarray(t, float)
    return P0 + np.outer(t, V0) + np.outer(t ** 2, [0.0, 0.0, -4.9])


def _render(rig, view, t_mid, omega, dot0, exposure_s, rho, rng, instants=24):
    """Grey frame of the ball at ``t_mid``: sub-exposure instants averaged."""
    w, h = rig.image_size
    img = np.full((h, w), 45.0)
    rate = float(np.linalg.norm(omega))
    axis = omega / rate
    c_mid = _centre_at([t_mid])
    uv = project(rig, c_mid, view)[0]
    r_px = rig.camera(view).K[0, 0] * rig.ball_radius_m / np.linalg.norm(
        c_mid[0] - rig.camera_center_world(view))
    half = int(2.0 * r_px) + 4
    u0, v0 = int(uv[0]) - half, int(uv[1]) - half
    us, vs = np.meshgrid(np.arange(u0, u0 + 2 * half), np.arange(v0, v0 + 2 * half))
    px = np.stack([us.ravel(), vs.ravel()], 1).astype(float)
    origin, dirs = rays_world(rig, view, px)
    light = np.array([0.3, -0.2, 0.93])
    acc = np.zeros(len(px))
    for tau in exposure_s * ((np.arange(instants) + 0.5) / instants - 0.5):
        t = t_mid + tau
        c = _centre_at([t])[0]
        oc = origin - c
        b = dirs @ oc
        disc = b * b - (oc @ oc - rig.ball_radius_m ** 2)
        hit = disc > 0
        n = origin + (-b - np.sqrt(np.clip(disc, 0, None)))[:, None] * dirs - c
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        d = rotate_about(dot0, axis, np.array([rate * t]))[0]
        ink = (n @ d > math.cos(rho)) | (n @ -d > math.cos(rho))
        ball = 190.0 * (0.55 + 0.45 * np.clip(n @ light, 0, None)) * np.where(ink, 0.25, 1.0)
        acc += np.where(hit, ball, 45.0)
    img[v0:v0 + 2 * half, u0:u0 + 2 * half] = (acc / instants).reshape(2 * half, 2 * half)
    img += rng.normal(scale=1.5, size=img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _views(rig, omega, exposure_s, frames=40, rho=0.2, seed=0):
    rng = np.random.default_rng(seed)
    axis = omega / np.linalg.norm(omega)
    e = np.cross(axis, [0.2, 0.9, 0.4])
    dot0 = math.cos(0.3) * e / np.linalg.norm(e) + math.sin(0.3) * axis
    dot0 /= np.linalg.norm(dot0)
    times = np.arange(frames) / FPS
    imgs = {f: (_render(rig, "left", times[f], omega, dot0, exposure_s, rho, rng),
                _render(rig, "right", times[f], omega, dot0, exposure_s, rho, rng))
            for f in range(frames)}
    return sample_ball_views(imgs.__getitem__, rig, _centre_at, np.arange(frames), times,
                             0.0, exposure_s)


def _tilted(axis, deg):
    e = np.cross(axis, [0.6, 0.0, 0.8])
    e /= np.linalg.norm(e)
    out = math.cos(math.radians(deg)) * axis + math.sin(math.radians(deg)) * e
    return out / np.linalg.norm(out)


def test_darkening_keeps_what_moves_and_drops_what_stays():
    rng = np.random.default_rng(3)
    k, p = 30, 200
    shading = np.linspace(120, 200, p)
    crops = np.tile(shading, (k, 1)) * rng.uniform(0.9, 1.1, size=(k, 1))  # flicker
    spot = (np.arange(k) * 7) % p  # a dark mark moving on
    crops[np.arange(k), spot] *= 0.8
    y = darkening(crops, np.ones(p, bool))
    assert np.allclose(y[np.arange(k), spot], -0.2, atol=0.04)
    others = np.ones_like(y, bool)
    others[np.arange(k), spot] = False
    # The mark's share of its neighbours' reference (1/7 of it at the ends).
    assert 0.01 < np.abs(y[others]).max() < 0.04
    # ... which is what the model is put through: the reference filter of the ink.
    ink = np.zeros((k, p))
    ink[np.arange(k), spot] = 0.2
    assert np.abs(y - reference_filter(-ink, np.arange(k))).max() < 0.01


def test_the_reference_filter_leaves_out_what_was_not_sampled():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(12, 5))
    frames = np.arange(100, 112)
    full = reference_filter(x, frames, half_window=2)
    # By hand: minus the mean of the frames within 2, then minus each column's mean.
    z = x - np.array([x[max(0, i - 2):i + 3].mean(0) for i in range(12)])
    assert np.allclose(full, z - z.mean(0))
    holed = x.copy()
    holed[3, 1] = np.nan
    out = reference_filter(holed, frames, half_window=2)
    assert np.isnan(out[3, 1]) and np.isfinite(np.delete(out.ravel(), 3 * 5 + 1)).all()
    zc = holed[:, 1] - np.array([np.nanmean(holed[max(0, i - 2):i + 3, 1]) for i in range(12)])
    assert np.allclose(out[:, 1], zc - np.nanmean(zc), equal_nan=True)
    # Frames are told apart by number, not by position: shuffled rows give the same.
    perm = rng.permutation(12)
    assert np.allclose(reference_filter(x[perm], frames[perm], 2), full[perm])


def test_surface_normals_face_the_camera_and_follow_the_ball():
    origin = np.zeros(3)
    dirs = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centres = np.array([[0.0, 0.0, 2.0], [0.01, 0.0, 2.0]])
    n, hit = surface_normals(origin, dirs, centres, 0.02)
    assert hit.tolist() == [True, False]  # the second ray misses the ball
    assert np.allclose(n[0, 0], [0, 0, -1])
    assert n[1, 0, 0] < 0  # the ball moved right: its left side is under the ray


@pytest.mark.parametrize("rps, axis", [
    (150.0, [0.0, -1.0, 0.0]),  # topspin: half a turn during 3 ms, alias −76 rps
    # The other sense, a tilted axis (37 s: slow; the mirror test below keeps
    # the sense in the default run).
    pytest.param(-185.0, [0.3, -0.7, 0.65], marks=pytest.mark.slow),
])
def test_smeared_images_give_rate_axis_and_sense(rig, rps, axis):
    axis = np.asarray(axis) / np.linalg.norm(axis)
    omega = 2 * math.pi * rps * axis
    views = _views(rig, omega, 3.0e-3)
    m = measure_smear(views, [_tilted(axis, 6.0)], max_rate_rps=240.0)
    assert m is not None
    measured = m.fit.omega_vec
    assert np.linalg.norm(measured) / np.linalg.norm(omega) == pytest.approx(1.0, abs=0.005)
    assert math.degrees(math.acos(min(1.0, measured @ omega / np.linalg.norm(measured) /
                                      np.linalg.norm(omega)))) < 2.0  # signed: sense too
    assert m.margin > MIN_MARGIN
    assert m.agreeing.mean() > 0.8
    # The ball's size in the images, for the markers' circle about the axis.
    t = np.arange(40) / FPS
    r_px = [rig.camera(v).K[0, 0] * rig.ball_radius_m / np.linalg.norm(
        _centre_at(t) - rig.camera_center_world(v), axis=1) for v in ("left", "right")]
    assert m.ball_radius_px == pytest.approx(np.median(np.concatenate(r_px)), rel=1e-6)
    assert "markers_near_axis" not in spin_from_smear(m, *_flight(measured), FlightModel(),
                                                      "pre_bounce").flags


def _measurement(margin, second_rps=-76.0, dot_colat_deg=90.0, ball_radius_px=12.0):
    axis = np.array([0.0, -1.0, 0.0])
    c = math.radians(dot_colat_deg)
    dot = np.array([math.sin(c), -math.cos(c), 0.0])
    fit = SmearFit(axis, 2 * math.pi * 150, dot, 0.1, 0.2, np.array([0.3, 0.2, 0.0]), 0.06)
    other = SmearFit(axis, 2 * math.pi * second_rps, dot, 0.1, 0.2,
                     np.array([0.3, 0.2, 0.0]), 0.06 / margin)
    n = 40
    return SmearMeasurement(fit, other, np.full(n, 5.0), np.full(n, 0.1), ball_radius_px)


def _flight(omega):
    """A flight curved by ω (the simulator's physics, a Magnus constant not the pipeline's)."""
    p = FlightParams(k_magnus=FlightParams().k_magnus * 1.2)
    fl = simulate_flight([2.9, 0.76, 0.35], [-8.0, 0.0, 1.2], omega, p, t_max=0.25,
                         max_bounces=0)
    t = np.arange(0, min(0.25, fl.segments[0].t1), 1 / FPS)
    return t, np.array([fl.state(tt)[0] for tt in t]), np.ones(len(t))


@pytest.mark.parametrize("margin, second_rps, ambiguous", [
    (1.8, -76.0, False),
    (1.05, -76.0, True),  # an alias explains the images as well
    (1.05, -150.0, False),  # the same spin reversed: the flight tells the sense
])
def test_a_close_second_reading_is_flagged_unless_the_flight_decides(margin, second_rps,
                                                                     ambiguous):
    m = _measurement(margin, second_rps)
    t, xyz, w = _flight(m.fit.omega_vec)
    res = spin_from_smear(m, t, xyz, w, FlightModel(), "pre_bounce")
    assert res.method == "smear"
    assert ("smear_ambiguous" in res.flags) == ambiguous
    assert "magnus_ambiguous" not in res.flags
    assert res.markers_used == 40 and res.residual_deg == pytest.approx(5.0)
    # An ambiguous reading keeps the runner-up, for the bounce to choose (stage 10).
    if ambiguous:
        assert res.runner_up is not None
        np.testing.assert_allclose(res.runner_up.omega_rad_s, m.runner_up.omega_vec)
    else:
        assert res.runner_up is None


@pytest.mark.parametrize("colat_deg, radius_px, near", [
    (90.0, 12.0, False),
    (10.0, 12.0, False),  # a circle of 2.1 px: the arcs still move
    (8.0, 5.0, True),  # 0.7 px on a far rig's ball
    (4.0, 12.0, True),
])
def test_markers_close_to_the_axis_are_flagged(colat_deg, radius_px, near):
    m = _measurement(1.8, dot_colat_deg=colat_deg, ball_radius_px=radius_px)
    assert m.marker_circle_px == pytest.approx(radius_px * math.sin(math.radians(colat_deg)))
    t, xyz, w = _flight(m.fit.omega_vec)
    res = spin_from_smear(m, t, xyz, w, FlightModel(), "pre_bounce")
    assert ("markers_near_axis" in res.flags) == near
    assert any(f"sit {colat_deg:.0f}° from the spin axis" in x for x in res.warnings) == near


def test_a_flight_curving_the_other_way_is_flagged():
    m = _measurement(1.8)
    t, xyz, w = _flight(-m.fit.omega_vec)
    res = spin_from_smear(m, t, xyz, w, FlightModel(), "pre_bounce")
    assert "magnus_ambiguous" in res.flags


def test_ink_only_darkens():
    rng = np.random.default_rng(5)
    cd, cx = rng.random(500), rng.random(500)
    coef, _ = _solve_darkness(0.2 * cd - 0.3 * cx, cd, cx)  # a bright "dot", a dark X
    assert coef[0] == 0.0 and coef[1] > 0.2


def test_thinned_views_keep_every_other_frame_and_instant():
    n = np.zeros((10, 3, 3))
    v = BallViews(np.arange(6.0), [np.zeros(3)] * 6, [n] * 6, np.arange(10.0), 3e-3,
                  np.arange(6), ["left"] * 3 + ["right"] * 3)
    t = v.thinned()
    assert len(t) == 3 and t.tau_s.tolist() == [0, 2, 4, 6, 8] and t.normals[0].shape[0] == 5


@pytest.mark.parametrize("exposure_s, flags, residual_deg, tried", [
    (1.0e-3, ["high_marker_residual"], 12.0, False),  # 240 rps turns a marker 86°: never smeared
    (3.0e-3, ["high_marker_residual"], 12.0, True),
    (3.0e-3, [], 6.0, False),  # the markers gave a confident, sharp answer
    (3.0e-3, ["no_rotation"], 5.0, False),
])
def test_the_images_are_fitted_only_where_smear_can_explain_a_doubtful_answer(
        exposure_s, flags, residual_deg, tried):
    sp = SpinResult(np.array([0.0, 100.0, 0.0]), 40, residual_deg, flags=list(flags))
    assert _smear_worth_fitting(sp, exposure_s, 240.0) == tried


def test_the_flight_adds_its_axis_to_the_search_unless_one_there_is_close():
    # Too few sightings for a plane fit; the markers read one axis (both senses).
    sp = SpinResult(np.array([0.0, 100.0, 0.0]), 2, 12.0,
                    candidates=[Candidate(np.array([0.0, s * 100.0, 0.0]), 1e-3, 0.0)
                                for s in (1, -1)])
    u, w = np.zeros((2, 3)), np.ones(2)
    assert len(smear_axes(u, w, sp)) == 1
    tilted = np.array([0.0, math.cos(0.5), math.sin(0.5)])  # 28.6° away
    axes = smear_axes(u, w, sp, tilted)
    assert len(axes) == 2 and np.allclose(axes[1], tilted)
    close = np.array([0.0, math.cos(0.1), math.sin(0.1)])  # 5.7° away: nothing new
    assert len(smear_axes(u, w, sp, close)) == 1


def test_the_model_is_filtered_per_camera_along_its_frames():
    rng = np.random.default_rng(6)
    # Two cameras' frame-views, listed out of frame order, each with its own grid points.
    frames = np.array([12, 10, 11, 13, 11, 10, 12, 13])
    views = ["left"] * 4 + ["right"] * 4
    idx = [rng.choice(6, size=int(rng.integers(3, 7)), replace=False) for _ in frames]
    y = [np.zeros(len(i)) for i in idx]
    v = BallViews(frames.astype(float), y, [np.zeros((2, len(i), 3)) for i in idx],
                  np.zeros(2), 3e-3, frames, views, idx, half_window=1)
    values = [rng.normal(size=len(i)) for i in idx]
    out, twice = v.filtered(values, [2 * x for x in values])
    assert all(np.allclose(b, 2 * a) for a, b in zip(out, twice, strict=True))
    for cam in ("left", "right"):
        ks = [k for k in range(8) if views[k] == cam]
        dense = np.full((4, 6), np.nan)
        for row, k in enumerate(ks):
            dense[row, idx[k]] = values[k]
        want = reference_filter(dense, frames[ks], half_window=1)
        for row, k in enumerate(ks):
            assert np.allclose(out[k], want[row, idx[k]])
    # Unfiltered views (no grid) give the model back as it is.
    plain = BallViews(frames.astype(float), y, v.normals, np.zeros(2), 3e-3, frames, views)
    assert plain.filtered(values)[0] is values


def test_the_model_derivatives_match_finite_differences():
    # The refinement's Jacobian is analytic; check every column against
    # central differences of the model itself, on random views.
    rng = np.random.default_rng(11)
    sizes = [40, 25, 33]
    normals = []
    for p in sizes:
        n = rng.normal(size=(6, p, 3))
        normals.append(n / np.linalg.norm(n, axis=2, keepdims=True))
    v = BallViews(np.array([0.0, 0.004, 0.009]), [np.zeros(p) for p in sizes], normals,
                  np.linspace(-1.4e-3, 1.4e-3, 6), 3e-3, np.arange(3), ["left"] * 3)
    axis = np.array([0.3, -0.9, 0.3]) / np.linalg.norm([0.3, -0.9, 0.3])
    dot = np.array([0.8, 0.3, 0.1]) / np.linalg.norm([0.8, 0.3, 0.1])
    omega, rho = 2 * math.pi * 140.0, 0.35
    axis_dirs, dot_dirs = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
    _, _, jd, jx = _coverage_jacobian_per_view(v, omega, axis, dot, rho, axis_dirs, dot_dirs)
    steps = [(d, 0, 0, 0) for d in axis_dirs] + [(0, 1.0, 0, 0)] + \
        [(0, 0, d, 0) for d in dot_dirs] + [(0, 0, 0, 1.0)]
    for i, (da, dw, dd, dr) in enumerate(steps):
        eps = 1e-7 if i == 2 else 1e-6
        plus = _coverage_per_view(v, omega + eps * dw, axis + eps * np.asarray(da),
                                  dot + eps * np.asarray(dd), rho + eps * dr)
        minus = _coverage_per_view(v, omega - eps * dw, axis - eps * np.asarray(da),
                                   dot - eps * np.asarray(dd), rho - eps * dr)
        for jac, p, m in ((jd, plus[0], minus[0]), (jx, plus[1], minus[1])):
            want = np.concatenate([(a - b) / (2 * eps) for a, b in zip(p, m, strict=True)])
            got = np.concatenate(jac)[:, i]
            assert np.abs(want).max() > 1e-3, f"column {i} does not move the model"
            assert np.allclose(got, want, rtol=1e-4, atol=1e-5 * np.abs(want).max()), i


def _random_views(rng, sizes=(40, 25, 33), instants=6):
    normals = []
    for p in sizes:
        n = rng.normal(size=(instants, p, 3))
        normals.append(n / np.linalg.norm(n, axis=2, keepdims=True))
    t = np.cumsum(rng.uniform(0.003, 0.006, len(sizes)))
    return BallViews(t, [rng.normal(0, 0.05, p) for p in sizes], normals,
                     np.linspace(-1.4e-3, 1.4e-3, instants), 3e-3, np.arange(len(sizes)),
                     ["left"] * len(sizes))


def test_the_compiled_model_is_the_plain_formula(rng):
    # The compiled coverage and derivatives against the model written out in
    # NumPy: tanh edges over every sample and instant, the Jacobian as the
    # normals' product with how the dot moves.
    v = _random_views(rng, sizes=(300, 180, 240, 90))
    axis = np.array([0.3, -0.9, 0.3]) / np.linalg.norm([0.3, -0.9, 0.3])
    dot = np.array([0.8, 0.3, 0.1]) / np.linalg.norm([0.8, 0.3, 0.1])
    omega, rho = 2 * math.pi * 170.0, 0.3
    axis_dirs, dot_dirs = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
    times = v.t_s[:, None] + v.tau_s[None, :] - v.t_ref
    dots = rotate_about(dot, axis, omega * times.ravel()).reshape(*times.shape, 3)
    width = _EDGE * math.sin(rho)
    cd, cx, jd, jx = _coverage_jacobian_per_view(v, omega, axis, dot, rho, axis_dirs, dot_dirs)
    plain = _coverage_per_view(v, omega, axis, dot, rho)
    eps = 1e-7
    for k, n in enumerate(v.normals):
        z = np.einsum("jpc,jc->jp", n, dots[k])
        for sign, cov, cov2 in ((1, cd, plain[0]), (-1, cx, plain[1])):
            want = (0.5 * (1 + np.tanh((sign * z - math.cos(rho)) / width))).mean(0)
            assert np.abs(cov[k] - want).max() < 1e-14 and np.abs(cov2[k] - want).max() < 1e-14
    assert min(max(c.max() for c in cd), max(c.max() for c in cx)) > 0.05, \
        "both markers must cover some samples"
    # The rate column against a difference of the plain formula.
    for jac, sign in ((jd, 1), (jx, -1)):
        def model(w, sign=sign):
            d = rotate_about(dot, axis, w * times.ravel()).reshape(*times.shape, 3)
            return np.concatenate([
                (0.5 * (1 + np.tanh((sign * np.einsum("jpc,jc->jp", n, d[k]) - math.cos(rho))
                                    / width))).mean(0) for k, n in enumerate(v.normals)])
        want = (model(omega + eps) - model(omega - eps)) / (2 * eps)
        got = np.concatenate(jac)[:, 2]
        assert np.abs(want).max() > 1e-4
        assert np.allclose(got, want, rtol=1e-5, atol=1e-6 * np.abs(want).max())


def test_the_search_maps_are_the_samples_binned(rng):
    v = _random_views(rng, sizes=(50, 70), instants=8)
    axis = np.array([0.0, 1.0, 0.0])
    row_cell, lon = _sphere_coords(v, axis)
    for omega in (900.0, -1400.0, 0.0):
        ink, count = np.split(_frame_map_stack(v, row_cell, lon, omega), 2)
        turned = lon - omega * v.tau_s[None, :]  # (samples, instants)
        flat = (row_cell + np.floor(turned / (2 * math.pi) * _N_LON).astype(np.int64)
                % _N_LON).ravel()
        size = len(v) * _N_LAT * _N_LON
        y = np.broadcast_to(-np.concatenate(v.y)[:, None], turned.shape).ravel()
        assert np.allclose(ink.ravel(), np.bincount(flat, y, size) / 8, rtol=0, atol=1e-15)
        assert np.array_equal(count.ravel(), np.bincount(flat, None, size) / 8)
        assert count.sum() == v.samples


def test_the_single_precision_search_terms_are_the_double_precision_ones(rng):
    # The coarse search runs in float32: its DFT-by-matrix of the maps and its
    # phasors (powers, re-seeded in double every 6th) against NumPy's FFT and
    # exp in double.
    maps = rng.normal(size=(5, _N_LAT, _N_LON))
    templates_f = rng.normal(size=(_HARMONICS + 1, _N_LAT, 7)) \
        + 1j * rng.normal(size=(_HARMONICS + 1, _N_LAT, 7))
    want = np.matmul(np.fft.rfft(maps, axis=2)[:, :, :_HARMONICS + 1].transpose(2, 0, 1),
                     templates_f)
    got = _correlation_harmonics(maps, templates_f.astype(np.complex64))
    assert got.dtype == np.complex64
    assert np.abs(got - want).max() < 1e-5 * np.abs(want).max()
    rates, t = np.linspace(-1400.0, 1400.0, 9), np.linspace(-0.1, 0.1, 11)
    phasors = _harmonic_phasors(rates, t)
    m = np.arange(_HARMONICS + 1)[:, None, None]
    assert np.abs(phasors - np.exp(1j * m * rates[None, :, None] * t[None, None, :])).max() < 2e-6


def test_the_search_scores_are_the_formula_written_out(rng):
    # The compiled scoring against the NumPy it replaced: the dot's score at
    # (φ, β) plus the X's at the antipode (φ + π, −β), each clipped
    # correlation squared over its coverage (floored at a quarter of the
    # median), the best `keep` cells.
    summed = rng.normal(size=(_N_LON, 9, 2 * _N_LAT)).astype(np.float32)
    summed[..., _N_LAT:] = np.abs(summed[..., _N_LAT:])
    summed[:5, :, _N_LAT:] = 0.0  # cells no sample covers
    frac = rng.uniform(0.2, 1.0, _N_LAT).astype(np.float32)
    sd, nd = np.split(summed, 2, axis=2)
    sx = np.roll(sd[:, :, ::-1], _N_LON // 2, axis=0)
    nx = np.roll(nd[:, :, ::-1], _N_LON // 2, axis=0)
    nd, nx = nd * frac[None, None, :], nx * frac[None, None, ::-1]
    floor = np.float32(0.25 * _median(nd[nd > 0]))
    score = (np.clip(sd, 0, None) ** 2 / np.maximum(nd, floor)
             + np.clip(sx, 0, None) ** 2 / np.maximum(nx, floor))
    norm, positive = _covered(summed, frac)
    assert np.array_equal(norm, nd) and np.array_equal(np.sort(positive), np.sort(nd[nd > 0]))
    assert _median(positive) == pytest.approx(float(np.median(nd[nd > 0])), rel=1e-7)
    best = _best_cells(summed, norm, floor, 6)
    want = np.sort(score, axis=None)[-6:]
    assert sorted(v for v, *_ in best) == [float(v) for v in want]
    for v, p, w, b in best:
        assert score[p, w, b] == np.float32(v)
    for n in (7, 8):  # odd and even counts
        a = rng.normal(size=n).astype(np.float32)
        assert _median(a) == pytest.approx(float(np.median(a)), rel=1e-7)


def test_the_darkness_is_the_least_squares_one_even_with_a_marker_unseen(rng):
    cd, cx = rng.random(400), rng.random(400)
    y = -0.3 * cd - 0.1 * cx + 0.02 + rng.normal(0, 0.01, 400)
    for x in (cx, np.zeros(400)):  # an X seen, and one never in view (a zero column)
        coef, resid, used, gram = _solve_darkness_columns(y, cd, x)
        cols = np.stack([-cd, -x, np.ones(400)], 1)
        keep = [0, 1, 2] if x.any() else [0, 2]
        want, *_ = np.linalg.lstsq(cols[:, keep], y, rcond=None)
        assert np.allclose(coef[keep], want, rtol=1e-9, atol=1e-12)
        assert np.allclose(resid, y - cols @ coef, atol=1e-12)
        assert np.allclose(gram, used.T @ used)


def test_views_are_checked():
    with pytest.raises(AssertionError, match="one entry per frame-view"):
        BallViews(np.zeros(2), [np.zeros(3)], [np.zeros((4, 3, 3))], np.zeros(4), 3e-3,
                  np.zeros(1, np.int64), ["left"])


def test_a_reading_of_the_wrong_sense_gives_way_to_its_mirror(rig):
    # An arc's length is blind to the sense; a search from an axis 15° off can
    # settle on the right rate turning the wrong way. Its mirror is tried too.
    axis = np.array([0.0, -1.0, 0.0])
    omega = 2 * math.pi * 150.0 * axis
    views = _views(rig, omega, 3.0e-3)
    start = [c for c in coarse_search(views, _tilted(axis, 15.0), 155.0, 145.0, keep=4)
             if c.omega_rad_s < 0]
    wrong = refine(views, start[0])
    assert wrong.omega_vec @ omega < 0
    best = _with_mirror(views, [wrong])[0]
    assert best.explained > wrong.explained
    assert best.spin_rps == pytest.approx(150.0, rel=0.005)
    assert math.degrees(math.acos(min(1.0, best.omega_vec @ omega / np.linalg.norm(
        best.omega_vec) / np.linalg.norm(omega)))) < 2.0


def test_the_images_rule_out_another_reading_but_not_their_own(rig):
    # The bounce check asks a segment's images about the other segment's
    # reading carried across the contact: a spin they hold as well as their
    # own (the same one, a percent off) is not ruled out; another rate is.
    axis = np.array([0.0, -1.0, 0.0])
    omega = 2 * math.pi * 150.0 * axis
    views = _views(rig, omega, 3.0e-3)
    own = fit_near(views, omega)
    assert own is not None and own.spin_rps == pytest.approx(150.0, rel=0.005)
    assert images_rule_out(views, own, 1.01 * omega) is False
    assert images_rule_out(views, own, 1.2 * omega) is True
    # Asked about an axis 12° off, the fit stays near it (it cannot slide back
    # to the images' own reading) and that reading is ruled out.
    tilt = math.radians(12.0)
    tilted = 2 * math.pi * 150.0 * np.array([math.sin(tilt), -math.cos(tilt), 0.0])
    near = fit_near(views, tilted)
    assert near is not None
    assert math.degrees(math.acos(min(1.0, near.axis @ tilted / np.linalg.norm(tilted)))) \
        <= 4.01
    assert images_rule_out(views, own, tilted) is True
    assert fit_near(views, np.zeros(3)) is None


def test_the_marker_edge_skips_only_where_tanh_is_minus_one_to_the_last_bit(rng):
    u = rng.uniform(-400.0, 2.0, (7, 1001))
    u.flat[::5] = rng.uniform(-25.0, 25.0, u.flat[::5].shape)  # around the cut, both sides
    assert np.array_equal(_tanh_edge(u), np.tanh(u))


@pytest.mark.parametrize("exposure_s, residual_deg, asked", [
    (3e-3, 11.2, True),   # unflagged at 85 rps (its smear allows 19°), yet beyond sharp markers
    (3e-3, 6.0, False),   # sharp enough: the markers' reading stands
    (1e-3, 11.2, False),  # no spin in range smears a marker at 1 ms: nothing to ask
])
def test_smeared_images_are_asked_when_markers_scatter_beyond_sharp_ones(exposure_s,
                                                                         residual_deg, asked):
    sp = SpinResult(np.array([0.0, 2 * math.pi * 85.0, 0.0]), 20, residual_deg)
    assert not sp.flags
    assert _smear_worth_fitting(sp, exposure_s, 230.0) == asked


@pytest.mark.parametrize("exposure_s, asked", [(3e-3, True), (1e-3, False)])
def test_a_marker_reading_the_flight_contradicts_is_put_to_the_images(monkeypatch, exposure_s,
                                                                      asked):
    """Before: at 3 ms a 208 rps serve's markers read 2.9 ± 0.14 rps about a
    wrong axis (hard tier, draw 32). Its only flag, rate_uncertain, is one the
    images cannot lift, so they were never fitted, and the flight's
    contradiction came only after: the segment was filled in from the bounce.
    Now the flight is asked first; the images then read 208.4 rps."""
    import types

    from spinscope.pipeline import analyze
    from spinscope.pipeline.spin import SpinResult, free_flight

    omega = 2 * math.pi * np.array([0.0, 208.0, 0.0])
    t, xyz, w = _flight(omega)
    slow = SpinResult(2 * math.pi * np.array([2.9, 0.0, 0.0]), 40, 3.0,
                      flags=["rate_uncertain"])  # about the flight's own direction
    seen: list[list[str]] = []

    def images(stage, sp, phase, arc, fr, exposure):
        seen.append(list(sp.flags))
        return SpinResult(omega, 90, 8.0)

    monkeypatch.setattr(analyze, "spin_from", lambda *a, **k: slow)
    monkeypatch.setattr(analyze, "spin_from_images", images)
    fl = types.SimpleNamespace(flight_of=lambda phase: (t, xyz, w))
    stage = types.SimpleNamespace(
        opt=analyze.AnalysisOptions(), exposure_s=exposure_s, smear_on=True, fl=fl,
        free_fits={"pre_bounce": free_flight(t, xyz, w, FlightModel())},
        markers=types.SimpleNamespace(sightings=None), segment_read=lambda: None)
    sp, _ = analyze.read_segment(stage, "pre_bounce", None, np.arange(len(t)))
    assert seen == ([["rate_uncertain", "flight_disagrees"]] if asked else [])
    assert (sp.markers_used == 90) == asked  # the images' reading, or the markers' flagged
    assert ("flight_disagrees" in sp.flags) != asked
