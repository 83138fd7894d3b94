"""One segment's signed spin from its sightings and its trajectory."""

from __future__ import annotations

import math

import numpy as np

from ..flight import FlightModel
from .axis import axis_candidates
from .checks import (
    MAX_PHASE_RESIDUAL_DEG,
    MIN_MARKER_WEIGHT,
    NEAR_AXIS_DEG,
    flag_rate_uncertain,
    marker_residual_limit_deg,
    near_standstill,
)
from .direction import SmearJudge, _alias_pool, _choose_alias
from .rate import _hypotheses_by_phase, _hypotheses_by_side, _Hypothesis, agreeing
from .reading import SpinResult
from .sphere import TWO_PI, FloatArray, fit_plane


def measure_spin(
    t_sight: FloatArray, u_sight: FloatArray, w_sight: FloatArray,
    t_traj: FloatArray, xyz_traj: FloatArray, w_traj: FloatArray,
    fps: float, model: FlightModel, phase: str,
    max_rate_rps: float = 230.0, min_markers: int = 8,
    kind_logits: FloatArray | None = None, exposure_s: float | None = None,
    smear_judge: SmearJudge | None = None,
) -> SpinResult:
    """Measure one segment's signed spin from its sightings and its trajectory.

    ``t_sight`` (M,), ``u_sight`` (M,3) unit dot directions (world),
    ``w_sight`` (M,) weights; ``t_traj``/``xyz_traj``/``w_traj`` the segment's
    measured ball centres for the direction choice. ``kind_logits`` (M,) is the
    images' evidence that each sighting's detected kind is right (log-odds;
    None: no evidence), which decides between readings the markers' positions
    cannot tell apart. ``exposure_s`` loosens the marker-scatter limit for
    markers smeared over the exposure.

    Every alias of a reading — the other sense (ω − 2π·fps) and the half-turn
    family (ω ± k·π·fps, kinds swapped every other frame) up to
    ``max_rate_rps`` — is a candidate. The marker fit rules out those that
    explain the sightings clearly worse, the detector's dot/X labels those they
    make unlikely, and the flight those that miss the arc with any real ball's
    lift (0 to 1.2× the model's constant); ``smear_judge``, where given, asks
    the smeared images about what is left whose marker arcs during the
    exposure differ. A choice that only the size of the lift makes is flagged
    ``alias_ambiguous`` and keeps its ``runner_up``.
    """
    res = SpinResult(None, len(t_sight), None)
    if len(t_sight) < min_markers:
        res.flags.append("few_markers")
        res.warnings.append(f"{phase}: only {len(t_sight)} marker sightings (need "
                            f"{min_markers}); spin not measured")
        return res
    order = np.argsort(t_sight, kind="stable")
    t, u, w = t_sight[order], u_sight[order], w_sight[order]
    logits = np.zeros(len(t)) if kind_logits is None else np.asarray(kind_logits, float)[order]
    spread = float(np.degrees(np.max(np.arccos(np.clip(u @ (u.mean(0) / np.linalg.norm(
        u.mean(0))), -1, 1)))))
    if spread < 8.0:
        res.flags.append("no_rotation")
        res.warnings.append(f"{phase}: the markers did not move (spread {spread:.1f}°): "
                            f"spin below what can be measured; axis undefined")
        res.omega_rad_s = np.zeros(3)
        res.residual_deg = spread
        return res
    max_rate = TWO_PI * max_rate_rps
    hyps: list[_Hypothesis] = []
    for normal_u, lat_sin in axis_candidates(u, w):
        hyps += (_hypotheses_by_side(t, u, w, fps, max_rate, normal_u) if lat_sin > 0.3
                 else _hypotheses_by_phase(t, u, w, fps, max_rate, normal_u))
    if not hyps:
        res.flags.append("rate_not_found")
        res.warnings.append(f"{phase}: no constant spin rate agrees with the sightings")
        return res
    planes = [fit_plane(u * h.signs[:, None], w) for h in hyps]
    res.coverage_deg = max(p.coverage_deg for p in planes)
    if not any(p.well_conditioned for p in planes):
        res.flags.append("ill_conditioned_plane")
        res.warnings.append(
            f"{phase}: marker sightings cover only {res.coverage_deg:.0f}° of the spin "
            f"circle (need ≥ 100°); axis not trustworthy, spin not reported")
        return res
    hyps = [h for h, p in zip(hyps, planes, strict=True) if p.well_conditioned]
    # A reading that explains well under half the sightings another one explains
    # is not a reading of them (a slow spin fits any flight; it must not win on
    # Magnus plausibility alone).
    most = max(h.markers_used for h in hyps)
    hyps = [h for h in hyps if h.markers_used >= 0.5 * most]
    pool = _alias_pool(t, u, w, hyps, fps, max_rate, min_markers, logits)
    if not pool:
        best_h = max(hyps, key=lambda h: h.markers_used)
        res.markers_used = best_h.markers_used
        res.flags.append("few_markers")
        res.warnings.append(f"{phase}: only {best_h.markers_used} sightings agree with one "
                            f"rotation; spin not measured")
        return res
    choice = _choose_alias(pool, t_traj, xyz_traj, w_traj, model, smear_judge, exposure_s)
    best, fit, signs = choice.best
    res.candidates = choice.candidates
    res.omega_rad_s = best.omega_rad_s
    if fit.alpha_rad_s2 != 0.0 and len(t_traj):
        # A spin that changes in flight is reported at the segment's mean time
        # (its mean rate): the rotation's own reference is the middle sighting.
        rate = float(np.linalg.norm(best.omega_rad_s))
        t_mid = float(np.mean(t_traj))
        res.omega_rad_s = best.omega_rad_s * max(
            rate + fit.alpha_rad_s2 * (t_mid - fit.t_ref), 0.0) / rate
        res.rate_drift_rad_s2 = fit.alpha_rad_s2
        res.rate_time_s = t_mid
    res.markers_used = best.markers_used
    res.residual_deg = best.residual_deg
    res.kinds_flipped = int(np.sum(signs < 0))
    res.rotation = fit
    res.alias_decided_by = choice.decided_by
    res.runner_up = choice.runner_up
    if choice.runner_up is not None:
        ru = choice.runner_up
        same_sense = float(ru.omega_rad_s @ best.omega_rad_s) > 0
        res.flags.append("alias_ambiguous")
        res.warnings.append(
            f"{phase}: {best.spin_rps:.1f} rps and {ru.spin_rps:.1f} rps "
            f"({'the same' if same_sense else 'the opposite'} sense) explain the marker "
            f"sightings alike; the detector's dot/X labels cannot tell them apart "
            f"(log-likelihoods {best.label_llr:.1f} and {ru.label_llr:.1f}), nor can the flight "
            f"with any real ball's lift ({best.rms_bounded_m * 1000:.1f} and "
            f"{ru.rms_bounded_m * 1000:.1f} mm RMS); {best.spin_rps:.1f} rps is preferred only "
            f"for its lift (Magnus constants {best.k_magnus_fit:.4f} and "
            f"{ru.k_magnus_fit:.4f}). A shorter exposure, a ball whose two markers differ "
            f"more, or a spin axis across the flight would decide it")
    elif choice.conflict:
        res.flags.append("magnus_ambiguous")
        res.warnings.append(
            f"{phase}: the images pick {best.spin_rps:.1f} rps, but its flight needs lift "
            f"outside a real ball's (Magnus constant {best.k_magnus_fit:.4f}, "
            f"{best.rms_bounded_m * 1000:.1f} mm RMS with the lift bounded against "
            f"{min(c.rms_bounded_m for c in choice.candidates) * 1000:.1f} mm for another "
            f"reading); the sense or the alias is uncertain")
    limit = marker_residual_limit_deg(best.spin_rps, exposure_s)
    if res.residual_deg is not None and res.residual_deg > limit:
        res.flags.append("high_marker_residual")
        res.warnings.append(
            f"{phase}: the markers scatter {res.residual_deg:.1f}° (RMS) about the fitted "
            f"rotation, over the {limit:.0f}° that "
            + (f"{best.spin_rps:.0f} rps at a {exposure_s * 1000:.2g} ms exposure allows"
               if exposure_s else "sharp markers allow") + "; the reading is doubtful")
    if near_standstill(best.spin_rps, fps):
        res.flags.append("near_standstill")
        res.warnings.append(
            f"{phase}: {best.spin_rps:.1f} rps turns the ball "
            f"{abs(best.spin_rps / fps - round(best.spin_rps / fps)) * 360:.1f}° short of a "
            f"whole turn per frame at {fps:g} fps: the markers barely move between frames, "
            f"as a highlight or a shadow's edge fixed on the ball's image would; the reading "
            f"is doubtful (a marker turned off the spin axis, or another frame rate, "
            f"would decide it)")
    # Markers close to the axis turn on a small circle: the same direction
    # error is a larger error of phase, and the rate comes from the phase.
    rate_axis = best.omega_rad_s / max(float(np.linalg.norm(best.omega_rad_s)), 1e-12)
    colat = math.acos(min(abs(float(fit.u_ref @ rate_axis)), 1.0))
    res.marker_axis_deg = math.degrees(colat)
    res.phase_residual_deg = (res.residual_deg or 0.0) / max(math.sin(colat), 1e-3)
    if res.marker_axis_deg < NEAR_AXIS_DEG:
        res.flags.append("markers_near_axis")
        res.warnings.append(
            f"{phase}: the markers sit {res.marker_axis_deg:.0f}° from the spin axis (under "
            f"{NEAR_AXIS_DEG:.0f}°): they only turn on the spot, and the images cannot show "
            f"the rate; it is not a measurement")
    elif res.phase_residual_deg > MAX_PHASE_RESIDUAL_DEG:
        res.flags.append("markers_near_axis")
        res.warnings.append(
            f"{phase}: the markers sit {math.degrees(colat):.0f}° from the spin axis, so "
            f"their phase scatters by {res.phase_residual_deg:.0f}° (over "
            f"{MAX_PHASE_RESIDUAL_DEG:.0f}°); the rate is uncertain")
    else:
        flag_rate_uncertain(res, t, phase)
    if res.markers_used < 2 * min_markers:
        res.flags.append("low_marker_support")
    agree = agreeing(fit, t, u, signs)
    # The plane check above counts every sighting; the reading rests on those
    # that agree with it. Where they bunch in a few places (a spin near a
    # third of the frame rate shows each marker at the same few phases) their
    # circle's plane — the axis — is barely held: a 75 rps topspin at 226 fps
    # read its axis 27.5° off with the rate right (clean tier, draw 8).
    held = fit_plane((u * signs[:, None])[agree], w[agree])
    if int(agree.sum()) >= 3 and not held.well_conditioned:
        strobe = _strobe_fraction(best.spin_rps, fps)
        res.flags.append("axis_uncertain")
        res.warnings.append(
            f"{phase}: the {int(agree.sum())} sightings that agree with {best.spin_rps:.1f} rps "
            f"bunch in a few places on the spin circle ({held.coverage_deg:.0f}° of it, "
            f"spread {held.conditioning:.3f} across where 0.02 pins the axis): the axis is "
            f"uncertain" + (f" — at {fps:g} fps the spin turns the ball close to {strobe} "
                            f"of a turn per frame, so the markers keep showing at the same "
                            f"phases; another frame rate would spread them" if strobe else ""))
    res.marker_weight = float(np.sum(w[agree]))
    if res.marker_weight < MIN_MARKER_WEIGHT:
        res.flags.append("faint_markers")
        res.warnings.append(
            f"{phase}: the {res.markers_used} sightings that agree with {best.spin_rps:.1f} rps "
            f"are ones the detector doubted (their weights sum to {res.marker_weight:.1f}, "
            f"under the {MIN_MARKER_WEIGHT:g} a reading needs): shadow edges, highlights or "
            f"a ball too small in the image can look like markers; the reading is doubtful "
            f"(more light on the ball, closer cameras or larger markers would decide it)")
    return res


def _strobe_fraction(spin_rps: float, fps: float) -> str:
    """"1/3", "2/5"… where the spin is within 2° a frame of that many turns per
    frame (stroboscopic: the markers recur at a few fixed phases), else ""."""
    turns = abs(spin_rps) / fps
    for q in (2, 3, 4, 5):
        for k in range(1, 2 * q):
            if math.gcd(k, q) == 1 and abs(turns - k / q) * 360.0 < 2.0 * q:
                return f"{k}/{q}"
    return ""
