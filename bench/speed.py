"""How long a serve's analysis takes, by where its frames come from.

    python bench/speed.py [--only NAME] [--thesis-models DIR] [--keep DIR]

For each serve (simulated once, its frames then stored both ways):

* ``png, cold``  — ``spinscope analyze`` in a new process on a PNG capture
  folder (imports, model loading and PNG decoding included);
* ``raw, cold``  — the same on raw streams (``left.npy``, ``right.npy``) with
  their pages dropped from the OS cache first, so they come from the disk;
* ``raw, worker`` — a worker's second serve (detector built, the flight
  integrator compiled), the raw streams' pages dropped from the cache; the
  bytes it brought in from the storage are printed beside it, with the
  storage's cold read rate measured just after it (a serve is 1.47 GB of
  colour frames; a tracked frame is read only around the ball);
* ``memory``     — a worker analysing frames already in memory (the live path).

Every mode must give the same result; a mismatch is printed. Per view, the
time spinscope's detector took (the worker's detect stage over the frame
views) and the thesis's inference. Then, in the same run: capture → stored
result on the simulated rig (its renderer writes raw streams, a worker
analyses them: ``--no-service`` skips it) and full-rate capture on pylon's
emulator (226 FPS asked for 1 s, test image, both cameras; skipped without
pypylon). With ``--thesis-models DIR`` (Ultralytics YOLO11n ``detect.onnx`` at 640 and
YOLO11n-seg ``segment.onnx`` at 128, with ``classes.json``: the thesis's
architecture) that detector's inference over the same frames is timed side by
side, and each mode's time is given as a share of it.

Targets (issue 26, 2 cores): a 157-frame serve ≤ 3 s from memory and ≤ 5 s
from disk, ≤ 0.15× the thesis architecture's inference; the 3 ms smear fit
(hard tier) ≤ 15 s.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from spinscope.capture import frame_path, open_capture
from spinscope.pipeline.analyze import AnalysisOptions, MemoryPairs, analyze_capture, analyze_frames
from spinscope.pipeline.detection import make_detector
from spinscope.sim.simulate import simulate_capture

sys.path.insert(0, str(Path(__file__).parent))
from accuracy import HARD_APP, HARD_CAL, Case, config_for
from host import host_line

SERVES = [  # (case, frames): the issue's serves, and the hard tier's smear fit
    (Case("topspin-60", 7, 4, target_rps=60), 157),
    (Case("topspin-112", 8, 2, target_rps=112), 111),
    (Case("far-topspin-60", 7, 4, target_rps=60, far=True), 156),
    (Case("hard-top-150 (3 ms)", 9, 3, target_rps=150, appearance=HARD_APP, skew_ms=0.3,
          calib=HARD_CAL), 157),
]
COMPARED = ("segments", "bounce", "trajectory", "markers", "flags")


def drop_cache(folder: Path) -> None:
    """Ask the OS to forget the cached pages of a capture's files (no root
    needed), so the next read comes from the disk."""
    for p in folder.iterdir():
        if p.is_file():
            with open(p, "rb") as fh:
                os.fsync(fh.fileno())  # pages not yet on the disk cannot be dropped
                os.posix_fadvise(fh.fileno(), 0, 0, os.POSIX_FADV_DONTNEED)


def read_from_storage() -> int | None:
    """Bytes this process has had brought in from the storage so far (Linux's
    /proc/self/io ``read_bytes``: page-cache misses, readahead included; all
    threads), or None where the system does not count them."""
    try:
        for line in Path("/proc/self/io").read_text().splitlines():
            if line.startswith("read_bytes:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def read_rate(folder: Path) -> float:
    """GB/s at which the capture's raw streams come back from the storage with
    their pages dropped (read in 16 MB blocks), their pages dropped again
    after. The from-disk figures depend on it: a 157-frame serve is 1.47 GB of
    colour frames, and on storage that delivers 0.5 GB/s the analysis waits
    ~3 s for it whatever the detector costs."""
    drop_cache(folder)
    total, buf = 0, bytearray(16 << 20)
    t0 = time.perf_counter()
    for p in sorted(folder.glob("*.npy")):
        with open(p, "rb", buffering=0) as fh:
            while n := fh.readinto(buf):
                total += n
    dt = time.perf_counter() - t0
    drop_cache(folder)
    return total / 1e9 / max(dt, 1e-9)


def as_png(raw: Path, png: Path) -> None:
    """The raw capture's frames as a PNG capture folder (the same pixels)."""
    cap = open_capture(raw)
    png.mkdir()
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1]

    def write(args: tuple[str, int]) -> None:
        view, i = args
        cv2.imwrite(str(frame_path(png, view, i)), cap.stream(view).read(i), params)

    for view in ("left", "right"):
        (png / view).mkdir()
    with ThreadPoolExecutor(2) as pool:
        list(pool.map(write, [(v, i) for v in ("left", "right")
                              for i in range(cap.frame_count)]))
    meta = json.loads((raw / "capture.json").read_text())
    meta.update(left="left", right="right")
    meta.pop("pixel_format", None)
    (png / "capture.json").write_text(json.dumps(meta))
    shutil.copy(raw / "rig.json", png / "rig.json")


def cold(capture: Path, out: Path) -> tuple[float, dict]:
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "spinscope", "analyze", str(capture), "--out",
                          str(out)], capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if run.returncode != 0:
        raise SystemExit(f"spinscope analyze failed on {capture}:\n{run.stderr[-2000:]}")
    return dt, json.loads(out.read_text())


def same(a: dict, b: dict) -> bool:
    return all(a.get(k) == b.get(k) for k in COMPARED)


def thesis_inference(model_dir: Path, capture: Path) -> float:
    """The thesis's inference over every frame-view of a capture: YOLO11n on
    the letterboxed frame, then YOLO11n-seg on the ball's crop, pre-processing
    included, PNG decoding not (the frames are read first). The crop is taken
    where our own result put the ball (an exported architecture with untrained
    weights finds no ball, and its cost does not depend on the weights)."""
    from spinscope.detect.yolo import letterbox
    from spinscope.detect.yolo_twostage import Yolo11TwoStage

    det = Yolo11TwoStage(model_dir)
    det_size, seg_size = int(det.classes["detect_size"]), int(det.classes["segment_size"])
    cap = open_capture(capture)
    result = json.loads((capture.parent / f"{capture.name}.json").read_text())
    balls = {(d["frame"], v): d[v]["ball"] for d in result["detections"]
             for v in ("left", "right") if d[v].get("ball")}
    views = [(i, v, cap.stream(v).read(i)) for i in range(cap.frame_count)
             for v in ("left", "right")]
    t0 = time.perf_counter()
    for i, v, img in views:
        x, _ = letterbox(img, det_size)
        det.det.run(x)
        ball = balls.get((i, v))
        if ball is not None:
            half = int(max(ball[2] * 2 * float(det.classes["crop_scale"]) / 2, 8))
            u, w = int(ball[0]), int(ball[1])
            crop = img[max(w - half, 0):w + half, max(u - half, 0):u + half]
            xs, _ = letterbox(np.ascontiguousarray(crop), seg_size)
            det.seg.run(xs)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="run only the serve of this name")
    ap.add_argument("--thesis-models", type=Path, help="YOLO11 detect/segment ONNX folder")
    ap.add_argument("--keep", type=Path, help="keep the captures here (and reuse them)")
    ap.add_argument("--no-service", action="store_true",
                    help="skip capture → result on the simulated rig and the emulator capture")
    a = ap.parse_args()
    print(host_line(), flush=True)
    root = a.keep or Path(tempfile.mkdtemp(prefix="spinscope-speed-"))
    root.mkdir(parents=True, exist_ok=True)
    detector = make_detector("learned")
    rows = []
    try:
        for case, frames in SERVES:
            if a.only and a.only != case.name:
                continue
            name = case.name.split(" ")[0]
            raw, png = root / f"{name}.raw", root / f"{name}.png"
            if not (raw / "capture.json").is_file():
                shutil.rmtree(raw, ignore_errors=True)
                simulate_capture(raw, config_for(case, 5, frames), workers=2, frames_as="npy")
            if not (png / "capture.json").is_file():
                shutil.rmtree(png, ignore_errors=True)
                as_png(raw, png)
            t_png, res_png = cold(png, root / f"{name}.png.json")
            drop_cache(raw)
            t_raw, res_raw = cold(raw, root / f"{name}.raw.json")
            analyze_capture(open_capture(raw), AnalysisOptions(), detector=detector)  # warm
            drop_cache(raw)
            b0 = read_from_storage()
            t0 = time.perf_counter()
            res_worker = analyze_capture(open_capture(raw), AnalysisOptions(),
                                         detector=detector).result()
            t_worker = time.perf_counter() - t0
            b1 = read_from_storage()
            read_gb = (b1 - b0) / 1e9 if b0 is not None and b1 is not None else math.nan
            # The storage as the worker's run found it. Measured after, not
            # before: a virtual machine's disk keeps what was read in the
            # host's cache, so reading the files first would have sped the run
            # up (a first read here came at 0.5 GB/s, the run after it at ~3).
            gbps = read_rate(raw)
            cap = open_capture(raw)
            pairs = MemoryPairs([(np.array(cap.left.read(i)), np.array(cap.right.read(i)))
                                 for i in range(cap.frame_count)])
            t0 = time.perf_counter()
            res_mem = analyze_frames(pairs, cap.rig, cap.meta.fps, cap.meta.frame_times("left"),
                                     AnalysisOptions(), detector,
                                     exposure_s=cap.meta.exposure_s).result()
            t_mem = time.perf_counter() - t0
            thesis = thesis_inference(a.thesis_models, png) if a.thesis_models else None
            ok = all(same(res_png, r) for r in (res_raw, res_worker, res_mem))
            rows.append((case.name, frames, frames / cap.meta.fps, t_png, t_raw, t_worker, t_mem,
                         thesis, ok, res_worker["timing_s"], gbps, read_gb))
            print(f"  [{case.name}] png {t_png:.2f} s, raw {t_raw:.2f} s, worker {t_worker:.2f} "
                  f"s (read {read_gb:.2f} GB from storage at {gbps:.2f} GB/s), memory "
                  f"{t_mem:.2f} s, same result: {ok}",
                  file=sys.stderr, flush=True)
    finally:
        if not a.keep:
            shutil.rmtree(root, ignore_errors=True)
    print(f"{'serve':<22}{'frames':>7}{'rec s':>7}{'png cold':>10}{'raw cold':>10}"
          f"{'raw worker':>12}{'memory':>8}{'thesis inf':>12}{'raw/thesis':>12}"
          f"{'worker/thesis':>15}{'ours ms/view':>14}{'thesis ms/view':>16}  same  "
          f"worker stages (detect / 3D / spin)  worker read GB at GB/s")
    for name, n, rec, tp, tr, tw, tm, th, ok, st, gbps, read_gb in rows:
        share = f"{tr / th:.3f}×" if th else "–"
        wshare = f"{tw / th:.3f}×" if th else "–"
        ths = f"{th:.1f}" if th else "–"
        per_view = f"{1e3 * th / (2 * n):.1f}" if th else "–"
        print(f"{name:<22}{n:>7}{rec:>7.2f}{tp:>10.2f}{tr:>10.2f}{tw:>12.2f}{tm:>8.2f}"
              f"{ths:>12}{share:>12}{wshare:>15}{1e3 * st['detect'] / (2 * n):>14.2f}"
              f"{per_view:>16}  {'yes' if ok else 'NO':<5} "
              f"{st['detect']:.2f} / {st['reconstruct']:.2f} / {st['spin']:.2f}"
              f"{read_gb:>11.2f} at {gbps:.2f}")
    if rows:
        print("worker read: what the worker's run brought in from the storage (a tracked frame "
              "needs only the rows around the ball; the recording stops being read when the ball "
              "has gone), and the storage's rate, its pages dropped, just after the run")
    if not a.thesis_models:
        print("thesis architecture: not timed (pass --thesis-models DIR with YOLO11n "
              "detect.onnx at 640 and YOLO11n-seg segment.onnx at 128)")
    if not a.no_service:
        service_figures(detector)


def service_figures(detector) -> None:
    """Capture → stored result on the simulated rig, and the emulator's capture."""
    from spinscope.service.cameras import CaptureRequest, SimulatedCameraRig

    root = Path(tempfile.mkdtemp(prefix="spinscope-speed-svc-"))
    try:
        req = CaptureRequest(8, 2, 0, frames=300, seed=7)
        t0 = time.perf_counter()
        out = SimulatedCameraRig(workers=2).capture(req, root / "sim")
        t1 = time.perf_counter()
        res = analyze_capture(open_capture(out), AnalysisOptions(), detector=detector).result()
        t2 = time.perf_counter()
        print(f"capture → result, simulated rig (300 frames, 2 render threads): "
              f"{t2 - t0:.1f} s = recording {t1 - t0:.1f} s (rendering: time a real camera "
              f"does not spend) + analysis {t2 - t1:.1f} s "
              f"({len(res['segments'])} segments)")
        try:
            import pypylon  # noqa: F401
        except ImportError:
            print("emulator capture: skipped (pip install pypylon)")
            return
        os.environ.setdefault("PYLON_CAMEMU", "2")
        from spinscope.rig import rig_to_dict
        from spinscope.service.sdk_cameras import PylonCameraRig
        from spinscope.sim.scene import reference_rig

        cam = PylonCameraRig(test_image="Testimage1", pixel_format="BayerRG8")
        rig = rig_to_dict(reference_rig())
        got = cam.capture(CaptureRequest(7, 4, 0, frames=226, fps=226.0, rig=rig),
                          root / "emu")
        c = json.loads((got / "capture.json").read_text())["camera"]
        st = cam.last_stats
        print(f"emulator capture, 1440×1080 BayerRG8, 226 FPS asked for 1 s: "
              f"{json.loads((got / 'capture.json').read_text())['frame_count']} of 226 frames "
              f"per camera, dropped {c['frames_dropped']}, unpaired {c['frames_unpaired']}, "
              f"reached "
              f"{c.get('achieved_fps', float('nan')):.1f} FPS at "
              f"{1e3 * c['exposure_s_read_back']['left']:.3f} ms exposure (read back), CPU "
              f"{st['cpu_ms_per_frame']:.2f} ms per stereo frame, the copy "
              f"{st['copy_ms_per_frame']:.2f} ms")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
