"""The spin change across the bounce: contact physics, fitted velocities, the
check of two readings and the transfer of a confident one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spinscope.pipeline.flight import FlightModel
from spinscope.pipeline.rebound import (
    BALL_INERTIA_RATIO,
    across_bounce,
    shell_inertia_ratio,
    spin_change,
    velocity_at,
)
from spinscope.pipeline.spin import SpinResult
from spinscope.sim.physics import FlightParams, simulate_flight

FPS = 226.0
R = 0.020


def test_inertia_ratio_of_thin_and_solid_balls():
    assert shell_inertia_ratio(R, 1e-6) == pytest.approx(2 / 3, rel=1e-4)
    assert shell_inertia_ratio(R, R) == pytest.approx(0.4)
    assert 0.64 < BALL_INERTIA_RATIO < 2 / 3


def test_spin_change_conserves_angular_momentum_about_the_contact(rng):
    m, beta = 0.0027, 0.62
    for _ in range(20):
        v0, w0 = rng.normal(0, 5, 3), rng.normal(0, 600, 3)
        impulse = rng.normal(0, 0.005, 3)  # N·s, at the contact point −r ẑ
        v1 = v0 + impulse / m
        w1 = w0 + np.cross([0, 0, -R], impulse) / (beta * m * R * R)
        np.testing.assert_allclose(spin_change(v0, v1, R, beta), w1 - w0, atol=1e-9)
        assert spin_change(v0, v1, R, beta)[2] == pytest.approx(0.0, abs=1e-12)


def _serve(omega_rps, seed=0, noise_m=0.001, k_magnus_scale=1.2, friction=0.25):
    """A simulated bounce (the simulator's own rebound model) sampled at 226 fps
    with noise: the two arcs' (t, xyz, weights), the contact time, true ω and v."""
    params = FlightParams(k_magnus=FlightParams().k_magnus * k_magnus_scale,
                          friction=friction, restitution=0.88)
    flight = simulate_flight([-0.2, 0.7, 0.25], [4.0, 0.2, -0.5],
                             2 * math.pi * np.asarray(omega_rps, float), params, t_max=0.8)
    pre, post = flight.segments[0], flight.segments[1]
    assert pre.ended_by == "bounce"
    g = np.random.default_rng(seed)
    arcs = []
    for seg in (pre, post):
        t = np.arange(math.ceil(seg.t0 * FPS), math.floor(min(seg.t1, seg.t0 + 0.25) * FPS)
                      + 1) / FPS
        xyz = np.array([seg.solution(tt)[:3] for tt in t]) + g.normal(0, noise_m, (len(t), 3))
        arcs.append((t, xyz, np.ones(len(t))))
    v_b, v_a = pre.solution(pre.t1)[3:], post.solution(post.t0)[3:]
    return (arcs[0], arcs[1]), pre.t1, pre.omega0_rad_s, post.omega0_rad_s, v_b, v_a


@pytest.fixture(scope="module")
def topspin():
    return _serve([0.0, 120.0, 8.0])


def test_fitted_velocities_at_the_contact(topspin):
    (fl_pre, fl_post), t_c, w_pre, w_post, v_b, v_a = topspin
    model = FlightModel()
    for fl, w, v in ((fl_pre, w_pre, v_b), (fl_post, w_post, v_a)):
        got, rms = velocity_at(*fl, w, model, t_c)
        assert np.linalg.norm(got - v) < 0.05 and rms < 0.0025  # noise: √3 mm
        # The Magnus constant is free, so the sense and rate do not matter.
        np.testing.assert_allclose(velocity_at(*fl, -0.7 * w, model, t_c)[0], got, atol=1e-3)


def test_an_arc_that_is_not_one_free_flight_says_nothing(topspin):
    # Half the post-bounce arc displaced by 5 cm (a hand, a second object).
    flights, t_c, w_pre, _w_post, _, _ = topspin
    t, xyz, w = flights[1]
    broken = (t, xyz + np.where(np.arange(len(t))[:, None] > len(t) // 2, 0.05, 0.0), w)
    _pre, post, b = across_bounce(_reading(w_pre), _reading(None, ["few_markers"]),
                                 (flights[0], broken), t_c, FlightModel(), R)
    assert b is None and post.omega_rad_s is None


def _reading(omega, flags=()):
    return SpinResult(None if omega is None else np.asarray(omega, float), 40, 3.0,
                      flags=list(flags))


def _rps(w):
    return float(np.linalg.norm(w)) / (2 * math.pi)


def test_two_right_readings_pass_the_check(topspin):
    flights, t_c, w_pre, w_post, _, _ = topspin
    pre, post, b = across_bounce(_reading(w_pre), _reading(w_post), flights, t_c,
                                 FlightModel(), R)
    assert b is not None and b.consistent and not pre.flags and not post.flags
    # The predicted change is within 10 % of the true one (the simulator's ball
    # is a thin shell, the pipeline's has a wall).
    assert np.linalg.norm(b.change_rad_s - (w_post - w_pre)) < 0.1 * np.linalg.norm(w_post - w_pre)
    assert b.mismatch_rad_s < 0.3 * b.tolerance_rad_s


@pytest.mark.parametrize("wrong", ["flipped", "alias", "scaled"])
def test_a_confident_wrong_reading_fails_the_check(topspin, wrong):
    flights, t_c, w_pre, w_post, _, _ = topspin
    bad = {"flipped": -w_post, "alias": w_post * (1 - FPS / (2 * math.pi) / _rps(w_post)),
           "scaled": 1.2 * w_post}[wrong]
    pre, post, b = across_bounce(_reading(w_pre), _reading(bad), flights, t_c, FlightModel(), R)
    assert b is not None and b.consistent is False
    assert "bounce_inconsistent" in pre.flags and "bounce_inconsistent" in post.flags
    assert "one of them is wrong" in b.warnings[0]


@pytest.mark.parametrize("wrong_phase", ["pre_bounce", "post_bounce"])
def test_the_segments_own_evidence_settles_two_confident_readings_that_disagree(
        topspin, wrong_phase):
    flights, t_c, w_pre, w_post, _, _ = topspin
    truth = {"pre_bounce": w_pre, "post_bounce": w_post}
    readings = {**truth, wrong_phase: 1.25 * truth[wrong_phase]}
    asked = {}

    def rules_out(phase, omega):
        # The wrong segment's evidence cannot tell its reading from the right
        # one carried across; the right segment's evidence rules the wrong one out.
        asked[phase] = omega
        return phase != wrong_phase

    pre, post, b = across_bounce(_reading(readings["pre_bounce"]),
                                 _reading(readings["post_bounce"]), flights, t_c,
                                 FlightModel(), R, rules_out=rules_out)
    fixed, kept = (pre, post) if wrong_phase == "pre_bounce" else (post, pre)
    assert not kept.flags
    assert fixed.flags == ["from_bounce"] and fixed.method == "bounce"
    assert _rps(fixed.omega_rad_s) == pytest.approx(_rps(truth[wrong_phase]), rel=0.01)
    assert b is not None and b.transferred_to == wrong_phase and b.consistent is False
    assert "one of them is wrong" in b.warnings[0] and "set aside" in b.warnings[1]
    # Each segment was asked about the other's reading carried across the contact.
    other = "post_bounce" if wrong_phase == "pre_bounce" else "pre_bounce"
    assert _rps(asked[wrong_phase]) == pytest.approx(_rps(truth[wrong_phase]), rel=0.02)
    change = w_post - w_pre
    carried = readings["post_bounce"] - change if other == "pre_bounce" else \
        readings["pre_bounce"] + change
    assert np.linalg.norm(asked[other] - carried) < 0.1 * np.linalg.norm(change)


@pytest.mark.parametrize("answers", [(True, True), (False, False), (None, True),
                                     (False, None)])
def test_two_confident_readings_stay_flagged_unless_their_evidence_is_clear(
        topspin, answers):
    flights, t_c, w_pre, w_post, _, _ = topspin
    said = dict(zip(["pre_bounce", "post_bounce"], answers, strict=True))
    pre, post, b = across_bounce(_reading(w_pre), _reading(1.25 * w_post), flights, t_c,
                                 FlightModel(), R, rules_out=lambda phase, _w: said[phase])
    assert "bounce_inconsistent" in pre.flags and "bounce_inconsistent" in post.flags
    assert b is not None and b.transferred_to is None


@pytest.mark.parametrize("missing", ["pre_bounce", "post_bounce"])
@pytest.mark.parametrize("own", [None, "wrong"])
def test_a_doubtful_or_missing_segment_is_filled_in_from_the_other(topspin, missing, own):
    flights, t_c, w_pre, w_post, _, _ = topspin
    truth = w_pre if missing == "pre_bounce" else w_post
    doubtful = _reading(None, ["few_markers"]) if own is None else \
        _reading(1.4 * truth, ["smear_ambiguous"])
    readings = (doubtful, _reading(w_post)) if missing == "pre_bounce" else \
        (_reading(w_pre), doubtful)
    pre, post, b = across_bounce(*readings, flights, t_c, FlightModel(), R)
    filled = pre if missing == "pre_bounce" else post
    assert filled.method == "bounce" and filled.flags == ["from_bounce"]
    assert b is not None and b.transferred_to == missing
    # A replaced reading's disagreement stays on record.
    assert b.consistent is (None if own is None else False)
    assert _rps(filled.omega_rad_s) == pytest.approx(_rps(truth), rel=0.01)
    axis_err = math.degrees(math.acos(np.clip(
        filled.omega_rad_s @ truth / np.linalg.norm(filled.omega_rad_s) / np.linalg.norm(truth),
        -1, 1)))
    assert axis_err < 1.0
    assert missing in b.warnings[0] and "from the" in b.warnings[0]


def test_doubtful_readings_are_left_alone(topspin):
    flights, t_c, w_pre, w_post, _, _ = topspin
    pre0, post0 = _reading(1.3 * w_pre, ["magnus_ambiguous"]), _reading(w_post, ["few_markers"])
    pre, post, b = across_bounce(pre0, post0, flights, t_c, FlightModel(), R)
    assert pre is pre0 and post is post0
    assert b is not None and b.consistent is False and b.transferred_to is None


def test_a_confident_no_rotation_is_not_replaced(topspin):
    flights, t_c, w_pre, _, _, _ = topspin
    still = SpinResult(np.zeros(3), 30, 2.0, flags=["no_rotation"])
    _pre, post, b = across_bounce(_reading(w_pre), still, flights, t_c, FlightModel(), R)
    assert post is still and b is None


def test_short_arcs_say_nothing(topspin):
    (fl_pre, fl_post), t_c, w_pre, _w_post, _, _ = topspin
    short = tuple(a[-5:] for a in fl_pre)
    _pre, post, b = across_bounce(_reading(w_pre), _reading(None, ["few_markers"]),
                                 (short, fl_post), t_c, FlightModel(), R)
    assert b is None and post.omega_rad_s is None


def test_a_doubtful_reading_whose_axis_strays_from_the_arc_is_still_filled_in(
        topspin, monkeypatch):
    # A wrong axis (along the flight: no Magnus push at all) puts the arc further
    # from its fitted flight than the limit for "one free flight"; the arc itself
    # is fine, so the confident reading across the bounce still fills it in.
    import spinscope.pipeline.rebound as rebound

    flights, t_c, w_pre, w_post, _, _ = topspin
    t, xyz, w = flights[1]
    along = (xyz[-1] - xyz[0]) / np.linalg.norm(xyz[-1] - xyz[0]) * np.linalg.norm(w_post)
    model = FlightModel()
    right_rms = rebound.velocity_at(t, xyz, w, w_post, model, t_c)[1]
    wrong_rms = rebound.velocity_at(t, xyz, w, along, model, t_c)[1]
    assert wrong_rms > 2 * right_rms
    monkeypatch.setattr(rebound, "MAX_ARC_RMS_M", (right_rms + wrong_rms) / 2)
    pre, post, b = across_bounce(_reading(w_pre), _reading(along, ["low_marker_support"]),
                                 flights, t_c, model, R)
    assert b is not None and b.transferred_to == "post_bounce"
    assert post.method == "bounce" and _rps(post.omega_rad_s) == pytest.approx(_rps(w_post),
                                                                            rel=0.01)
    # Nothing to compare the replaced reading with: its arc did not fit.
    assert b.mismatch_rad_s is None
    # Two confident readings are still never compared over an arc that strays.
    pre, post, b = across_bounce(_reading(w_pre), _reading(along), flights, t_c, model, R)
    assert b is None and not pre.flags and not post.flags


@pytest.mark.parametrize("scale, kept", [(1.01, True), (1.3, False)])
def test_a_reading_doubtful_only_for_its_rate_is_kept_where_the_bounce_agrees(
        topspin, scale, kept):
    # A slow spin's own reading (flagged for its ±) is the better number where
    # the bounce agrees with it; where the bounce contradicts it, it is replaced.
    flights, t_c, w_pre, w_post, _, _ = topspin
    own = _reading(scale * w_post, ["rate_uncertain"])
    own.rate_uncertainty_rad_s = 2 * math.pi * 0.5
    _pre, post, _b = across_bounce(_reading(w_pre), own, flights, t_c, FlightModel(), R)
    assert (post is own) is kept
    assert post.flags == (["rate_uncertain"] if kept else ["from_bounce"])


@pytest.mark.parametrize("sigma_rps, kept", [(0.05, True), (40.0, False)])
def test_a_slow_reading_the_bounce_could_not_check_keeps_its_tighter_plus_minus(
        topspin, monkeypatch, sigma_rps, kept):
    # Clean draw 8's backspin after the bounce: 0.79 rps ± 0.05 for 0.80, flagged
    # only for its ±; the two arcs could not be compared with the readings as
    # they were, and the bounce's 0.39 ± ~4 rps replaced it. The tighter one stays.
    from spinscope.pipeline import rebound

    real, calls = rebound._measured_change, []

    def first_fails(*args, **kw):
        calls.append(1)
        return None if len(calls) == 1 else real(*args, **kw)

    monkeypatch.setattr(rebound, "_measured_change", first_fails)
    flights, t_c, w_pre, w_post, _, _ = topspin
    own = _reading(w_post, ["rate_uncertain"])
    own.rate_uncertainty_rad_s = 2 * math.pi * sigma_rps
    _pre, post, _b = across_bounce(_reading(w_pre), own, flights, t_c, FlightModel(), R)
    assert (post is own) is kept
    assert post.flags == (["rate_uncertain"] if kept else ["from_bounce"])


def _ambiguous(omega, rival, flag):
    from spinscope.pipeline.spin import Candidate

    sp = _reading(omega, [flag])
    sp.runner_up = Candidate(np.asarray(rival, float), 0.001, 0.004)
    return sp


@pytest.mark.parametrize("doubtful", ["pre_bounce", "post_bounce"])
@pytest.mark.parametrize("flag", ["alias_ambiguous", "smear_ambiguous"])
def test_the_bounce_settles_a_reading_its_own_evidence_could_not_choose(topspin, doubtful,
                                                                       flag):
    """A segment's images (and its flight, with any real lift) could not tell
    its reading from a runner-up; the other segment is confident. Before, it
    stayed flagged although the contact fits one and not the other (a Cycles
    2 ms serve: 87.6 rps or 138.8; the bounce from the 66.0 after it said
    87.6, the truth 87.1)."""
    flights, t_c, w_pre, w_post, _, _ = topspin
    truth = w_pre if doubtful == "pre_bounce" else w_post
    alias = truth * (1 - FPS / (2 * math.pi) / _rps(truth))  # a half-turn alias
    d = _ambiguous(truth, alias, flag)
    readings = (d, _reading(w_post)) if doubtful == "pre_bounce" else (_reading(w_pre), d)
    pre, post, b = across_bounce(*readings, flights, t_c, FlightModel(), R)
    settled = pre if doubtful == "pre_bounce" else post
    assert b is not None and b.consistent and b.transferred_to is None
    assert settled.flags == [] and settled.alias_decided_by == "bounce"
    assert settled.runner_up is d.runner_up  # kept, for whoever reads result.json
    np.testing.assert_allclose(settled.omega_rad_s, truth)
    assert any("the bounce does" in w and doubtful in w for w in b.warnings)


def test_the_bounce_does_not_settle_what_it_cannot_tell_apart(topspin):
    flights, t_c, w_pre, w_post, _, _ = topspin
    # a runner-up within the contact's tolerance of the reading: not ruled out
    near = _ambiguous(w_pre, 1.02 * w_pre, "alias_ambiguous")
    pre, _post, _b = across_bounce(near, _reading(w_post), flights, t_c, FlightModel(), R)
    assert pre.flags == ["alias_ambiguous"] and pre.alias_decided_by is None
    # nor a reading doubtful for another reason too, nor one beside a doubtful one
    other = _ambiguous(w_pre, -w_pre, "alias_ambiguous")
    other.flags.append("low_marker_support")
    pre, _post, _b = across_bounce(other, _reading(w_post), flights, t_c, FlightModel(), R)
    assert "alias_ambiguous" in pre.flags
    both = _ambiguous(w_pre, -w_pre, "smear_ambiguous")
    pre, _post, _b = across_bounce(both, _reading(w_post, ["few_markers"]), flights, t_c,
                                  FlightModel(), R)
    assert pre.flags == ["smear_ambiguous"]
