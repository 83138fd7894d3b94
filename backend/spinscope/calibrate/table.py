"""Table corners found for you: a proposal of c0..c3 in both views, with a score.

Per view (:func:`find_table_outline`):

1. The white edge lines stand out in the *darkest* colour channel (white is
   bright in all three, a coloured table top or floor in at most two); a white
   top-hat keeps what is brighter than its surroundings and thinner than the
   structuring element.
2. The largest bright component is the table's border (joined to the centre
   line and the net's tape). Its outer contour, undistorted, is cut into four
   straight lines by sequential RANSAC; the net tape's ends and the clamps
   that interrupt the sides are outliers.
3. Each line is refined on sub-pixel edges: along its normal, the steepest
   fall from the white line to the outside, located by a parabola through the
   gradient; a line is fitted to them in undistorted coordinates (straight
   there) and adjacent lines are intersected.

Across the views (:func:`propose_corners`): every pairing of the two
quadrilaterals' corners and every labelling is triangulated and fitted onto
the 2.74 × 1.525 m table; the best fit that keeps the cameras above the table
names c0..c3 as the world frame needs them (c0 at the end nearer the cameras,
c1 along the long side, z up). The score says how far the best fit is from
the table and from the runner-up.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ..rig import (
    TABLE_LENGTH_M,
    TABLE_WIDTH_M,
    Camera,
    Rig,
    RigError,
    View,
    cameras_below,
    fit_corners,
    normalized_to_px,
    project,
    rays_world,
    undistort_px,
    with_world_from_left,
)

FloatArray = NDArray[np.float64]
VIEWS: tuple[View, View] = ("left", "right")

#: sub-pixel edge samples this far outward / inward of the contour (pixels)
EDGE_SEARCH_PX = 3.0
EDGE_INWARD_PX = 3.0
#: a white line narrower than this (pixels) is located by its peak, not its edge
NARROW_PX = 3.0
#: the white edge lines are 2 cm wide
LINE_WIDTH_M = 0.02
#: RANSAC inlier band for a table side (pixels, converted to normalised units)
LINE_TOL_PX = 2.0


class CornerProposalError(ValueError):
    """No table outline could be found; the message says why and what helps."""


@dataclass(frozen=True)
class Outline:
    """Four table corners found in one view (raw pixels, (4,2), going round the table)
    and how well each side's edge fitted a straight line (rms, pixels)."""

    corners_px: FloatArray
    side_rms_px: FloatArray
    side_points: NDArray[np.int64]


@dataclass(frozen=True)
class CornerProposal:
    """Proposed c0..c3 per view (raw pixels), the 3D fit behind them, and a score in 0–1."""

    left: FloatArray
    right: FloatArray
    rms_mm: float
    runner_up_mm: float
    scale: float
    score: float
    side_rms_px: dict[str, list[float]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"left": np.round(self.left, 2).tolist(), "right": np.round(self.right, 2).tolist(),
                "rms_mm": round(self.rms_mm, 2), "runner_up_mm": round(self.runner_up_mm, 2),
                "table_scale": round(self.scale, 5), "score": round(self.score, 3),
                "side_rms_px": self.side_rms_px, "notes": list(self.notes)}


# ---------------------------------------------------------------------------
# One view


def white_mask(image: NDArray[np.uint8], kernel_px: int = 41) -> NDArray[np.uint8]:
    """Thin bright-in-every-channel structures (the table's white lines), 0/1."""
    low = image.min(axis=2) if image.ndim == 3 else image
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kernel_px, kernel_px))
    hat = cv2.morphologyEx(low, cv2.MORPH_TOPHAT, k).astype(np.float32)
    hat = np.asarray(cv2.GaussianBlur(hat, (0, 0), 0.8), np.float32)
    top = float(np.percentile(hat, 99.7))
    # The far end's line is seen at a grazing angle, a pixel or so high: keep what
    # stands clear of the noise, not only what is as bright as the near lines.
    med = float(np.median(hat))
    noise = 1.4826 * float(np.median(np.abs(hat - med)))
    thr = max(0.10 * top, med + 8.0 * noise, 6.0)
    return (hat > thr).astype(np.uint8)


def _fit_line(xy: FloatArray) -> tuple[FloatArray, float]:
    """Total-least-squares line (a, b, c) with a²+b² = 1 through points (N,2)."""
    c0 = xy.mean(axis=0)
    d = xy - c0
    cov = d.T @ d
    _w, v = np.linalg.eigh(cov)
    n = v[:, 0]  # the normal: the direction of least spread
    return np.array([n[0], n[1], -n @ c0]), float(np.sqrt(np.mean((d @ n) ** 2)))


def _ransac_lines(xy: FloatArray, tol: float, count: int, rng: np.random.Generator,
                  min_points: int) -> list[NDArray[np.int64]]:
    """Indices of the inliers of up to ``count`` lines, strongest first."""
    remaining = np.arange(len(xy))
    found: list[NDArray[np.int64]] = []
    for _ in range(count):
        if len(remaining) < min_points:
            break
        pts = xy[remaining]
        best: NDArray[np.int64] = np.zeros(0, np.int64)
        for _ in range(400):
            i, j = rng.choice(len(pts), 2, replace=False)
            d = pts[j] - pts[i]
            nrm = np.hypot(*d)
            if nrm < 1e-9:
                continue
            n = np.array([-d[1], d[0]]) / nrm
            inl = np.flatnonzero(np.abs((pts - pts[i]) @ n) < tol)
            if len(inl) > len(best):
                best = inl
        if len(best) < min_points:
            break
        # Refit and take the inliers of the refined line.
        line, _ = _fit_line(pts[best])
        inl = np.flatnonzero(np.abs(pts @ line[:2] + line[2]) < tol)
        found.append(remaining[inl])
        remaining = np.delete(remaining, inl)
    return found


def _intersect(a: FloatArray, b: FloatArray) -> FloatArray | None:
    p = np.cross(a, b)
    if abs(p[2]) < 1e-12:
        return None
    return np.asarray(p[:2] / p[2])


def _subpixel_edges(low: NDArray[np.float32], px: FloatArray, outward: FloatArray,
                    widths: FloatArray | None = None) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Refine edge points: along ``outward`` (unit, per point), the table's outer edge.

    Where the white line is a few pixels wide, the edge is the steepest fall from
    white to the outside. Where it is narrower than :data:`NARROW_PX` (the far
    end's line, seen at a grazing angle, is a pixel or so high) the blur merges
    its two edges and the steepest fall sits inside the line: there the edge is
    the line's brightness peak plus half its width (``widths``, predicted from a
    first fit of the table).
    """
    # The contour is the outermost bright pixel: the edge lies within a pixel or
    # two of it, outward. Looking further inward would find the net's tape or the
    # inner edge of the white line.
    steps = np.arange(-EDGE_INWARD_PX, EDGE_SEARCH_PX + 0.01, 0.5)
    samp = px[:, None, :] + steps[None, :, None] * outward[:, None, :]
    vals = cv2.remap(low, samp[..., 0].astype(np.float32), samp[..., 1].astype(np.float32),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    rows = np.arange(len(px))

    def parabola(y: FloatArray, k: NDArray[np.int64]) -> tuple[FloatArray, NDArray[np.bool_]]:
        ok = (k > 0) & (k < y.shape[1] - 1)
        kk = np.clip(k, 1, y.shape[1] - 2)
        y0, y1, y2 = y[rows, kk - 1], y[rows, kk], y[rows, kk + 1]
        den = y0 - 2 * y1 + y2
        off = np.where(np.abs(den) > 1e-9, 0.5 * (y0 - y2) / np.where(den == 0, 1, den), 0.0)
        return steps[kk] + np.clip(off, -1, 1) * (steps[1] - steps[0]), ok

    def outermost_peak(y: FloatArray) -> NDArray[np.int64]:
        """Per row, the most outward local maximum at least half the row's highest:
        the table's own edge, not the net's tape or a line further in."""
        top = y.max(axis=1, keepdims=True)
        base = np.minimum(y[:, -1:], top)
        strong = (y - base) >= 0.5 * (top - base)
        local = np.zeros_like(strong)
        local[:, 1:-1] = (y[:, 1:-1] >= y[:, :-2]) & (y[:, 1:-1] >= y[:, 2:])
        cand = strong & local
        idx = np.where(cand, np.arange(y.shape[1])[None, :], -1).max(axis=1)
        return np.where(idx >= 0, idx, np.argmax(y, axis=1))

    grad = -np.gradient(vals, axis=1)  # white inside → dark outside: positive
    s_fall, ok_fall = parabola(grad, outermost_peak(grad))
    s = s_fall
    ok = ok_fall
    if widths is not None:
        narrow = widths < NARROW_PX
        if np.any(narrow):
            v64 = np.asarray(vals, np.float64)
            s_peak, ok_peak = parabola(v64, outermost_peak(v64))
            s = np.where(narrow, s_peak + 0.5 * widths, s_fall)
            ok = np.where(narrow, ok_peak, ok_fall)
    contrast = vals.max(axis=1) - vals.min(axis=1)
    ok = ok & (contrast > 4)
    return px + s[:, None] * outward, ok


def table_region(mask: NDArray[np.uint8], bridge_px: int = 25) -> NDArray[np.uint8]:
    """The table top with its border: the white lines closed over short gaps (the net
    posts' clamps) and everything they enclose filled, 0/1."""
    H, W = mask.shape
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (bridge_px, bridge_px))
    closed = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k)
    # Fill: what the image border cannot reach without crossing a line.
    flood = (1 - closed).astype(np.uint8)
    pad = np.ones((H + 2, W + 2), np.uint8)
    pad[1:-1, 1:-1] = flood
    cv2.floodFill(pad, None, (0, 0), 2)
    outside = pad[1:-1, 1:-1] == 2
    return (~outside).astype(np.uint8)


def find_table_outline(image: NDArray[np.uint8], camera: Camera, seed: int = 0,
                       line_width_px: Callable[[FloatArray, FloatArray], FloatArray] | None = None
                       ) -> Outline:
    """The table's four outer corners in one raw image (see the module's doc).

    ``line_width_px`` maps edge points (N,2) and their side's outward image normal
    to the white line's width there in pixels (from a first fit of the table);
    without it every line is taken to be wide enough to show both its edges.
    """
    return _refine_outline(camera, _rough_outline(image, camera, seed), line_width_px)


@dataclass(frozen=True)
class _Rough:
    """The first look at one view: the outline's contour (raw and undistorted
    points), the RANSAC lines (indices into them) and the four chosen, in order
    round the table, with their intersections (undistorted); ``low`` the image's
    darkest channel, lightly blurred, that the edges are measured on."""

    low: NDArray[np.float32]
    cont: FloatArray
    xy: FloatArray
    sides: list[NDArray[np.int64]]
    side_idx: list[int]
    quad: FloatArray


def _rough_outline(image: NDArray[np.uint8], camera: Camera, seed: int = 0) -> _Rough:
    if image.ndim != 3 or image.shape[2] != 3:
        raise CornerProposalError("a table frame must be a colour (BGR) image")
    H, W = image.shape[:2]
    mask = white_mask(image)
    if mask.sum() < 200:
        raise CornerProposalError("no white table lines found in the frame: is the table in "
                                  "view and lit?")
    # Bridge ever longer gaps in the border (net posts, a hand, a ball): a short
    # bridge may enclose only part of the table (the near half, closed by the net's
    # tape), so take the smallest bridge that encloses nearly the most.
    found: list[tuple[int, NDArray[np.uint8]]] = []
    # (closing and filling only where the lines are: the table is a part of the frame)
    ys, xs = np.nonzero(mask)
    y0, y1 = max(int(ys.min()) - 80, 0), min(int(ys.max()) + 81, H)
    x0, x1 = max(int(xs.min()) - 80, 0), min(int(xs.max()) + 81, W)
    for bridge in (15, 31, 51, 75):
        region = np.zeros_like(mask)
        region[y0:y1, x0:x1] = table_region(mask[y0:y1, x0:x1], bridge)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(region, connectivity=8)
        if n < 2:
            continue
        comp = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        area = int(stats[comp, cv2.CC_STAT_AREA])
        if area >= 0.02 * W * H and area > 4 * mask.sum():
            found.append((area, (labels == comp).astype(np.uint8)))
    blob = None
    if found:
        most = max(a for a, _ in found)
        blob = next(b for a, b in found if a >= 0.9 * most)
    if blob is None:
        raise CornerProposalError("no closed table border found: is the whole table in view, "
                                  "with its white edge lines?")
    contours, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cont = max(contours, key=len).reshape(-1, 2).astype(float)
    # Points at the image border are not table edges.
    inside = (cont[:, 0] > 1) & (cont[:, 0] < W - 2) & (cont[:, 1] > 1) & (cont[:, 1] < H - 2)
    cont = cont[inside]
    f = 0.5 * (camera.K[0, 0] + camera.K[1, 1])
    xy = undistort_px(camera, cont)
    rng = np.random.default_rng(seed)
    sides = _ransac_lines(xy, LINE_TOL_PX / f, 7, rng, min_points=max(15, len(xy) // 60))
    if len(sides) < 4:
        raise CornerProposalError(f"only {len(sides)} straight table edges found (need 4): "
                                  "the table may be cut off by the image or hidden")
    # Of the strongest lines, the four whose quadrilateral is most like the table
    # seen through this lens (a 2.74 × 1.525 m rectangle), then the longest.
    centroid = xy.mean(axis=0)
    best: tuple[float, list[int], FloatArray] | None = None
    tape_like = False
    side_lines = [_fit_line(xy[idx])[0] for idx in sides]
    reach = 1.5 * np.ptp(xy, axis=0)
    side_ang = [math.atan2(*(xy[idx].mean(axis=0) - centroid)[::-1]) for idx in sides]
    for combo in itertools.combinations(range(len(sides)), 4):
        lines = [side_lines[i] for i in combo]
        ang = [side_ang[i] for i in combo]
        order = list(np.argsort(ang))
        quad = []
        for a, b in zip(order, order[1:] + order[:1], strict=True):
            p = _intersect(lines[a], lines[b])
            if p is None:
                break
            quad.append(p)
        if len(quad) < 4:
            continue
        q = np.array(quad)
        if not _convex(q) or np.any(np.abs(q - centroid) > reach):
            continue  # (nearly parallel lines meet far outside the image)
        # A table edge ends at its corners; the net's tape runs on past both sides.
        past = False
        for j in range(4):
            pts = xy[sides[combo[order[j]]]]
            a_, b_ = q[j - 1], q[j]
            t = (pts - a_) @ (b_ - a_) / max(float((b_ - a_) @ (b_ - a_)), 1e-18)
            beyond = max(15, len(pts) // 20)
            if (t < -0.05).sum() >= beyond and (t > 1.05).sum() >= beyond:
                past = True
        if past:
            tape_like = True
            continue
        support = sum(len(sides[combo[i]]) for i in range(4)) / len(xy)
        cost = _rectangle_misfit_px(q, f) + 20.0 * (1.0 - support)
        if best is None or cost < best[0]:
            best = (cost, [combo[i] for i in order], q)
    if best is None:
        if tape_like:
            raise CornerProposalError(
                "the far end of the table is hidden: the only line found there runs on past "
                "both sides (the net's tape). The far edge is behind the net from this camera, "
                "or too dark to tell from its surroundings: raise the cameras until the far "
                "end shows above the net (`spinscope rig check` says how high) or light it, "
                "or click the corners yourself")
        raise CornerProposalError("the table's edges found do not close into a quadrilateral")
    _, side_idx, _q = best
    low = np.asarray(cv2.GaussianBlur(image.min(axis=2).astype(np.float32), (0, 0), 0.7),
                     np.float32)
    return _Rough(low, cont, xy, sides, side_idx, _q)


def _refine_outline(camera: Camera, rough: _Rough,
                    line_width_px: Callable[[FloatArray, FloatArray], FloatArray] | None
                    ) -> Outline:
    """Sub-pixel refinement of each side on the image, then the final lines."""
    low, cont, xy, sides, side_idx, _q = rough.low, rough.cont, rough.xy, rough.sides, \
        rough.side_idx, rough.quad
    f = 0.5 * (camera.K[0, 0] + camera.K[1, 1])
    refined, rms = [], []
    q_px = normalized_to_px(camera, _q)
    centre_px = q_px.mean(axis=0)
    first = [_fit_line(xy[sides[si]])[0] for si in side_idx]
    for k in range(len(side_idx)):
        # Every contour point near this side's first line, not just RANSAC's inliers.
        near = np.abs(xy @ first[k][:2] + first[k][2]) * f < 2 * LINE_TOL_PX
        a, b = _q[(k - 1) % 4], _q[k]  # this side runs between corners k-1 and k
        t = (xy - a) @ (b - a) / max(float((b - a) @ (b - a)), 1e-18)
        near &= (t > 0.03) & (t < 0.97)  # away from the corners' rounding
        pts_px = cont[near]
        if len(pts_px) < 10:
            raise CornerProposalError("a table edge is too short to measure")
        line_px, _ = _fit_line(pts_px)
        nrm = line_px[:2]
        if (pts_px.mean(axis=0) - centre_px) @ nrm < 0:
            nrm = -nrm
        widths = line_width_px(pts_px, nrm) if line_width_px is not None else None
        edge, ok = _subpixel_edges(low, pts_px, np.broadcast_to(nrm, pts_px.shape).copy(),
                                   widths)
        if ok.sum() < 10:
            raise CornerProposalError("a table edge has no contrast with its surroundings")
        e_xy = undistort_px(camera, edge[ok])
        line, _ = _fit_line(e_xy)
        for _ in range(2):  # trimming against stray points (clamps, the net's tape)
            d = np.abs(e_xy @ line[:2] + line[2]) * f
            keep = d < max(3 * np.median(d) + 0.2, 0.5)
            line, r = _fit_line(e_xy[keep])
        refined.append(line)
        rms.append(r * f)
    corners = []
    for k in range(4):
        p = _intersect(refined[k], refined[(k + 1) % 4])
        if p is None:
            raise CornerProposalError("two table edges are parallel in the image")
        corners.append(p)
    c_px = normalized_to_px(camera, np.array(corners))
    return Outline(c_px, np.array(rms), np.array([len(sides[i]) for i in side_idx]))


def _rectangle_misfit_px(q: FloatArray, f: float) -> float:
    """How far (pixels) a quadrilateral (undistorted, (4,2)) is from an image of the
    table's rectangle, over both ways round (which pair of sides is the long one)."""
    best = math.inf
    L, Wd = TABLE_LENGTH_M, TABLE_WIDTH_M
    for obj in (np.array([[0, 0, 0], [L, 0, 0], [L, Wd, 0], [0, Wd, 0]], float),
                np.array([[0, 0, 0], [Wd, 0, 0], [Wd, L, 0], [0, L, 0]], float)):
        for flip in (False, True):
            pts = q[::-1] if flip else q
            ok, rvec, tvec = cv2.solvePnP(obj, pts.reshape(-1, 1, 2), np.eye(3), None,
                                          flags=cv2.SOLVEPNP_IPPE)
            if not ok:
                continue
            proj, _ = cv2.projectPoints(obj, rvec, tvec, np.eye(3), None)
            err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - pts) ** 2, axis=1)))) * f
            best = min(best, err)
    return best


def _convex(q: FloatArray) -> bool:
    s = []
    for i in range(4):
        a, b = q[(i + 1) % 4] - q[i], q[(i + 2) % 4] - q[(i + 1) % 4]
        s.append(float(a[0] * b[1] - a[1] * b[0]))
    return bool(all(v > 0 for v in s) or all(v < 0 for v in s))


# ---------------------------------------------------------------------------
# Both views: pairing and naming


def _dihedral(n: int = 4) -> list[list[int]]:
    out = []
    for shift in range(n):
        base = [(i + shift) % n for i in range(n)]
        out.append(base)
        out.append([base[0], *base[1:][::-1]])
    return out


def name_corners(rig: Rig, left: FloatArray, right: FloatArray
                 ) -> tuple[FloatArray, FloatArray, float, float, float]:
    """Label two views' corner quadrilaterals c0..c3 from their 3D fit.

    Returns (left c0..c3, right c0..c3, rms mm, runner-up rms mm among the other
    pairings, triangulated scale).
    """
    fits = []
    cam_mid = 0.5 * (np.zeros(3) - rig.R.T @ rig.T)  # rig (left camera) frame
    for pl in _dihedral():
        for pr in _dihedral():
            try:
                fit = fit_corners(rig, left[pl], right[pr])
            except RigError:
                continue
            w = fit.world_from_left
            if cameras_below(rig, w) or not np.all(fit.corners_rig[:, 2] > 0):
                continue  # mirrored (cameras under the table) or behind them
            near = float(w.apply(cam_mid[None])[0, 0]) < TABLE_LENGTH_M / 2
            fits.append((fit.rms_mm, near, tuple(pl), tuple(pr), fit.scale))
    if not fits:
        raise CornerProposalError("the two views' outlines do not triangulate to a table in "
                                  "front of the cameras: is this the rig of these frames?")
    fits.sort(key=lambda f: (round(f[0], 6), not f[1]))
    best = fits[0]
    # the half-turn relabelling fits identically: take the one with c0 nearer the cameras
    twins = [f for f in fits if abs(f[0] - best[0]) < 1e-6 and f[1]]
    if twins:
        best = twins[0]
    # the runner-up: the best fit that pairs the views' corners differently

    def pairing(f: tuple[Any, ...]) -> tuple[int, ...]:
        inv_l = np.argsort(f[2])
        return tuple(np.asarray(f[3])[inv_l].tolist())

    runner = min((f[0] for f in fits if pairing(f) != pairing(best)), default=math.inf)
    return left[list(best[2])], right[list(best[3])], best[0], runner, best[4]


def _width_predictor(placed: Rig, view: View
                     ) -> Callable[[FloatArray, FloatArray], FloatArray]:
    """(edge pixels, the side's outward image normal) → the white line's width (px)
    across that side, from the placed table."""

    def width(px: FloatArray, outward: FloatArray) -> FloatArray:
        o, d = rays_world(placed, view, px)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[2] / d[:, 2]
        p = o + t[:, None] * d  # on the table plane
        a = project(placed, p, view)
        # The line runs along this side: of the table's four inward directions, the
        # one that moves across the side in the image, not along it.
        best = np.zeros(len(px))
        for inward in ([1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]):
            b = project(placed, p + LINE_WIDTH_M * np.asarray(inward), view)
            across = -(b - a) @ outward
            best = np.maximum(best, np.where(np.isfinite(across), across, 0.0))
        return np.where((t > 0) & (best > 0), best, np.inf)

    return width


def propose_corners(rig: Rig, left_image: NDArray[np.uint8], right_image: NDArray[np.uint8]
                    ) -> CornerProposal:
    """Propose c0..c3 in both raw frames (see the module's doc)."""
    for view, img in (("left", left_image), ("right", right_image)):
        if img.shape[1] != rig.image_size[0] or img.shape[0] != rig.image_size[1]:
            raise CornerProposalError(
                f"the {view} frame is {img.shape[1]}×{img.shape[0]} but the rig's cameras are "
                f"{rig.image_size[0]}×{rig.image_size[1]}")
    outlines: dict[View, Outline] = {}
    roughs: dict[View, _Rough] = {}
    for view, img in ((VIEWS[0], left_image), (VIEWS[1], right_image)):
        try:
            roughs[view] = _rough_outline(img, rig.camera(view))
            outlines[view] = _refine_outline(rig.camera(view), roughs[view], None)
        except CornerProposalError as exc:
            raise CornerProposalError(f"{view} frame: {exc}") from exc
    cl, cr, rms, runner, scale = name_corners(rig, outlines["left"].corners_px,
                                              outlines["right"].corners_px)
    # Second pass: with the table placed, the far lines' widths in pixels are known.
    try:
        placed = with_world_from_left(rig, fit_corners(rig, cl, cr).world_from_left)
        for v2 in VIEWS:
            outlines[v2] = _refine_outline(rig.camera(v2), roughs[v2],
                                           _width_predictor(placed, v2))
        cl, cr, rms, runner, scale = name_corners(rig, outlines["left"].corners_px,
                                                  outlines["right"].corners_px)
    except (CornerProposalError, RigError):
        pass  # keep the first pass
    notes = []
    # 0–1: a fit within a few mm, clearly ahead of any other pairing, clean edges
    edge = max(float(outlines[v].side_rms_px.max()) for v in ("left", "right"))
    score = math.exp(-rms / 15.0) * (1 - math.exp(-(runner / max(rms, 1.0)) / 3.0)) \
        * math.exp(-max(edge - 0.5, 0) / 2.0)
    if rms > 15:
        notes.append(f"the proposed corners fit the table only to {rms:.0f} mm: check them, "
                     "or the calibration")
    if edge > 1.5:
        notes.append(f"a table edge is ragged ({edge:.1f} px rms from a straight line): "
                     "something may cover it; check the corners next to it")
    return CornerProposal(cl, cr, rms, runner, scale, float(np.clip(score, 0, 1)),
                          {v: np.round(outlines[v].side_rms_px, 3).tolist()
                           for v in ("left", "right")}, notes)
