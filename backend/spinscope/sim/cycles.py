"""A second, physically based renderer: Blender's Cycles path tracer.

spinscope's own renderer (:mod:`spinscope.sim.render`) draws a Lambert ball in
a flat-shaded hall. This one path-traces what a real hall varies: overhead
LED panels, windows and spotlights; a ball that is matte to glossy, with a
seam, a printed logo, wear and a slight surface texture; ink that is matte
or glossy, slightly grey, with bled edges; a glossy table, a thread-mesh
net, advertising boards and standing people; soft shadows and real motion
blur over the exposure (translation and rotation). The camera adds
vignetting and defocus; the sensor (flicker, noise, Bayer, JPEG) is the
one :mod:`spinscope.sim.render` uses, so only the scene differs.

It shares the simulator's flight, machine, rig placement and truth: a serve
is a :class:`~spinscope.sim.simulate.SimConfig` with ``renderer="cycles"``.
The static hall is rendered once per camera and look (cached on disk); per
frame only the ball's region is path-traced (with the hall around it, so
shadows and reflections are right) and blended in with a feathered edge.

Cycles renders a pinhole image; every raw pixel is looked up through the
rig's lens model (:func:`spinscope.rig.undistort_px`), so the geometry is
exact in the distorted image the pipeline sees.

``bpy`` pins numpy 1.26 and keeps one global scene per process, so it runs in
its own interpreter (``make cycles`` makes ``.venv-cycles``; or point
``SPINSCOPE_CYCLES_PYTHON`` at one), driven over a pipe
(:mod:`spinscope.sim.cycles_worker`). Like the rest of ``spinscope.sim`` it
is never imported by the pipeline.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import tempfile
import threading
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from spinscope.rig import (
    NET_HEIGHT_M,
    TABLE_LENGTH_M,
    TABLE_WIDTH_M,
    Rig,
    View,
    project,
    undistort_px,
)

from . import scene
from .physics import Flight
from .render import Appearance, Sensor, draw_person, flicker_gain

FloatArray = NDArray[np.float64]

WORKER = Path(__file__).with_name("cycles_worker.py")
REPO_VENV = Path(__file__).resolve().parents[3] / ".venv-cycles" / "bin" / "python"
HALL_SAMPLES = 4  # + OIDN's fast mode: ~27 s for a 1772 × 1326 pinhole hall on 2 cores
CROP_SAMPLES = 8  # + OIDN: ~0.3 s for a ball-sized region on one core
FEATHER_PX = 6


class CyclesUnavailable(RuntimeError):
    """Blender's Cycles (``bpy``) cannot be started."""


def cycles_python() -> Path:
    """The interpreter that has ``bpy``: ``SPINSCOPE_CYCLES_PYTHON`` or the repo's
    ``.venv-cycles``."""
    env = os.environ.get("SPINSCOPE_CYCLES_PYTHON")
    path = Path(env) if env else REPO_VENV
    if not path.is_file():
        raise CyclesUnavailable(
            f"the physically based renderer needs Blender's bpy in its own environment "
            f"({path} not found): run `make cycles` (creates .venv-cycles with bpy 5.0.1), "
            f"or set SPINSCOPE_CYCLES_PYTHON to a Python that has bpy")
    return path


def available() -> bool:
    try:
        cycles_python()
    except CyclesUnavailable:
        return False
    return True


def cache_dir() -> Path:
    d = Path(os.environ.get("SPINSCOPE_CYCLES_CACHE",
                            Path.home() / ".cache" / "spinscope" / "cycles"))
    d.mkdir(parents=True, exist_ok=True)
    return d


# ---------------------------------------------------------------------------
# The look: what a real hall, ball and camera vary (seeded)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def hall_look(hall_seed: int, appearance: Appearance) -> dict[str, Any]:
    """The hall: lights, surfaces, boards, people (everything but the ball)."""
    rng = np.random.default_rng([hall_seed, 2801])
    L, W, fz = TABLE_LENGTH_M, TABLE_WIDTH_M, scene.FLOOR_Z
    kind = rng.choice(["led", "led", "window", "spot"])
    warm = _u(rng, 0.85, 1.0)
    panels = []
    rows = int(rng.integers(2, 5))
    for k in range(rows):
        for side in (-1, 1):
            x = L / 2 + (k - (rows - 1) / 2) * _u(rng, 1.6, 2.6)
            panels.append({"xyz": [x, W / 2 + side * _u(rng, 0.3, 1.5), fz + _u(rng, 3.2, 4.5)],
                           "size": [_u(rng, 0.3, 1.2), _u(rng, 0.3, 1.2)],
                           "power_w": _u(rng, 300, 900) * (0.5 if kind == "window" else 1.0),
                           "rgb": [warm, _u(rng, 0.92, 1.0), 1.0]})
    windows = []
    if kind == "window" or rng.random() < 0.3:
        yy = scene.SIDE_WALL_Y[int(rng.integers(0, 2))]
        for _ in range(int(rng.integers(1, 4))):
            windows.append({"centre": [_u(rng, -2.0, L + 4.0), yy + (0.01 if yy < 0 else -0.01),
                                       fz + _u(rng, 1.8, 3.0)],
                            "size": [_u(rng, 1.0, 2.5), _u(rng, 0.8, 1.6)],
                            "rot": [math.pi / 2, 0, 0], "rgb": [0.85, 0.92, 1.0],
                            "strength": _u(rng, 2.0, 12.0)})
    spots = []
    if kind == "spot" or rng.random() < 0.2:
        for _ in range(int(rng.integers(1, 3))):
            spots.append({"xyz": [_u(rng, -1.0, L + 1.0), _u(rng, -2.0, W + 2.0),
                                  fz + _u(rng, 3.0, 4.5)],
                          "target": [_u(rng, 0.3, L - 0.3), _u(rng, 0.2, W - 0.2), 0.0],
                          "power_w": _u(rng, 300, 1500), "cone_deg": _u(rng, 30, 70)})
    table = [(0.03, 0.08, 0.25), (0.03, 0.14, 0.07), (0.02, 0.04, 0.12),
             (0.05, 0.06, 0.08)][int(rng.integers(0, 4))]
    floor = [(0.35, 0.08, 0.05), (0.08, 0.12, 0.3), (0.45, 0.28, 0.14),
             (0.2, 0.2, 0.2)][int(rng.integers(0, 4))]
    wall = [(0.02, 0.02, 0.05), (0.04, 0.04, 0.04), (0.2, 0.2, 0.22), (0.03, 0.07, 0.03),
            (0.3, 0.28, 0.25)][int(rng.integers(0, 5))]
    boards = []
    for _ in range(int(rng.integers(2, 7))):
        side = rng.choice(["far", "left", "right"])
        if side == "far":
            boards.append([L + _u(rng, 2.0, 4.5), _u(rng, -2.0, W + 2.0), math.pi / 2])
        else:
            boards.append([_u(rng, -1.0, L + 4.0), -2.6 if side == "left" else W + 2.6, 0.0])
    people = []
    for _ in range(int(rng.integers(0, 3))):
        shirt = [(0.9, 0.35, 0.05), (0.85, 0.85, 0.85), (0.05, 0.1, 0.4), (0.5, 0.05, 0.05),
                 (0.1, 0.1, 0.1)][int(rng.integers(0, 5))]
        people.append({"x": _u(rng, L + 1.0, L + 4.0), "y": _u(rng, -2.2, W + 2.2),
                       "height": _u(rng, 1.55, 1.9), "shirt": shirt,
                       "skin": [(0.6, 0.4, 0.3), (0.35, 0.2, 0.12), (0.75, 0.55, 0.45)][
                           int(rng.integers(0, 3))],
                       "trousers": [_u(rng, 0.02, 0.2)] * 3})
    return {
        "seed": int(hall_seed), "kind": str(kind),
        "ambient": _u(rng, 0.1, 0.6), "ambient_rgb": [0.9, 0.9, 1.0],
        "floor_rgb": list(floor), "floor_roughness": _u(rng, 0.25, 0.7),
        "wall_rgb": list(wall),
        "table_rgb": list(table), "table_roughness": _u(rng, 0.12, 0.45),
        "table_coat": _u(rng, 0.0, 0.6), "net_rgb": [0.02, 0.02, 0.03],
        "panels": panels, "windows": windows, "spots": spots, "boards": boards,
        "people": people, "orange_box": bool(appearance.orange_object),
    }


def ball_look(seed: int, appearance: Appearance) -> dict[str, Any]:
    """The ball and its markers (sizes from ``appearance``; finish, ink, seam, logo, wear drawn)."""
    rng = np.random.default_rng([seed, 2802])
    if appearance.ball_colour == "white":
        rgb = [_u(rng, 0.78, 0.9)] * 2 + [_u(rng, 0.72, 0.86)]
    else:
        rgb = [_u(rng, 0.85, 0.97), _u(rng, 0.28, 0.42), _u(rng, 0.03, 0.08)]
    ink = _u(rng, 0.015, 0.13)
    seam_n = rng.normal(size=3)
    logo_dir = rng.normal(size=3)
    logo_dir[2] *= 0.3  # away from both markers (they sit on ±z)
    glossy = rng.random() < 0.5
    return {
        "seed": int(seed),
        "ball": {"rgb": rgb, "roughness": _u(rng, 0.15, 0.4) if glossy else _u(rng, 0.45, 0.8),
                 "coat": _u(rng, 0.2, 0.8) if glossy else 0.0, "specular": _u(rng, 0.3, 0.7),
                 "subsurface": _u(rng, 0.0, 0.3), "bump": _u(rng, 0.0, 0.4),
                 "wear": _u(rng, 0.0, 0.12), "seam": bool(rng.random() < 0.8),
                 "seam_normal": (seam_n / np.linalg.norm(seam_n)).tolist(),
                 "seam_gain": _u(rng, 0.85, 1.08), "logo": bool(rng.random() < 0.7),
                 "logo_dir": (logo_dir / np.linalg.norm(logo_dir)).tolist(),
                 "logo_letters": int(rng.integers(2, 5)), "logo_strength": _u(rng, 0.25, 0.6),
                 "logo_rgb": [[0.05, 0.05, 0.05], [0.6, 0.05, 0.05], [0.05, 0.1, 0.5]][
                     int(rng.integers(0, 3))]},
        "markers": {"dot_diameter_m": appearance.dot_diameter_m, "x_size_m": appearance.x_size_m,
                    "x_line_m": appearance.x_line_m, "bleed_m": _u(rng, 0.0001, 0.0007),
                    "ink_rgb": [ink * _u(rng, 0.9, 1.1), ink, ink * _u(rng, 0.9, 1.15)],
                    "ink_roughness": _u(rng, 0.2, 0.9)},
    }


@dataclass(frozen=True)
class CameraLook:
    """The lens and sensor effects Cycles' pinhole does not have."""

    vignetting: float  # relative fall-off at the image corner
    defocus_px: float  # Gaussian σ of the blur circle
    ball_level: float  # the lit ball's brightest channel, relative (auto exposure)


def camera_look(seed: int) -> CameraLook:
    rng = np.random.default_rng([seed, 2803])
    return CameraLook(vignetting=_u(rng, 0.0, 0.35), defocus_px=_u(rng, 0.0, 0.9),
                      ball_level=_u(rng, 0.55, 0.85))


def geometry(radius_m: float) -> dict[str, Any]:
    return {"table_length": TABLE_LENGTH_M, "table_width": TABLE_WIDTH_M,
            "net_height": NET_HEIGHT_M, "floor_z": scene.FLOOR_Z,
            "far_wall_x": scene.FAR_WALL_X, "side_wall_y": list(scene.SIDE_WALL_Y),
            "machine_box": [b.tolist() for b in scene.MACHINE_BOX],
            "orange_box": [b.tolist() for b in scene.ORANGE_BOX], "ball_radius": radius_m}


# ---------------------------------------------------------------------------
# The worker process


class CyclesWorker:
    """One Blender (bpy) process that renders on request."""

    def __init__(self, threads: int | None = None):
        python = cycles_python()
        r, w = os.pipe()
        env = dict(os.environ)
        if threads:
            env["SPINSCOPE_CYCLES_THREADS"] = str(threads)
        self._log: deque[str] = deque(maxlen=40)
        self.proc = subprocess.Popen(
            [str(python), str(WORKER), str(w)], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, pass_fds=(w,), env=env)
        os.close(w)
        self._reply = os.fdopen(r, "r")
        assert self.proc.stdout is not None
        threading.Thread(target=self._drain, args=(self.proc.stdout,), daemon=True).start()
        self.scene_key: str | None = None

    def _drain(self, stream: Any) -> None:
        for line in stream:
            self._log.append(line.rstrip())

    def call(self, req: dict[str, Any]) -> dict[str, Any]:
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write(json.dumps(req) + "\n")
            self.proc.stdin.flush()
            line = self._reply.readline()
        except BrokenPipeError:
            line = ""
        if not line:
            raise CyclesUnavailable("the Cycles worker stopped:\n" + "\n".join(self._log))
        out: dict[str, Any] = json.loads(line)
        if not out.get("ok"):
            raise RuntimeError(f"Cycles: {out.get('error')}\n{out.get('trace', '')}")
        return out

    def set_scene(self, geom: dict[str, Any], look: dict[str, Any]) -> None:
        key = hashlib.sha256(json.dumps([geom, look], sort_keys=True).encode()).hexdigest()
        if key != self.scene_key:
            self.call({"op": "scene", "geometry": geom, "look": look})
            self.scene_key = key

    def render(self, camera: dict[str, Any], box: tuple[int, int, int, int],
               poses: list[list[float]] | None, samples: int, turn_deg: float = 0.0,
               denoise: str = "high", matte: bool = False) -> NDArray[np.float32]:
        with tempfile.TemporaryDirectory(prefix="spinscope-cycles-") as d:
            out = Path(d) / "r.npy"
            self.call({"op": "render", "camera": camera, "box": list(box), "ball": poses,
                       "samples": samples, "out": str(out), "turn_deg": turn_deg,
                       "denoise": denoise, "matte": matte})
            return np.asarray(np.load(out), np.float32)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                assert self.proc.stdin is not None
                self.proc.stdin.write('{"op": "quit"}\n')
                self.proc.stdin.close()
                self.proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
        self._reply.close()


# ---------------------------------------------------------------------------
# Pinhole image ↔ raw pixels


class PinholeView:
    """The pinhole image Cycles renders for one camera of a rig, and the lookup
    from the camera's raw (distorted) pixels into it."""

    def __init__(self, rig: Rig, view: View):
        self.rig, self.view = rig, view
        cam = rig.camera(view)
        W, H = rig.image_size
        self.f = float(cam.K[0, 0])
        edge = np.concatenate([
            np.stack([np.linspace(0, W - 1, 64), np.zeros(64)], 1),
            np.stack([np.linspace(0, W - 1, 64), np.full(64, H - 1.0)], 1),
            np.stack([np.zeros(64), np.linspace(0, H - 1, 64)], 1),
            np.stack([np.full(64, W - 1.0), np.linspace(0, H - 1, 64)], 1)])
        xy = undistort_px(cam, edge) * self.f
        self.width = 2 * int(math.ceil(np.abs(xy[:, 0]).max() + 4))
        self.height = 2 * int(math.ceil(np.abs(xy[:, 1]).max() + 4))
        pose = rig.cam_from_world(view).inverse()
        self.camera = {"width": self.width, "height": self.height, "f_px": self.f,
                       "world_from_cam": pose.R.tolist(), "centre": pose.t.tolist()}

    def to_pinhole(self, px: FloatArray) -> FloatArray:
        """Raw pixels (N, 2) → pinhole pixel indices (N, 2)."""
        xy = undistort_px(self.rig.camera(self.view), px)
        return np.asarray(xy * self.f + [self.width / 2 - 0.5, self.height / 2 - 0.5])

    def maps(self, x0: int, y0: int, x1: int, y1: int) -> tuple[NDArray[np.float32],
                                                                  NDArray[np.float32]]:
        """cv2.remap maps: where raw pixels [x0, x1) × [y0, y1) are in the pinhole image."""
        uu, vv = np.meshgrid(np.arange(x0, x1, dtype=float), np.arange(y0, y1, dtype=float))
        p = self.to_pinhole(np.stack([uu.ravel(), vv.ravel()], 1)).reshape(y1 - y0, x1 - x0, 2)
        return p[..., 0].astype(np.float32), p[..., 1].astype(np.float32)


def _vignette(rig: Rig, view: View, strength: float) -> NDArray[np.float32]:
    W, H = rig.image_size
    K = rig.camera(view).K
    uu, vv = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    r2 = ((uu - K[0, 2]) ** 2 + (vv - K[1, 2]) ** 2) / float(K[0, 2] ** 2 + K[1, 2] ** 2)
    return np.asarray(1.0 - strength * r2, np.float32)


# ---------------------------------------------------------------------------
# One camera's frames


class CyclesViewRenderer:
    """Renders one camera's frames of one serve with Cycles (the drop-in for
    :class:`spinscope.sim.simulate.ViewRenderer`)."""

    def __init__(self, config: Any, rig_true: Rig, view: View, flight: Flight,
                 worker: CyclesWorker | None = None, threads: int | None = None):
        from .simulate import _background, _seeds  # the sibling renderer's hall depth

        self.config = config
        self.rig = rig_true
        self.view = view
        self.flight = flight
        a: Appearance = config.appearance
        seeds = _seeds(config.seed)
        self.hall = hall_look(config.hall_seed if config.hall_seed is not None else config.seed, a)
        self.ball = ball_look(config.seed, a)
        self.cam = camera_look(config.seed)
        self.look = {**self.hall, "ball": self.ball["ball"], "markers": self.ball["markers"]}
        self.geom = geometry(rig_true.ball_radius_m)
        self.worker = worker or CyclesWorker(threads=threads)
        self._own_worker = worker is None
        self.worker.set_scene(self.geom, self.look)
        self.pin = PinholeView(rig_true, view)
        self.sensor = Sensor(a, np.random.default_rng(seeds[view]))
        self.flicker_phase = float(np.random.default_rng(seeds["flicker"]).uniform(0, 2 * math.pi))
        self.skew = config.trigger_skew_s if view == "right" else 0.0
        self.vignette = _vignette(rig_true, view, self.cam.vignetting)
        self.depth = _background(rig_true, view, a).depth_m if a.distractor else None
        hall_pin = self._hall_pinhole()
        W, H = rig_true.image_size
        # Where every raw pixel is in the pinhole image: the hall's lookup, and
        # each frame's ball region is a slice of it.
        self.map_x, self.map_y = self.pin.maps(0, 0, W, H)
        self.scale = self._exposure_scale()
        hall = cv2.remap(hall_pin, self.map_x, self.map_y, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
        self.background = self._camera(hall[..., ::-1] * self.scale, 0, 0)

    # -- the hall, once per camera and look (cached on disk)
    def _hall_pinhole(self) -> NDArray[np.float32]:
        key = hashlib.sha256(json.dumps([self.geom, self.hall, self.pin.camera, HALL_SAMPLES],
                                        sort_keys=True).encode()).hexdigest()[:24]
        path = cache_dir() / f"hall-{key}.npy"
        if path.is_file():
            return np.asarray(np.load(path), np.float32)
        img = self.worker.render(self.pin.camera, (0, 0, self.pin.width, self.pin.height),
                                 None, HALL_SAMPLES, denoise="fast")
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npy")
        np.save(tmp, img.astype(np.float16))
        tmp.replace(path)
        return img

    def _exposure_scale(self) -> float:
        """Auto exposure: the lit ball's brightest channel, at its 60th percentile
        (a glossy ball's highlights may clip), at ``ball_level``, from one still
        render of the ball nearest the left image's centre (both views use it)."""
        pin = self.pin if self.view == "left" else PinholeView(self.rig, "left")
        key = hashlib.sha256(json.dumps([self.geom, self.look, self.config.seed, pin.camera],
                                        sort_keys=True).encode()).hexdigest()[:24]
        path = cache_dir() / f"scale-{key}.json"
        if path.is_file():
            return float(json.loads(path.read_text())["scale"])
        # The ball where it is nearest the left image's centre.
        W, H = self.rig.image_size
        times = np.linspace(0.0, self.flight.t_end, 60)
        where = project(self.rig, np.array([self.flight.state(t)[0] for t in times]), "left")
        off = np.hypot(where[:, 0] / W - 0.5, where[:, 1] / H - 0.5)
        t = float(times[int(np.nanargmin(np.where(np.isfinite(off), off, np.inf)))])
        p, _v, _w, rot = self.flight.state(t)
        box = self._pin_box(pin, [p])
        if box is None:
            value = 1.0
        else:
            pose = [[*p.tolist(), *_quat_wxyz(rot)]]
            with_ball = self.worker.render(pin.camera, box, pose, 8)
            without = self.worker.render(pin.camera, box, None, 8)
            diff = np.abs(with_ball - without).max(axis=2)
            ball_px = with_ball.max(axis=2)[diff > 0.25 * diff.max()]
            # The median of the ball, not its top: a glossy ball's highlights
            # may saturate, as they do in a real camera.
            top = float(np.percentile(ball_px, 60)) if ball_px.size else 1.0
            value = self.cam.ball_level * self.config.appearance.brightness / max(top, 1e-6)
        path.write_text(json.dumps({"scale": value}))
        return value

    def _pin_box(self, pin: PinholeView, positions: list[FloatArray],
                 margin: float = 1.5) -> tuple[int, int, int, int] | None:
        r = self.rig.ball_radius_m
        pts = np.asarray(positions)
        px = project(self.rig, pts, pin.view)
        if not np.all(np.isfinite(px)):
            return None
        depth = self.rig.cam_from_world(pin.view).apply(pts)[:, 2]
        rad = self.rig.camera(pin.view).K[0, 0] * r / max(depth.min(), 0.05)
        q = pin.to_pinhole(px)
        pad = rad * margin + FEATHER_PX + 4
        x0, y0 = np.floor(q.min(0) - pad).astype(int)
        x1, y1 = np.ceil(q.max(0) + pad).astype(int)
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, pin.width), min(y1, pin.height)
        return (int(x0), int(y0), int(x1), int(y1)) if x1 > x0 + 2 and y1 > y0 + 2 else None

    def _camera(self, radiance_bgr: NDArray[np.float32], x0: int, y0: int
                ) -> NDArray[np.float32]:
        h, w = radiance_bgr.shape[:2]
        img = np.asarray(radiance_bgr * self.vignette[y0:y0 + h, x0:x0 + w, None], np.float32)
        if self.cam.defocus_px > 0.05:
            img = np.asarray(cv2.GaussianBlur(img, (0, 0), self.cam.defocus_px), np.float32)
        return img

    def _ball_patch(self, t_mid: float) -> tuple[int, int, NDArray[np.float32]] | None:
        """The ball's region of the frame exposed around ``t_mid`` (raw pixels, BGR),
        or None when no part of the exposure sees it."""
        c = self.config
        e = c.appearance.exposure_s
        ft0, ft1 = t_mid - e / 2 - c.t_launch, t_mid + e / 2 - c.t_launch
        if ft1 <= 0 or ft0 >= self.flight.t_end:
            return None
        rate = float(np.linalg.norm(self.flight.state(
            min(max(t_mid - c.t_launch, 0.0), self.flight.t_end))[2]))
        turn = math.degrees(rate * e)
        n = int(np.clip(math.ceil(turn / 8.0), 4, 40)) + 1
        times = np.linspace(ft0, ft1, n)
        poses, pos = [], []
        for ft in times:
            p, _v, _w, rot = self.flight.state(float(np.clip(ft, 0.0, self.flight.t_end)))
            if not 0.0 <= ft <= self.flight.t_end:
                p = p + np.array([0.0, 0.0, -100.0])  # not launched yet / gone: out of sight
            poses.append([*p.tolist(), *_quat_wxyz(rot)])
            if 0.0 <= ft <= self.flight.t_end:
                pos.append(p)
        if not pos:
            return None
        # The raw pixel box, and the pinhole box that covers it.
        r = self.rig.ball_radius_m
        px = project(self.rig, np.asarray(pos), self.view)
        if not np.all(np.isfinite(px)):
            return None
        depth = self.rig.cam_from_world(self.view).apply(np.asarray(pos))[:, 2]
        if depth.min() <= 0.05:
            return None
        rad = self.rig.camera(self.view).K[0, 0] * r / depth.min() * 1.3 + FEATHER_PX + 4
        W, H = self.rig.image_size
        x0 = max(int(math.floor(px[:, 0].min() - rad)), 0)
        y0 = max(int(math.floor(px[:, 1].min() - rad)), 0)
        x1 = min(int(math.ceil(px[:, 0].max() + rad)), W)
        y1 = min(int(math.ceil(px[:, 1].max() + rad)), H)
        if x1 <= x0 + 2 or y1 <= y0 + 2:
            return None
        mx, my = self.map_x[y0:y1, x0:x1], self.map_y[y0:y1, x0:x1]
        bx0 = max(int(math.floor(mx.min())) - 3, 0)
        by0 = max(int(math.floor(my.min())) - 3, 0)
        bx1 = min(int(math.ceil(mx.max())) + 4, self.pin.width)
        by1 = min(int(math.ceil(my.max())) + 4, self.pin.height)
        crop = self.worker.render(self.pin.camera, (bx0, by0, bx1, by1), poses, CROP_SAMPLES,
                                  turn_deg=turn)
        patch = cv2.remap(crop, mx - bx0, my - by0, cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
        patch = self._camera(patch[..., ::-1] * self.scale, x0, y0)
        return x0, y0, patch

    def frame(self, i: int) -> NDArray[np.uint8]:
        c = self.config
        t_mid = i / c.fps + self.skew
        rad = self.background.copy()
        got = self._ball_patch(t_mid)
        if got is not None:
            x0, y0, patch = got
            h, w = patch.shape[:2]
            ramp_y = np.clip(np.minimum(np.arange(h) + 1, h - np.arange(h)) / FEATHER_PX, 0, 1)
            ramp_x = np.clip(np.minimum(np.arange(w) + 1, w - np.arange(w)) / FEATHER_PX, 0, 1)
            alpha = (ramp_y[:, None] * ramp_x[None, :])[..., None].astype(np.float32)
            region = rad[y0:y0 + h, x0:x0 + w]
            region[:] = alpha * patch + (1 - alpha) * region
        if c.appearance.distractor and self.depth is not None:
            draw_person(rad, self.depth, self.rig, self.view, t_mid)
        return self.sensor.record(rad, flicker_gain(t_mid, c.appearance, self.flicker_phase))

    def close(self) -> None:
        if self._own_worker:
            self.worker.close()


def _quat_wxyz(rot: Any) -> list[float]:
    x, y, z, w = rot.as_quat()
    return [float(w), float(x), float(y), float(z)]


__all__ = ["CyclesUnavailable", "CyclesViewRenderer", "CyclesWorker", "PinholeView",
           "available", "ball_look", "camera_look", "cycles_python", "hall_look"]
