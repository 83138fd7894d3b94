"""Labelled training samples for the learned detector, rendered by the simulator.

Each simulated serve draws its own hall: ball colour, marker size, exposure
(blur), flicker, noise, Bayer, JPEG, a walking person, an orange box,
brightness and the rig placement (near and far). Per view it renders the
background samples the runtime uses, frames with the ball and frames
without, and turns them into

* stage-1 samples: the shrunk frame, the view's background and the ball's
  centre and radius in frame pixels (or none);
* stage-2 samples: 128 × 128 crops around a jittered ball position (the error
  stage 1 or tracking makes), with the ball's mid-exposure centre and radius
  and the dot / X centres in crop pixels, or empty crops — random ones and
  hard negatives on the person's head, hands and feet and on the orange box.

Labels come from the simulator's flight and the true rig, never from a
detector. Crops and inputs go through ``spinscope.detect.learned``'s own
preprocessing so training and runtime cannot drift apart.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from spinscope.detect.learned import ViewBackground, extract_crop, shrink
from spinscope.rig import project
from spinscope.sim import machine, scene
from spinscope.sim.physics import FlightParams, draw_lift
from spinscope.sim.render import Appearance, person_polygons
from spinscope.sim.scene import RigPlacement
from spinscope.sim.simulate import SimConfig, image_truth, plan_flight, true_rig, view_renderer

DOWNSCALE = 4
CROP_SIZE = 128
CROP_SCALE = 2.0
N_BACKGROUND = 11  # as AnalysisOptions.background_samples
GRAZING_COS = 0.2  # markers seen more edge-on than this are "don't care" in the loss


LONG_SEED0 = 100_000  # seeds from here on: long exposure at high spin
CYCLES_SEED0 = 200_000  # seeds from here on: rendered by Cycles (spinscope.sim.cycles)
CYCLES_TRAIN_HALLS = 6  # Cycles halls 1..6 for training (the benches hold out 9001–9004)
# A Cycles serve's cost is Blender's start and the background samples, not its ball
# crops (~0.4 s a view): take twice the ball frames from each (seeds from 200032 on;
# the first 32 were rendered with 20).
CYCLES_BALL_FRAMES = 40
CYCLES_BALL_FRAMES_FROM = CYCLES_SEED0 + 32


def hall_placement(hall: int) -> RigPlacement:
    """The rig's place in Cycles hall ``hall`` (fixed per hall: its render is cached)."""
    rng = np.random.default_rng([hall, 2804])
    if hall % 3 == 0:  # every third hall films from behind the far end
        return RigPlacement(behind_m=float(rng.uniform(3.5, 5.0)),
                            height_m=float(rng.uniform(0.8, 1.2)), aim_x_m=1.0,
                            lateral_m=float(rng.uniform(-0.4, 0.4)))
    return RigPlacement(behind_m=float(rng.uniform(1.3, 2.0)),
                        height_m=float(rng.uniform(0.5, 0.8)), aim_x_m=float(rng.uniform(1.0, 1.3)),
                        lateral_m=float(rng.uniform(-0.3, 0.3)))


def cycles_config(seed: int, frames: int = 200) -> SimConfig:
    """A random serve rendered by Cycles in one of the training halls."""
    k = seed - CYCLES_SEED0
    hall = 1 + k % CYCLES_TRAIN_HALLS
    base = random_config(50_000 + k, frames)
    return replace(base, seed=seed, renderer="cycles", hall_seed=hall,
                   placement=hall_placement(hall))


def random_config(seed: int, frames: int = 200) -> SimConfig:
    """A random serve in a random hall (seeded). Seeds from ``LONG_SEED0`` on
    are the hardest case for the markers: 2.5–3.5 ms exposure at 80–200 rps,
    where a marker smears over a third to a whole turn."""
    long_exposure = seed >= LONG_SEED0
    rng = np.random.default_rng(50_000 + seed)
    kind = rng.choice(["top", "back", "side", "flat"], p=[0.4, 0.3, 0.2, 0.1])
    if kind == "top":
        top, bottom = rng.uniform(5, 9.9), rng.uniform(0, 4)
    elif kind == "back":
        top, bottom = rng.uniform(1, 4), rng.uniform(5, 9.9)
    else:
        top = bottom = rng.uniform(3, 7)
        top += rng.uniform(0, 3) if kind == "side" else 0.0
    angle = float(rng.uniform(-45, 45)) if kind == "side" else float(rng.uniform(-10, 10))
    marker = float(rng.uniform(0.006, 0.012))
    app = Appearance(
        exposure_s=float(rng.choice([2.5e-3, 3e-3, 3.5e-3] if long_exposure else
                                    [0.5e-3, 1e-3, 1e-3, 2e-3, 3e-3, 3.5e-3])),
        ball_colour="white" if rng.random() < 0.25 else "orange",
        dot_diameter_m=marker, x_size_m=marker * rng.uniform(1.0, 1.2),
        x_line_m=marker * rng.uniform(0.2, 0.3),
        flicker=float(rng.uniform(0.0, 0.4)), noise_sigma=float(rng.uniform(0.8, 5.0)),
        shot_gain=float(rng.uniform(0.02, 0.08)), bayer=bool(rng.random() < 0.35),
        jpeg_quality=int(rng.uniform(70, 95)) if rng.random() < 0.3 else None,
        distractor=bool(rng.random() < 0.4), orange_object=bool(rng.random() < 0.4),
        brightness=float(rng.uniform(0.55, 1.35)))
    far = rng.random() < 0.3
    placement = (RigPlacement(behind_m=float(rng.uniform(3.5, 5.0)),
                              height_m=float(rng.uniform(0.8, 1.2)), aim_x_m=1.0,
                              lateral_m=float(rng.uniform(-0.4, 0.4))) if far else
                 RigPlacement(behind_m=float(rng.uniform(1.3, 2.0)),
                              height_m=float(rng.uniform(0.5, 0.8)),
                              aim_x_m=float(rng.uniform(1.0, 1.3)),
                              lateral_m=float(rng.uniform(-0.3, 0.3))))
    base = FlightParams()
    flight = replace(base, k_drag=base.k_drag * rng.uniform(0.85, 1.15))
    rng.uniform(0.8, 1.25)  # the old Magnus draw, kept so later draws stay the same
    # A real ball's lift, lift-crisis valley included (its own stream).
    flight = draw_lift(np.random.default_rng([seed, 7]), flight)
    target = float(rng.uniform(80, 200) if long_exposure else rng.uniform(5, 200))
    scale = target / max(abs(machine.wheel_model().spin_rps(top, bottom)), 1.0)
    return SimConfig(top=round(float(top), 1), bottom=round(float(bottom), 1),
                     angle_deg=angle, bounce_x=float(rng.uniform(0.4, 1.0)) if
                     rng.random() > 0.1 else -0.3, spin_scale=float(np.clip(scale, 0.05, 4)),
                     frames=frames, seed=seed, placement=placement, flight=flight,
                     appearance=app)


def _crop_label(lab: dict[str, Any] | None, M: np.ndarray) -> np.ndarray:
    """[has_ball, u, v, r, dot_state, du, dv, x_state, xu, xv] in crop pixels;
    marker state 1 = visible, 0 = hidden, -1 = don't care (grazing)."""
    out = np.zeros(10, np.float32)
    if lab is None:
        return out
    s = M[0, 0]
    out[:4] = (1.0, s * lab["u"] + M[0, 2], s * lab["v"] + M[1, 2], s * lab["r"])
    for k, name in ((4, "dot"), (7, "x")):
        mu, mv, cos = lab[name]
        state = 1.0 if cos > GRAZING_COS else (-1.0 if cos > -0.05 else 0.0)
        out[k:k + 3] = (state, s * mu + M[0, 2], s * mv + M[1, 2])
    return out


def distractor_spots(config: SimConfig, rig: Any, view: str, i: int
                     ) -> list[tuple[float, float, float]]:
    """``(u, v, r_px)`` of the ball-like things in a frame that are not the
    ball: the walking person's head, hands and feet, and the orange box —
    where a detector's false balls come from (hard negatives for stage 2)."""
    spots: list[tuple[float, float, float]] = []
    if config.appearance.distractor:
        for poly in person_polygons(i / config.fps, rig, view):
            pts = poly.astype(float) / 16.0
            if len(pts) == 4:  # a limb or the torso: its two ends, half its width
                r = 0.5 * float(np.linalg.norm(pts[1] - pts[0]))
                spots += [(*((pts[0] + pts[1]) / 2), r), (*((pts[2] + pts[3]) / 2), r)]
            else:  # the head
                r = 0.5 * float(np.ptp(pts, axis=0).min())
                spots.append((*pts.mean(0), r))
    spots = [(u, v, float(np.clip(r, 3.0, 40.0))) for u, v, r in spots]
    if config.appearance.orange_object:
        lo, hi = scene.ORANGE_BOX
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        px = project(rig, corners, view)  # type: ignore[arg-type]
        if np.all(np.isfinite(px)):
            ext = px.max(0) - px.min(0)
            spots.append((*px.mean(0), float(np.clip(ext.min() / 2, 3.0, 40.0))))
    W, H = rig.image_size
    return [(float(u), float(v), r) for u, v, r in spots if 0 <= u < W and 0 <= v < H]


def crops_for(frame: np.ndarray, lab: dict[str, Any] | None, rng: np.random.Generator,
              n_ball: int, spots: Sequence[tuple[float, float, float]] = ()
              ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Stage-2 samples of one labelled frame: ``n_ball`` crops around a jittered
    ball position (the error stage 1 or tracking makes; 12 % far off, as at a
    bounce), one ball-sized crop elsewhere and, where there are distractor
    ``spots`` away from the ball, one crop on one of them at the size stage 1
    would propose (its own, or a ball's)."""
    out = []
    away = [sp for sp in spots if lab is None or
            math.hypot(sp[0] - lab["u"], sp[1] - lab["v"]) > lab["r"] + 2.5 * sp[2]]
    if away:
        u, v, r = away[int(rng.integers(len(away)))]
        r_est = r * math.exp(rng.normal(0, 0.3)) if rng.random() < 0.6 else rng.uniform(4, 16)
        u, v = u + rng.normal(0, 0.3) * r, v + rng.normal(0, 0.3) * r
        crop, M = extract_crop(frame, u, v, max(CROP_SCALE * 2 * r_est, 16.0), CROP_SIZE)
        out.append((crop, _crop_label(None, M)))
    H, W = frame.shape[:2]
    if lab is not None:
        for _ in range(n_ball):
            far = rng.random() < 0.12
            jitter = rng.normal(0, 0.25, 2) if not far else rng.uniform(-1.4, 1.4, 2)
            r_est = lab["r"] * math.exp(rng.normal(0, 0.15))
            cu, cv = lab["u"] + jitter[0] * lab["r"], lab["v"] + jitter[1] * lab["r"]
            crop, M = extract_crop(frame, cu, cv, max(CROP_SCALE * 2 * r_est, 16.0), CROP_SIZE)
            out.append((crop, _crop_label(lab, M)))
    r_est = float(rng.uniform(4, 16))
    for _ in range(10):
        cu, cv = rng.uniform(0, W), rng.uniform(0, H)
        if lab is None or math.hypot(cu - lab["u"], cv - lab["v"]) > \
                lab["r"] + 2 * CROP_SCALE * r_est:
            crop, M = extract_crop(frame, cu, cv, max(CROP_SCALE * 2 * r_est, 16.0), CROP_SIZE)
            out.append((crop, _crop_label(None, M)))
            break
    return out


def render_serve(seed: int, ball_frames: int = 20, empty_frames: int = 4,
                 crops_per_ball: int = 3) -> dict[str, np.ndarray] | None:
    """All training samples of one random serve (both views)."""
    config = cycles_config(seed) if seed >= CYCLES_SEED0 else random_config(seed)
    if seed >= CYCLES_BALL_FRAMES_FROM:
        ball_frames = max(ball_frames, CYCLES_BALL_FRAMES)
    rig = true_rig(config)
    try:
        _launch, flight, _ = plan_flight(config, rig)
    except ValueError:
        return None
    rng = np.random.default_rng(seed)
    s1_small, s1_bg, s1_mean, s1_lab = [], [], [], []
    s2_crop, s2_lab = [], []
    for view in ("left", "right"):
        ren = view_renderer(config, rig, view, flight, threads=1)
        n = config.frames
        bg_idx = np.unique(np.linspace(0, n - 1, N_BACKGROUND).round().astype(int))
        bg = ViewBackground.from_samples([shrink(ren.frame(int(i)), DOWNSCALE) for i in bg_idx])
        labels = {i: image_truth(config, rig, flight, view, i) for i in range(n)}
        with_ball = [i for i, lab in labels.items() if lab is not None]
        without = [i for i, lab in labels.items() if lab is None]
        if not with_ball:
            continue
        pick = list(rng.choice(with_ball, min(ball_frames, len(with_ball)), replace=False))
        pick += list(rng.choice(without, min(empty_frames, len(without)), replace=False))
        for i in pick:
            frame = ren.frame(int(i))
            lab = labels[int(i)]
            s1_small.append(shrink(frame, DOWNSCALE))
            s1_bg.append(bg.small.astype(np.float16))
            s1_mean.append(bg.mean)
            s1_lab.append([1.0, lab["u"], lab["v"], lab["r"]] if lab else [0.0, 0, 0, 0])
            spots = distractor_spots(config, rig, view, int(i))
            for crop, clab in crops_for(frame, lab, rng, crops_per_ball, spots):
                s2_crop.append(crop)
                s2_lab.append(clab)
        ren.close()
    if not s1_small:
        return None
    return {"s1_small": np.stack(s1_small), "s1_bg": np.stack(s1_bg),
            "s1_mean": np.stack(s1_mean), "s1_lab": np.asarray(s1_lab, np.float32),
            "s2_crop": np.stack(s2_crop), "s2_lab": np.stack(s2_lab)}


def build_dataset(cache: Path, serves: int, workers: int = 2, first_seed: int = 0) -> None:
    """Render ``serves`` serves into ``cache/serve-<seed>.npz`` (kept; reruns skip)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    cache.mkdir(parents=True, exist_ok=True)
    todo = [s for s in range(first_seed, first_seed + serves)
            if not (cache / f"serve-{s:05d}.npz").exists()]
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        for seed, data in zip(todo, pool.map(render_serve, todo), strict=True):
            path = cache / f"serve-{seed:05d}.npz"
            if data is None:
                np.savez(path, empty=np.zeros(0))
                continue
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, **data)
            tmp.replace(path)
            print(f"  serve {seed}: {len(data['s1_lab'])} frames, {len(data['s2_lab'])} crops",
                  flush=True)


def load_dataset(cache: Path, seeds: range | None = None) -> dict[str, np.ndarray]:
    parts: dict[str, list[np.ndarray]] = {}
    files = sorted(cache.glob("serve-*.npz"))
    for f in files:
        seed = int(f.stem.split("-")[1].split(".")[0])
        if seeds is not None and seed not in seeds:
            continue
        with np.load(f) as z:
            if "empty" in z.files:
                continue
            for k in z.files:
                parts.setdefault(k, []).append(z[k])
    if not parts:
        raise SystemExit(f"no training data in {cache}")
    return {k: np.concatenate(v) for k, v in parts.items()}
