"""The physically based renderer (Blender's Cycles): geometry against the rig's
own projection, markers where the truth says, and a clear error without bpy.

The renders use a half-resolution rig (720 × 540) so the hall takes seconds.
``make test`` installs bpy (``make cycles``); without it these tests skip
only when SPINSCOPE_REQUIRE_CYCLES is unset (CI sets it).
"""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np
import pytest

from spinscope.rig import REFERENCE_LEFT, REFERENCE_RIGHT, Camera, project
from spinscope.sim import cycles
from spinscope.sim.render import Appearance
from spinscope.sim.scene import RigPlacement, place_rig
from spinscope.sim.simulate import SimConfig, image_truth, plan_flight, view_renderer

needs_cycles = pytest.mark.skipif(
    not cycles.available() and not os.environ.get("SPINSCOPE_REQUIRE_CYCLES"),
    reason="Blender's bpy is not installed (make cycles)")


def _half(cam: Camera) -> Camera:
    K = cam.K.copy()
    K[:2, :2] *= 0.5
    K[:2, 2] = (K[:2, 2] + 0.5) * 0.5 - 0.5
    return Camera(K, cam.dist)


@pytest.fixture(scope="module")
def small_rig():
    return place_rig(RigPlacement(behind_m=1.2, height_m=0.6), left=_half(REFERENCE_LEFT),
                     right=_half(REFERENCE_RIGHT), image_size=(720, 540))


@pytest.fixture(scope="module", autouse=True)
def _cache(tmp_path_factory):
    old = os.environ.get("SPINSCOPE_CYCLES_CACHE")
    os.environ["SPINSCOPE_CYCLES_CACHE"] = str(tmp_path_factory.mktemp("cycles-cache"))
    yield
    if old is None:
        os.environ.pop("SPINSCOPE_CYCLES_CACHE", None)
    else:
        os.environ["SPINSCOPE_CYCLES_CACHE"] = old


def test_pinhole_lookup_matches_the_rigs_projection(small_rig):
    """A raw pixel's place in the pinhole image is the point's pinhole projection."""
    pin = cycles.PinholeView(small_rig, "left")
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0.2, 2.5, 50), rng.uniform(0.1, 1.4, 50),
                           rng.uniform(0.0, 0.5, 50)])
    raw = project(small_rig, pts, "left")
    cam_pts = small_rig.cam_from_world("left").apply(pts)
    expect = pin.f * cam_pts[:, :2] / cam_pts[:, 2:] + [pin.width / 2 - 0.5, pin.height / 2 - 0.5]
    assert np.abs(pin.to_pinhole(raw) - expect).max() < 0.01
    # and the whole raw image lands inside the pinhole image
    W, H = small_rig.image_size
    corners = pin.to_pinhole(np.array([[0, 0], [W - 1, 0], [0, H - 1], [W - 1, H - 1.0]]))
    assert (corners >= 0).all() and (corners[:, 0] < pin.width).all() \
        and (corners[:, 1] < pin.height).all()


def test_missing_bpy_says_how_to_get_it(monkeypatch, tmp_path):
    monkeypatch.setenv("SPINSCOPE_CYCLES_PYTHON", str(tmp_path / "no-such-python"))
    with pytest.raises(cycles.CyclesUnavailable, match="make cycles"):
        cycles.CyclesWorker()
    with pytest.raises(ValueError, match="renderer must be one of"):
        view_renderer(SimConfig(renderer="povray"), place_rig(), "left", None)  # type: ignore[arg-type]


@needs_cycles
def test_cycles_silhouette_is_centred_on_the_projected_ball(small_rig):
    """Cycles' camera (pose, focal length, pixel centres, rows) agrees with the
    pinhole lookup: a matte ball's silhouette is centred on its projection."""
    worker = cycles.CyclesWorker()
    try:
        look = {**cycles.hall_look(5, Appearance()),
                **{k: v for k, v in cycles.ball_look(1, Appearance()).items() if k != "seed"}}
        worker.set_scene(cycles.geometry(small_rig.ball_radius_m), look)
        for view in ("left", "right"):
            pin = cycles.PinholeView(small_rig, view)
            for p in ([0.6, 0.4, 0.25], [1.9, 1.1, 0.15], [1.2, 0.76, 0.4]):
                q = pin.to_pinhole(project(small_rig, np.array(p), view))[0]
                box = (int(q[0]) - 14, int(q[1]) - 14, int(q[0]) + 15, int(q[1]) + 15)
                pose = [[*p, 1.0, 0.0, 0.0, 0.0]]
                lit = worker.render(pin.camera, box, pose, 4, matte=True).max(axis=2)
                assert lit.shape == (29, 29)
                w = np.clip(lit / 1000.0, 0, 1) * (lit > 1.0)
                yy, xx = np.mgrid[box[1]:box[3], box[0]:box[2]]
                cu, cv = (w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()
                assert math.hypot(cu - q[0], cv - q[1]) < 0.1, (view, p, (cu, cv), q)
    finally:
        worker.close()


def _mid_frames(config: SimConfig, rig, flight, view: str, want_dot: bool) -> list[int]:
    out = []
    for i in range(config.frames):
        lab = image_truth(config, rig, flight, view, i)
        if lab is None or not (60 < lab["u"] < rig.image_size[0] - 60
                               and 60 < lab["v"] < rig.image_size[1] - 60):
            continue
        # the dot facing the camera on the ball's lit (upper) half
        if want_dot and (lab["dot"][2] < 0.6 or lab["dot"][1] > lab["v"] - 0.25 * lab["r"]):
            continue
        out.append(i)
    return out


@needs_cycles
def test_cycles_ball_and_dot_land_where_the_truth_says(small_rig):
    """The rendered ball's silhouette is centred on its projected centre and its
    dot's ink on the dot's projection: the camera, lens and body conventions
    agree with the simulator's truth."""
    app = Appearance(exposure_s=0.5e-3, noise_sigma=0.0, shot_gain=0.0, flicker=0.0,
                     dot_diameter_m=0.012, x_size_m=0.013, x_line_m=0.003)
    for seed in range(11, 60):  # a serve whose dot faces the left camera mid-frame
        config = SimConfig(top=4, bottom=3, spin_scale=0.3, frames=150, seed=seed,
                           renderer="cycles", hall_seed=5, appearance=app)
        _launch, flight, _ = plan_flight(config, small_rig)
        if _mid_frames(config, small_rig, flight, "left", want_dot=True):
            break
    no_ink = replace(config, appearance=replace(app, dot_diameter_m=1e-6, x_size_m=1e-6,
                                                x_line_m=1e-7))
    frames = _mid_frames(config, small_rig, flight, "left", want_dot=True)
    assert frames, "no frame with the dot facing the left camera"
    i = frames[len(frames) // 2]
    lab = image_truth(config, small_rig, flight, "left", i)
    before = next(k for k in range(config.frames)
                  if image_truth(config, small_rig, flight, "left", k) is None)
    ren = view_renderer(config, small_rig, "left", flight)
    ren_bare = view_renderer(no_ink, small_rig, "left", flight)
    try:
        empty = ren.frame(before).astype(float)
        img = ren.frame(i).astype(float)
        bare = ren_bare.frame(i).astype(float)
    finally:
        ren.close()
        ren_bare.close()
    yy, xx = np.mgrid[:img.shape[0], :img.shape[1]]
    ball = np.abs(bare - empty).max(axis=2)
    near = np.hypot(xx - lab["u"], yy - lab["v"]) < 3 * lab["r"]
    mask = (ball > 0.15 * ball[near].max()) & near
    # Lit from above, the ball's underside may be as dark as the hall behind it:
    # judge the silhouette by its sides and its lit top edge.
    rows = [np.nonzero(m)[0] for m in mask if m.sum() >= 0.6 * mask.sum(axis=1).max()]
    cu = float(np.median([(r[0] + r[-1]) / 2 for r in rows]))  # mid of the widest rows
    # the lit top edge: where the centre column crosses half its peak (sub-pixel)
    col = ball[:, int(round(cu))] * near[:, int(round(cu))]
    k = int(np.argmax(col >= 0.5 * col.max()))
    top = k - 1 + (0.5 * col.max() - col[k - 1]) / (col[k] - col[k - 1])
    assert abs(cu - lab["u"]) < 0.6, (cu, lab)
    assert abs(top - (lab["v"] - lab["r"])) < 0.6, (top, lab)
    widest = mask.sum(axis=1).max()
    assert abs(widest - 2 * lab["r"]) < 1.5, (widest, lab)
    ink = np.clip((bare - img).mean(axis=2), 0, None) * mask
    assert ink.max() > 20, "the dot does not darken the ball"
    w = ink * (ink > 0.4 * ink.max())
    du, dv = (w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()
    assert math.hypot(du - lab["dot"][0], dv - lab["dot"][1]) < 1.0, ((du, dv), lab["dot"])


@needs_cycles
def test_cycles_frames_are_reproducible_and_blur_with_the_exposure(small_rig):
    """The same serve renders the same frame twice; a long exposure smears the
    ball along its path (motion blur over the shutter, not one instant)."""
    base = SimConfig(top=8, bottom=2, frames=150, seed=12, renderer="cycles", hall_seed=5,
                     appearance=Appearance(exposure_s=0.2e-3, noise_sigma=0.0, shot_gain=0.0,
                                           flicker=0.0))
    _launch, flight, _ = plan_flight(base, small_rig)
    def travel(i: int) -> float:  # pixels the ball moves over a 3 ms exposure
        t = i / base.fps - base.t_launch
        p0 = project(small_rig, flight.state(t - 1.5e-3)[0], "left")[0]
        p1 = project(small_rig, flight.state(t + 1.5e-3)[0], "left")[0]
        return float(np.linalg.norm(p1 - p0))

    i = max(_mid_frames(base, small_rig, flight, "left", want_dot=False), key=travel)
    spans = []
    for exposure in (0.2e-3, 3e-3):
        config = replace(base, appearance=replace(base.appearance, exposure_s=exposure))
        ren = view_renderer(config, small_rig, "left", flight)
        try:
            empty = ren.frame(0).astype(float)
            a = ren.frame(i)
            if exposure < 1e-3:
                assert np.array_equal(a, ren.frame(i))
            diff = np.abs(a.astype(float) - empty).max(axis=2)
            diff = diff > 0.3 * diff.max()
        finally:
            ren.close()
        ys, xs = np.nonzero(diff)
        spans.append(max(np.ptp(xs), np.ptp(ys)))
    assert travel(i) > 2.5
    assert spans[1] - spans[0] > 0.6 * travel(i), (spans, travel(i))


def test_cli_simulate_without_bpy_is_a_clear_error(monkeypatch, tmp_path, capsys):
    from spinscope.cli import main

    monkeypatch.setenv("SPINSCOPE_CYCLES_PYTHON", str(tmp_path / "no-such-python"))
    rc = main(["simulate", "--renderer", "cycles", "--frames", "3", "--workers", "1",
               "--out", str(tmp_path / "cap")])
    assert rc != 0
    assert "make cycles" in capsys.readouterr().err


def test_the_analysis_imports_neither_renderer():
    """The pipeline and the detectors never import the simulator (either renderer)."""
    import subprocess
    import sys

    code = ("import sys, spinscope.pipeline.analyze, spinscope.pipeline.detection, "
            "spinscope.detect.learned, spinscope.capture\n"
            "bad = sorted(m for m in sys.modules if m.startswith('spinscope.sim') or m == 'bpy')\n"
            "assert not bad, bad\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
