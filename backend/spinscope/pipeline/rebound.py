"""Spin across the table contact: what the bounce says about the two segments.

Beyond the thesis. The table pushes on the ball only where it touches it, so
during the contact the ball's angular momentum about the contact point does not
change (a rigid ball without rolling torque, as in the rebound model of Nakashima
et al., ACC 2010)::

    I (ω⁺ − ω⁻) = −m r n × (v⁺ − v⁻),     I = β m r²

whatever the friction and restitution are. The velocity jump v⁺ − v⁻ is
measured without the images: each arc is fitted with the flight model and its
own spin, and both fits are evaluated at the contact time. That gives the spin
change the bounce made, and with it two things:

- a check: where both segments are measured, their difference must be that
  change, or one of them is wrong (``bounce_inconsistent``);
- a transfer: where one segment is measured with confidence and the other is
  not, the other is the measured one less (or plus) the change. Such a reading
  is flagged ``from_bounce``: it rests on the contact model, not on the
  segment's own images.

Where two confident readings fail the check, each segment's own evidence can
be asked about the other's reading carried across the contact (the smeared
images: how well they explain it against their own reading). A segment that
cannot rule out the other's reading while the other rules out its own is the
wrong one: it is set aside and filled in from the other.

Only the change along the table (the axis n × Δv) is predicted; the spin about
the table normal passes the contact unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from .flight import FlightModel, fit_flight, propagate
from .spin import TWO_PI, SpinResult

FloatArray = NDArray[np.float64]
TABLE_NORMAL = np.array([0.0, 0.0, 1.0])  # world z is up (FORMATS.md)


def shell_inertia_ratio(radius_m: float, wall_m: float) -> float:
    """β = I / (m r²) of a hollow ball of uniform wall: (2/5)(R⁵ − r⁵)/((R³ − r³) R²)."""
    inner = radius_m - wall_m
    return 0.4 * (radius_m**5 - inner**5) / ((radius_m**3 - inner**3) * radius_m**2)


# A 40 mm, 2.7 g ball's plastic wall is 0.4–0.5 mm thick: β ≈ 0.653 (a thin
# shell's 2/3 less its wall).
BALL_INERTIA_RATIO = shell_inertia_ratio(0.020, 0.0004)
# How far apart two right readings can lie across the bounce: the contact
# model and the fitted velocities (20 % of the change, the larger share in the
# benchmark's worst case is 16 %), each reading's axis (2°), and a floor.
CHANGE_MODEL_SHARE = 0.20
AXIS_SLACK_RAD = math.radians(2.0)
FLOOR_RPS = 1.5
MIN_ARC_POINTS = 8
# Above this RMS distance from its fitted flight an arc is not one free flight
# (a second bounce, the net, a hand): its velocity at the contact is not used.
# The benchmark's arcs: 0.4–1 mm on the clean tier, up to 6.5 mm on the far rig.
MAX_ARC_RMS_M = 0.015


def spin_change(v_before: FloatArray, v_after: FloatArray, radius_m: float,
                inertia_ratio: float = BALL_INERTIA_RATIO) -> FloatArray:
    """ω⁺ − ω⁻ (rad/s, (3,)) of a ball whose centre velocity jumps v⁻ → v⁺ at
    the table: angular momentum about the contact point is conserved."""
    dv = np.asarray(v_after, float) - np.asarray(v_before, float)
    return np.asarray(-np.cross(TABLE_NORMAL, dv) / (inertia_ratio * radius_m))


def velocity_at(t: FloatArray, xyz: FloatArray, weights: FloatArray, omega: FloatArray,
                model: FlightModel, t_query: float) -> tuple[FloatArray, float]:
    """Velocity (3,) at ``t_query`` of the flight model fitted to one arc with
    spin ``omega``, and the fit's RMS distance (m) from the arc.

    Drag and, for a spinning ball, the Magnus constant are free, so only the
    spin's axis matters: a wrong rate or sense is absorbed by the constant."""
    omega = np.asarray(omega, float)
    fit = fit_flight(t, xyz, omega, model, weights, fit_drag=True,
                     fit_magnus=bool(np.any(omega)))
    _, vel = propagate(fit.p0[None], fit.v0[None], omega[None], np.array([t[0], t_query]),
                       fit.k_drag, fit.k_magnus, model.gravity)
    return np.asarray(vel[0, -1]), fit.rms_m


def change_tolerance(change: FloatArray, *omegas: FloatArray) -> float:
    """Largest mismatch (rad/s) between right readings across the bounce."""
    return float(TWO_PI * FLOOR_RPS + CHANGE_MODEL_SHARE * np.linalg.norm(change)
                 + AXIS_SLACK_RAD * sum(float(np.linalg.norm(w)) for w in omegas))


Flight = tuple[FloatArray, FloatArray, FloatArray]  # times, centres, weights of one arc


@dataclass
class BounceSpin:
    """What the contact says: the spin change, the velocities it came from, and
    how the two segments' readings compare with it (rad/s)."""

    change_rad_s: FloatArray
    v_before: FloatArray
    v_after: FloatArray
    mismatch_rad_s: float | None = None
    tolerance_rad_s: float | None = None
    transferred_to: str | None = None  # phase filled in from the other one
    warnings: list[str] = field(default_factory=list)

    @property
    def consistent(self) -> bool | None:
        if self.mismatch_rad_s is None or self.tolerance_rad_s is None:
            return None
        return self.mismatch_rad_s <= self.tolerance_rad_s


# Whether a segment's own evidence rules out a spin (rad/s) carried across the
# bounce from the other segment: True (it does), False (it explains that spin
# about as well as its own reading), None (it cannot say).
RulesOut = Callable[[str, FloatArray], bool | None]


def _confident(sp: SpinResult) -> bool:
    return sp.measured and not sp.flags


def _replaceable(sp: SpinResult) -> bool:
    """A reading the other segment may stand in for: none, or a doubtful one
    (a confident "no rotation" is a reading)."""
    return "no_rotation" not in sp.flags and (sp.omega_rad_s is None or bool(sp.flags))


def _measured_change(flights: tuple[Flight, Flight], omegas: tuple[FloatArray, FloatArray],
                     t_contact: float, model: FlightModel, radius_m: float
                     ) -> BounceSpin | None:
    """The change from the two arcs' velocities at the contact; None where an
    arc is not one free flight."""
    (v_b, rms_b), (v_a, rms_a) = (velocity_at(*fl, w, model, t_contact)
                                  for fl, w in zip(flights, omegas, strict=True))
    if max(rms_b, rms_a) > MAX_ARC_RMS_M:
        return None
    return BounceSpin(spin_change(v_b, v_a, radius_m), v_b, v_a)


def across_bounce(pre: SpinResult, post: SpinResult, flights: tuple[Flight, Flight],
                  t_contact: float, model: FlightModel, radius_m: float,
                  rules_out: RulesOut | None = None
                  ) -> tuple[SpinResult, SpinResult, BounceSpin | None]:
    """Check the two segments' readings against the contact, or fill in the
    doubtful or missing one from the confident one.

    ``flights`` are the pre- and post-bounce arcs' measured centres. Where two
    confident readings disagree, ``rules_out`` (if given) asks each segment's
    own evidence about the other's reading carried across; the one shown wrong
    is filled in from the other. Returns the two readings (new objects where
    they change) and what the contact said; None where an arc is too short or
    nothing could be compared.
    """
    if min(len(f[0]) for f in flights) < MIN_ARC_POINTS:
        return pre, post, None
    checked = None
    if pre.measured and post.measured:
        assert pre.omega_rad_s is not None and post.omega_rad_s is not None
        # None where an arc strays from its flight with these spins: a broken
        # arc, or a doubtful reading's wrong axis, which the transfer below
        # (flying the confident reading's spin) can tell apart.
        checked = _measured_change(flights, (pre.omega_rad_s, post.omega_rad_s), t_contact,
                                   model, radius_m)
    if checked is not None:
        # The spins just before and after the contact: a spin that decays in
        # flight is carried from each segment's mean time to the contact.
        pre_c, post_c = pre.omega_at(t_contact), post.omega_at(t_contact)
        assert pre_c is not None and post_c is not None
        checked.mismatch_rad_s = float(np.linalg.norm(post_c - pre_c - checked.change_rad_s))
        checked.tolerance_rad_s = change_tolerance(checked.change_rad_s, pre_c, post_c)
        if checked.consistent:
            pre, post = _settle_by_bounce(pre, post, checked, flights, t_contact, model,
                                          radius_m)
            return pre, post, checked
        if _confident(pre) and _confident(post):
            checked.warnings.append(_inconsistent_warning(pre, post, checked))
            wrong = _shown_wrong(pre, post, checked.change_rad_s, rules_out)
            pre = replace(pre, flags=[*pre.flags, "bounce_inconsistent"]) \
                if wrong != "post_bounce" else pre
            post = replace(post, flags=[*post.flags, "bounce_inconsistent"]) \
                if wrong != "pre_bounce" else post
            if wrong is None:
                return pre, post, checked
            checked.warnings.append(
                f"{wrong}: its own images explain the other segment's reading, carried "
                f"across the bounce, about as well as their own or better, while the other "
                f"segment's images rule the {wrong} reading out: it is set aside")
    src_is_pre = _confident(pre) and _replaceable(post)
    if not (src_is_pre or (_confident(post) and _replaceable(pre))):
        return pre, post, checked
    src, dst = (pre, post) if src_is_pre else (post, pre)
    moved_b = _transfer(src, dst, src_is_pre, flights, t_contact, model, radius_m)
    if moved_b is None:
        return pre, post, checked
    moved, b = moved_b
    if checked is None and _tighter_than(dst, b):
        return pre, post, checked
    if checked is not None:  # what the replaced reading disagreed by, and why it was
        b.mismatch_rad_s, b.tolerance_rad_s = checked.mismatch_rad_s, checked.tolerance_rad_s
        b.warnings[:0] = checked.warnings
    return (pre, moved, b) if src_is_pre else (moved, post, b)


# What the contact can settle: a reading whose own evidence could not tell it
# from a runner-up (the images alike: ``smear_ambiguous``; the images and the
# flight with any real ball's lift alike: ``alias_ambiguous``).
SETTLED_BY_BOUNCE = frozenset({"alias_ambiguous", "smear_ambiguous"})
# The runner-up is ruled out where it misses the change by more than this many
# times the mismatch two right readings can show.
RULED_OUT_BY_BOUNCE = 2.0


def _settle_by_bounce(pre: SpinResult, post: SpinResult, checked: BounceSpin,
                      flights: tuple[Flight, Flight], t_contact: float, model: FlightModel,
                      radius_m: float) -> tuple[SpinResult, SpinResult]:
    """Where one segment is confident and the other doubtful only because its
    own evidence could not choose between its reading and a runner-up, and
    its reading meets the other's across the contact (``checked``) while the
    runner-up misses by :data:`RULED_OUT_BY_BOUNCE` × the tolerance: the
    bounce has chosen. The reading keeps its runner-up, is no longer flagged,
    and says so (``alias_decided_by`` = ``bounce``)."""
    out = {"pre_bounce": pre, "post_bounce": post}
    for phase, other in (("pre_bounce", "post_bounce"), ("post_bounce", "pre_bounce")):
        d, src = out[phase], out[other]
        if not _confident(src) or not d.flags or not set(d.flags) <= SETTLED_BY_BOUNCE \
                or d.runner_up is None or d.omega_rad_s is None:
            continue
        rival = np.asarray(d.runner_up.omega_rad_s, float)
        is_pre = phase == "pre_bounce"
        assert src.omega_rad_s is not None
        rival_b = _measured_change(
            flights, (rival, src.omega_rad_s) if is_pre else (src.omega_rad_s, rival),
            t_contact, model, radius_m)
        if rival_b is None:  # its arc strays from any flight with that spin: not compared
            continue
        src_c = src.omega_at(t_contact)
        assert src_c is not None
        before, after = (rival, src_c) if is_pre else (src_c, rival)
        miss = float(np.linalg.norm(after - before - rival_b.change_rad_s))
        tol = change_tolerance(rival_b.change_rad_s, before, after)
        if miss <= RULED_OUT_BY_BOUNCE * tol:
            continue
        assert checked.mismatch_rad_s is not None and checked.tolerance_rad_s is not None
        own = float(np.linalg.norm(d.omega_rad_s)) / TWO_PI
        checked.warnings.append(
            f"{phase}: its own evidence could not choose between {own:.1f} rps and "
            f"{d.runner_up.spin_rps:.1f} rps ({', '.join(d.flags)}); the bounce does: with "
            f"the {other} reading ({float(np.linalg.norm(src.omega_rad_s)) / TWO_PI:.1f} "
            f"rps) the contact's spin change fits {own:.1f} rps (off by "
            f"{checked.mismatch_rad_s / TWO_PI:.1f} rps, where two right readings may be "
            f"{checked.tolerance_rad_s / TWO_PI:.1f} apart) and not {d.runner_up.spin_rps:.1f} "
            f"rps (off by {miss / TWO_PI:.1f} rps, against {tol / TWO_PI:.1f}), so {own:.1f} "
            f"rps is measured")
        out[phase] = replace(d, flags=[], alias_decided_by="bounce")
    return out["pre_bounce"], out["post_bounce"]


def _tighter_than(dst: SpinResult, b: BounceSpin) -> bool:
    """A reading doubtful only for its rate's ± (``rate_uncertain``), whose ± is
    smaller than the one the bounce would give it: where the two readings could
    not be compared, it is the better number and stays (flagged, with its ±)."""
    return (set(dst.flags) == {"rate_uncertain"} and dst.rate_uncertainty_rad_s is not None
            and b.tolerance_rad_s is not None
            and dst.rate_uncertainty_rad_s < b.tolerance_rad_s)


def _shown_wrong(pre: SpinResult, post: SpinResult, change: FloatArray,
                 rules_out: RulesOut | None) -> str | None:
    """The segment whose reading the two segments' own evidence shows wrong:
    it cannot rule out the other's reading carried across the contact, while
    the other rules its reading out. None where that is not so clear."""
    if rules_out is None:
        return None
    assert pre.omega_rad_s is not None and post.omega_rad_s is not None
    pre_rules_out = rules_out("pre_bounce", post.omega_rad_s - change)
    post_rules_out = rules_out("post_bounce", pre.omega_rad_s + change)
    if pre_rules_out is False and post_rules_out is True:
        return "pre_bounce"
    if post_rules_out is False and pre_rules_out is True:
        return "post_bounce"
    return None


def _transfer(src: SpinResult, dst: SpinResult, src_is_pre: bool,
              flights: tuple[Flight, Flight], t_contact: float, model: FlightModel,
              radius_m: float) -> tuple[SpinResult, BounceSpin] | None:
    """The reading of the segment across the bounce from ``src``, the confident one."""
    assert src.omega_rad_s is not None
    # The arc being filled in is fitted with its own derived spin: start from
    # the source's; one refinement is enough (only the axis matters to the
    # fit, and the change tilts it by a few degrees at most).
    sign = 1.0 if src_is_pre else -1.0
    # The source's spin at the contact (carried along its drift); the segment
    # filled in gets the spin just across the contact.
    src_c = src.omega_at(t_contact)
    assert src_c is not None
    guess = src_c
    b: BounceSpin | None = None
    for _ in range(2):
        omegas = (src.omega_rad_s, guess) if src_is_pre else (guess, src.omega_rad_s)
        b = _measured_change(flights, omegas, t_contact, model, radius_m)
        if b is None:
            return None
        guess = src_c + sign * b.change_rad_s
    assert b is not None
    src_phase, dst_phase = ("pre_bounce", "post_bounce") if src_is_pre else \
        ("post_bounce", "pre_bounce")
    b.transferred_to = dst_phase
    b.tolerance_rad_s = change_tolerance(b.change_rad_s, src_c)
    own = (f"its own reading, {float(np.linalg.norm(dst.omega_rad_s)) / TWO_PI:.1f} rps "
           f"({', '.join(dst.flags)}), is not used" if dst.omega_rad_s is not None
           else f"it had no reading of its own ({', '.join(dst.flags) or 'no markers'})")
    b.warnings.append(
        f"{dst_phase}: {float(np.linalg.norm(guess)) / TWO_PI:.1f} rps from the {src_phase} "
        f"reading and the bounce (the velocity jump at the table changes the spin by "
        f"{float(np.linalg.norm(b.change_rad_s)) / TWO_PI:.1f} rps, ± "
        f"{b.tolerance_rad_s / TWO_PI:.1f}); {own}")
    return SpinResult(guess, 0, None, flags=["from_bounce"], method="bounce"), b


def _inconsistent_warning(pre: SpinResult, post: SpinResult, b: BounceSpin) -> str:
    assert pre.omega_rad_s is not None and post.omega_rad_s is not None
    assert b.mismatch_rad_s is not None and b.tolerance_rad_s is not None
    return (f"the bounce changes the spin by {np.linalg.norm(b.change_rad_s) / TWO_PI:.1f} "
            f"rps, but the readings before and after it differ by "
            f"{np.linalg.norm(post.omega_rad_s - pre.omega_rad_s) / TWO_PI:.1f} rps (a "
            f"mismatch of {b.mismatch_rad_s / TWO_PI:.1f} rps, more than the "
            f"{b.tolerance_rad_s / TWO_PI:.1f} two right readings can show): one of them is "
            f"wrong")
