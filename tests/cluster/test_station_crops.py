"""A capture station's cropped recording (``.crops.npz``) is measured as its full
frames are: the claim that lets a station send ~3 % of the bytes."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from spinscope.capture import open_capture, write_crop_stream


def test_a_cropped_recording_is_measured_as_the_full_one(tmp_path, short_capture) -> None:
    """The simulated serve's frames, cropped as a station uploads them: the same
    readings as from every full frame (to 0.1 %, the same flags)."""
    from spinscope.pipeline.analyze import AnalysisOptions, analyze_capture

    cap_dir, truth = short_capture
    full = open_capture(cap_dir)
    crop_dir = tmp_path / "cropped"
    crop_dir.mkdir()
    shutil.copy(cap_dir / "rig.json", crop_dir / "rig.json")
    meta = json.loads((cap_dir / "capture.json").read_text())
    sizes = {}
    for view in ("left", "right"):
        stack = np.stack([full.stream(view).read(i) for i in range(full.frame_count)])
        sizes[view] = write_crop_stream(crop_dir / f"{view}.crops.npz", stack)["kept"]
        meta[view] = f"{view}.crops.npz"
    meta["pixel_format"] = "BGR8"
    (crop_dir / "capture.json").write_text(json.dumps(meta))
    assert max(sizes.values()) < 0.06, sizes
    opts = AnalysisOptions(detector="learned")
    a = analyze_capture(full, opts).result()
    b = analyze_capture(open_capture(crop_dir), opts).result()
    for sa, sb in zip(a["segments"], b["segments"], strict=True):
        assert sa["phase"] == sb["phase"] and sa["confident"] == sb["confident"]
        assert sb["spin_rps"] == pytest.approx(sa["spin_rps"], rel=1e-3)
        assert sorted(sa["flags"]) == sorted(sb["flags"])
    assert b["segments"][0]["spin_rps"] == pytest.approx(truth["segments"][0]["spin_rps"],
                                                         rel=0.02)
