"""Simulate one serve: flight, both cameras' frames, and the ground truth.

:func:`simulate_capture` writes a capture folder per FORMATS.md and its truth as
``<folder>.truth.json`` beside it (never inside, so nothing that analyses the
capture can read it). :func:`render_frames` yields the same frames in memory
for the service's simulated camera.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import math
import os
import threading
import zipfile
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from spinscope.capture import (
    CaptureMeta,
    RawStreamWriter,
    ServeInfo,
    frame_path,
    write_capture_json,
)
from spinscope.rig import (
    TABLE_CORNERS_WORLD,
    Camera,
    Rig,
    View,
    project,
    with_world_from_left,
    world_from_corners,
)

from . import machine
from .physics import Flight, FlightParams, simulate_flight
from .render import (
    Appearance,
    Background,
    RayTiles,
    Sensor,
    ball_patch,
    draw_person,
    flicker_gain,
    raw_format,
)
from .render import render_background as _render_background
from .scene import RigPlacement, place_rig

FloatArray = NDArray[np.float64]
TRUTH_FORMAT = "spinscope-truth/1"


@dataclass(frozen=True)
class CalibrationError:
    """How far the written ``rig.json`` is from the true cameras."""

    focal_rel: float = 0.0  # e.g. 0.005 = focal lengths 0.5 % off
    principal_px: float = 0.0  # principal point shifted by this many pixels
    rotation_deg: float = 0.0  # stereo rotation off by this angle
    click_px: float = 0.0  # noise of the clicked table corners


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a simulated serve (all knobs recorded in the truth)."""

    top: float = 8.0
    bottom: float = 2.0
    angle_deg: float = 0.0
    direction_deg: float = 0.0
    bounce_x: float = 0.7  # < 0: a long serve that never touches the table
    spin_scale: float = 1.0
    fps: float = 226.0
    frames: int = 500
    t_launch: float = 0.12
    seed: int = 0
    trigger_skew_s: float = 0.0  # right camera exposes this much later
    placement: RigPlacement = field(default_factory=RigPlacement)
    flight: FlightParams = field(default_factory=FlightParams)
    appearance: Appearance = field(default_factory=Appearance)
    calibration_error: CalibrationError = field(default_factory=CalibrationError)
    player: str = ""
    note: str = ""
    # "spinscope" (this package's renderer) or "cycles" (Blender's path tracer,
    # spinscope.sim.cycles); ``hall_seed`` picks the Cycles hall (default: seed).
    renderer: str = "spinscope"
    hall_seed: int | None = None


@dataclass(frozen=True)
class SimResult:
    capture_dir: Path
    truth_path: Path
    truth: dict[str, Any]


def _seeds(seed: int) -> dict[str, int]:
    ss = np.random.SeedSequence(seed)
    names = ["machine", "orientation", "flicker", "left", "right", "calib"]
    return {n: int(s.generate_state(1)[0]) for n, s in zip(names, ss.spawn(len(names)),
                                                          strict=True)}


def plan_flight(config: SimConfig, rig_true: Rig) -> tuple[machine.Launch, Flight, Rotation]:
    """Solve the launch and integrate the flight (deterministic for a seed)."""
    seeds = _seeds(config.seed)
    params = replace(config.flight, radius_m=rig_true.ball_radius_m)
    launch = machine.launch(config.top, config.bottom, config.angle_deg, params,
                            direction_deg=config.direction_deg, bounce_x=config.bounce_x,
                            rng=np.random.default_rng(seeds["machine"]),
                            spin_scale=config.spin_scale)
    rot0 = Rotation.random(random_state=seeds["orientation"])
    flight = simulate_flight(launch.position, launch.velocity, launch.omega_rad_s, params,
                             rot0=rot0, t_max=3.0)
    return launch, flight, rot0


def written_rig(rig_true: Rig, err: CalibrationError, seed: int) -> Rig:
    """The ``rig.json`` a user would have: calibration error and clicked corners applied."""
    rng = np.random.default_rng(seed)
    corners = {v: project(rig_true, TABLE_CORNERS_WORLD, v) for v in ("left", "right")}
    if err == CalibrationError():
        return Rig(image_size=rig_true.image_size, left=rig_true.left, right=rig_true.right,
                   R=rig_true.R, T=rig_true.T, world_from_left=rig_true.world_from_left,
                   ball_radius_m=rig_true.ball_radius_m, table_corners_px=corners)

    def cam(c: Camera) -> Camera:
        K = c.K.copy()
        K[0, 0] *= 1 + err.focal_rel * rng.choice([-1, 1])
        K[1, 1] *= 1 + err.focal_rel * rng.choice([-1, 1])
        ang = rng.uniform(0, 2 * math.pi)
        K[0, 2] += err.principal_px * math.cos(ang)
        K[1, 2] += err.principal_px * math.sin(ang)
        return Camera(K, c.dist)

    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    dR = Rotation.from_rotvec(axis * math.radians(err.rotation_deg)).as_matrix()
    clicks = {v: c + rng.normal(scale=err.click_px, size=c.shape) if err.click_px else c
              for v, c in corners.items()}
    rig = Rig(image_size=rig_true.image_size, left=cam(rig_true.left), right=cam(rig_true.right),
              R=dR @ rig_true.R, T=rig_true.T, world_from_left=rig_true.world_from_left,
              ball_radius_m=rig_true.ball_radius_m, table_corners_px=clicks)
    # As the rig set-up does: the world frame comes from the clicked corners.
    fit = world_from_corners(rig, clicks["left"], clicks["right"], limit_mm=1e9)
    return with_world_from_left(rig, fit.world_from_left)


class ViewRenderer:
    """Renders one camera's frames of one serve (one per process when writing)."""

    def __init__(self, config: SimConfig, rig_true: Rig, view: View, flight: Flight):
        self.config = config
        self.rig = rig_true
        self.view = view
        self.flight = flight
        seeds = _seeds(config.seed)
        self.background: Background = _background(rig_true, view, config.appearance)
        self.rays = _rays(rig_true, view)
        self.sensor = Sensor(config.appearance, np.random.default_rng(seeds[view]))
        self.flicker_phase = float(np.random.default_rng(seeds["flicker"]).uniform(0, 2 * math.pi))
        self.skew = config.trigger_skew_s if view == "right" else 0.0

    def frame(self, i: int, raw: bool = False) -> NDArray[np.uint8]:
        """Frame ``i`` as BGR, or with ``raw`` as the camera sends it
        (:func:`raw_pixel_format`)."""
        c = self.config
        t_mid = i / c.fps + self.skew
        rad = self.background.radiance
        if c.appearance.distractor:
            rad = rad.copy()
            draw_person(rad, self.background.depth_m, self.rig, self.view, t_mid)
        ft = t_mid - c.t_launch
        ball = None  # the ball's window, over the hall (which is not copied for it)
        if -c.appearance.exposure_s < ft < self.flight.t_end + c.appearance.exposure_s:
            ball = ball_patch(rad, self.rig, self.view, self.flight, c.t_launch, t_mid,
                              c.appearance, rays=self.rays)
        return self.sensor.record(rad, flicker_gain(t_mid, c.appearance, self.flicker_phase),
                                  ball, raw=raw)

    def close(self) -> None:
        """Nothing to release (the Cycles renderer stops its worker process here)."""


RENDERERS = ("spinscope", "cycles")


def view_renderer(config: SimConfig, rig_true: Rig, view: View, flight: Flight,
                  threads: int | None = None) -> Any:
    """The renderer of one camera's frames that ``config.renderer`` names."""
    if config.renderer == "cycles":
        from .cycles import CyclesViewRenderer

        return CyclesViewRenderer(config, rig_true, view, flight, threads=threads)
    if config.renderer != "spinscope":
        raise ValueError(f"simulate: renderer must be one of {', '.join(RENDERERS)}, "
                         f"got {config.renderer!r}")
    return ViewRenderer(config, rig_true, view, flight)


_BG_CACHE: dict[tuple[Any, ...], Background] = {}


def _camera_key(rig: Rig, view: View) -> tuple[Any, ...]:
    return (view, rig.image_size, rig.world_from_left.R.tobytes(), rig.world_from_left.t.tobytes(),
            rig.camera(view).K.tobytes(), rig.camera(view).dist.tobytes(), rig.R.tobytes(),
            rig.T.tobytes())


_RAYS_CACHE: dict[tuple[Any, ...], RayTiles] = {}


def _rays(rig: Rig, view: View) -> RayTiles:
    """The camera's kept ball-window rays: a process renders serve after
    serve from the same cameras."""
    key = _camera_key(rig, view)
    if key not in _RAYS_CACHE:
        if len(_RAYS_CACHE) > 4:
            _RAYS_CACHE.clear()
        _RAYS_CACHE[key] = RayTiles(rig, view)
    return _RAYS_CACHE[key]


_BG_LOCK = threading.Lock()
_BG_MAKING: dict[tuple[Any, ...], threading.Lock] = {}
HALL_CACHE_ENV = "SPINSCOPE_HALL_CACHE"
HALLS_KEPT_ON_DISK = 8  # a look's two halls are 50 MB


def hall_cache_dir() -> Path | None:
    """Where made halls are kept between processes: ``$SPINSCOPE_HALL_CACHE``
    (``off``: nowhere), else ``$XDG_CACHE_HOME/spinscope/halls`` or
    ``~/.cache/spinscope/halls``."""
    env = os.environ.get(HALL_CACHE_ENV, "").strip()
    if env.lower() == "off":
        return None
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "spinscope" / "halls"


@functools.cache
def _hall_code_version() -> str:
    """What a kept hall was made by: the code that ray-traces it (this
    package's render and scene, the rig's lens model) and the libraries
    whose arithmetic it uses. Any change makes a new hall."""
    import spinscope.rig as rig_module

    from . import render as render_module
    from . import scene as scene_module

    h = hashlib.sha256()
    for mod in (render_module, scene_module, rig_module):
        h.update(Path(str(mod.__file__)).read_bytes())
    h.update(f"{np.__version__} {cv2.__version__}".encode())
    return h.hexdigest()[:16]


def _hall_file(key: tuple[Any, ...]) -> Path | None:
    folder = hall_cache_dir()
    if folder is None:
        return None
    digest = hashlib.sha256(repr((_hall_code_version(), key)).encode()).hexdigest()[:32]
    return folder / f"hall-{digest}.npz"


def _load_hall(path: Path, shape: tuple[int, int]) -> Background | None:
    """A kept hall, or None where it is missing, unreadable or not this
    camera's size (then it is made again)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            rad, depth = np.asarray(z["radiance"]), np.asarray(z["depth_m"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    H, W = shape
    if rad.shape != (H, W, 3) or depth.shape != (H, W) or rad.dtype != np.float32 \
            or depth.dtype != np.float32:
        return None
    with contextlib.suppress(OSError):
        os.utime(path)  # kept the longest: the halls in use
    return Background(rad, depth)


def _keep_hall(path: Path, bg: Background) -> None:
    """Write the hall for the next process (whole or not at all), and keep
    only the most recently used few. A full or read-only disk only costs the
    next process the ray-tracing."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            np.savez(fh, radiance=bg.radiance, depth_m=bg.depth_m)
        tmp.replace(path)
        kept = sorted(path.parent.glob("hall-*.npz"), key=lambda q: q.stat().st_mtime,
                      reverse=True)
        for old in kept[HALLS_KEPT_ON_DISK:]:
            old.unlink(missing_ok=True)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)


def _hall_key(rig: Rig, view: View, appearance: Appearance) -> tuple[Any, ...]:
    """What a hall depends on: the camera, and every field of the look that
    render_background reads (and no other)."""
    a = appearance
    return (*_camera_key(rig, view), a.orange_object, a.brightness, tuple(a.table_bgr),
            a.light_falloff, a.light_spot, tuple(a.light_spot_xy), a.net_posts)


def _background(rig: Rig, view: View, appearance: Appearance) -> Background:
    """The camera's hall in this look, ray-traced once (about 5 s at
    1440×1080) and kept: in this process, and on disk for the next ones
    (:func:`hall_cache_dir`, keyed by the camera, the look and the code that
    made it; read back in ~0.1 s). Made once even when asked for at once
    from two threads (a worker's warm-up and its first serve): the second
    waits for the first's."""
    key = _hall_key(rig, view, appearance)
    with _BG_LOCK:
        bg = _BG_CACHE.get(key)
        if bg is not None:
            return bg
        making = _BG_MAKING.setdefault(key, threading.Lock())
    with making:
        with _BG_LOCK:
            bg = _BG_CACHE.get(key)
        if bg is None:
            path = _hall_file(key)
            bg = _load_hall(path, (rig.image_size[1], rig.image_size[0])) if path else None
            if bg is None:
                bg = _render_background(rig, view, appearance)
                if path is not None:
                    _keep_hall(path, bg)
            for arr in (bg.radiance, bg.depth_m):  # shared by every frame: drawn over, never into
                arr.flags.writeable = False
            with _BG_LOCK:
                if len(_BG_CACHE) > 8:
                    _BG_CACHE.clear()
                    _BG_MAKING.clear()
                _BG_CACHE[key] = bg
    return bg


def prepare(config: SimConfig | None = None, rig: Rig | None = None) -> None:
    """Make ready what a process's first serve would otherwise wait for: both
    cameras' halls (``config``'s look; default: the reference hall), and the
    renderer's compiled steps, by rendering one frame of each view with the
    ball in it, the two views in two threads. The ball's rays of that frame
    are kept too."""
    config = config or SimConfig(frames=1)
    rig_true = true_rig(config, rig)
    _launch, flight, _ = plan_flight(config, rig_true)
    i = int((config.t_launch + 0.4 * flight.t_end) * config.fps)
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="prepare") as threads:
        list(threads.map(lambda v: ViewRenderer(config, rig_true, v, flight).frame(i),
                         ("left", "right")))


def true_rig(config: SimConfig, rig: Rig | None = None) -> Rig:
    return rig if rig is not None else place_rig(config.placement)


def build_truth(config: SimConfig, rig_true: Rig, launch: machine.Launch,
                flight: Flight, capture_name: str) -> dict[str, Any]:
    """The truth file's content (FORMATS.md ``spinscope-truth/1`` plus our metadata)."""
    r = rig_true.ball_radius_m
    W, H = rig_true.image_size
    n = config.frames
    t_end = flight.t_end
    frames = []
    phases: list[int] = []
    for i in range(n):
        entry: dict[str, Any] = {"frame": i, "t": round(i / config.fps, 9)}
        px: dict[str, Any] = {}
        in_view: dict[str, bool] = {}
        dot_vis: dict[str, bool] = {}
        x_vis: dict[str, bool] = {}
        for view in ("left", "right"):
            t_mid = i / config.fps + (config.trigger_skew_s if view == "right" else 0.0)
            ft = t_mid - config.t_launch
            p, _v, w_now, rot = flight.state(min(max(ft, 0.0), t_end))
            dot = rot.apply([0.0, 0.0, 1.0])
            if view == "left":
                entry["xyz"] = np.round(p, 6).tolist()
                entry["dot"] = np.round(dot, 6).tolist()
                # Beyond FORMATS.md: the spin at this instant (it decays in flight).
                entry["omega_rad_s"] = np.round(w_now, 4).tolist()
                phases.append(flight.segment_at(ft) if 0 <= ft <= t_end else -1)
            uv = project(rig_true, p, view)[0]
            c = rig_true.camera_center_world(view)
            inside = bool(np.all(np.isfinite(uv)) and 0 <= uv[0] < W and 0 <= uv[1] < H)
            flying = 0.0 <= ft <= t_end
            in_view[view] = inside and flying
            px[view] = np.round(uv, 3).tolist() if np.all(np.isfinite(uv)) else None
            dot_vis[view] = bool(in_view[view] and np.dot(c - (p + r * dot), dot) > 0)
            x_vis[view] = bool(in_view[view] and np.dot(c - (p - r * dot), -dot) > 0)
        entry.update(px=px, in_view=in_view, dot_visible=dot_vis, x_visible=x_vis)
        frames.append(entry)

    bounce = None
    segments = []
    seg_frames: dict[int, list[int]] = {}
    for i, ph in enumerate(phases):
        if ph >= 0:
            seg_frames.setdefault(ph, []).append(i)
    bounces = flight.bounces
    if bounces:
        tb, pb = bounces[0]
        bounce = {"frame": round((tb + config.t_launch) * config.fps),
                  "t": round(tb + config.t_launch, 9), "xyz": np.round(pb, 6).tolist()}
    for k, name in enumerate(["pre_bounce", "post_bounce"]):
        if k >= len(flight.segments) or (k == 1 and not bounces):
            break
        idx = [i for i in seg_frames.get(k, []) if bounce is None or
               (i < bounce["frame"] if k == 0 else i > bounce["frame"])]
        if not idx:
            continue
        omegas = np.array([flight.state(i / config.fps - config.t_launch)[2] for i in idx])
        w = omegas.mean(axis=0)
        rate = float(np.linalg.norm(w))
        segments.append({
            "phase": name, "frames": [idx[0], idx[-1]],
            "omega_rad_s": np.round(w, 6).tolist(),
            "spin_rps": round(rate / (2 * math.pi), 6),
            "axis": np.round(w / rate, 6).tolist() if rate > 0 else None,
            "omega_start_rad_s": np.round(flight.segments[k].omega0_rad_s, 6).tolist(),
        })
    app = asdict(config.appearance)
    return {
        "format": TRUTH_FORMAT,
        "capture": capture_name,
        "fps": config.fps,
        "ball_radius_m": r,
        "serve": {"top": config.top, "bottom": config.bottom, "angle_deg": config.angle_deg},
        "world_from_left": {"R": np.round(rig_true.world_from_left.R, 10).tolist(),
                            "t": np.round(rig_true.world_from_left.t, 10).tolist()},
        "frames": frames,
        "bounce": bounce,
        "segments": segments,
        # Beyond FORMATS.md: every knob, so a benchmark can say what it varied.
        "realism": {
            "appearance": app,
            "trigger_skew_s": config.trigger_skew_s,
            "calibration_error": asdict(config.calibration_error),
            "placement": asdict(config.placement),
            "seed": config.seed,
            "t_launch_s": config.t_launch,
            "spin_scale": config.spin_scale,
            "renderer": config.renderer,
            **({"cycles": _cycles_look(config)} if config.renderer == "cycles" else {}),
        },
        "flight": {**asdict(flight.params),
                   "ended_by": [s.ended_by for s in flight.segments]},
        "launch": {"position": launch.position.tolist(), "velocity": launch.velocity.tolist(),
                   "omega_rad_s": launch.omega_rad_s.tolist(),
                   "elevation_deg": launch.elevation_deg, "bounce_x": launch.target_bounce_x},
        "true_rig_differs_from_file": config.calibration_error != CalibrationError(),
    }


def _cycles_look(config: SimConfig) -> dict[str, Any]:
    from .cycles import ball_look, camera_look, hall_look

    hall = config.hall_seed if config.hall_seed is not None else config.seed
    return {"hall": hall_look(hall, config.appearance),
            "ball": ball_look(config.seed, config.appearance),
            "camera": asdict(camera_look(config.seed))}


def _apparent_radius(rig: Rig, view: View, p: np.ndarray, r: float) -> float:
    c = rig.camera_center_world(view)
    ray = (p - c) / np.linalg.norm(p - c)
    e = np.cross(ray, [0.0, 0.0, 1.0])
    e /= np.linalg.norm(e)
    uv = project(rig, np.stack([p, p + r * e, p - r * e]), view)
    return float(0.5 * (np.linalg.norm(uv[1] - uv[0]) + np.linalg.norm(uv[2] - uv[0])))


def image_truth(config: SimConfig, rig: Rig, flight: Flight, view: View, i: int
                 ) -> dict[str, Any] | None:
    """Where the ball and its markers are in frame ``i`` of ``view`` (raw pixels,
    mid-exposure), or None when the ball is not in view.

    ``u, v`` the projected centre, ``r`` the apparent radius; ``dot`` and ``x``
    are ``(u, v, cos)`` with ``cos`` the cosine between the marker's surface
    normal and the direction to the camera (> 0: it faces the camera).
    """
    ft = i / config.fps - config.t_launch
    if not 0.0 <= ft <= flight.t_end:
        return None
    W, H = rig.image_size
    p, _v, _w, rot = flight.state(ft)
    r = rig.ball_radius_m
    uv = project(rig, p, view)[0]
    if not (np.all(np.isfinite(uv)) and 0 <= uv[0] < W and 0 <= uv[1] < H):
        return None
    c = rig.camera_center_world(view)
    dot = rot.apply([0.0, 0.0, 1.0])
    out: dict[str, Any] = {"u": float(uv[0]), "v": float(uv[1]),
                           "r": _apparent_radius(rig, view, p, r)}
    for name, n in (("dot", dot), ("x", -dot)):
        s = p + r * n
        to_cam = (c - s) / np.linalg.norm(c - s)
        cos = float(np.dot(to_cam, n))
        m = project(rig, s, view)[0]
        out[name] = (float(m[0]), float(m[1]), cos)
    return out


def png_params(level: int = 1) -> list[int]:
    """Fast PNG settings for noisy frames: SUB filter + Huffman (≈ 40 ms, 2 MB a frame)."""
    return [cv2.IMWRITE_PNG_COMPRESSION, level, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB,
            cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]


FRAME_FORMATS = ("png", "npy")


def rendered_count(out_dir: str | Path, view: View) -> int:
    """How many frames of ``view`` the renderer has written so far: PNG files,
    or the whole frames a raw stream being written holds (its ``.part``
    file's size past the header: no counter file beside it, whose every
    replacement waited on the file system)."""
    out = Path(out_dir)
    part = out / f"{view}.npy.part"
    raw = out / f"{view}.npy"
    for path in (part, raw):
        try:
            with open(path, "rb") as fh:
                np.lib.format.read_magic(fh)
                shape, _fortran, dtype = np.lib.format.read_array_header_1_0(fh)
                start = fh.tell()
                size = os.fstat(fh.fileno()).st_size
        except (OSError, ValueError):
            continue
        per = int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize
        if not shape or per <= 0:
            return 0
        return int(min(shape[0], max(0, size - start) // per))
    folder = out / view
    return sum(1 for _ in folder.glob("*.png")) if folder.is_dir() else 0


def _write_view(config: SimConfig, rig_true: Rig, view: View, flight: Flight, out_dir: str,
                png_level: int, frames_as: str = "png", threads: int | None = None) -> int:
    renderer = view_renderer(config, rig_true, view, flight, threads=threads)
    try:
        return _write_frames(renderer, config, rig_true, view, out_dir, png_level, frames_as)
    finally:
        renderer.close()


def _write_frames(renderer: Any, config: SimConfig, rig_true: Rig, view: View, out_dir: str,
                  png_level: int, frames_as: str) -> int:
    if frames_as == "npy":
        W, H = rig_true.image_size
        # The camera's own pixels: a Bayer camera's mosaic is a third of the
        # bytes to make noisy and to write, and reads back as the same frame.
        mosaic = raw_pixel_format(config) != "BGR8"
        shape = (H, W) if mosaic else (H, W, 3)
        with RawStreamWriter(Path(out_dir) / f"{view}.npy", config.frames, shape) as stream:
            for i in range(config.frames):  # rendered_count reads the progress off its size
                stream.write(renderer.frame(i, raw=True) if mosaic else renderer.frame(i))
        return config.frames
    (Path(out_dir) / view).mkdir(parents=True, exist_ok=True)
    for i in range(config.frames):
        img = renderer.frame(i)
        ok = cv2.imwrite(str(frame_path(out_dir, view, i)), img, png_params(png_level))
        if not ok:
            raise OSError(f"cannot write {frame_path(out_dir, view, i)}")
    return config.frames


def raw_pixel_format(config: SimConfig) -> str:
    """capture.json's ``pixel_format`` for ``config``'s raw streams: the
    mosaic a Bayer camera sends (``BayerBG8``) where the look has one and no
    JPEG stage after it, and the spinscope renderer draws it; BGR8 frames
    otherwise."""
    return raw_format(config.appearance) if config.renderer == "spinscope" else "BGR8"


def simulate_capture(
    out_dir: str | Path,
    config: SimConfig,
    rig: Rig | None = None,
    workers: int | None = None,
    png_level: int = 1,
    progress: Callable[[str], None] | None = None,
    frames_as: str = "png",
) -> SimResult:
    """Simulate a serve and write the capture folder and ``<out_dir>.truth.json``.

    ``rig`` gives the true cameras (default: the reference rig in its default
    place). The two views are rendered at once, in two threads, when
    ``workers`` ≥ 2 (the default on two cores or more). The renderer's heavy
    steps release the interpreter, and the threads share this process's
    halls and ball rays from one serve to the next.
    ``frames_as``: ``png`` (a folder of images per view, what any tool reads)
    or ``npy`` (one raw BGR stream per view: no encoding, no decoding).
    """
    if config.renderer not in RENDERERS:
        raise ValueError(f"simulate: renderer must be one of {', '.join(RENDERERS)}, "
                         f"got {config.renderer!r}")
    if frames_as not in FRAME_FORMATS:
        raise ValueError(f"simulate: frames_as must be one of {', '.join(FRAME_FORMATS)}, "
                         f"got {frames_as!r}")
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"simulate: {out} exists and is not empty; choose a new --out")
    out.mkdir(parents=True, exist_ok=True)
    rig_true = true_rig(config, rig)
    machine.validate_settings(config.top, config.bottom, config.angle_deg)
    launch, flight, _rot0 = plan_flight(config, rig_true)
    rig_file = written_rig(rig_true, config.calibration_error, _seeds(config.seed)["calib"])
    raw = frames_as == "npy"
    meta = CaptureMeta(
        fps=config.fps, frame_count=config.frames, rig="rig.json",
        left="left.npy" if raw else "left", right="right.npy" if raw else "right",
        pixel_format=raw_pixel_format(config) if raw else None,
        timestamps={"left": np.arange(config.frames) / config.fps,
                    "right": np.arange(config.frames) / config.fps},
        serve=ServeInfo(config.top, config.bottom, config.angle_deg, config.player, config.note),
        exposure_s=config.appearance.exposure_s,
    )
    write_capture_json(out, meta, rig_file)
    n_workers = workers if workers is not None else min(2, os.cpu_count() or 1)
    if progress:
        progress(f"rendering {config.frames} frames × 2 views")
    if n_workers >= 2:
        # Two threads, not two processes: as fast as a kept pair of render
        # processes and faster than a new one (no imports, each camera's hall
        # made once per process), and a daemonic process (the service's
        # workers) may start no processes.
        with ThreadPoolExecutor(max_workers=2, thread_name_prefix="render") as threads:
            views: tuple[View, View] = ("left", "right")
            jobs = [threads.submit(_write_view, config, rig_true, v, flight, str(out),
                                   png_level, frames_as, 1) for v in views]
            # The truth meanwhile: the render threads spend most of their
            # time in compiled steps that let this one run.
            truth = build_truth(config, rig_true, launch, flight, out.name)
            for f in jobs:
                f.result()
    else:
        for v in ("left", "right"):
            _write_view(config, rig_true, v, flight, str(out), png_level, frames_as)
        truth = build_truth(config, rig_true, launch, flight, out.name)
    truth_path = out.parent / f"{out.name}.truth.json"
    truth_path.write_text(json.dumps(truth, indent=1) + "\n")
    return SimResult(out, truth_path, truth)


def render_frames(config: SimConfig, rig: Rig | None = None
                  ) -> Iterator[tuple[int, NDArray[np.uint8], NDArray[np.uint8]]]:
    """Yield ``(index, left, right)`` BGR frames of a simulated serve, in memory."""
    rig_true = true_rig(config, rig)
    _launch, flight, _ = plan_flight(config, rig_true)
    left = view_renderer(config, rig_true, "left", flight)
    right = view_renderer(config, rig_true, "right", flight)
    try:
        for i in range(config.frames):
            yield i, left.frame(i), right.frame(i)
    finally:
        left.close()
        right.close()


__all__ = ["CalibrationError", "SimConfig", "SimResult", "prepare", "render_frames",
           "simulate_capture"]
