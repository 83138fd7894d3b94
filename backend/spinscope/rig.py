"""Stereo rig geometry: ``rig.json`` I/O, projection, undistortion, triangulation.

Conventions (FORMATS.md): OpenCV camera frames (x right, y down, z forward), the
left camera is the rig frame, ``X_right = R @ X_left + T`` and
``X_world = world_from_left.R @ X_left + world_from_left.t``. Lengths in metres.

Everything here is a pure function of arrays and frozen dataclasses; file I/O is
limited to :func:`load_rig` and :func:`save_rig`.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

RIG_FORMAT = "spinscope-rig/1"
TABLE_LENGTH_M = 2.74
TABLE_WIDTH_M = 1.525
NET_HEIGHT_M = 0.1525
# c0..c3 of FORMATS.md, world frame.
TABLE_CORNERS_WORLD = np.array(
    [[0.0, 0.0, 0.0], [TABLE_LENGTH_M, 0.0, 0.0],
     [TABLE_LENGTH_M, TABLE_WIDTH_M, 0.0], [0.0, TABLE_WIDTH_M, 0.0]]
)
# Corners triangulated from careful clicks fit the table to a few mm at 3 m; a
# wrong order or a wrong image leaves tens of centimetres.
CORNER_RESIDUAL_LIMIT_MM = 40.0

View = Literal["left", "right"]
VIEWS: tuple[View, View] = ("left", "right")
FloatArray = NDArray[np.float64]


class RigError(ValueError):
    """A rig description that cannot be used; the message names the field."""


@dataclass(frozen=True)
class Pose:
    """Rigid transform ``X_to = R @ X_from + t`` (R (3,3) rotation, t (3,) metres)."""

    R: FloatArray
    t: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "R", np.asarray(self.R, dtype=float).reshape(3, 3))
        object.__setattr__(self, "t", np.asarray(self.t, dtype=float).reshape(3))

    def apply(self, points: ArrayLike) -> FloatArray:
        """Map points (N,3) or (3,) through the transform."""
        p = np.asarray(points, dtype=float)
        return p @ self.R.T + self.t

    def inverse(self) -> Pose:
        return Pose(self.R.T, -self.R.T @ self.t)

    def compose(self, other: Pose) -> Pose:
        """``self ∘ other``: first ``other``, then ``self``."""
        return Pose(self.R @ other.R, self.R @ other.t + self.t)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera with OpenCV's 5-term distortion ``(k1, k2, p1, p2, k3)``."""

    K: FloatArray
    dist: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", np.asarray(self.K, dtype=float).reshape(3, 3))
        object.__setattr__(self, "dist", np.asarray(self.dist, dtype=float).reshape(5))

    @property
    def focal_px(self) -> tuple[float, float]:
        return float(self.K[0, 0]), float(self.K[1, 1])


@dataclass(frozen=True)
class Rig:
    """A calibrated stereo pair placed in the table (world) frame.

    ``image_size`` is ``(width, height)`` in pixels. ``R``/``T`` are the stereo
    extrinsics (right from left). ``table_corners_px`` maps ``"left"``/``"right"``
    to (4,2) raw pixel clicks of c0..c3, or is None. ``extra`` keeps fields of the
    file this rig was read from that spinscope does not know, so a round trip
    loses nothing.
    """

    image_size: tuple[int, int]
    left: Camera
    right: Camera
    R: FloatArray
    T: FloatArray
    world_from_left: Pose
    ball_radius_m: float = 0.020
    table_corners_px: dict[str, FloatArray] | None = None
    world_from_left_given: bool = True
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "R", np.asarray(self.R, dtype=float).reshape(3, 3))
        object.__setattr__(self, "T", np.asarray(self.T, dtype=float).reshape(3))

    def camera(self, view: View) -> Camera:
        return self.left if view == "left" else self.right

    def cam_from_world(self, view: View) -> Pose:
        """Pose mapping world points into the named camera's frame."""
        left_from_world = self.world_from_left.inverse()
        if view == "left":
            return left_from_world
        return Pose(self.R, self.T).compose(left_from_world)

    def camera_center_world(self, view: View) -> FloatArray:
        return self.cam_from_world(view).inverse().t

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.T))


# ---------------------------------------------------------------------------
# Lens model


def distort_normalized(xy: ArrayLike, dist: ArrayLike) -> FloatArray:
    """Apply OpenCV's distortion to normalised image coordinates (N,2) -> (N,2)."""
    xy = np.asarray(xy, dtype=float)
    k1, k2, p1, p2, k3 = np.asarray(dist, dtype=float)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def _distortion_jacobian(xy: FloatArray, dist: FloatArray) -> FloatArray:
    k1, k2, p1, p2, k3 = dist
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
    j = np.empty((*xy.shape[:-1], 2, 2))
    j[..., 0, 0] = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
    j[..., 0, 1] = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
    j[..., 1, 0] = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
    j[..., 1, 1] = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
    return j


def undistort_px(camera: Camera, px: ArrayLike, iterations: int = 20) -> FloatArray:
    """Raw (distorted) pixels (N,2) -> undistorted normalised coordinates (N,2).

    Newton's method on the distortion model, started from the distorted point;
    converges to ~1e-12 in a handful of steps over the whole image of the
    reference lenses (OpenCV's default 5 fixed-point iterations leave ~0.1 px).
    """
    px = np.asarray(px, dtype=float)
    K = camera.K
    yd = (px[..., 1] - K[1, 2]) / K[1, 1]
    xd = (px[..., 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    target = np.stack([xd, yd], axis=-1)
    xy = target.copy()
    for _ in range(iterations):
        resid = distort_normalized(xy, camera.dist) - target
        if np.all(np.abs(resid) < 1e-13):
            break
        j = _distortion_jacobian(xy, camera.dist)
        det = j[..., 0, 0] * j[..., 1, 1] - j[..., 0, 1] * j[..., 1, 0]
        dx = (j[..., 1, 1] * resid[..., 0] - j[..., 0, 1] * resid[..., 1]) / det
        dy = (j[..., 0, 0] * resid[..., 1] - j[..., 1, 0] * resid[..., 0]) / det
        xy = xy - np.stack([dx, dy], axis=-1)
    return xy


def normalized_to_px(camera: Camera, xy_undistorted: ArrayLike) -> FloatArray:
    """Undistorted normalised coordinates (N,2) -> raw pixels (N,2)."""
    d = distort_normalized(xy_undistorted, camera.dist)
    K = camera.K
    u = K[0, 0] * d[..., 0] + K[0, 1] * d[..., 1] + K[0, 2]
    v = K[1, 1] * d[..., 1] + K[1, 2]
    return np.stack([u, v], axis=-1)


def project(rig: Rig, points_world: ArrayLike, view: View) -> FloatArray:
    """World points (N,3) -> raw (distorted) pixels (N,2) in ``view``.

    Points behind the camera come out as NaN.
    """
    p = np.atleast_2d(np.asarray(points_world, dtype=float))
    pc = rig.cam_from_world(view).apply(p)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = pc[:, :2] / z[:, None]
    xy[z <= 1e-9] = np.nan
    return normalized_to_px(rig.camera(view), xy)


def rays_world(rig: Rig, view: View, px: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Raw pixels (N,2) -> (camera centre (3,), unit ray directions (N,3)) in world."""
    xy = undistort_px(rig.camera(view), px)
    d_cam = np.concatenate([xy, np.ones((*xy.shape[:-1], 1))], axis=-1)
    world_from_cam = rig.cam_from_world(view).inverse()
    d = d_cam @ world_from_cam.R.T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return world_from_cam.t, d


# ---------------------------------------------------------------------------
# Triangulation


@dataclass(frozen=True)
class Triangulation:
    """Result of :func:`triangulate`.

    ``points_world`` (N,3) metres; ``error_left_px`` / ``error_right_px`` (N,)
    reprojection error in raw pixels of each view.
    """

    points_world: FloatArray
    error_left_px: FloatArray
    error_right_px: FloatArray

    @property
    def error_px(self) -> FloatArray:
        """Mean of the two views' reprojection errors, (N,)."""
        return 0.5 * (self.error_left_px + self.error_right_px)


def triangulate(rig: Rig, px_left: ArrayLike, px_right: ArrayLike) -> Triangulation:
    """Linear (DLT) triangulation of matched raw pixels (N,2), (N,2).

    Undistorts both views, solves the homogeneous 4×4 system of each point with an
    SVD (thesis §3.4.1) in the left camera frame, maps the points to the world and
    reprojects them into both raw images.
    """
    pl = np.atleast_2d(np.asarray(px_left, dtype=float))
    pr = np.atleast_2d(np.asarray(px_right, dtype=float))
    if pl.shape != pr.shape or pl.shape[-1] != 2:
        raise ValueError(f"triangulate: expected two (N,2) arrays, got {pl.shape} and {pr.shape}")
    xl = undistort_px(rig.left, pl)
    xr = undistort_px(rig.right, pr)
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([rig.R, rig.T[:, None]])
    A = np.empty((len(pl), 4, 4))
    A[:, 0] = xl[:, :1] * P1[2] - P1[0]
    A[:, 1] = xl[:, 1:] * P1[2] - P1[1]
    A[:, 2] = xr[:, :1] * P2[2] - P2[0]
    A[:, 3] = xr[:, 1:] * P2[2] - P2[1]
    # Row scaling keeps the SVD well conditioned for points far from the rig.
    A /= np.linalg.norm(A, axis=2, keepdims=True)
    _, _, vt = np.linalg.svd(A)
    h = vt[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        X_left = h[:, :3] / h[:, 3:4]
    X_world = rig.world_from_left.apply(X_left)
    err_l = np.linalg.norm(project(rig, X_world, "left") - pl, axis=1)
    err_r = np.linalg.norm(project(rig, X_world, "right") - pr, axis=1)
    return Triangulation(X_world, err_l, err_r)


# ---------------------------------------------------------------------------
# World frame from the table corners


def fit_rigid(src: ArrayLike, dst: ArrayLike) -> tuple[Pose, FloatArray]:
    """Least-squares rigid transform (Kabsch) with ``dst ≈ R @ src + t``.

    Returns the pose and the per-point residual distances (N,).
    """
    a = np.asarray(src, dtype=float)
    b = np.asarray(dst, dtype=float)
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    H = (a - ca).T @ (b - cb)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    pose = Pose(R, cb - R @ ca)
    return pose, np.linalg.norm(pose.apply(a) - b, axis=1)


@dataclass(frozen=True)
class CornerFit:
    """World frame from clicked corners: the pose, per-corner residual (mm), rms (mm),
    and the triangulated table's size relative to the real one (1.0 = right size;
    0.97 = the calibration's scale is 3 % short)."""

    world_from_left: Pose
    residual_mm: FloatArray
    rms_mm: float
    reprojection_px: FloatArray
    scale: float
    corners_rig: FloatArray  # (4,3) triangulated c0..c3, left-camera frame
    warnings: tuple[str, ...] = ()  # accepted, but a calibration error shows


def fit_corners(rig: Rig, corners_left_px: ArrayLike, corners_right_px: ArrayLike
                ) -> CornerFit:
    """Triangulate clicked c0..c3 and fit the rigid transform onto the table,
    without judging the fit (see :func:`world_from_corners`)."""
    cl = np.asarray(corners_left_px, dtype=float).reshape(-1, 2)
    cr = np.asarray(corners_right_px, dtype=float).reshape(-1, 2)
    if cl.shape != (4, 2) or cr.shape != (4, 2):
        raise RigError(
            f"table_corners_px: need 4 [u, v] clicks per view (c0..c3), "
            f"got {cl.shape[0]} left and {cr.shape[0]} right"
        )
    # Triangulate in the rig frame (identity world), then fit onto the table.
    rig_frame = _replace_world(rig, Pose(np.eye(3), np.zeros(3)))
    tri = triangulate(rig_frame, cl, cr)
    if not np.all(np.isfinite(tri.points_world)):
        raise RigError("table_corners_px: corners could not be triangulated (rays parallel)")
    pts = tri.points_world
    pose, resid = fit_rigid(pts, TABLE_CORNERS_WORLD)
    resid_mm = resid * 1000.0
    spread = pts - pts.mean(axis=0)
    true_spread = TABLE_CORNERS_WORLD - TABLE_CORNERS_WORLD.mean(axis=0)
    scale = float(np.sqrt((spread**2).sum() / (true_spread**2).sum()))
    return CornerFit(pose, resid_mm, float(np.sqrt(np.mean(resid_mm**2))),
                     np.maximum(tri.error_left_px, tri.error_right_px), scale, pts)


# A calibration error (focal lengths, principal points, R and T a little off)
# bends the triangulated table as a whole: its shape stays a rectangle to this
# share of the table's diagonal (rms, after the best scale), and its size
# within this share. On the reference rig, focal lengths 0.5 % and R 0.1° off
# leave up to 1.2 % of the diagonal (scale within 2.5 %), 2 % and 0.3° up to
# 4.2 % (scale within 7.5 %); a wrong click order or a swapped pair leaves
# 10-40 %, and is caught first by another order fitting better.
CALIBRATION_SHAPE_SHARE = 0.06
CALIBRATION_SCALE_SHARE = 0.08
# Another order that fits in under this share of the clicked order's residual
# is "clearly better": the clicks are in the wrong order.
BETTER_ORDER_SHARE = 0.5
TABLE_DIAGONAL_MM = 1000.0 * math.hypot(TABLE_LENGTH_M, TABLE_WIDTH_M)


def cameras_below(rig: Rig, pose: Pose) -> bool:
    return min(pose.apply(np.zeros(3))[2], pose.apply(-rig.R.T @ rig.T)[2]) <= 0


def shape_residual_mm(corners: FloatArray) -> float:
    """RMS distance (mm) of four triangulated corners (4,3) from the table
    rectangle after the best rigid fit *with* scale: what is left of the
    residual once a calibration's scale error is taken out."""
    a = np.asarray(corners, float) - np.mean(corners, axis=0)
    b = TABLE_CORNERS_WORLD - TABLE_CORNERS_WORLD.mean(axis=0)
    U, sv, Vt = np.linalg.svd(a.T @ b)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    scale = float(np.sum(sv * np.diag(D)) / np.sum(a * a))
    return 1000.0 * float(np.sqrt(np.mean(np.sum((scale * a @ R.T - b) ** 2, axis=1))))


def _orderings(cl: FloatArray, cr: FloatArray) -> list[tuple[str, FloatArray, FloatArray]]:
    """Other ways the clicks might have been meant: another order in both
    views, a pair swapped in one view, the views exchanged."""
    out: list[tuple[str, FloatArray, FloatArray]] = []
    for perm in itertools.permutations(range(4)):
        if perm != (0, 1, 2, 3):
            p = list(perm)
            # cl[p] puts click p[j] at corner j: click i was corner p⁻¹[i].
            clicked = [p.index(i) for i in range(4)]
            out.append((f"the clicks read as c{', c'.join(map(str, clicked))} (in the order "
                        f"clicked, in both views)", cl[p], cr[p]))
    for i, j in itertools.combinations(range(4), 2):
        p = [0, 1, 2, 3]
        p[i], p[j] = j, i
        out.append((f"c{i} and c{j} swapped in the left view", cl[p], cr))
        out.append((f"c{i} and c{j} swapped in the right view", cl, cr[p]))
    out.append(("the left and right views' clicks exchanged", cr, cl))
    return out


def world_from_corners(
    rig: Rig,
    corners_left_px: ArrayLike,
    corners_right_px: ArrayLike,
    limit_mm: float = CORNER_RESIDUAL_LIMIT_MM,
) -> CornerFit:
    """Triangulate clicked c0..c3 and fit the rigid transform onto the table.

    Within ``limit_mm`` (rms) the fit is returned as it is. Beyond it the
    clicks are judged: where another order, a pair swapped in one view or the
    views exchanged fits clearly better, or where the residual is beyond what a
    calibration error produces (the shape no rectangle, or the size more than
    5 % off), :class:`RigError` says which; where the clicked order is the
    best and a calibration error explains the residual, the fit is returned
    with a warning (``CornerFit.warnings``) giving the residual and the
    table's triangulated size.
    """
    fit = fit_corners(rig, corners_left_px, corners_right_px)
    pose, resid_mm, rms = fit.world_from_left, fit.residual_mm, fit.rms_mm
    # A mirrored order (c3, c2, c1, c0) fits as well but puts the table upside
    # down, with the cameras below it.
    shape_mm = shape_residual_mm(fit.corners_rig)
    if cameras_below(rig, pose) and (rms <= limit_mm or
                                      shape_mm <= CALIBRATION_SHAPE_SHARE * TABLE_DIAGONAL_MM):
        raise RigError(
            "table_corners_px: the clicked corners are mirrored (the fitted table has the "
            "cameras below it). Click c0..c3 in order going round the table: c0 (0,0), c1 "
            "along the long side, c2 diagonally opposite c0, c3 along the short side."
        )
    in_front = bool(np.all(fit.corners_rig[:, 2] > 0))
    if rms <= limit_mm and in_front:
        return fit
    how = ("Click c0..c3 in order — c0 (0,0), c1 along the long side, c2 diagonally opposite "
           "c0, c3 along the short side — and check that the left clicks are on the left image.")
    worst = int(np.argmax(resid_mm))
    said = (f"the clicked corners do not form the {TABLE_LENGTH_M} × {TABLE_WIDTH_M} m table "
            f"(rms residual {rms:.0f} mm, worst c{worst} {resid_mm[worst]:.0f} mm, limit "
            f"{limit_mm:.0f} mm)")
    cl = np.asarray(corners_left_px, float).reshape(-1, 2)
    cr = np.asarray(corners_right_px, float).reshape(-1, 2)
    better: tuple[float, str] | None = None
    for name, al, ar in _orderings(cl, cr):
        try:
            alt = fit_corners(rig, al, ar)
        except RigError:
            continue
        if cameras_below(rig, alt.world_from_left) or not np.all(alt.corners_rig[:, 2] > 0):
            continue
        if better is None or alt.rms_mm < better[0]:
            better = (alt.rms_mm, name)
    wrong = "the clicks are in the wrong order"
    if better is not None and better[0] < BETTER_ORDER_SHARE * rms:
        raise RigError(
            f"table_corners_px: {said}, but with {better[1]} they fit it to {better[0]:.0f} mm: "
            f"{'the clicks are on the wrong images' if 'exchanged' in better[1] else wrong}. {how}")
    size = (f"the corners triangulate to a {TABLE_LENGTH_M * fit.scale:.3f} × "
            f"{TABLE_WIDTH_M * fit.scale:.3f} m table, {100 * abs(fit.scale - 1):.1f} % "
            f"{'smaller' if fit.scale < 1 else 'larger'} than the real one")
    if not in_front or shape_mm > CALIBRATION_SHAPE_SHARE * TABLE_DIAGONAL_MM or \
            abs(fit.scale - 1.0) > CALIBRATION_SCALE_SHARE:
        raise RigError(
            f"table_corners_px: {said}, and no calibration error bends a table that far "
            f"({size}; its shape is {shape_mm:.0f} mm from a rectangle, a calibration error "
            f"leaves under {CALIBRATION_SHAPE_SHARE * TABLE_DIAGONAL_MM:.0f} mm and a size "
            f"within {100 * CALIBRATION_SCALE_SHARE:.0f} %): the clicks are not on the table's "
            f"corners, or the rig was calibrated for other cameras. {how}")
    warning = (f"table_corners_px: the clicked corners fit the {TABLE_LENGTH_M} × "
               f"{TABLE_WIDTH_M} m table only to {rms:.0f} mm rms (worst c{worst} "
               f"{resid_mm[worst]:.0f} mm; a careful click on a right rig: a few mm); {size}, "
               f"and its shape is {shape_mm:.0f} mm from a rectangle. The clicked order fits "
               f"best of all orders, so the calibration is off, not the clicks: the world "
               f"frame is fitted, but 3D positions and speeds carry the error — recalibrate "
               f"(spinscope calibrate)")
    return replace(fit, warnings=(warning,))


# Clicks good to a pixel size the table to ~0.1 % at 3 m; beyond this the
# calibration itself (focal lengths, baseline) is off.
TABLE_SCALE_LIMIT = 0.01


def rig_warnings(rig: Rig) -> list[str]:
    """What a rig's own table corners say about it, when it has them: the
    calibration's scale (the corners triangulate to a table of the wrong size)
    and, when ``world_from_left`` was given too, whether that frame still puts
    the clicked corners on the table (a camera knocked since). A calibration
    written with ``--force`` despite failing its checks says so first."""
    cal = rig.extra.get("calibration")
    forced = [f"rig.json: written with --force although its calibration failed the checks: {w}"
              for w in (cal.get("warnings") or [] if isinstance(cal, Mapping) else [])]
    return forced + table_warnings(rig)


def table_warnings(rig: Rig) -> list[str]:
    """What the table corners alone say about a rig (see :func:`rig_warnings`)."""
    if rig.table_corners_px is None:
        return []
    try:
        fit = fit_corners(rig, rig.table_corners_px["left"], rig.table_corners_px["right"])
        if fit.rms_mm > CORNER_RESIDUAL_LIMIT_MM:
            # Judged as when the world frame is fitted: a calibration error's
            # warning (the residual and the table's size), or why it is refused.
            return [f"rig.json: {w}" for w in world_from_corners(
                rig, rig.table_corners_px["left"], rig.table_corners_px["right"]).warnings]
    except RigError as exc:
        return [f"rig.json: {exc}"]
    if abs(fit.scale - 1.0) > TABLE_SCALE_LIMIT:
        # (a frame fitted to a table of the wrong size cannot fit it well either)
        return [
            f"rig.json: the table corners triangulate to a table "
            f"{100 * abs(fit.scale - 1):.1f} % {'smaller' if fit.scale < 1 else 'larger'} than "
            f"2.74 × 1.525 m, so the calibration's scale (focal lengths or baseline T) is off "
            f"by about that much, and with it 3D positions and speeds; recalibrate "
            f"(`spinscope calibrate`) or check the corner clicks"]
    out = []
    if rig.world_from_left_given:
        on_table = rig.world_from_left.apply(fit.corners_rig)
        rms = 1000 * float(np.sqrt(np.mean(np.sum((on_table - TABLE_CORNERS_WORLD) ** 2, 1))))
        if rms > CORNER_RESIDUAL_LIMIT_MM:
            out.append(
                f"rig.json: world_from_left puts the clicked table corners {rms:.0f} mm (rms) "
                f"from the table (limit {CORNER_RESIDUAL_LIMIT_MM:.0f} mm): a camera may have "
                f"moved since the rig was placed; set the corners again (`spinscope corners`)")
    return out


def _replace_world(rig: Rig, pose: Pose, given: bool = True) -> Rig:
    return Rig(
        image_size=rig.image_size, left=rig.left, right=rig.right, R=rig.R, T=rig.T,
        world_from_left=pose, ball_radius_m=rig.ball_radius_m,
        table_corners_px=rig.table_corners_px, world_from_left_given=given,
        extra=rig.extra,
    )


def with_world_from_left(rig: Rig, pose: Pose) -> Rig:
    """A copy of ``rig`` placed in the world by ``pose``."""
    return _replace_world(rig, pose)


# ---------------------------------------------------------------------------
# rig.json


def _field(obj: Mapping[str, Any], key: str, where: str) -> Any:
    if not isinstance(obj, Mapping):
        raise RigError(f"rig.json: {where or 'top level'} must be an object")
    if key not in obj:
        raise RigError(f"rig.json: missing key '{(where + '.') if where else ''}{key}'")
    return obj[key]


def _matrix(value: Any, name: str, shape: tuple[int, ...]) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise RigError(f"rig.json: {name} must be numbers, got {value!r}") from exc
    if arr.shape != shape:
        want = "×".join(map(str, shape))
        got = "×".join(map(str, arr.shape)) or "a scalar"
        raise RigError(f"rig.json: {name} must be {want}, got {got}")
    if not np.all(np.isfinite(arr)):
        raise RigError(f"rig.json: {name} contains a non-finite value ({arr.tolist()})")
    return arr


def _rotation(value: Any, name: str) -> FloatArray:
    R = _matrix(value, name, (3, 3))
    ortho = float(np.abs(R @ R.T - np.eye(3)).max())
    det = float(np.linalg.det(R))
    # Four-decimal matrices (as in FORMATS.md) are orthogonal to ~1e-4.
    if ortho > 2e-3 or abs(det - 1) > 2e-3:
        raise RigError(
            f"rig.json: {name} is not a rotation (|R Rᵀ − I| = {ortho:.2g}, det = {det:.4f})"
        )
    # Re-orthonormalise the rounded matrix so downstream maths is exact.
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def _camera(obj: Mapping[str, Any], view: str) -> Camera:
    cam = _field(obj, view, "")
    K = _matrix(_field(cam, "K", view), f"{view}.K", (3, 3))
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise RigError(f"rig.json: {view}.K focal lengths must be positive, got "
                       f"fx={K[0, 0]}, fy={K[1, 1]}")
    if not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise RigError(f"rig.json: {view}.K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    dist_raw = np.asarray(_field(cam, "dist", view), dtype=object).ravel()
    if dist_raw.size != 5:
        raise RigError(
            f"rig.json: {view}.dist must have 5 values (k1, k2, p1, p2, k3), got {dist_raw.size}"
        )
    dist = _matrix(list(dist_raw), f"{view}.dist", (5,))
    return Camera(K, dist)


def rig_from_dict(obj: Mapping[str, Any]) -> Rig:
    """Validate a parsed ``rig.json`` object and build a :class:`Rig`.

    Raises :class:`RigError` naming the offending field.
    """
    if not isinstance(obj, Mapping):
        raise RigError("rig.json: the file must hold a JSON object")
    fmt = obj.get("format")
    if fmt != RIG_FORMAT:
        raise RigError(f"rig.json: format must be '{RIG_FORMAT}', got {fmt!r}")
    size = _matrix(_field(obj, "image_size", ""), "image_size", (2,))
    if np.any(size <= 0) or np.any(size != np.round(size)):
        raise RigError(f"rig.json: image_size must be two positive integers, got {size.tolist()}")
    left, right = _camera(obj, "left"), _camera(obj, "right")
    R = _rotation(_field(obj, "R", ""), "R")
    T = _matrix(_field(obj, "T", ""), "T", (3,))
    if np.linalg.norm(T) < 1e-3:
        raise RigError(f"rig.json: T (baseline) is {np.linalg.norm(T):.2g} m; expected metres")
    ball = obj.get("ball", {"radius_m": 0.020})
    radius = float(_matrix(_field(ball, "radius_m", "ball"), "ball.radius_m", ()))
    if not 0.005 < radius < 0.1:
        raise RigError(f"rig.json: ball.radius_m must be in metres (0.005–0.1), got {radius}")

    corners: dict[str, FloatArray] | None = None
    if obj.get("table_corners_px") is not None:
        tc = obj["table_corners_px"]
        corners = {v: _matrix(_field(tc, v, "table_corners_px"), f"table_corners_px.{v}", (4, 2))
                   for v in VIEWS}
    known = {"format", "image_size", "left", "right", "R", "T", "world_from_left",
             "table_corners_px", "ball"}
    extra = {k: v for k, v in obj.items() if k not in known}
    rig = Rig(
        image_size=(int(size[0]), int(size[1])), left=left, right=right, R=R, T=T,
        world_from_left=Pose(np.eye(3), np.zeros(3)), ball_radius_m=radius,
        table_corners_px=corners, world_from_left_given=False, extra=extra,
    )
    wfl = obj.get("world_from_left")
    if wfl is not None:
        pose = Pose(_rotation(_field(wfl, "R", "world_from_left"), "world_from_left.R"),
                    _matrix(_field(wfl, "t", "world_from_left"), "world_from_left.t", (3,)))
        return _replace_world(rig, pose, given=True)
    if corners is None:
        raise RigError("rig.json: needs world_from_left or table_corners_px (or both)")
    fit = world_from_corners(rig, corners["left"], corners["right"])
    return _replace_world(rig, fit.world_from_left, given=False)


def rig_to_dict(rig: Rig) -> dict[str, Any]:
    """Serialise per FORMATS.md; ``world_from_left`` is always written."""

    def lst(a: FloatArray) -> list[Any]:
        out: list[Any] = np.round(a, 10).tolist()
        return out

    out: dict[str, Any] = {
        "format": RIG_FORMAT,
        "image_size": list(rig.image_size),
        "left": {"K": lst(rig.left.K), "dist": lst(rig.left.dist)},
        "right": {"K": lst(rig.right.K), "dist": lst(rig.right.dist)},
        "R": lst(rig.R),
        "T": lst(rig.T),
        "world_from_left": {"R": lst(rig.world_from_left.R), "t": lst(rig.world_from_left.t)},
    }
    if rig.table_corners_px is not None:
        out["table_corners_px"] = {v: lst(rig.table_corners_px[v]) for v in VIEWS}
    out["ball"] = {"radius_m": rig.ball_radius_m}
    out.update(rig.extra)
    return out


def load_rig(source: str | Path | Mapping[str, Any]) -> Rig:
    """Read and validate a ``rig.json`` path or an already-parsed object."""
    if isinstance(source, Mapping):
        return rig_from_dict(source)
    path = Path(source)
    try:
        text = path.read_text()
    except OSError as exc:
        raise RigError(f"rig.json: cannot read {path}: {exc.strerror}") from exc
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RigError(f"rig.json: {path} is not valid JSON ({exc})") from exc
    except RecursionError as exc:
        raise RigError(f"rig.json: {path} is nested too deeply to be a rig") from exc
    try:
        return rig_from_dict(obj)
    except RigError as exc:
        raise RigError(f"{exc} [{path}]") from None


def save_rig(rig: Rig, path: str | Path) -> None:
    Path(path).write_text(json.dumps(rig_to_dict(rig), indent=2) + "\n")


# ---------------------------------------------------------------------------
# The reference rig of FORMATS.md (intrinsics and stereo extrinsics only).

REFERENCE_LEFT = Camera(
    K=np.array([[1568.39, 0, 749.72], [0, 1572.81, 561.19], [0, 0, 1]]),
    dist=np.array([-0.3962, 0.2782, -0.0000, 0.0004, -0.1801]),
)
REFERENCE_RIGHT = Camera(
    K=np.array([[1559.41, 0, 736.03], [0, 1563.76, 585.86], [0, 0, 1]]),
    dist=np.array([-0.3963, 0.2640, 0.0004, -0.0005, -0.1624]),
)
REFERENCE_R = _rotation(
    [[0.9102, 0.0044, 0.4142], [-0.0008, 0.9996, -0.0088], [-0.4142, 0.0076, 0.9101]], "R"
)
REFERENCE_T = np.array([-0.7290923, 0.0032789, 0.1518171])
REFERENCE_IMAGE_SIZE = (1440, 1080)


def rotation_angle_deg(R: ArrayLike) -> float:
    """Angle of a rotation matrix in degrees."""
    c = (np.trace(np.asarray(R, dtype=float)) - 1) / 2
    return math.degrees(math.acos(float(np.clip(c, -1, 1))))
