"""The learned detector: crop geometry, decoding, model checks, the shipped models."""

from __future__ import annotations

import json
import math
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from spinscope.detect.learned import (
    DEFAULT_MODEL_DIR,
    LearnedDetector,
    ViewBackground,
    cell_to_small,
    decode_stage1,
    decode_stage2,
    extract_crop,
    shrink,
    small_to_cell,
    small_to_frame,
    stage1_input,
)
from spinscope.detect.onnx_models import ModelError

REPO = Path(__file__).resolve().parents[1]


def _spot(shape: tuple[int, int], u: float, v: float, sigma: float) -> np.ndarray:
    ys, xs = np.mgrid[0:shape[0], 0:shape[1]]
    g = np.exp(-((xs - u) ** 2 + (ys - v) ** 2) / (2 * sigma**2))
    return np.repeat((g * 250).astype(np.uint8)[..., None], 3, axis=-1)


@pytest.mark.parametrize("side", [40.0, 300.0])  # enlarged and shrunk crops
def test_crop_maps_a_point_to_its_transform(side: float) -> None:
    u, v = 611.3, 402.7
    frame = _spot((1080, 1440), u, v, sigma=side / 40)
    crop, M = extract_crop(frame, u + 3.1, v - 2.2, side, 128)
    x, y = M @ [u, v, 1.0]
    w = crop[..., 0].astype(float)
    ys, xs = np.mgrid[0:128, 0:128]
    cx, cy = (w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()
    assert math.hypot(cx - x, cy - y) < 0.1


def test_stage1_cell_round_trip() -> None:
    for x in (0.0, 3.2, 99.99, 180.5):
        k, o = small_to_cell(x)
        assert 0 <= o < 1
        assert cell_to_small(k, o) == pytest.approx(x)


def test_decode_stage1_finds_the_peak_in_frame_pixels() -> None:
    out = np.full((4, 136, 180), -10.0, np.float32)
    u_true, v_true = 700.0, 500.0
    sx, sy = (u_true + 0.5) / 4 - 0.5, (v_true + 0.5) / 4 - 0.5
    (kx, ox), (ky, oy) = small_to_cell(sx), small_to_cell(sy)
    out[0, ky, kx] = 5.0
    out[1, ky, kx], out[2, ky, kx], out[3, ky, kx] = ox, oy, math.log(11.0)
    (u, v, r, score), = decode_stage1(out, 4, 0.3, 3, (270, 360))
    assert (u, v) == pytest.approx((u_true, v_true), abs=1e-4)
    assert r == pytest.approx(11.0, rel=1e-4) and score > 0.99


def test_decode_stage2_centre_radius_and_markers() -> None:
    s = 64
    ys, xs = np.mgrid[0:s, 0:s].astype(float)
    cx, cy, rc = 30.3, 33.6, 11.0  # in output cells
    # A mask smeared along x (motion blur): the centre and the minor radius hold.
    d = np.hypot(np.maximum(np.abs(xs - cx) - 4.0, 0), ys - cy)
    logits = np.full((3, s, s), -8.0, np.float32)
    logits[0] = np.where(d <= rc, 8.0, -8.0)
    logits[1] = 12 * np.exp(-((xs - 36.4) ** 2 + (ys - 30.2) ** 2) / 2) - 6
    M = np.array([[128 / 40, 0, -100.0], [0, 128 / 40, -50.0]])
    f = decode_stage2(logits, M, 128)
    assert f.ball is not None and not f.touches_border

    def frame(x: float, y: float) -> tuple[float, float]:
        px, py = (x + 0.5) * 2 - 0.5, (y + 0.5) * 2 - 0.5
        return (px - M[0, 2]) / M[0, 0], (py - M[1, 2]) / M[1, 1]

    u, v = frame(cx, cy)
    assert math.hypot(f.ball[0] - u, f.ball[1] - v) < 0.05
    assert f.ball[2] == pytest.approx(rc * 2 / M[0, 0], rel=0.08)
    (kind, mu, mv, _sc), = f.markers
    assert kind == "dot"
    assert math.hypot(mu - frame(36.4, 30.2)[0], mv - frame(36.4, 30.2)[1]) < 0.1


def test_stage1_input_cancels_flicker() -> None:
    rng = np.random.default_rng(0)
    base = rng.uniform(20, 120, (270, 360, 3))
    samples = [np.clip(base * g, 0, 255).astype(np.uint8) for g in (0.8, 1.0, 1.2, 0.9)]
    bg = ViewBackground.from_samples(samples)
    x = stage1_input(np.clip(base * 1.3, 0, 255).astype(np.uint8), bg)
    assert x.shape == (6, 272, 360)
    assert np.abs(x[3:, :270]).mean() < 0.03  # flicker is no difference


def test_missing_and_wrong_models_are_named(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="model.json"):
        LearnedDetector(tmp_path)
    if not (DEFAULT_MODEL_DIR / "model.json").exists():
        pytest.skip("no trained models in models/spinscope")
    bad = tmp_path / "m"
    shutil.copytree(DEFAULT_MODEL_DIR, bad)
    (bad / "markers.onnx").write_bytes(b"not onnx")
    with pytest.raises(ModelError, match="markers.onnx"):
        LearnedDetector(bad)
    card = json.loads((DEFAULT_MODEL_DIR / "model.json").read_text())
    card["crop_size"] = 96
    shutil.copy(DEFAULT_MODEL_DIR / "markers.onnx", bad / "markers.onnx")
    (bad / "model.json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match=r"\[B, 3, 96, 96\]"):
        LearnedDetector(bad)
    card["crop_size"] = 128
    card["marker_conf"] = "low"
    (bad / "model.json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match="'marker_conf' must be a number between 0 and 1"):
        LearnedDetector(bad)
    card["marker_conf"] = 0.4
    (bad / "model.json").write_text(json.dumps(card))
    assert LearnedDetector(bad).marker_conf == 0.4  # the model's own operating point
    assert LearnedDetector(bad, marker_conf=0.2).marker_conf == 0.2


@pytest.mark.skipif(not (DEFAULT_MODEL_DIR / "model.json").exists(),
                    reason="no trained models in models/spinscope")
def test_shipped_models_find_ball_and_markers_in_rendered_frames() -> None:
    from spinscope.sim.render import Appearance
    from spinscope.sim.simulate import SimConfig, image_truth, plan_flight, render_frames, true_rig

    config = SimConfig(top=7, bottom=3, frames=70, seed=77,
                       appearance=Appearance(flicker=0.3, noise_sigma=3.0, distractor=True))
    rig = true_rig(config)
    _l, flight, _ = plan_flight(config, rig)
    frames = [(a, b) for _i, a, b in render_frames(config)]
    det = LearnedDetector()
    det.prepare([f[0] for f in frames[::7]], [f[1] for f in frames[::7]])
    errs, mk, n, false = [], [], 0, 0
    for i, (a, b) in enumerate(frames):
        for view, d in zip(("left", "right"), det.detect(i, a, b), strict=True):
            t = image_truth(config, rig, flight, view, i)
            if t is None:
                false += d.ball is not None
                continue
            n += 1
            if d.ball is not None:
                errs.append(math.hypot(d.ball.u - t["u"], d.ball.v - t["v"]))
                m = d.best("dot")
                if m is not None and t["dot"][2] > 0.3:
                    mk.append(math.hypot(m.u - t["dot"][0], m.v - t["dot"][1]))
    # The walking person fools stage 2 now and then (the stereo stage drops those);
    # a track locked onto the person would give a false ball in nearly every view.
    assert n > 40 and false <= 0.2 * (140 - n)
    assert len(errs) >= 0.95 * n
    assert np.median(errs) < 1.0
    assert len(mk) > 5 and np.median(mk) < 1.5
    assert det.stats["tracked_views"] > 0.8 * n  # tracking skipped stage 1


def test_yolo_dataset_reader(tmp_path: Path) -> None:
    sys.path.insert(0, str(REPO / "models" / "train"))
    import yolo_dataset

    (tmp_path / "images" / "rec1").mkdir(parents=True)
    (tmp_path / "labels" / "rec1").mkdir(parents=True)
    (tmp_path / "data.yaml").write_text("names: ['ball', 'dot', 'x']\n")
    W, H = 640, 480
    for k in range(3):
        img = np.full((H, W, 3), 40, np.uint8)
        u, v = 200 + 50 * k, 240.0
        cv2.circle(img, (int(u), int(v)), 12, (0, 120, 255), -1)
        cv2.imwrite(str(tmp_path / "images" / "rec1" / f"f{k}.png"), img)
        poly = [(u + 12 * math.cos(a), v + 12 * math.sin(a))
                for a in np.linspace(0, 2 * math.pi, 24, endpoint=False)]
        dot = [(u + 3 + 2 * math.cos(a), v - 4 + 2 * math.sin(a)) for a in (0, 2, 4)]
        line = lambda c, pts: f"{c} " + " ".join(f"{x / W:.6f} {y / H:.6f}" for x, y in pts)  # noqa: E731
        (tmp_path / "labels" / "rec1" / f"f{k}.txt").write_text(
            line(0, poly) + "\n" + line(1, dot) + "\n")
    seg = yolo_dataset.load_segment(tmp_path, crops_per_ball=2)
    assert seg["s2_crop"].shape[1:] == (128, 128, 3)
    balls = seg["s2_lab"][seg["s2_lab"][:, 0] > 0]
    assert len(balls) == 6 and np.all(balls[:, 4] == 1) and np.all(balls[:, 7] == 0)
    (tmp_path / "labels" / "rec1" / "f0.txt").write_text("0 0.3 0.5 0.04 0.05\n")
    det = yolo_dataset.load_detect(tmp_path)
    assert det["s1_lab"][0].tolist() == pytest.approx([1, 192, 240, 0.25 * (25.6 + 24)])
    (tmp_path / "labels" / "rec1" / "f1.txt").write_text("0 0.3 zero\n")
    with pytest.raises(yolo_dataset.DatasetError, match="f1.txt:1"):
        yolo_dataset.load_detect(tmp_path)


def test_shrink_and_frame_mapping() -> None:
    frame = _spot((1080, 1440), 801.0, 333.0, 6.0)
    small = shrink(frame, 4).astype(float)[..., 0]
    ys, xs = np.mgrid[0:small.shape[0], 0:small.shape[1]]
    sx, sy = (small * xs).sum() / small.sum(), (small * ys).sum() / small.sum()
    u, v = small_to_frame(sx, sy, 4)
    assert math.hypot(u - 801.0, v - 333.0) < 0.05


@pytest.mark.skipif(not (DEFAULT_MODEL_DIR / "model.json").exists(),
                    reason="no trained models in models/spinscope")
def test_ball_centre_outside_the_frame_is_not_a_ball() -> None:
    from spinscope.detect.learned import CropFinding

    det = LearnedDetector()
    frame = np.zeros((1080, 1440, 3), np.uint8)
    inside = CropFinding((700.0, 1075.0, 10.0, 0.9), (), False)
    below = CropFinding((700.0, 1090.0, 10.0, 0.9), (), False)
    left = CropFinding((-3.0, 500.0, 10.0, 0.9), (), False)
    assert det._plausible(inside, 10.0, frame)
    assert not det._plausible(below, 10.0, frame)
    assert not det._plausible(left, 10.0, frame)
    assert not det._plausible(inside, 40.0, frame)  # not the size the crop was made for


def test_views_in_parallel_match_views_one_after_the_other() -> None:
    if not (DEFAULT_MODEL_DIR / "model.json").exists():
        pytest.skip("no trained models in models/spinscope")
    from spinscope.sim.simulate import SimConfig, render_frames

    frames = [(a, b) for _i, a, b in render_frames(SimConfig(top=7, bottom=3, frames=60,
                                                                seed=5))]
    out = []
    for threads in (2, 1):
        det = LearnedDetector(threads=threads)
        det.prepare([f[0] for f in frames[::5]], [f[1] for f in frames[::5]])
        out.append([det.detect(i, a, b) for i, (a, b) in enumerate(frames)])
    assert sum(d.ball is not None for pair in out[0] for d in pair) >= 40
    for p, s in zip(out[0], out[1], strict=True):
        for dp, ds in zip(p, s, strict=True):
            assert (dp.ball is None) == (ds.ball is None)
            if dp.ball is not None and ds.ball is not None:
                assert abs(dp.ball.u - ds.ball.u) < 1e-3 and abs(dp.ball.v - ds.ball.v) < 1e-3


def test_training_data_has_hard_negatives_on_the_person_and_the_box() -> None:
    sys.path.insert(0, str(REPO / "models" / "train"))
    import simdata

    from spinscope.sim.render import Appearance
    from spinscope.sim.simulate import SimConfig, true_rig

    config = SimConfig(frames=200, appearance=Appearance(distractor=True, orange_object=True))
    rig = true_rig(config)
    spots = simdata.distractor_spots(config, rig, "left", 100)
    W, H = rig.image_size
    assert len(spots) >= 2  # the person's parts and the box are in view
    assert all(0 <= u < W and 0 <= v < H and 3 <= r <= 40 for u, v, r in spots)
    assert simdata.distractor_spots(SimConfig(frames=200), rig, "left", 100) == []
    frame = np.zeros((H, W, 3), np.uint8)
    rng = np.random.default_rng(0)
    lab = {"u": 100.0, "v": 100.0, "r": 8.0, "dot": (100.0, 98.0, 0.9), "x": (0, 0, -0.9)}
    out = simdata.crops_for(frame, lab, rng, 2, spots)
    assert len(out) == 4  # a hard negative, two on the ball, one random empty crop
    assert out[0][1][0] == 0 and out[1][1][0] == 1 and out[-1][1][0] == 0
