"""Full-rate capture into memory on pylon's camera emulator (no hardware).

    python bench/capture_rate.py [--fps 226] [--seconds 3] [--size 1440x1080]
                                 [--trigger software]

Two emulated Basler cameras in their generated test-image mode, software
triggered at the requested rate (the host paces the triggers), acquired into
the preallocated ring (:class:`spinscope.service.sdk_cameras.FrameRing`) and
stored as raw streams when the recording is over. Prints the frames delivered
per camera, the frames dropped (gaps in the cameras' frame numbers) and those
let go because the other camera dropped their partner, the rate
achieved, the CPU time per stereo frame in the acquisition loop, the trigger
skew between the two cameras, and how long storing took.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("PYLON_CAMEMU", "2")

from host import host_line
from spinscope.rig import rig_to_dict
from spinscope.service.cameras import CaptureRequest
from spinscope.service.sdk_cameras import PylonCameraRig
from spinscope.sim.scene import reference_rig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fps", type=float, default=226.0)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--size", default="1440x1080")
    ap.add_argument("--exposure-ms", type=float, default=1.0)
    ap.add_argument("--pixel-format", default=None,
                    help="e.g. Mono8, BayerRG8 (default: colour, BGR8Packed on the emulator)")
    a = ap.parse_args()
    W, H = (int(x) for x in a.size.split("x"))
    rig = rig_to_dict(reference_rig())
    rig["image_size"] = [W, H]
    frames = int(round(a.fps * a.seconds))
    root = Path(tempfile.mkdtemp(prefix="spinscope-capture-"))
    try:
        cam = PylonCameraRig(test_image="Testimage1", pixel_format=a.pixel_format)
        req = CaptureRequest(7, 4, 0, frames=frames, fps=a.fps, exposure_s=a.exposure_ms / 1e3,
                             rig=rig)
        t0 = time.perf_counter()
        out = cam.capture(req, root / "capture")
        total = time.perf_counter() - t0
        meta = json.loads((out / "capture.json").read_text())
        c = meta["camera"]
        st = cam.last_stats
        size = sum(p.stat().st_size for p in out.iterdir())
        print(host_line())
        print(f"pylon emulator, test image, {W}x{H} {c['pixel_format']}, software trigger "
              f"at {a.fps:g} FPS for {a.seconds:g} s ({frames} frames asked per camera)")
        print(f"  delivered      {meta['frame_count']} per camera")
        print(f"  dropped        left {c['frames_dropped']['left']}, right "
              f"{c['frames_dropped']['right']}; let go unpaired (the other camera dropped "
              f"its partner) left {c['frames_unpaired']['left']}, right "
              f"{c['frames_unpaired']['right']}")
        print(f"  achieved       {c.get('achieved_fps', float('nan')):.1f} FPS "
              f"(acquisition {st['seconds']:.2f} s)")
        exp = c["exposure_s_read_back"]
        print(f"  exposure       {a.exposure_ms:g} ms asked, read back left "
              f"{1e3 * exp['left']:.3f} ms, right {1e3 * exp['right']:.3f} ms; frame-rate cap "
              f"read back {c['max_fps_read_back']['left']} FPS")
        print(f"  CPU            {st['cpu_ms_per_frame']:.2f} ms per stereo frame in this "
              f"process (the emulator's image generation included); the copy into the ring "
              f"{st['copy_ms_per_frame']:.2f} ms")
        sk = c.get("trigger_skew_ms", {})
        print(f"  trigger skew   median {sk.get('median', float('nan')):.3f} ms, "
              f"max {sk.get('max', float('nan')):.3f} ms")
        print(f"  stored         {size / 1e9:.2f} GB raw in {total - st['seconds']:.1f} s "
              f"after the recording (open, configure and write)")
        for w in c.get("warnings", []):
            print(f"  warning        {w}")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
