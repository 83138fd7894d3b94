"""The classical baseline detector: flicker-normalised background difference.

For each view a background is the per-pixel median of a few frames spread over
the recording, each first divided by its own per-channel mean so that
mains flicker (brightness *and* colour changing frame to frame) cancels. In a
frame, pixels that differ from the background by more than a few noise sigmas
form blobs (searched at half resolution, refined at full resolution with
hysteresis); round blobs of plausible size are ball candidates. Markers are dark
dips inside the ball disc against a morphological closing of the brightest
channel (works for orange and white balls).

It is the fallback and the baseline the learned detector is measured against;
candidate pairs are chosen by the stereo stage, not here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from .detection import (
    BallDetection,
    Image,
    MarkerDetection,
    MarkerKind,
    ViewDetection,
    register,
)

FloatImage = NDArray[np.float32]


@dataclass
class _ViewModel:
    background: FloatImage  # full resolution, flicker-normalised
    background_half: FloatImage
    sample_mean: NDArray[np.float64]  # (3,) mean of the samples (normalisation target)
    threshold: float  # DN


def _channel_means(img: Image) -> NDArray[np.float64]:
    small = img[::8, ::8]
    return np.asarray(small.reshape(-1, 3).mean(axis=0), dtype=float) + 1e-6


@register("classical")
class ClassicalDetector:
    """Background-difference ball finder with marker dips; no learned parts."""

    name = "classical"

    def __init__(self, min_radius_px: float = 3.0, max_radius_px: float = 80.0,
                 max_candidates: int = 4, marker_dip: float = 0.32):
        self.min_radius_px = min_radius_px
        self.max_radius_px = max_radius_px
        self.max_candidates = max_candidates
        self.marker_dip = marker_dip
        self.models: dict[str, _ViewModel] = {}

    # -- set-up --------------------------------------------------------------

    def prepare(self, sample_left: Sequence[Image], sample_right: Sequence[Image]) -> None:
        for view, samples in (("left", sample_left), ("right", sample_right)):
            if len(samples) < 3:
                raise ValueError("classical detector: needs ≥ 3 sample frames per view")
            means = np.array([_channel_means(s) for s in samples])
            target = means.mean(axis=0)
            norm = np.stack([s.astype(np.float32) * (target / m).astype(np.float32)
                             for s, m in zip(samples, means, strict=True)])
            bg = np.median(norm, axis=0).astype(np.float32)
            # Noise: robust spread of sample − background per channel (the
            # median ignores moving things), the worst channel counts.
            resid = np.abs(norm[:, ::4, ::4] - bg[::4, ::4]).reshape(-1, 3)
            sigma = float(np.max(np.median(resid, axis=0))) / 0.6745 + 0.3
            thr = float(np.clip(4.0 * sigma, 6.0, 40.0))
            half = cv2.resize(bg, (bg.shape[1] // 2, bg.shape[0] // 2),
                              interpolation=cv2.INTER_AREA)
            self.models[view] = _ViewModel(bg, np.asarray(half, np.float32), target, thr)

    # -- per frame -----------------------------------------------------------

    def detect(self, index: int, left: Image, right: Image
               ) -> tuple[ViewDetection, ViewDetection]:
        return self._detect_view("left", left), self._detect_view("right", right)

    def _normalise(self, model: _ViewModel, img: NDArray[np.uint8]) -> FloatImage:
        gain = (model.sample_mean / _channel_means(img)).astype(np.float32)
        return np.asarray(img.astype(np.float32) * gain, dtype=np.float32)

    def _detect_view(self, view: str, img: Image) -> ViewDetection:
        if view not in self.models:
            raise RuntimeError("classical detector: prepare() was not called")
        m = self.models[view]
        H, W = img.shape[:2]
        half = np.asarray(cv2.resize(img, (W // 2, H // 2), interpolation=cv2.INTER_AREA),
                          np.uint8)
        norm_half = self._normalise(m, half)
        diff = np.abs(norm_half - m.background_half).max(axis=-1)
        strong = (diff > 2.0 * m.threshold).astype(np.uint8)
        n, _labels, stats, _ = cv2.connectedComponentsWithStats(strong, connectivity=8)
        order = np.argsort(-stats[1:, cv2.CC_STAT_AREA])[: 4 * self.max_candidates] + 1
        cands: list[ViewDetection] = []
        gain = (m.sample_mean / _channel_means(img)).astype(np.float32)
        for k in order[:n]:
            x, y, w, h, area = stats[k]
            r_est = 0.5 * min(w, h) * 2  # full-res radius estimate
            if area < 2 or r_est > 2.5 * self.max_radius_px or max(w, h) * 2 < \
                    2 * self.min_radius_px:
                continue
            det = self._refine(m, img, gain, 2 * x, 2 * y, 2 * w, 2 * h)
            if det is not None:
                cands.append(det)
        cands.sort(key=lambda d: -(d.ball.score if d.ball else 0))
        cands = cands[: self.max_candidates]
        if not cands:
            return ViewDetection()
        best = cands[0]
        return ViewDetection(best.ball, best.markers, tuple(cands[1:]))

    def _refine(self, m: _ViewModel, img: Image, gain: NDArray[np.float32],
                x: int, y: int, w: int, h: int) -> ViewDetection | None:
        H, W = img.shape[:2]
        pad = max(6, int(0.5 * max(w, h)))
        x0, y0 = max(x - pad, 0), max(y - pad, 0)
        x1, y1 = min(x + w + pad, W), min(y + h + pad, H)
        roi = img[y0:y1, x0:x1].astype(np.float32) * gain
        bg = m.background[y0:y1, x0:x1]
        diff = np.abs(roi - bg).max(axis=-1)
        weak = (diff > m.threshold).astype(np.uint8)
        strong = diff > 2.0 * m.threshold
        n, labels, _stats, _ = cv2.connectedComponentsWithStats(weak, connectivity=8)
        if n < 2:
            return None
        # Hysteresis: the weak component holding the most strong pixels.
        counts = np.bincount(labels[strong], minlength=n)
        counts[0] = 0
        k = int(np.argmax(counts))
        if counts[k] == 0:
            return None
        mask = (labels == k).astype(np.uint8)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        cnts, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not cnts:
            return None
        cnt = max(cnts, key=cv2.contourArea)
        area = float(cv2.contourArea(cnt)) + 0.5 * len(cnt)
        if len(cnt) >= 6:
            (cx, cy), (a1, a2), _ang = cv2.fitEllipse(cnt)
            r_minor, r_major = 0.5 * min(a1, a2), 0.5 * max(a1, a2)
        else:
            (cx, cy), r_minor = cv2.minEnclosingCircle(cnt)
            r_major = r_minor
        if not (self.min_radius_px <= r_minor <= self.max_radius_px):
            return None
        # A motion-blurred ball is a stadium: area ≈ π r² + 2 r·(blur length).
        blur = 2 * max(r_major - r_minor, 0.0)
        expect = math.pi * r_minor**2 + 2 * r_minor * blur
        fill = min(area / max(expect, 1e-6), expect / max(area, 1e-6))
        elong = r_major / max(r_minor, 1e-6)
        if elong > 4.0 or fill < 0.6:
            return None
        # Ball colour: saturated (orange) or bright and neutral (white); not dark.
        inside = mask.astype(bool)
        pix = roi[inside]
        mx, mn = pix.max(axis=1), pix.min(axis=1)
        sat = float(np.mean((mx - mn) / (mx + 1.0)))
        bright = float(np.mean(mx)) / 255.0
        colour = max(sat, min(1.0, 1.5 * bright) * (1 - sat))
        score = float(np.clip(fill, 0, 1) * np.clip(colour * 1.6, 0, 1)
                      * (1.0 if elong < 3 else 0.6))
        ball = BallDetection(float(cx + x0), float(cy + y0), float(r_minor), score)
        markers = self._markers(roi, inside, cx, cy, r_minor, r_major, x0, y0,
                                noise_dn=m.threshold / 4.0)
        return ViewDetection(ball, markers)

    def _markers(self, roi: FloatImage, inside: NDArray[np.bool_], cx: float, cy: float,
                 r: float, r_major: float, x0: int, y0: int,
                 noise_dn: float = 2.0) -> tuple[MarkerDetection, ...]:
        if r < 3.0:
            return ()
        # Light smoothing so single noisy pixels on the ball's dark side are no dips.
        bright = cv2.GaussianBlur(np.ascontiguousarray(roi.max(axis=-1)), (0, 0), 0.7)
        ksz = int(max(5, round(0.9 * r))) | 1
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (ksz, ksz))
        # Fill the ball's own dark spots: closing of the brightest channel.
        filled = np.where(inside, bright, 0).astype(np.float32)
        closed = cv2.morphologyEx(filled, cv2.MORPH_CLOSE, kernel)
        dip = (closed - bright) / np.maximum(closed, 1.0)
        core = cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        # A dip must be deep relative to the ball and well above the noise.
        cand = (dip > self.marker_dip) & ((closed - bright) > 3.0 * noise_dn) & core
        min_area = max(2.0, 0.01 * math.pi * r * r)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(
            np.asarray(cand, np.uint8), connectivity=8)
        out = []
        for k in range(1, n):
            if stats[k, cv2.CC_STAT_AREA] < min_area:
                continue
            sel = labels == k
            wts = dip[sel]
            ys, xs = np.nonzero(sel)
            mu, mv = float((xs * wts).sum() / wts.sum()), float((ys * wts).sum() / wts.sum())
            radial = math.hypot(mu - cx, mv - cy) / max(r, 1e-6)
            if radial > 1.0:
                continue
            comp = sel.astype(np.uint8)
            cnts, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            hull_area = cv2.contourArea(cv2.convexHull(cnts[0])) if cnts else 0.0
            solidity = float(stats[k, cv2.CC_STAT_AREA]) / max(hull_area + 1.0, 1.0)
            kind: MarkerKind = "x" if solidity < 0.62 and stats[k, cv2.CC_STAT_AREA] > 12 \
                else "dot"
            score = float(np.clip(wts.mean() * 1.5, 0, 1) * (1.0 - 0.5 * radial))
            out.append(MarkerDetection(mu + x0, mv + y0, kind, score, radial))
        out.sort(key=lambda mk: -mk.score)
        return tuple(out[:2])
