"""spinscope's own two-stage learned detector (ONNX, onnxruntime only).

Stage 1, ``ball.onnx``: a small fully convolutional heat-map network (CenterNet
style) on the frame shrunk ``downscale`` times, given the frame and its
difference from a flicker-normalised background (6 channels). It outputs, at
half its input resolution, the ball-centre heat map, the sub-cell offset and
the log ball radius. Stage 2, ``markers.onnx``: on a square crop of side
``crop_scale`` × the ball's diameter around the ball, resized to
``crop_size`` (128, as in the thesis), a small U-Net outputs at half that
resolution the ball's mask *at mid-exposure* (it learns to undo motion blur)
and heat maps of the dot and the X centres. The ball centre is the mask's
weighted centroid and its radius twice the square root of the smaller
second moment (both unbiased by blur along the motion); marker centres are
heat-map peaks refined to sub-pixel by a 3 × 3 weighted centroid; all are
mapped back to frame pixels by the crop's affine transform (thesis eqs.
3-1/3-2).

Tracking: where a view's ball was found in the previous frame, stage 2 runs
on a window at the constant-velocity prediction and stage 1 is skipped; when
that finds no ball, stage 1 searches the whole frame. The two views run in
parallel on two threads (faster here than batching them into one run); all of
a view's stage-1 candidates go through stage 2 in one batch.

The preprocessing functions here are also what ``models/train`` uses, so the
training and the runtime cannot drift apart.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from spinscope.pipeline.detection import (
    BallDetection,
    Image,
    MarkerDetection,
    MarkerKind,
    ViewDetection,
    register,
)

from .onnx_models import ModelError, OnnxModel, read_model_json

FloatArray = NDArray[np.float32]
MODEL_FORMAT = "spinscope-detector/1"
DEFAULT_MODEL_DIR = Path(__file__).resolve().parents[3] / "models" / "spinscope"
DIFF_SCALE = 48.0  # DN per unit of the difference channels
# Marker heat-map peak a dot / X is reported at, unless model.json says
# otherwise ("marker_conf"). A smeared or faint marker peaks at 0.15–0.4, so
# 0.3 missed half of them (held out: X 60 % → 82 % at 0.15). The extra reports
# are mostly the other channel firing on the one visible marker (dot and X look
# alike when blurred); the spin stage re-decides every sighting's kind and
# drops strays, so they cost the pipeline nothing it can measure (MODEL_CARD.md).
MARKER_CONF = 0.15


# ---------------------------------------------------------------------------
# Shared preprocessing (runtime and training)


def channel_means(img: NDArray[Any]) -> NDArray[np.float64]:
    small = img[::4, ::4]
    return np.asarray(small.reshape(-1, 3).mean(axis=0), dtype=float) + 1e-6


@dataclass(frozen=True)
class ViewBackground:
    """A view's flicker-normalised median background at the stage-1 scale."""

    small: FloatArray  # (h, w, 3) float32
    mean: NDArray[np.float64]  # (3,) the normalisation target

    @staticmethod
    def from_samples(samples_small: Sequence[NDArray[np.uint8]]) -> ViewBackground:
        if len(samples_small) < 3:
            raise ValueError("learned detector: needs ≥ 3 sample frames per view")
        means = np.array([channel_means(s) for s in samples_small])
        target = means.mean(axis=0)
        norm = np.stack([s.astype(np.float32) * (target / m).astype(np.float32)
                         for s, m in zip(samples_small, means, strict=True)])
        return ViewBackground(np.median(norm, axis=0).astype(np.float32), target)

    def chw_scaled(self) -> FloatArray:
        """The background channel-first over ``DIFF_SCALE`` (computed once)."""
        cached: FloatArray | None = self.__dict__.get("_chw")
        if cached is None:
            cached = np.ascontiguousarray(np.moveaxis(self.small, -1, 0),
                                          np.float32) / np.float32(DIFF_SCALE)
            object.__setattr__(self, "_chw", cached)
        return cached


def shrink(frame: NDArray[np.uint8], downscale: int) -> NDArray[np.uint8]:
    """Area-average ``downscale`` × smaller. A power of two goes in 2× steps,
    which OpenCV does ~6× faster than one 4× area resize (the mean of 2 × 2
    means is the 4 × 4 mean, up to uint8 rounding in between)."""
    H, W = frame.shape[:2]
    out: NDArray[Any] = frame
    f = downscale
    while f % 2 == 0 and f > 1 and out.shape[0] % 2 == 0 and out.shape[1] % 2 == 0:
        out = cv2.resize(out, (out.shape[1] // 2, out.shape[0] // 2),
                         interpolation=cv2.INTER_AREA)
        f //= 2
    if f > 1 or out.shape[:2] != (H // downscale, W // downscale):
        out = cv2.resize(frame, (W // downscale, H // downscale), interpolation=cv2.INTER_AREA)
    return np.asarray(out, np.uint8)


def padded_shape(h: int, w: int, multiple: int = 8) -> tuple[int, int]:
    return -(-h // multiple) * multiple, -(-w // multiple) * multiple


def stage1_input(small: NDArray[np.uint8], bg: ViewBackground) -> FloatArray:
    """(6, H8, W8) network input: the shrunk frame and its flicker-normalised
    difference from the background, zero-padded to a multiple of 8."""
    gain = (bg.mean / channel_means(small)).astype(np.float32)
    h, w = small.shape[:2]
    H8, W8 = padded_shape(h, w)
    x = np.zeros((6, H8, W8), np.float32)
    chw = np.moveaxis(small, -1, 0)
    np.multiply(chw, np.float32(1.0 / 255.0), out=x[:3, :h, :w])
    diff = x[3:, :h, :w]
    np.multiply(chw, (gain / np.float32(DIFF_SCALE))[:, None, None], out=diff)
    diff -= bg.chw_scaled()
    np.clip(diff, -3.0, 3.0, out=diff)
    return x


def frame_to_small(u: float, v: float, downscale: int) -> tuple[float, float]:
    """Frame pixel → shrunk-image pixel (pixel centres at integers)."""
    return (u + 0.5) / downscale - 0.5, (v + 0.5) / downscale - 0.5


def small_to_frame(x: float, y: float, downscale: int) -> tuple[float, float]:
    return (x + 0.5) * downscale - 0.5, (y + 0.5) * downscale - 0.5


def small_to_cell(x: float) -> tuple[int, float]:
    """Shrunk-image coordinate → (stage-1 output cell, offset in [0, 1))."""
    c = (x + 0.5) / 2.0
    k = math.floor(c)
    return k, c - k


def cell_to_small(k: int, offset: float) -> float:
    return 2.0 * (k + offset) - 0.5


def crop_transform(cu: float, cv: float, side: float, size: int) -> NDArray[np.float64]:
    """2×3 affine from frame pixels to crop pixels for a square window of
    ``side`` frame pixels centred on ``(cu, cv)``, resized to ``size``."""
    s = size / side
    # Pixel centres at integers: the window's edge cu − side/2 maps to −0.5.
    return np.array([[s, 0.0, -(cu - side / 2) * s - 0.5],
                     [0.0, s, -(cv - side / 2) * s - 0.5]])


def crop_to_frame(M: NDArray[np.float64], x: float, y: float) -> tuple[float, float]:
    return (x - M[0, 2]) / M[0, 0], (y - M[1, 2]) / M[1, 1]


def extract_crop(frame: NDArray[np.uint8], cu: float, cv: float, side: float,
                 size: int) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    M = crop_transform(cu, cv, side, size)
    interp = cv2.INTER_LINEAR if side <= size else cv2.INTER_AREA
    if interp == cv2.INTER_AREA:
        # warpAffine has no area filter: pre-shrink the region, then warp.
        f = side / size
        x0, y0 = int(max(cu - side, 0)), int(max(cv - side, 0))
        x1 = int(min(cu + side, frame.shape[1]))
        y1 = int(min(cv + side, frame.shape[0]))
        region = frame[y0:y1, x0:x1]
        if region.size == 0:
            return np.zeros((size, size, 3), np.uint8), M
        small = cv2.resize(region, (max(1, round(region.shape[1] / f)),
                                    max(1, round(region.shape[0] / f))),
                           interpolation=cv2.INTER_AREA)
        sx, sy = region.shape[1] / small.shape[1], region.shape[0] / small.shape[0]
        # crop = M · (x0 + (p + 0.5)·s − 0.5): compose with the shrink.
        A = np.array([[M[0, 0] * sx, 0.0, M[0, 0] * (x0 + 0.5 * sx - 0.5) + M[0, 2]],
                      [0.0, M[1, 1] * sy, M[1, 1] * (y0 + 0.5 * sy - 0.5) + M[1, 2]]])
        crop = cv2.warpAffine(small, A, (size, size), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)
    else:
        crop = cv2.warpAffine(frame, M, (size, size), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)
    return np.asarray(crop, np.uint8), M


def stage2_input(crops: Sequence[NDArray[np.uint8]]) -> FloatArray:
    x = np.stack([np.moveaxis(c, -1, 0) for c in crops]).astype(np.float32)
    return np.asarray(x / 255.0, np.float32)


# ---------------------------------------------------------------------------
# Decoding (pure)


def sigmoid(x: NDArray[Any]) -> NDArray[np.float64]:
    return np.asarray(1.0 / (1.0 + np.exp(-np.clip(x, -40, 40))), dtype=float)


def decode_stage1(out: FloatArray, downscale: int, conf: float, k: int,
                  valid_hw: tuple[int, int]) -> list[tuple[float, float, float, float]]:
    """Ball candidates ``(u, v, radius_px, score)`` in frame pixels from one
    (4, h, w) stage-1 output, best first."""
    heat = sigmoid(out[0])
    h2, w2 = (valid_hw[0] + 1) // 2, (valid_hw[1] + 1) // 2
    heat = heat[:h2, :w2]
    peaks = (heat >= conf) & (heat == cv2.dilate(heat.astype(np.float32),
                                                 np.ones((3, 3), np.uint8)))
    ys, xs = np.nonzero(peaks)
    order = np.argsort(-heat[ys, xs])[:k]
    cands = []
    for j in order:
        y, x = int(ys[j]), int(xs[j])
        sx = cell_to_small(x, float(out[1, y, x]))
        sy = cell_to_small(y, float(out[2, y, x]))
        u, v = small_to_frame(sx, sy, downscale)
        r = float(np.exp(np.clip(out[3, y, x], -1.0, 5.0)))
        cands.append((u, v, r, float(heat[y, x])))
    return cands


@dataclass(frozen=True)
class CropFinding:
    ball: tuple[float, float, float, float] | None  # u, v, r (frame px), score
    markers: tuple[tuple[MarkerKind, float, float, float], ...]  # kind, u, v, score
    touches_border: bool
    # Per marker, the other kind's heat at its peak (3 × 3 max): how much the
    # other channel also believes this blob is its marker (dot/X identity).
    other_scores: tuple[float, ...] = ()


def decode_stage2(out: FloatArray, M: NDArray[np.float64], in_size: int,
                  ball_conf: float = 0.5, marker_conf: float = MARKER_CONF) -> CropFinding:
    """Ball and marker centres (frame pixels) from one (3, s, s) stage-2 output."""
    s = out.shape[-1]
    stride = in_size / s
    prob = sigmoid(out[0])
    if prob.max() < ball_conf:
        return CropFinding(None, (), False)
    mask = (prob >= ball_conf).astype(np.uint8)
    _n, labels = cv2.connectedComponents(mask, connectivity=8)
    peak = np.unravel_index(int(np.argmax(prob)), prob.shape)
    comp = labels == labels[peak]
    w = prob * comp
    ys, xs = np.mgrid[0:s, 0:s].astype(float)
    tot = float(w.sum())
    mx, my = float((w * xs).sum() / tot), float((w * ys).sum() / tot)
    cxx = float((w * (xs - mx) ** 2).sum() / tot)
    cyy = float((w * (ys - my) ** 2).sum() / tot)
    cxy = float((w * (xs - mx) * (ys - my)).sum() / tot)
    lam_min = 0.5 * (cxx + cyy) - math.sqrt(0.25 * (cxx - cyy) ** 2 + cxy**2)
    r_cells = 2.0 * math.sqrt(max(lam_min, 1e-6))
    touches = bool(comp[0].any() or comp[-1].any() or comp[:, 0].any() or comp[:, -1].any())

    def to_frame(x: float, y: float) -> tuple[float, float]:
        return crop_to_frame(M, (x + 0.5) * stride - 0.5, (y + 0.5) * stride - 0.5)

    u, v = to_frame(mx, my)
    r_px = r_cells * stride / M[0, 0]
    score = float(prob[peak]) * min(1.0, tot / max(math.pi * r_cells**2, 1e-6))
    markers: list[tuple[MarkerKind, float, float, float]] = []
    others: list[float] = []
    heat = {1: sigmoid(out[1]), 2: sigmoid(out[2])}
    for ch, kind in ((1, "dot"), (2, "x")):
        hm = heat[ch]
        y, x = np.unravel_index(int(np.argmax(hm)), hm.shape)
        pk = float(hm[y, x])
        if pk < marker_conf:
            continue
        y0, y1, x0, x1 = max(y - 1, 0), min(y + 2, s), max(x - 1, 0), min(x + 2, s)
        win = hm[y0:y1, x0:x1]
        gy, gx = np.mgrid[y0:y1, x0:x1].astype(float)
        px = float((win * gx).sum() / win.sum())
        py = float((win * gy).sum() / win.sum())
        mu, mv = to_frame(px, py)
        markers.append((kind, mu, mv, pk))  # type: ignore[arg-type]
        others.append(float(heat[3 - ch][y0:y1, x0:x1].max()))
    return CropFinding((u, v, r_px, score), tuple(markers), touches, tuple(others))


# ---------------------------------------------------------------------------
# The detector


def read_card(model_dir: Path) -> dict[str, Any]:
    path = model_dir / "model.json"
    card = read_model_json(path, f"the learned detector needs model.json, ball.onnx and "
                                 f"markers.onnx in {model_dir} (train them with `make "
                                 f"models`, or pass --detector classical)")
    if card.get("format") != MODEL_FORMAT:
        raise ModelError(f"{path}: 'format' must be {MODEL_FORMAT!r}, got {card.get('format')!r}")
    for key in ("downscale", "crop_size", "crop_scale"):
        if not isinstance(card.get(key), (int, float)) or card[key] <= 0:
            raise ModelError(f"{path}: '{key}' must be a positive number")
    conf = card.get("marker_conf", MARKER_CONF)
    if not isinstance(conf, (int, float)) or not 0 < conf < 1:
        raise ModelError(f"{path}: 'marker_conf' must be a number between 0 and 1 (the "
                         f"marker heat-map peak to report at; leave it out for "
                         f"{MARKER_CONF}), got {conf!r}")
    return card


_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def _view_pool() -> ThreadPoolExecutor:
    """One process-wide pair of threads for the two views (onnxruntime, OpenCV
    and NumPy release the GIL in the heavy calls)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(2, thread_name_prefix="spinscope-view")
        return _POOL


@dataclass
class _Track:
    index: int
    u: float
    v: float
    r: float
    du: float = 0.0
    dv: float = 0.0


@register("learned")
class LearnedDetector:
    """spinscope's own two-stage ONNX detector with tracking (module docstring)."""

    name = "learned"

    def __init__(self, model_dir: str | Path | None = None, conf: float = 0.3,
                 max_candidates: int = 3, tracking: bool = True, threads: int = 2,
                 redetect_every: int = 4, min_radius_px: float = 2.5,
                 marker_conf: float | None = None):
        d = Path(model_dir) if model_dir is not None else DEFAULT_MODEL_DIR
        self.card = read_card(d)
        self.downscale = int(self.card["downscale"])
        self.crop_size = int(self.card["crop_size"])
        self.crop_scale = float(self.card["crop_scale"])
        # Two views in parallel, each onnxruntime run on its own thread, beat
        # both views batched into one run on two threads (7 vs 12 ms per
        # ball-less frame pair, 2 cores): the stage-1 net is too small to keep
        # two threads busy inside one run.
        self.parallel = threads >= 2
        per_run = 1 if self.parallel else max(threads, 1)
        self.ball = OnnxModel(d / "ball.onnx", outputs=1, threads=per_run)
        self.markers = OnnxModel(d / "markers.onnx", outputs=1, threads=per_run)
        self._check_shapes(d)
        self.conf = conf
        self.max_candidates = max_candidates
        self.tracking = tracking
        self.redetect_every = max(1, redetect_every)
        self.min_radius_px = min_radius_px
        self.marker_conf = float(self.card.get("marker_conf", MARKER_CONF)) \
            if marker_conf is None else marker_conf
        self.backgrounds: dict[str, ViewBackground] = {}
        self.tracks: dict[str, _Track | None] = {"left": None, "right": None}
        self.stats_by_view = {v: {"stage1_views": 0, "stage2_crops": 0, "tracked_views": 0}
                              for v in ("left", "right")}

    def _check_shapes(self, d: Path) -> None:
        ins1 = self.ball.input_shape
        if ins1[1] != 6:
            raise ModelError(f"{d / 'ball.onnx'}: input must be [B, 6, H, W] (frame + "
                             f"background difference), got {ins1}")
        ins2 = self.markers.input_shape
        if ins2[1] != 3 or ins2[2] != self.crop_size or ins2[3] != self.crop_size:
            raise ModelError(f"{d / 'markers.onnx'}: input must be [B, 3, {self.crop_size}, "
                             f"{self.crop_size}] per model.json crop_size, got {ins2}")
        probe = self.markers.run(np.zeros((1, 3, self.crop_size, self.crop_size), np.float32))
        if probe[0].ndim != 4 or probe[0].shape[1] != 3:
            raise ModelError(f"{d / 'markers.onnx'}: output must be [B, 3, s, s] (ball mask, "
                             f"dot, X), got {list(probe[0].shape)}")

    def prepare(self, sample_left: Sequence[Image], sample_right: Sequence[Image]) -> None:
        for view, samples in (("left", sample_left), ("right", sample_right)):
            self.backgrounds[view] = ViewBackground.from_samples(
                [shrink(s, self.downscale) for s in samples])
        # A new serve: no track and no counts carried over from the last one
        # (a worker reuses its detector).
        self.tracks = {"left": None, "right": None}
        self.stats_by_view = {v: dict.fromkeys(self.stats_by_view[v], 0)
                              for v in ("left", "right")}

    # -- per frame -----------------------------------------------------------

    def detect(self, index: int, left: Image, right: Image
               ) -> tuple[ViewDetection, ViewDetection]:
        if not self.backgrounds:
            raise RuntimeError("learned detector: prepare() was not called")
        if self.parallel:
            pool = _view_pool()
            futures = [pool.submit(self._detect_view, v, index, f)
                       for v, f in (("left", left), ("right", right))]
            out = [f.result() for f in futures]
            return out[0], out[1]
        return self._detect_view("left", index, left), self._detect_view("right", index, right)

    def _detect_view(self, view: str, index: int, frame: Image) -> ViewDetection:
        """One view of one frame (views are independent: they run in parallel)."""
        stats = self.stats_by_view[view]
        found: list[CropFinding] = []
        # 1) tracked: one stage-2 window at the predicted position.
        pred = self._predict(view, index)
        if pred is not None:
            f = self._stage2(frame, [pred], stats)[0]
            if f.ball is not None and f.touches_border:
                f = self._stage2(frame, [(f.ball[0], f.ball[1], pred[2])], stats)[0]
            if self._plausible(f, pred[2], frame):
                found = [f]
                stats["tracked_views"] += 1
        # 2) stage 1 on the whole frame when nothing is tracked — and every few
        #    frames anyway, so a track on the wrong thing cannot hide the ball.
        if not found or index % self.redetect_every == 0:
            jobs = [(u, v, r) for (u, v, r, _s) in self._stage1(view, frame, stats)
                    if not any(math.hypot(u - f.ball[0], v - f.ball[1]) < 2 * f.ball[2]
                               for f in found if f.ball is not None)]
            for job, f in zip(jobs, self._stage2(frame, jobs, stats) if jobs else [],
                              strict=True):
                if self._plausible(f, job[2], frame):
                    found.append(f)
        views = self._dedupe([self._to_view(f) for f in found])
        views.sort(key=lambda d: -(d.ball.score if d.ball else 0.0))
        self._update_track(view, index, views[0] if views else None)
        return ViewDetection(views[0].ball, views[0].markers, tuple(views[1:])) \
            if views else ViewDetection()

    @property
    def stats(self) -> dict[str, int]:
        """Work done so far, both views together."""
        return {k: self.stats_by_view["left"][k] + self.stats_by_view["right"][k]
                for k in self.stats_by_view["left"]}

    def _plausible(self, f: CropFinding, r_expected: float, frame: Image) -> bool:
        """A ball of the size the crop was made for, confidently segmented, with
        its centre inside the frame (a ball half out of the picture has no
        centre worth measuring)."""
        if f.ball is None or f.ball[3] < self.conf or f.ball[2] < self.min_radius_px:
            return False
        u, v = f.ball[0], f.ball[1]
        if not (-0.5 <= u <= frame.shape[1] - 0.5 and -0.5 <= v <= frame.shape[0] - 0.5):
            return False
        return 0.4 <= f.ball[2] / max(r_expected, 1.0) <= 2.5

    def _predict(self, view: str, index: int) -> tuple[float, float, float] | None:
        t = self.tracks[view]
        if not self.tracking or t is None or index - t.index != 1:
            return None
        return t.u + t.du, t.v + t.dv, t.r

    def _update_track(self, view: str, index: int, d: ViewDetection | None) -> None:
        prev = self.tracks[view]
        if d is None or d.ball is None:
            self.tracks[view] = None
            return
        b = d.ball
        du = dv = 0.0
        if prev is not None and index - prev.index == 1:
            du, dv = b.u - prev.u, b.v - prev.v
        self.tracks[view] = _Track(index, b.u, b.v, b.radius_px, du, dv)

    def _stage1(self, view: str, frame: Image, stats: dict[str, int]
                ) -> list[tuple[float, float, float, float]]:
        small = shrink(frame, self.downscale)
        x = stage1_input(small, self.backgrounds[view])[None]
        (out,) = self.ball.run(x)
        stats["stage1_views"] += 1
        return decode_stage1(out[0], self.downscale, self.conf, self.max_candidates,
                             small.shape[:2])

    def _stage2(self, frame: Image, jobs: Sequence[tuple[float, float, float]],
                stats: dict[str, int]) -> list[CropFinding]:
        """All of a view's windows ``(u, v, r)`` in one onnxruntime call."""
        crops, Ms = [], []
        for u, v, r in jobs:
            side = max(self.crop_scale * 2.0 * max(r, 2.0), 16.0)
            c, M = extract_crop(frame, u, v, side, self.crop_size)
            crops.append(c)
            Ms.append(M)
        (out,) = self.markers.run(stage2_input(crops))
        stats["stage2_crops"] += len(jobs)
        return [decode_stage2(out[k], Ms[k], self.crop_size, marker_conf=self.marker_conf)
                for k in range(len(jobs))]

    @staticmethod
    def _to_view(f: CropFinding) -> ViewDetection:
        assert f.ball is not None
        u, v, r, score = f.ball
        ball = BallDetection(u, v, max(r, 0.5), score)
        markers = []
        others = f.other_scores or (None,) * len(f.markers)
        for (kind, mu, mv, sc), other in zip(f.markers, others, strict=True):
            radial = math.hypot(mu - u, mv - v) / ball.radius_px
            if radial <= 1.05:
                markers.append(MarkerDetection(mu, mv, kind, sc, min(radial, 1.0), other))
        return ViewDetection(ball, tuple(markers))

    @staticmethod
    def _dedupe(views: list[ViewDetection]) -> list[ViewDetection]:
        """Two stage-1 candidates on one ball give one detection (the better)."""
        out: list[ViewDetection] = []
        for d in sorted(views, key=lambda d: -(d.ball.score if d.ball else 0.0)):
            assert d.ball is not None
            if all(math.hypot(d.ball.u - o.ball.u, d.ball.v - o.ball.v) > o.ball.radius_px
                   for o in out if o.ball is not None):
                out.append(d)
        return out


__all__ = ["LearnedDetector", "ViewBackground", "decode_stage1", "decode_stage2",
           "extract_crop", "stage1_input", "stage2_input"]
