"""Orchestration: frames → detections → 3D flight → spin per segment → result.

:func:`analyze_capture` reads a capture folder; :func:`analyze_frames` takes
frames from anything with random access (the service's live path passes
frames held in memory, never writing PNGs).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from spinscope.calibrate.check import capture_warnings
from spinscope.capture import Capture, CaptureError
from spinscope.rig import Rig, rig_warnings

from .detection import (
    Detector,
    ExitWatch,
    FrameDetections,
    Image,
    ViewDetection,
    make_detector,
)
from .flight import FlightModel
from .rebound import BounceSpin, across_bounce
from .result import build_result
from .smear import (
    BallViews,
    SmearFit,
    explained_by,
    images_rule_out,
    measure_smear,
    sample_ball_views,
    smear_axes,
    spin_from_smear,
)
from .spin import (
    MARKER_RESIDUAL_DEG,
    MAX_SMEAR_DEG,
    FreeFlight,
    RotationFit,
    SmearJudge,
    SpinResult,
    check_against_flight,
    flag_marker_smear,
    free_flight,
    measure_spin,
    predicted_dots,
    prefer_reading,
)
from .stereo import (
    BallPoints,
    ImageOffsets,
    Sightings,
    SkewEstimate,
    StreamPairing,
    compensate_skew,
    estimate_trigger_skew,
    find_pairing,
    image_offsets,
    marker_sightings,
    repair_detections,
    seen_in_both_views,
    triangulate_balls,
)
from .trajectory import (
    Bounce,
    SmoothedArc,
    find_bounce,
    knn_outliers,
    local_outliers,
    longest_continuous_run,
    smooth_arc,
)

FloatArray = NDArray[np.float64]
# Frames with the ball in both views that a flight is rebuilt from, at least.
MIN_BALL_FRAMES = 8

# progress(stage, done, total): "detect" counts frames, "reconstruct" is 0 of 1,
# "spin" counts the segments read, "done" is 1 of 1.
Progress = Callable[[str, int, int], None]


# Above this mean offset (px) between the triangulated centre's projection and
# the ball each camera sees, rig.json is reported as off.
RIG_OFFSET_WARN_PX = 1.0
# Below this offset, as a fraction of the ball's radius (2° on the sphere), it
# is what detection alone gives on a rig that is right (0.2 px on a 15 px ball
# in the clean benchmark), and the triangulated centre, which averages the two
# views, is the better place to put markers around.
RIG_OFFSET_MIN_REL = 0.03


class AnalysisError(ValueError):
    """The recording cannot give a measurement; the message says why."""


class FramePairs(Protocol):
    """Random access to synchronised frame pairs."""

    def __len__(self) -> int: ...

    def read(self, index: int) -> tuple[Image, Image]: ...


class CapturePairs:
    """Frame pairs of an opened capture folder."""

    def __init__(self, capture: Capture):
        self.capture = capture

    def __len__(self) -> int:
        return self.capture.frame_count

    def read(self, index: int) -> tuple[Image, Image]:
        return self.capture.left.read(index), self.capture.right.read(index)


class MemoryPairs:
    """Frame pairs held in memory: a sequence of (left, right) images."""

    def __init__(self, pairs: Sequence[tuple[Image, Image]]):
        self.pairs = pairs

    def __len__(self) -> int:
        return len(self.pairs)

    def read(self, index: int) -> tuple[Image, Image]:
        return self.pairs[index]


class RepairedPairs:
    """Frame pairs as a :class:`~spinscope.pipeline.stereo.StreamPairing`
    pairs them: the views swapped where it says so, then each left frame with
    its right frame. A left frame without one gets a black right image (its
    right detections are empty, so nothing is read from it)."""

    def __init__(self, pairs: FramePairs, pairing: StreamPairing):
        self.pairs = pairs
        self.pairing = pairing
        self.right_index = pairing.right_index(len(pairs))

    def __len__(self) -> int:
        return len(self.pairs)

    def _view(self, index: int, view: int) -> Image:
        pair = self.pairs.read(index)
        return pair[1 - view] if self.pairing.swapped else pair[view]

    def read(self, index: int) -> tuple[Image, Image]:
        j = int(self.right_index[index])
        left = self._view(index, 0)
        if j < 0:
            return left, np.zeros_like(left)
        return left, self._view(j, 1)


@dataclass(frozen=True)
class AnalysisOptions:
    """Knobs of the pipeline (all have defaults that work on the reference rig)."""

    detector: str = "learned"
    max_reproj_px: float = 3.0
    flight: FlightModel = field(default_factory=FlightModel)
    # Every alias of a reading up to this rate is a candidate (the machine's
    # fastest serves reach ~200 rps).
    max_rate_rps: float = 230.0
    min_markers: int = 8
    background_samples: int = 11
    # Stop searching frames once the ball has left both views for good
    # (:class:`ExitWatch`); False searches every frame.
    stop_when_ball_leaves: bool = True
    # Beyond the thesis: a marker seen by one camera only still gives a direction
    # (its ray meets the ball sphere). False keeps only markers seen in both.
    single_view_markers: bool = True
    # Weight of markers near the silhouette (radial 0.85–1), used only for a
    # segment that has too few others; 0 never uses them.
    limb_weight: float = 0.15
    # Fit the spin to the smeared marker images where the exposure is long
    # enough to smear them and the marker centres gave no confident answer.
    smear_fit: bool = True
    # Check the two segments against the spin change the bounce made, and fill
    # in a doubtful or missing one from a confident one (``rebound``).
    bounce_check: bool = True
    # Flag a reading whose axis the ball's flight contradicts, and a "no
    # rotation" of a ball that curves like a spinning one (``check_against_flight``).
    flight_check: bool = True


@dataclass
class Analysis:
    """Everything the pipeline produced, for result.json and for tests."""

    fps: float
    frame_count: int
    detections: FrameDetections
    balls: BallPoints
    inlier: NDArray[np.bool_]
    bounce: Bounce | None
    arcs: list[tuple[str, SmoothedArc, NDArray[np.int64]]]
    sightings: Sightings
    spins: list[tuple[str, SpinResult]]
    warnings: list[str]
    timing_s: dict[str, float]
    detector_name: str
    rig: Rig
    trigger_skew_s: float
    times: FloatArray  # exposure time of every frame (s), left camera
    # Per segment, where each view (left, right) sees the ball relative to
    # where the smoothed centre projects.
    offsets: dict[str, tuple[ImageOffsets, ImageOffsets]] = field(default_factory=dict)
    bounce_spin: BounceSpin | None = None  # what the contact says about the spin
    # The right camera's trigger delay as estimated (trigger_skew_s is the part
    # compensated: the estimate where significant, else 0).
    skew_estimate: SkewEstimate | None = None
    # Without a bounce, how far the one arc lies from its best free flight (m).
    single_arc_rms_m: float | None = None
    # How the streams were paired: swapped (the stream named left was the right
    # camera's), then from each step's first frame on right frame f + offset
    # with left frame f (as named and in step: not swapped, one step of 0).
    pairing: StreamPairing | None = None

    def result(self) -> dict[str, Any]:
        return build_result(self)


def _checked(i: int, pair: tuple[NDArray[Any], NDArray[Any]],
             image_size: tuple[int, int]) -> tuple[NDArray[Any], NDArray[Any]]:
    """The frame pair, if both images are the rig's size (frame 0 that is not
    says the rig belongs to other cameras; a later one, an odd frame)."""
    for view, img in zip(("left", "right"), pair, strict=True):
        seen = (img.shape[1], img.shape[0])
        if seen == image_size:
            continue
        rig_size = f"rig.json image_size is {image_size[0]}×{image_size[1]}"
        if i == 0:
            raise AnalysisError(f"frames are {seen[0]}×{seen[1]} but {rig_size}: the rig "
                                f"does not belong to these cameras")
        raise AnalysisError(f"frame {i} ({view}) is {seen[0]}×{seen[1]}, but {rig_size}: every "
                            f"frame of a capture must come from the same cameras at the same "
                            f"resolution")
    return pair


def image_up(rig: Rig) -> tuple[tuple[float, float], tuple[float, float]]:
    """The image direction of world up in each view (at the image's centre);
    straight up in the image where the rig is not placed at a table."""
    out = []
    for view in ("left", "right"):
        d = rig.cam_from_world(view).R @ np.array([0.0, 0.0, 1.0])
        norm = float(np.hypot(d[0], d[1]))
        out.append((float(d[0] / norm), float(d[1] / norm))
                   if rig.world_from_left_given and norm > 0.1 else (0.0, -1.0))
    return out[0], out[1]


def _detect_all(pairs: FramePairs, detector: Detector, n_samples: int,
                progress: Progress | None, image_size: tuple[int, int],
                watch: ExitWatch | None = None) -> FrameDetections:
    """Every frame's detections, in order. With ``watch``, the frames after the
    ball has left both views are not searched (they get empty detections);
    ``info["searched_frames"]`` says how many were."""
    n = len(pairs)

    def read(i: int) -> tuple[NDArray[Any], NDArray[Any]]:
        return _checked(i, pairs.read(i), image_size)

    # Frame 0 first: a rig of other cameras is named as that, not as one odd frame.
    idx = np.unique(np.linspace(0, n - 1, min(n, n_samples)).round().astype(int))
    samples = [read(int(i)) for i in idx]
    detector.prepare([s[0] for s in samples], [s[1] for s in samples])
    left: list[ViewDetection] = []
    right: list[ViewDetection] = []
    # Decode a few frames ahead on other threads (PNG decoding releases the GIL).
    ahead = 4
    searched = n
    with ThreadPoolExecutor(max_workers=2) as pool:
        pending = deque(pool.submit(read, i) for i in range(min(n, ahead)))
        for i in range(n):
            li, ri = pending.popleft().result()
            if i + ahead < n:
                pending.append(pool.submit(read, i + ahead))
            dl, dr = detector.detect(i, li, ri)
            left.append(dl)
            right.append(dr)
            gone = watch is not None and i < n - 1 and watch.update(i, dl, dr)
            if progress and (i % 10 == 0 or i == n - 1 or gone):
                progress("detect", n if gone else i + 1, n)
            if gone:
                searched = i + 1
                for f in pending:
                    f.cancel()
                break
    left += [ViewDetection() for _ in range(n - searched)]
    right += [ViewDetection() for _ in range(n - searched)]
    return FrameDetections(left, right, {"searched_frames": searched})


def analyze_frames(
    pairs: FramePairs,
    rig: Rig,
    fps: float,
    frame_times: FloatArray | None = None,
    options: AnalysisOptions | None = None,
    detector: Detector | None = None,
    progress: Progress | None = None,
    exposure_s: float | None = None,
) -> Analysis:
    """Run the whole pipeline on synchronised frame pairs.

    ``exposure_s``, where known, flags segments whose spin smears the markers
    (``marker_smear``). Raises :class:`AnalysisError` when the ball is not found
    often enough. ``pairs.read`` and ``progress`` are called from the
    analysis's own threads too (frames decoded ahead, the segments read side
    by side): both must be safe to call that way.

    The stages, each a function of its own: :func:`_detect_all` (2D),
    :func:`rebuild_flight` (stereo, trigger skew, outliers, bounce, smoothed
    arcs), :func:`place_markers` (markers on the sphere), :func:`read_spins`
    (each segment's spin, side by side) and :func:`check_across_bounce`.
    """
    opt = options or AnalysisOptions()
    det = detector or make_detector(opt.detector)
    n = len(pairs)
    times = np.arange(n) / fps if frame_times is None else np.asarray(frame_times, float)
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    if n < MIN_BALL_FRAMES:
        raise AnalysisError(
            f"the capture has {n} frame{'' if n == 1 else 's'}; rebuilding a flight needs the "
            f"ball in both views in ≥ {MIN_BALL_FRAMES}: record the whole serve")
    # Every frame is checked against the rig's image size as it is read.
    size = (int(rig.image_size[0]), int(rig.image_size[1]))
    watch = ExitWatch(size, image_up(rig), min_seen=MIN_BALL_FRAMES) \
        if opt.stop_when_ball_leaves else None
    dets = _detect_all(pairs, det, opt.background_samples, progress, size, watch)
    timing["detect"] = time.perf_counter() - t0
    if progress:
        progress("reconstruct", 0, 1)
    t1 = time.perf_counter()
    # What the rig itself says (its table size, a forced calibration) and the rig
    # check's warnings that apply to every capture (ball size, depth error, table in
    # view).
    warnings = rig_warnings(rig) + capture_warnings(rig)
    pairing = find_pairing(rig, dets.ball_px("left"), dets.ball_px("right"))
    if pairing.changed:
        dets = repair_detections(dets, pairing)
        pairs = RepairedPairs(pairs, pairing)
        warnings.extend(_pairing_warnings(pairing))
    fl = rebuild_flight(rig, dets, times, opt, warnings)
    markers = place_markers(rig, dets, times, fl, opt, warnings)
    timing["reconstruct"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    stage = SpinStage(pairs, rig, fps, times, opt, exposure_s, fl, markers, dets, progress)
    spins, limb_used = read_spins(stage)
    for _, sp in spins:
        warnings.extend(sp.warnings)
    spins, bounce_spin = check_across_bounce(stage, spins)
    warnings.extend(bounce_spin.warnings if bounce_spin else [])
    sightings = stage.limb_sightings() if limb_used else markers.sightings
    # Without a bounce: does the one arc fly as one free flight (a serve whose
    # contact is out of view), or is a bounce hidden in it (then it is doubt)?
    single_arc_rms = None
    if fl.bounce is None and fl.arcs:
        single_arc_rms = stage.free_fits[fl.arcs[0][0]]().rms_m
    timing["spin"] = time.perf_counter() - t2
    if progress:
        progress("done", 1, 1)
    return Analysis(fps, n, dets, fl.balls, fl.inlier, fl.bounce, fl.arcs, sightings, spins,
                    warnings, timing, det.name, rig, fl.skew_s, times, markers.offsets_of,
                    bounce_spin, fl.skew, single_arc_rms, pairing)


def _pairing_warnings(p: StreamPairing) -> list[str]:
    """What the re-pairing did and how to record so that it is not needed."""
    how = (f"(the ball's pairs lie {p.chosen_px:.1f} px from their epipolar lines so, "
           f"{p.as_given_px:.0f} px as recorded)")
    out = []
    if p.swapped:
        out.append(
            f"the stream named left is the right camera's, and the one named right the left's "
            f"(as named, the ball's pairs reproject {p.reprojection_px[False]:.1f} px off and "
            f"make it {p.size_factor[False]:.1f}× its size; swapped, "
            f"{p.reprojection_px[True]:.1f} px and {p.size_factor[True]:.2f}×): analysed "
            f"swapped. Swap the two cameras' cables or serial numbers in the station's "
            f"settings (or left and right in capture.json)")
    k = p.frames
    if len(p.steps) == 1 and k:
        ahead, lost = ("right", "left") if k > 0 else ("left", "right")
        n, s = abs(k), "s" if abs(k) > 1 else ""
        out.append(f"the streams were {n} frame{s} out of step: {ahead} frame i + {n} shows the "
                   f"instant of {lost} frame i" + ("" if p.swapped else f" {how}") + ". The "
                   f"frames were re-paired and frame numbers are the left camera's. The {lost} "
                   f"camera lost its first frame{s}, or the streams started apart: trigger "
                   f"both cameras from one source and start them before the first trigger")
    elif len(p.steps) > 1:
        def said(first: int, k: int) -> str:
            return (f"from frame {first}, right frame i {'+' if k >= 0 else '-'} {abs(k)} "
                    f"shows left frame i")
        slips = []
        for (first, k), (_, before) in zip(p.steps[1:], p.steps[:-1], strict=True):
            lost = "right" if k < before else "left"
            slips.append(f"{said(first, k)} (the {lost} camera lost {abs(k - before)} "
                         f"frame{'s' if abs(k - before) > 1 else ''} there)")
        out.append(f"the streams fell out of step during the recording: "
                   f"{said(*p.steps[0])}; " + "; ".join(slips) + ". The frames were re-paired "
                   "(a frame at each seam is left unpaired) and frame numbers are the left "
                   "camera's. A camera dropped frames that no timestamp recorded: record "
                   "with timestamps (capture.json), or with a lower frame rate or a shorter "
                   "image")
    return out


Arc = tuple[str, SmoothedArc, NDArray[np.int64]]  # phase, smoothed arc, its frames


@dataclass
class Flight3D:
    """The rebuilt flight: the ball's triangulated points (``balls``, skew
    compensated), which of them are the ball's own (``inlier``), the bounce,
    each segment's points (``seg_masks``) and smoothed arc (``arcs``)."""

    balls: BallPoints
    inlier: NDArray[np.bool_]
    bounce: Bounce | None
    seg_masks: dict[str, NDArray[np.bool_]]
    arcs: list[Arc]
    skew: SkewEstimate
    skew_s: float  # the right camera's delay compensated (0 where not significant)
    t_b: FloatArray  # each triangulated point's time

    def flight_of(self, phase: str) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The segment's measured centres (times, xyz) and their relative weights."""
        mask = self.seg_masks[phase]
        w_traj = 1.0 / np.maximum(np.trace(self.balls.cov_world[mask], axis1=1, axis2=2),
                                  1e-12)
        return self.t_b[mask], self.balls.xyz_world[mask], w_traj / w_traj.mean()


def rebuild_flight(rig: Rig, dets: FrameDetections, times: FloatArray, opt: AnalysisOptions,
                   warnings: list[str]) -> Flight3D:
    """Stereo pairs, the trigger skew, outliers, the bounce and each segment's
    smoothed arc (stages 2, 4 and 5); what it finds worth saying goes to
    ``warnings``. Raises :class:`AnalysisError` with too few ball frames."""
    n = len(dets)
    balls = triangulate_balls(rig, dets, max_reproj_px=opt.max_reproj_px)
    if len(balls.frames) < MIN_BALL_FRAMES:
        seen_l = sum(d.ball is not None for d in dets.left)
        seen_r = sum(d.ball is not None for d in dets.right)
        raise AnalysisError(
            f"the ball was found in both views in only {len(balls.frames)} frames (left "
            f"{seen_l}, right {seen_r} of {n}); need ≥ {MIN_BALL_FRAMES} to rebuild a flight. "
            f"Check that the cameras see the serve and that rig.json belongs to this rig.")
    # The ball's own points: no KNN outliers, one run a ball could fly through.
    t_all = times[balls.frames]
    track = ~knn_outliers(balls.xyz_world)
    track[track] = longest_continuous_run(t_all[track], balls.xyz_world[track])
    skew = estimate_trigger_skew(rig, balls.subset(track), times)
    skew_s = 0.0
    if skew.significant:
        skew_s = skew.skew_s
        balls = compensate_skew(rig, balls, times, skew_s)
        warnings.append(f"trigger skew: the right camera exposed {skew_s * 1000:.3f} ms "
                        f"(± {skew.uncertainty_s * 1000:.3f}) after the left; compensated")
    if balls.kept_over_gate:
        n_kept = balls.kept_over_gate
        worst = float(balls.reproj_px.max())
        warnings.append(f"{n_kept} frame{'s' if n_kept != 1 else ''} kept although the ball "
                        f"pair reprojects above {opt.max_reproj_px} px (up to {worst:.1f} px): "
                        f"in line with the error's smooth trend along the flight, which a "
                        f"rig.json a little off gives")
    if balls.rejected_reproj:
        n_rej = balls.rejected_reproj
        warnings.append(f"{n_rej} frame{'s' if n_rej != 1 else ''} dropped: ball pair "
                        f"reprojection above {opt.max_reproj_px} px")
    t_b = times[balls.frames]
    inlier = track.copy()
    bounce = find_bounce(t_b[inlier], balls.xyz_world[inlier], rig.ball_radius_m)
    segments: list[tuple[str, NDArray[np.bool_]]] = []
    if bounce is None:
        segments.append(("pre_bounce", inlier.copy()))
    else:
        segments.append(("pre_bounce", inlier & (t_b < bounce.t)))
        segments.append(("post_bounce", inlier & (t_b > bounce.t)))
    arcs: list[Arc] = []
    seg_masks: dict[str, NDArray[np.bool_]] = {}
    for phase, mask in segments:
        sel = np.nonzero(mask)[0]
        if len(sel) >= 6:
            bad = local_outliers(t_b[sel], balls.xyz_world[sel])
            inlier[sel[bad]] = False
            mask = mask & inlier
        sel = np.nonzero(mask)[0]
        seg_masks[phase] = mask
        if len(sel) < 6:
            warnings.append(f"{phase}: only {len(sel)} ball positions; segment not measured")
            continue
        cov = balls.cov_world[sel] * (0.35**2) + np.eye(3) * (0.3e-3) ** 2
        arc = smooth_arc(t_b[sel], balls.xyz_world[sel], cov, opt.flight)
        f0, f1 = int(balls.frames[sel[0]]), int(balls.frames[sel[-1]])
        arcs.append((phase, arc, np.arange(f0, f1 + 1)))
    if bounce is None:
        warnings.append("no bounce found: the ball did not touch the table in view")
    return Flight3D(balls, inlier, bounce, seg_masks, arcs, skew, skew_s, t_b)


@dataclass
class MarkerPlacement:
    """Where the markers go (stage 3): every arc frame's smoothed centre at
    each camera's exposure time, where each view sees the ball relative to it
    (``offsets_of``, per segment) and whether that offset is the rig's (then
    markers are placed by it), and the sightings at full weight only."""

    frames_all: NDArray[np.int64]
    centres: FloatArray
    centres_r: FloatArray
    offsets_of: dict[str, tuple[ImageOffsets, ImageOffsets]]
    allow_for_rig: bool
    offsets_all: tuple[FloatArray, FloatArray] | None
    sightings: Sightings


def _sightings(rig: Rig, dets: FrameDetections, frames_all: NDArray[np.int64],
               centres: FloatArray, centres_r: FloatArray,
               offsets_all: tuple[FloatArray, FloatArray] | None, limb_weight: float,
               single_view: bool) -> Sightings:
    """Marker sightings on the sphere; only those both views saw unless
    ``single_view``."""
    s = marker_sightings(rig, dets, frames_all, centres, centres_r, limb_weight, offsets_all)
    return s if single_view else s.subset(seen_in_both_views(s))


def place_markers(rig: Rig, dets: FrameDetections, times: FloatArray, fl: Flight3D,
                  opt: AnalysisOptions, warnings: list[str]) -> MarkerPlacement:
    """Markers on the sphere around the smoothed centre of every arc frame, at
    each camera's own exposure time (stage 3)."""
    arcs = fl.arcs
    at_left = {phase: arc.at(times[fr]) for phase, arc, fr in arcs}
    at_right = {phase: arc.at(times[fr] + fl.skew_s) for phase, arc, fr in arcs}
    frames_all = np.concatenate([np.zeros(0, np.int64), *(fr for _, _, fr in arcs)])
    centres = np.concatenate([np.zeros((0, 3)), *at_left.values()])
    centres_r = np.concatenate([np.zeros((0, 3)), *at_right.values()])
    # Where each view sees the ball relative to where the smoothed centre
    # projects (a rig.json slightly off puts them a pixel or two apart).
    offsets_of = {phase: (image_offsets(rig, dets, "left", fr, at_left[phase]),
                          image_offsets(rig, dets, "right", fr, at_right[phase]))
                  for phase, _, fr in arcs}
    warnings.extend(_rig_offset_warnings(offsets_of))
    allow_for_rig = _allow_for_rig(offsets_of)

    def smooth_offsets(side: int) -> FloatArray:  # in the order of frames_all
        return np.concatenate([np.zeros((0, 2)),
                               *(pair[side].smooth for pair in offsets_of.values())])

    offsets_all = (smooth_offsets(0), smooth_offsets(1)) if allow_for_rig else None
    sightings = _sightings(rig, dets, frames_all, centres, centres_r, offsets_all, 0.0,
                           opt.single_view_markers)
    return MarkerPlacement(frames_all, centres, centres_r, offsets_of, allow_for_rig,
                           offsets_all, sightings)


@dataclass
class SpinStage:
    """What reading the segments' spin needs, shared by the segments read side
    by side: the frames (for the smeared-image fit), the rebuilt flight, the
    markers, each arc's free-spin flight (fitted once, when first asked for),
    the images fitted per segment (for the bounce check), and the locks."""

    pairs: FramePairs
    rig: Rig
    fps: float
    times: FloatArray
    opt: AnalysisOptions
    exposure_s: float | None
    fl: Flight3D
    markers: MarkerPlacement
    dets: FrameDetections
    progress: Progress | None = None
    free_fits: dict[str, FreeFlight] = field(default_factory=dict)
    image_fits: dict[str, tuple[BallViews, SmearFit]] = field(default_factory=dict)
    views: dict[str, BallViews] = field(default_factory=dict)  # sampled once per segment
    segments_read: int = 0
    _limb: list[Sightings] = field(default_factory=list)
    _limb_lock: threading.Lock = field(default_factory=threading.Lock)
    _count_lock: threading.Lock = field(default_factory=threading.Lock)
    _read_lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        # Each segment's arc fitted with its spin free, for the flight checks
        # of all its readings (made only if one of them is checked).
        self.free_fits = {phase: free_flight(*self.fl.flight_of(phase), self.opt.flight)
                          for phase, _, _ in self.fl.arcs}

    @property
    def smear_on(self) -> bool:
        """Whether the smeared-image fit may be asked at this exposure."""
        return self.exposure_s is not None and self.opt.smear_fit and \
            _exposure_can_smear(self.exposure_s, self.opt.max_rate_rps)

    def limb_sightings(self) -> Sightings:
        """The sightings with the markers near the silhouette too (made once)."""
        with self._limb_lock:
            if not self._limb:
                m = self.markers
                self._limb.append(_sightings(
                    self.rig, self.dets, m.frames_all, m.centres, m.centres_r,
                    m.offsets_all, self.opt.limb_weight, self.opt.single_view_markers))
            return self._limb[0]

    def segment_read(self) -> None:
        """One more segment read: the spin stage counts them."""
        with self._count_lock:
            self.segments_read += 1
            if self.progress:
                self.progress("spin", self.segments_read, len(self.fl.arcs))


def ball_views(stage: SpinStage, phase: str, arc: SmoothedArc, fr: NDArray[np.int64],
               exposure_s: float) -> BallViews:
    """The segment's ball images sampled for the smeared-image fit (once per
    segment: the alias judge and the fit share them)."""
    m, fl = stage.markers, stage.fl
    with stage._read_lock:  # one segment's frames in order: a video then seeks once
        if phase not in stage.views:
            stage.views[phase] = sample_ball_views(
                stage.pairs.read, stage.rig, arc.at, fr, stage.times, fl.skew_s, exposure_s,
                (m.offsets_of[phase][0].smooth, m.offsets_of[phase][1].smooth)
                if m.allow_for_rig else None)
        return stage.views[phase]


def smear_judge(stage: SpinStage, phase: str, arc: SmoothedArc, fr: NDArray[np.int64]
                ) -> SmearJudge | None:
    """How well the segment's images explain each of some spins (rad/s): the
    share of their variance the best smeared-marker fit near each explains.
    None where the exposure is not known or the images cannot be fitted."""
    exposure_s = stage.exposure_s
    if exposure_s is None or not stage.opt.smear_fit:
        return None

    def judge(rotations: list[RotationFit]) -> list[float] | None:
        views = ball_views(stage, phase, arc, fr, exposure_s)
        if not views.y:
            return None
        at = np.array([views.t_ref])
        return [max(explained_by(views, r.omega_rad_s, predicted_dots(r, at)[0]), 0.0)
                for r in rotations]

    return judge


def spin_from(stage: SpinStage, s: Sightings, phase: str, arc: SmoothedArc,
              fr: NDArray[np.int64]) -> SpinResult:
    """The segment's spin from the marker sightings of its frames ``fr``."""
    opt = stage.opt
    sel = np.isin(s.frames, fr)
    t_s = s.times(stage.times, stage.fl.skew_s)[sel]
    return measure_spin(t_s, s.dirs_world[sel], s.weights[sel], *stage.fl.flight_of(phase),
                        stage.fps, opt.flight, phase, max_rate_rps=opt.max_rate_rps,
                        min_markers=opt.min_markers, kind_logits=s.logits[sel],
                        exposure_s=stage.exposure_s,
                        smear_judge=smear_judge(stage, phase, arc, fr))


def spin_from_images(stage: SpinStage, sp: SpinResult, phase: str, arc: SmoothedArc,
                     fr: NDArray[np.int64], exposure_s: float) -> SpinResult:
    """The segment's spin from its smeared images (stage 9), or the markers'
    reading ``sp`` where that is the better one."""
    opt, m = stage.opt, stage.markers
    fl = stage.fl
    views = ball_views(stage, phase, arc, fr, exposure_s)
    s = m.sightings
    sel = np.isin(s.frames, fr)
    found = measure_smear(views, smear_axes(s.dirs_world[sel], s.weights[sel], sp,
                                            stage.free_fits[phase]().spin_axis_across()),
                          opt.max_rate_rps)
    if found is None:
        return sp
    sm = spin_from_smear(found, *fl.flight_of(phase), opt.flight, phase, opt.min_markers)
    chosen = prefer_reading(sp, sm, *fl.flight_of(phase), opt.flight, phase,
                            opt.flight_check, stage.free_fits[phase])
    if chosen is sm:
        stage.image_fits[phase] = (views, found.fit)
    return chosen


def read_segment(stage: SpinStage, phase: str, arc: SmoothedArc, fr: NDArray[np.int64]
                 ) -> tuple[SpinResult, bool]:
    """The segment's spin, and whether the markers near the silhouette gave it."""
    opt, exposure_s = stage.opt, stage.exposure_s
    sp = spin_from(stage, stage.markers.sightings, phase, arc, fr)
    limb_used = False
    unmeasured = sp.omega_rad_s is None and "no_rotation" not in sp.flags
    # A doubtful reading, where the smeared-image fit cannot be asked instead.
    doubtful = sp.omega_rad_s is not None and _doubtful(sp) and not stage.smear_on
    if opt.limb_weight > 0 and (unmeasured or doubtful):
        # Markers that never leave the silhouette (near the spin axis, the
        # axis across the view): use them, weakly, rather than measure
        # nothing, or rather than a doubtful reading of the few that leave it.
        sp_limb = spin_from(stage, stage.limb_sightings(), phase, arc, fr)
        if sp_limb.omega_rad_s is not None and (unmeasured or not _doubtful(sp_limb)):
            sp_limb.warnings.insert(
                0, f"{phase}: the markers away from the ball's silhouette gave "
                   f"{'no' if unmeasured else 'a doubtful'} reading ({', '.join(sp.flags)}); "
                   f"measured with the markers near it")
            sp, limb_used = sp_limb, True
    flag_marker_smear(sp, exposure_s, phase)
    if stage.smear_on and exposure_s is not None and opt.flight_check and \
            sp.omega_rad_s is not None and "no_rotation" not in sp.flags and \
            _exposure_can_smear(exposure_s, opt.max_rate_rps):
        # A reading the ball's flight contradicts is doubtful, whatever else
        # it is: the images are asked. (Checked only after them, a 3 ms
        # serve's markers read 2.9 rps ± 0.14 for 208 — rate_uncertain, which
        # the images cannot lift — and the smeared images were never fitted.)
        check_against_flight(sp, *stage.fl.flight_of(phase), opt.flight, phase,
                             free_fit=stage.free_fits[phase])
    if stage.smear_on and exposure_s is not None and \
            _smear_worth_fitting(sp, exposure_s, opt.max_rate_rps):
        sp = spin_from_images(stage, sp, phase, arc, fr, exposure_s)
    if opt.flight_check:
        check_against_flight(sp, *stage.fl.flight_of(phase), opt.flight, phase,
                             free_fit=stage.free_fits[phase])
    stage.segment_read()
    return sp, limb_used


def read_spins(stage: SpinStage) -> tuple[list[tuple[str, SpinResult]], bool]:
    """Every segment's spin (stages 6–9), and whether the markers near the
    silhouette were used for one. The segments are read side by side: a long
    exposure's smeared-image fit takes 7–10 s of CPU per segment (the 3 ms
    serve of `bench/speed.py`), most of it compiled code and BLAS that leave
    the interpreter free (within a segment, its axes and refinements run two
    at a time too; the same numbers). BLAS runs one thread in each meanwhile:
    its own threads on top of ours only contend for the cores (that serve,
    the code of 2026-12-23: 59 s with them, 45 s with one, on 2 cores)."""
    arcs = stage.fl.arcs
    if stage.progress:
        stage.progress("spin", 0, len(arcs))
    with ThreadPoolExecutor(max_workers=max(1, min(2, len(arcs)))) as pool, \
            threadpool_limits(1, user_api="blas"):
        read = list(pool.map(lambda a: read_segment(stage, *a), arcs))
    spins = [(phase, sp) for (phase, _, _), (sp, _) in zip(arcs, read, strict=True)]
    return spins, any(used for _, used in read)


def check_across_bounce(stage: SpinStage, spins: list[tuple[str, SpinResult]]
                        ) -> tuple[list[tuple[str, SpinResult]], BounceSpin | None]:
    """The two segments against the spin change the contact made (stage 10),
    a doubtful or missing one filled in from a confident one."""
    fl, opt = stage.fl, stage.opt
    if fl.bounce is None or not opt.bounce_check or \
            [p for p, _ in spins] != ["pre_bounce", "post_bounce"]:
        return spins, None

    def rule_out(phase: str, omega: FloatArray) -> bool | None:
        seen = stage.image_fits.get(phase)
        return None if seen is None else images_rule_out(*seen, omega)

    pre, post, bounce_spin = across_bounce(
        spins[0][1], spins[1][1], (fl.flight_of("pre_bounce"), fl.flight_of("post_bounce")),
        fl.bounce.t, opt.flight, stage.rig.ball_radius_m, rule_out)
    return [("pre_bounce", pre), ("post_bounce", post)], bounce_spin


def _rig_offset_warnings(offsets: dict[str, tuple[ImageOffsets, ImageOffsets]]) -> list[str]:
    """A warning when the smoothed centre projects well beside the ball seen."""
    bias = [v.bias_px for pair in offsets.values() for v in pair]
    if not bias or float(np.mean(bias)) <= RIG_OFFSET_WARN_PX:
        return []
    return [f"rig.json looks off: the ball's centre, triangulated, projects a mean "
            f"{np.mean(bias):.1f} px beside the ball each camera sees, smoothly across the "
            f"image (a calibration error, not noise). Markers are placed and the trigger skew "
            f"is estimated allowing for it, but 3D positions and speeds carry it; recalibrate "
            f"the rig (spinscope calibrate)"]


def _allow_for_rig(offsets: dict[str, tuple[ImageOffsets, ImageOffsets]]) -> bool:
    """Whether the ball's image offsets are the rig's, not detection's own."""
    rel = [v.bias_px / v.radius_px for pair in offsets.values() for v in pair
           if v.radius_px > 0]
    return bool(rel) and float(np.mean(rel)) >= RIG_OFFSET_MIN_REL


def _smear_worth_fitting(sp: SpinResult, exposure_s: float, max_rate_rps: float) -> bool:
    """Whether the exposure can smear a marker at some spin in range and the
    marker centres gave no confident answer — or scatter more than sharp
    markers do: the marker-scatter limit allows for the smear a reading's own
    rate implies, and a wrong reading of smeared markers (85 rps for 165 at
    3 ms, 11° RMS) implies enough smear to pass it, so the images are asked
    whenever the scatter is beyond a sharp marker's."""
    if not _exposure_can_smear(exposure_s, max_rate_rps):
        return False
    scattered = sp.residual_deg is not None and sp.residual_deg > MARKER_RESIDUAL_DEG and \
        "no_rotation" not in sp.flags  # (its residual is the markers' spread, not a scatter)
    return sp.omega_rad_s is None or _doubtful(sp) or scattered


# Flags that another reading of the same segment cannot lift: "no rotation" is
# a reading, and a slow spin's ± (rate_uncertain: under a turn or two seen)
# is what its arc holds; the smeared images of a marker that barely moves, or
# the markers near the silhouette, only give the aliases a chance to win.
NOT_DOUBT = {"no_rotation", "rate_uncertain"}


def _doubtful(sp: SpinResult) -> bool:
    """Whether a reading carries a flag that another reading might lift."""
    return bool(set(sp.flags) - NOT_DOUBT)


def _exposure_can_smear(exposure_s: float, max_rate_rps: float) -> bool:
    """Whether some spin in range turns a marker beyond use during one exposure."""
    return 360.0 * max_rate_rps * exposure_s > MAX_SMEAR_DEG


def compile_kernels() -> None:
    """Compile what every analysis runs, or load it from numba's cache: the
    flight integrator, the smoother's motion model and the rate vote. On a new
    install (an empty cache) a first analysis otherwise spends ~8 s compiling
    them; a worker calls this as it starts. The smeared-image fit's kernels
    compile when a long exposure first needs them."""
    from . import flight, trajectory
    from .spin import rate

    for module in (flight, trajectory, rate):
        module.compile_kernels()


def analyze_capture(capture: Capture, options: AnalysisOptions | None = None,
                    detector: Detector | None = None,
                    progress: Progress | None = None) -> Analysis:
    """Run the pipeline on an opened capture folder."""
    try:
        return analyze_frames(CapturePairs(capture), capture.rig, capture.meta.fps,
                              capture.meta.frame_times("left"), options, detector, progress,
                              exposure_s=capture.meta.exposure_s)
    except CaptureError as exc:
        raise AnalysisError(str(exc)) from exc
