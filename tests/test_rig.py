"""Rig geometry: rig.json validation, projection, undistortion, triangulation, corners."""

from __future__ import annotations

import copy
import json
import math
from contextlib import nullcontext as does_not_raise

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from spinscope.rig import (
    TABLE_CORNERS_WORLD,
    Pose,
    RigError,
    fit_rigid,
    load_rig,
    normalized_to_px,
    project,
    rig_from_dict,
    rig_to_dict,
    rig_warnings,
    rotation_angle_deg,
    save_rig,
    triangulate,
    undistort_px,
    with_world_from_left,
    world_from_corners,
)

# Points over the working volume: above the table and up to 1 m beyond its ends.
volume = st.tuples(st.floats(-0.8, 3.2), st.floats(-0.3, 1.8), st.floats(0.0, 1.0))


@settings(max_examples=200, deadline=None)
@given(volume)
def test_project_undistort_triangulate_returns_the_point(rig, xyz):
    p = np.array([xyz])
    pl, pr = project(rig, p, "left"), project(rig, p, "right")
    # The working volume is what both cameras see; outside the image the
    # polynomial lens model folds back and is not invertible.
    for px in (pl, pr):
        assume(np.all(np.isfinite(px)) and 0 <= px[0, 0] < 1440 and 0 <= px[0, 1] < 1080)
    tri = triangulate(rig, pl, pr)
    assert np.linalg.norm(tri.points_world - p) < 1e-6
    assert tri.error_left_px[0] < 1e-6 and tri.error_right_px[0] < 1e-6


@settings(max_examples=100, deadline=None)
@given(st.floats(0, 1439), st.floats(0, 1079))
def test_undistort_inverts_distortion_over_the_whole_image(rig, u, v):
    px = np.array([[u, v]])
    xy = undistort_px(rig.left, px)
    assert np.abs(normalized_to_px(rig.left, xy) - px).max() < 1e-8


def test_reprojection_error_grows_with_pixel_noise(rig, rng):
    pts = np.column_stack([rng.uniform(0, 2.7, 400), rng.uniform(0, 1.5, 400),
                           rng.uniform(0.05, 0.6, 400)])
    pl, pr = project(rig, pts, "left"), project(rig, pts, "right")
    errors = []
    for sigma in (0.25, 0.5, 1.0, 2.0):
        tri = triangulate(rig, pl + rng.normal(scale=sigma, size=pl.shape),
                          pr + rng.normal(scale=sigma, size=pr.shape))
        errors.append(float(np.mean(tri.error_px)))
    # Two views, three unknowns, four measurements: one residual degree of freedom,
    # so the reprojection error is proportional to the noise.
    ratios = np.array(errors) / np.array([0.25, 0.5, 1.0, 2.0])
    assert np.all(np.diff(errors) > 0)
    assert ratios.max() / ratios.min() < 1.25
    assert 0.2 < ratios.mean() < 1.0


def test_world_from_corners_recovers_a_known_transform(rig):
    fit = world_from_corners(rig, rig.table_corners_px["left"], rig.table_corners_px["right"])
    assert fit.rms_mm < 1.0
    dR = fit.world_from_left.R @ rig.world_from_left.R.T
    assert rotation_angle_deg(dR) < 0.05
    assert np.linalg.norm(fit.world_from_left.t - rig.world_from_left.t) < 1e-3


@pytest.mark.parametrize("order", [[1, 0, 2, 3], [0, 1, 3, 2], [3, 2, 1, 0], [1, 2, 3, 0]])
def test_swapped_corners_are_refused_with_a_large_residual(rig, order):
    cl = rig.table_corners_px["left"][order]
    cr = rig.table_corners_px["right"][order]
    with pytest.raises(RigError, match="do not form the|mirrored"):
        world_from_corners(rig, cl, cr)


def test_corners_clicked_on_the_wrong_images_are_refused(rig):
    with pytest.raises(RigError, match="residual"):
        world_from_corners(rig, rig.table_corners_px["right"], rig.table_corners_px["left"])


def test_a_consistent_rig_has_no_warnings_and_its_table_is_to_scale(rig):
    assert rig_warnings(rig) == []
    fit = world_from_corners(rig, rig.table_corners_px["left"], rig.table_corners_px["right"])
    assert fit.scale == pytest.approx(1.0, abs=1e-6)


def test_a_baseline_off_by_2_percent_shows_in_the_table_scale(rig):
    obj = _good(rig)
    obj["T"] = (np.asarray(obj["T"]) * 1.02).tolist()  # the corners were clicked on the true rig
    warnings = rig_warnings(rig_from_dict(obj))
    assert len(warnings) == 1
    assert "2.0 % larger" in warnings[0] and "recalibrate" in warnings[0]


def test_a_given_world_frame_that_misses_the_clicked_corners_is_reported(rig):
    obj = _good(rig)
    moved = Pose(Rotation.from_euler("z", 2, degrees=True).as_matrix(), rig.world_from_left.t)
    obj["world_from_left"] = {"R": moved.R.tolist(), "t": moved.t.tolist()}
    warnings = rig_warnings(rig_from_dict(obj))
    assert len(warnings) == 1 and "moved" in warnings[0] and "spinscope corners" in warnings[0]


def test_fit_rigid_is_exact_for_a_rigid_motion(rng):
    R = Rotation.random(random_state=3).as_matrix()
    t = rng.normal(size=3)
    pose, resid = fit_rigid(TABLE_CORNERS_WORLD, TABLE_CORNERS_WORLD @ R.T + t)
    assert np.allclose(pose.R, R) and np.allclose(pose.t, t) and resid.max() < 1e-12


def test_pose_inverse_and_compose():
    a = Pose(Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix(), [1, 2, 3])
    ident = a.compose(a.inverse())
    assert np.allclose(ident.R, np.eye(3)) and np.allclose(ident.t, 0)


# ---------------------------------------------------------------------------
# rig.json


def _good(rig):
    return rig_to_dict(rig)


def test_rig_json_round_trip(tmp_path, rig):
    path = tmp_path / "rig.json"
    save_rig(rig, path)
    back = load_rig(path)
    assert np.allclose(back.left.K, rig.left.K) and np.allclose(back.R, rig.R)
    assert np.allclose(back.world_from_left.t, rig.world_from_left.t)
    assert back.table_corners_px is not None


def test_formats_example_numbers_load():
    obj = {
        "format": "spinscope-rig/1", "image_size": [1440, 1080],
        "left": {"K": [[1568.39, 0, 749.72], [0, 1572.81, 561.19], [0, 0, 1]],
                 "dist": [-0.3962, 0.2782, -0.0000, 0.0004, -0.1801]},
        "right": {"K": [[1559.41, 0, 736.03], [0, 1563.76, 585.86], [0, 0, 1]],
                  "dist": [-0.3963, 0.2640, 0.0004, -0.0005, -0.1624]},
        "R": [[0.9102, 0.0044, 0.4142], [-0.0008, 0.9996, -0.0088], [-0.4142, 0.0076, 0.9101]],
        "T": [-0.7290923, 0.0032789, 0.1518171],
        "world_from_left": {"R": np.eye(3).tolist(), "t": [0, 0, 0]},
        "ball": {"radius_m": 0.020},
    }
    rig = rig_from_dict(obj)
    assert math.isclose(rig.baseline_m, 0.7447, rel_tol=1e-3)
    assert 23 < rotation_angle_deg(rig.R) < 26


def test_only_corners_computes_world_from_left(rig):
    obj = _good(rig)
    del obj["world_from_left"]
    back = rig_from_dict(obj)
    assert not back.world_from_left_given
    assert np.linalg.norm(back.world_from_left.t - rig.world_from_left.t) < 1e-3


def test_world_from_left_wins_over_corners(rig):
    obj = _good(rig)
    obj["world_from_left"] = {"R": np.eye(3).tolist(), "t": [5, 5, 5]}
    assert np.allclose(rig_from_dict(obj).world_from_left.t, [5, 5, 5])


def test_unknown_fields_survive_a_round_trip(rig):
    obj = _good(rig)
    obj["lab"] = {"hall": "B"}
    assert rig_to_dict(rig_from_dict(obj))["lab"] == {"hall": "B"}


def _mutate(rig, path, value):
    obj = copy.deepcopy(_good(rig))
    cur = obj
    for k in path[:-1]:
        cur = cur[k]
    if value is KeyError:
        del cur[path[-1]]
    else:
        cur[path[-1]] = value
    return obj


@pytest.mark.parametrize(
    "path, value, expect",
    [
        (("format",), "other/1", pytest.raises(RigError, match="format")),
        (("left", "K"), KeyError, pytest.raises(RigError, match="missing key 'left.K'")),
        (("right", "K"), [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]],
         pytest.raises(RigError, match=r"right.K must be 3×3, got 3×4")),
        (("left", "K"), [[-1500, 0, 700], [0, 1500, 500], [0, 0, 1]],
         pytest.raises(RigError, match="focal lengths must be positive")),
        (("left", "dist"), [0.1, 0.2, 0, 0], pytest.raises(RigError, match="5 values")),
        (("T",), [0.7, float("nan"), 0.1], pytest.raises(RigError, match="non-finite")),
        (("R",), [[1, 0, 0], [0, 2, 0], [0, 0, 1]], pytest.raises(RigError, match="not a rot")),
        (("R",), [[1, 0, 0], [0, 1, 0], [0, 0, -1]], pytest.raises(RigError, match="not a rot")),
        (("image_size",), [1440], pytest.raises(RigError, match="image_size must be 2")),
        (("ball", "radius_m"), 20, pytest.raises(RigError, match="metres")),
        (("world_from_left", "t"), [0, 0], pytest.raises(RigError, match="world_from_left.t")),
        (("table_corners_px",), None, does_not_raise()),
        (("image_size",), [1440, 1080], does_not_raise()),
    ],
)
def test_bad_rig_files_name_the_field(rig, path, value, expect):
    with expect:
        rig_from_dict(_mutate(rig, path, value))


def test_neither_world_nor_corners_is_an_error(rig):
    obj = _good(rig)
    del obj["world_from_left"], obj["table_corners_px"]
    with pytest.raises(RigError, match="needs world_from_left or table_corners_px"):
        rig_from_dict(obj)


def test_invalid_json_names_the_file(tmp_path):
    p = tmp_path / "rig.json"
    p.write_text("{not json")
    with pytest.raises(RigError, match="not valid JSON"):
        load_rig(p)


def test_error_names_file_path(tmp_path, rig):
    obj = _mutate(rig, ("left", "dist"), [1, 2, 3])
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(obj))
    with pytest.raises(RigError, match="bad.json"):
        load_rig(p)


def test_moving_the_world_moves_projections(rig):
    moved = with_world_from_left(rig, Pose(rig.world_from_left.R, rig.world_from_left.t + 0.1))
    p = np.array([[1.0, 0.7, 0.3]])
    assert np.linalg.norm(project(moved, p, "left") - project(rig, p, "left")) > 1.0


def _rig_off(rig, seed=3, focal_rel=0.005, rotation_deg=0.1):
    """rig.json as a user has it: focal lengths 0.5 % and R 0.1° off, the corners
    clicked carefully (0.5 px) on the real table."""
    from spinscope.sim.simulate import CalibrationError, written_rig

    return written_rig(rig, CalibrationError(focal_rel=focal_rel, principal_px=2.0,
                                             rotation_deg=rotation_deg, click_px=0.5), seed)


def test_a_calibration_error_beyond_the_corner_limit_is_fitted_with_a_warning(rig):
    # The case: the clicks in the right order through a rig.json 0.5 %
    # / 0.1° off leave 47 mm — a calibration error, not a wrong click order.
    off = _rig_off(rig)
    cl, cr = off.table_corners_px["left"], off.table_corners_px["right"]
    fit = world_from_corners(off, cl, cr)
    assert fit.rms_mm > 40.0
    assert len(fit.warnings) == 1
    w = fit.warnings[0]
    assert f"{fit.rms_mm:.0f} mm rms" in w and "recalibrate" in w
    assert f"{2.74 * fit.scale:.3f} ×" in w  # the table's triangulated size
    # A rig.json with only the corners loads (the analysis is not refused) and
    # repeats the warning.
    obj = rig_to_dict(off)
    del obj["world_from_left"]
    loaded = rig_from_dict(obj)
    assert any("calibration is off" in x for x in rig_warnings(loaded))


@pytest.mark.parametrize("how, match", [
    ("swap-right", "c1 and c2 swapped in the right view"),
    ("rotated", "read as c1, c2, c3, c0"),
    ("exchanged", "wrong images"),
    ("mirrored", "mirrored"),
])
def test_a_wrong_order_is_refused_even_through_an_imperfect_calibration(rig, how, match):
    off = _rig_off(rig)
    cl, cr = off.table_corners_px["left"], off.table_corners_px["right"]
    cl, cr = {"swap-right": (cl, cr[[0, 2, 1, 3]]), "rotated": (cl[[1, 2, 3, 0]], cr[[1, 2, 3, 0]]),
              "exchanged": (cr, cl), "mirrored": (cl[[3, 2, 1, 0]], cr[[3, 2, 1, 0]])}[how]
    with pytest.raises(RigError, match=match):
        world_from_corners(off, cl, cr)


def test_clicks_off_the_corners_are_refused_as_beyond_a_calibration_error(rig):
    # The best order, but c2 clicked 250 px off its corner in both views: no
    # calibration error bends a table so.
    off = _rig_off(rig)
    cl = off.table_corners_px["left"].copy()
    cr = off.table_corners_px["right"].copy()
    cl[2] += (200.0, -150.0)
    cr[2] += (200.0, -150.0)
    with pytest.raises(RigError, match="no calibration error bends a table that far"):
        world_from_corners(off, cl, cr)
