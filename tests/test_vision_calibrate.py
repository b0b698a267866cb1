"""Intrinsics from rendered ChArUco views; poor coverage gets advice; arena calibration."""

from __future__ import annotations

import numpy as np
import pytest

from hil.errors import HilError
from vision.calibrate import calibrate_arena, calibrate_intrinsics, charuco_board
from vision.camera_model import CameraModel
from vision.scenes import reference_scene
from vision.synthetic import charuco_views


@pytest.fixture(scope="module")
def truth() -> CameraModel:
    cam = CameraModel.from_fov(960, 540, 65.0, [-0.15, 0.06, 0.001, -0.0005, 0.0])
    cam.camera_matrix[0, 2] += 11.0
    cam.camera_matrix[1, 2] -= 7.0
    cam.camera_matrix[1, 1] *= 1.004
    return cam


@pytest.fixture(scope="module")
def board():  # type: ignore[no-untyped-def]
    return charuco_board((7, 5), 0.03, 0.022, "DICT_5X5_100")


def test_recovers_rendered_camera(truth: CameraModel, board) -> None:  # type: ignore[no-untyped-def]
    views = charuco_views(truth, board, 15, seed=3)
    result = calibrate_intrinsics([(f"v{i}", v) for i, v in enumerate(views)], board)
    print("\n" + result.report())
    est = result.camera
    for name in ("fx", "fy", "cx", "cy"):
        assert abs(getattr(est, name) / getattr(truth, name) - 1) < 0.01, name
    assert abs(est.fx - truth.fx) < 3 and abs(est.cx - truth.cx) < 3
    assert abs(est.dist_coeffs[0] - truth.dist_coeffs[0]) < 0.02
    assert result.rms_px < 0.5
    assert not result.poor


def test_poor_coverage_gets_advice(truth: CameraModel, board) -> None:  # type: ignore[no-untyped-def]
    views = charuco_views(truth, board, 6, seed=4, poor=True)
    result = calibrate_intrinsics([(f"v{i}", v) for i, v in enumerate(views)], board)
    text = result.report()
    print("\n" + text)
    assert result.poor
    assert "tilt the board" in text
    assert "top-left" in text and "move the board there" in text
    assert "take 15-25 views" in text


def test_rejects_views_with_too_few_corners(truth: CameraModel, board) -> None:  # type: ignore[no-untyped-def]
    views = charuco_views(truth, board, 4, seed=5)
    blank = np.full_like(views[0], 128)
    named = [(f"v{i}", v) for i, v in enumerate(views)] + [("blank.png", blank)]
    result = calibrate_intrinsics(named, board)
    rejected = [v for v in result.views if not v.used]
    assert [v.name for v in rejected] == ["blank.png"]
    assert "0 corners < 8" in rejected[0].reason
    with pytest.raises(HilError, match="only 0 usable views"):
        calibrate_intrinsics([("blank.png", blank)] * 3, board)


def test_arena_calibration_residuals_and_pose() -> None:
    scene = reference_scene(1280, 720)
    image = scene.camera.render_scene(scene.arena, {})
    cal = calibrate_arena(image, scene.arena, scene.model)
    text = cal.report()
    print("\n" + text)
    assert sorted(cal.found) == [0, 1, 2, 3]
    # corner residuals carry the detector's sub-pixel corner bias (~0.3-1 px on 6 cm markers)
    assert max(cal.residual_mm.values()) < 3.0
    pos = cal.frame.camera_position_m
    assert pos is not None
    assert np.allclose(pos, [0.0, -0.45, 1.0], atol=0.005)
    assert "id 0:" in text and "mm" in text
    homography_only = calibrate_arena(image, scene.arena, None)
    assert not homography_only.frame.has_pose
    assert "cannot be corrected" in homography_only.report()
