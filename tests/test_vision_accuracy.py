"""Tracker accuracy on frames of the independent ray-cast renderer (tilted camera, raised markers).

``vision.raycast`` shares no rendering code with ``vision.synthetic`` (per-pixel rays through the
lens model, exact marker bits, jittered supersampling): a bias of the tracker cannot hide in the
renderer's own approximations. Targets (issue 11): mean ≤ 0.3 mm and ≤ 0.2° at 1280×720,
≤ 0.6 mm and ≤ 0.5° at 640×480, every marker found, no id swaps. Timing is in
benchmarks/bench_tracker.py, not here.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from vision.raycast import RaycastCamera, RaycastOptions
from vision.scenes import reference_scene
from vision.scoring import TrackScore
from vision.table_frame import marker_corners_3d
from vision.tracker import MarkerDetector, Tracker

TARGETS = {(1280, 720): (0.3, 0.2), (640, 480): (0.6, 0.5)}


@pytest.mark.parametrize(("width", "height"), list(TARGETS))
def test_accuracy_on_independent_renders(width: int, height: int) -> None:
    scene = reference_scene(width, height)
    cam = RaycastCamera(scene.model, scene.camera.rvec, scene.camera.tvec,
                        RaycastOptions(supersample=4, seed=3))
    tracker = Tracker(scene.arena, scene.model)
    score = TrackScore()
    for k in range(3):
        t = 0.37 * k
        truth = scene.poses(t)
        score.add(tracker.process(cam.render(scene.arena, truth), t), truth)
    pos_mm, head_deg = score.pos_mean_mm, score.head_mean_deg
    found, total, swaps = score.found, score.total, score.swaps
    print(f"\n{width}x{height} ray-cast: {pos_mm:.3f} mm, {head_deg:.3f} deg mean, "
          f"found {found}/{total}")
    max_mm, max_deg = TARGETS[(width, height)]
    assert found == total
    assert swaps == 0
    assert pos_mm <= max_mm
    assert head_deg <= max_deg


def test_edge_refinement_lands_on_the_true_corners() -> None:
    """Corners within a tenth of a pixel of the projected truth on average, with no bias
    outward (corners outside the black square) or inward."""
    scene = reference_scene(1280, 720)
    cam = RaycastCamera(scene.model, scene.camera.rvec, scene.camera.tvec,
                        RaycastOptions(supersample=4, seed=5))
    truth = scene.poses(0.0)
    image = cam.render(scene.arena, truth)
    by_id = {r.marker_id: r for r in scene.arena.robots.values()}
    errs, radial = [], []
    for refinement in ("none", "edge"):
        corners, ids = MarkerDetector(scene.arena.dictionary_id(), refinement,
                                      camera=scene.model).detect(image)
        e, out = [], []
        for c, i in zip(corners, ids, strict=True):
            r = by_id.get(int(i))
            if r is None:
                continue
            p = truth[r.name]
            true_px = cam.project(marker_corners_3d(p["x_m"], p["y_m"], r.size_m,
                                                    p["theta_rad"], r.height_m))
            d = c - true_px
            e.append(np.linalg.norm(d, axis=1))
            away = true_px - true_px.mean(axis=0)
            out.append((d * away).sum(axis=1) / np.linalg.norm(away, axis=1))
        errs.append(float(np.mean(e)))
        radial.append(float(np.mean(out)))
    print(f"\ncorner error: none {errs[0]:.3f} px, edge {errs[1]:.3f} px; "
          f"outward bias edge {radial[1]:+.3f} px")
    assert errs[1] < 0.1
    assert errs[1] < errs[0] / 3
    assert abs(radial[1]) < 0.05


PHOTO = Path(__file__).resolve().parent / "data" / "aruco_6x6_photo.jpg"  # tests/data/README.md
PHOTO_IDS = [23, 40, 62, 98, 124, 203]


def _diagonal_probes(gray: np.ndarray, corners: np.ndarray, modules: int,
                     reach: float = 0.45) -> tuple[np.ndarray, np.ndarray]:
    """Mean grey of a 3×3 cloud (0.5 px apart) ``reach`` modules inside and outside each corner,
    along the diagonal from the marker's centre: (inner, outer), M×4 each."""
    centre = corners.mean(axis=1, keepdims=True)
    u = corners - centre
    u /= np.linalg.norm(u, axis=2, keepdims=True)
    module = np.linalg.norm(corners - np.roll(corners, -1, axis=1), axis=2).mean(axis=1) / modules
    cloud = np.array([[dx, dy] for dx in (-0.5, 0.0, 0.5) for dy in (-0.5, 0.0, 0.5)])

    def grey(points: np.ndarray) -> np.ndarray:
        m = (points[:, :, None, :] + cloud).astype(np.float32).reshape(1, -1, 2)
        v = cv2.remap(gray, m, None, cv2.INTER_LINEAR).astype(np.float64)
        return v.reshape(*points.shape[:2], len(cloud)).mean(axis=2)

    step = reach * module[:, None, None] * u
    return grey(corners - step), grey(corners + step)


def test_edge_refinement_on_a_real_photograph() -> None:
    """On a real photograph (printed markers, JPEG, no intrinsics) every edge-refined corner sits
    on the corner of the black square: a probe 0.45 module inside it along the diagonal is darker
    than the mid grey, one 0.45 module outside lighter — the symptom of issue 11 (corners 2-5 px
    outside the square) fails the first, as the same corners pushed 2.5 px outward all do here
    (negative control); and no corner moves more than 1.5 px from the detector's."""
    gray = cv2.imread(str(PHOTO), cv2.IMREAD_GRAYSCALE)
    assert gray is not None, PHOTO
    dictionary = cv2.aruco.DICT_6X6_250
    modules = cv2.aruco.getPredefinedDictionary(dictionary).markerSize + 2
    found = {}
    for refinement in ("none", "edge"):
        corners, ids = MarkerDetector(dictionary, refinement).detect(gray)
        found[refinement] = dict(zip(ids.tolist(), corners, strict=True))
    assert sorted(found["edge"]) == PHOTO_IDS
    edge = np.array([found["edge"][i] for i in PHOTO_IDS])
    raw = np.array([found["none"][i] for i in PHOTO_IDS])
    moved = np.linalg.norm(edge - raw, axis=2)
    inner, outer = _diagonal_probes(gray, edge, modules)
    mid = 0.5 * (np.median(inner) + np.median(outer))  # between the black border and the paper
    outward = edge + 2.5 * (edge - edge.mean(axis=1, keepdims=True)) / np.linalg.norm(
        edge - edge.mean(axis=1, keepdims=True), axis=2, keepdims=True)
    pushed_inner, _ = _diagonal_probes(gray, outward, modules)
    print(f"\nphoto: inner probes {inner.mean():.0f} (max {inner.max():.0f}), outer "
          f"{outer.mean():.0f} (min {outer.min():.0f}), mid {mid:.0f}; pushed 2.5 px out: inner "
          f"min {pushed_inner.min():.0f}; moved from the detector's {moved.mean():.2f} px mean, "
          f"{moved.max():.2f} max")
    assert inner.max() < mid
    assert outer.min() > mid
    assert pushed_inner.min() > mid  # every corner 2.5 px outside the square is seen
    assert moved.max() < 1.5
