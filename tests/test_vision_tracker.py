"""Tracker accuracy on rendered frames, height correction, filter, whitelist and duplicates."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from vision.scenes import Scene, reference_scene
from vision.scoring import TrackScore
from vision.synthetic import marker_plane
from vision.table_frame import TableFrame
from vision.tracker import Tracker


def run_tracker(scene: Scene, tracker: Tracker, frames: int, dt_s: float = 0.1) -> dict:
    """Per-frame errors of the raw measurements and of the filtered poses against the truth."""
    score, filt = TrackScore(), []
    for k in range(frames):
        t = k * dt_s
        truth = scene.poses(t)
        out = tracker.process(scene.camera.render_scene(scene.arena, truth), t)
        score.add(out, truth)
        filt += [math.hypot(out.poses[n].x_m - p["x_m"], out.poses[n].y_m - p["y_m"])
                 for n, p in truth.items() if n in out.measured]
    return {"pos_mm": score.pos_mean_mm, "pos_max_mm": score.pos_max_mm,
            "head_deg": score.head_mean_deg, "head_max_deg": score.head_max_deg,
            "filtered_mm": 1e3 * np.mean(filt), "found": score.found / score.total,
            "swaps": score.swaps}


@pytest.fixture(scope="module")
def hd() -> Scene:
    return reference_scene(1280, 720)


def test_accuracy_1280x720(hd: Scene) -> None:
    r = run_tracker(hd, Tracker(hd.arena, hd.model), frames=60)
    print(f"\n1280x720: position {r['pos_mm']:.3f} mm mean ({r['pos_max_mm']:.3f} max), heading "
          f"{r['head_deg']:.3f} deg mean ({r['head_max_deg']:.3f} max), filtered "
          f"{r['filtered_mm']:.3f} mm, found {100 * r['found']:.1f} %")
    assert r["pos_mm"] <= 1.0
    assert r["head_deg"] <= 0.5
    assert r["found"] >= 0.99
    assert r["swaps"] == 0
    assert r["filtered_mm"] <= 1.0


def test_accuracy_640x480_reported() -> None:
    scene = reference_scene(640, 480)
    r = run_tracker(scene, Tracker(scene.arena, scene.model), frames=60)
    print(f"\n640x480: position {r['pos_mm']:.3f} mm mean ({r['pos_max_mm']:.3f} max), heading "
          f"{r['head_deg']:.3f} deg mean ({r['head_max_deg']:.3f} max), filtered "
          f"{r['filtered_mm']:.3f} mm, found {100 * r['found']:.1f} %")
    # 5 cm markers are ~17-25 px here (3-4 px per module): reported, with looser bounds
    assert r["pos_mm"] <= 1.0
    assert r["head_deg"] <= 1.0
    assert r["found"] >= 0.95
    assert r["swaps"] == 0


def test_height_correction_removes_centimetre_error(hd: Scene) -> None:
    good = run_tracker(hd, Tracker(hd.arena, hd.model), frames=10)
    wrong_robots = {n: dataclasses.replace(r, height_m=0.0) for n, r in hd.arena.robots.items()}
    wrong_arena = dataclasses.replace(hd.arena, robots=wrong_robots)
    wrong = run_tracker(hd, Tracker(wrong_arena, hd.model), frames=10)
    print(f"\nheight 0.05 m: {good['pos_mm']:.3f} mm; height wrongly 0: {wrong['pos_mm']:.2f} mm "
          f"mean, {wrong['pos_max_mm']:.2f} mm max")
    assert wrong["pos_mm"] > 5.0
    assert wrong["pos_mm"] > 20 * good["pos_mm"]


def test_without_intrinsics_homography_only_is_off_by_the_height_parallax() -> None:
    scene = reference_scene(1280, 720, distortion=False)
    tracker = Tracker(scene.arena, None)
    r = run_tracker(scene, tracker, frames=5)
    assert isinstance(tracker.table_frame, TableFrame) and not tracker.table_frame.has_pose
    print(f"\nno intrinsics (homography only): {r['pos_mm']:.2f} mm mean")
    assert r["pos_mm"] > 5.0  # documented limitation: no height correction without intrinsics


def test_missed_robot_is_predicted_then_stale_then_held(hd: Scene) -> None:
    tracker = Tracker(hd.arena, hd.model)  # stale_after_s 0.15, coast_s 0.3, frames at 10 Hz
    hidden = "r3"
    poses = []
    for k in range(12):
        t = k * 0.1
        truth = hd.poses(t)
        shown = {n: p for n, p in truth.items() if not (n == hidden and 4 <= k < 10)}
        out = tracker.process(hd.camera.render_scene(hd.arena, shown), t)
        p = out.poses[hidden]
        poses.append(p)
        if 4 <= k <= 6:  # coasting on the velocity estimate within coast_s
            assert math.hypot(p.x_m - truth[hidden]["x_m"], p.y_m - truth[hidden]["y_m"]) < 0.01
    measured = [p.measured for p in poses]
    assert measured == [True] * 4 + [False] * 6 + [True] * 2
    assert [round(p.age_s, 3) for p in poses[3:11]] == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.0]
    # one missed frame is a prediction (not stale); from two on the pose is stale
    assert [p.stale for p in poses] == [False] * 5 + [True] * 5 + [False] * 2
    # past coast_s the pose is held where the prediction stopped
    assert (poses[7].x_m, poses[7].y_m) == (poses[9].x_m, poses[9].y_m)
    assert poses[6].x_m != poses[5].x_m
    r = poses[5].reading()
    assert r["stale"] == 1.0 and r["measured"] == 0.0 and r["age_s"] == pytest.approx(0.2)
    assert poses[11].reading()["measured"] == 1.0 and poses[11].reading()["age_s"] == 0.0


def test_stale_after_is_a_setting(hd: Scene) -> None:
    opts = dataclasses.replace(hd.arena.tracker, stale_after_s=0.25)
    tracker = Tracker(dataclasses.replace(hd.arena, tracker=opts), hd.model)
    stale = []
    for k in range(6):
        truth = hd.poses(0.1 * k)
        shown = {n: p for n, p in truth.items() if not (n == "r0" and k >= 2)}
        stale.append(tracker.process(hd.camera.render_scene(hd.arena, shown), 0.1 * k)
                     .poses["r0"].stale)
    assert stale == [False, False, False, False, True, True]


def test_duplicate_and_unknown_ids_are_rejected(hd: Scene) -> None:
    tracker = Tracker(hd.arena, hd.model)
    truth = hd.poses(0.0)
    d = hd.arena.dictionary_id()
    planes = hd.camera.scene_planes(hd.arena, truth)
    # a second marker with r0's id, and a marker whose id is not in the arena
    planes.append(marker_plane(d, 10, 0.0, 0.05, 0.05, 0.0, 0.05))
    planes.append(marker_plane(d, 40, 0.15, -0.1, 0.05, 0.0, 0.05))
    out = tracker.process(hd.camera.render_planes(planes), 0.0)
    assert "r0" not in out.poses  # never seen alone: both copies dropped
    assert (10, "duplicate id") in out.rejected
    assert tracker.stats["not_whitelisted"] >= 1
    assert set(out.poses) == {f"r{i}" for i in range(1, 8)}

    # once tracked, the copy nearest the prediction is kept
    tracker2 = Tracker(hd.arena, hd.model)
    tracker2.process(hd.camera.render_scene(hd.arena, truth), 0.0)
    out2 = tracker2.process(hd.camera.render_planes(planes), 0.1)
    m = out2.measured["r0"]
    assert math.hypot(m[0] - truth["r0"]["x_m"], m[1] - truth["r0"]["y_m"]) < 0.002


def test_table_frame_kept_while_the_camera_is_still_and_resolved_when_it_moves(
        hd: Scene, monkeypatch: pytest.MonkeyPatch) -> None:
    """The frame is solved once while only the noise moves the corner markers' corners (the
    largest of their 16 corners moves 0.1-0.2 px from frame to frame by noise alone, their mean
    ~0.05 px), and solved again when a camera moved by 5 mm shifts them all; the
    poses measured after the move are as accurate as before it."""
    import vision.tracker as tracker_module
    from vision.scenes import CAMERA_POSITION_M, LOOK_AT_M
    from vision.synthetic import SyntheticCamera

    solves = []
    real_solve = tracker_module.solve_table_frame

    def counting_solve(*args: object, **kwargs: object) -> TableFrame | None:
        solves.append(1)
        return real_solve(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(tracker_module, "solve_table_frame", counting_solve)
    tracker = Tracker(hd.arena, hd.model)
    moved = SyntheticCamera.looking_at(hd.model, [CAMERA_POSITION_M[0] + 0.005,
                                                  *CAMERA_POSITION_M[1:]], LOOK_AT_M,
                                       hd.camera.options)
    errors = []
    for k in range(8):
        t = 0.1 * k
        truth = hd.poses(t)
        camera = hd.camera if k < 4 else moved
        out = tracker.process(camera.render_scene(hd.arena, truth), t)
        errors.append(max(math.hypot(m[0] - truth[n]["x_m"], m[1] - truth[n]["y_m"])
                          for n, m in out.measured.items()))
        if k == 3:
            assert len(solves) == 1  # still: the first frame's solution kept
    assert len(solves) >= 2  # moved: solved again
    # negative control: a tracker that never re-solves reads the moved view off by > 1 mm
    monkeypatch.setattr(tracker_module, "SAME_VIEW_PX", math.inf)
    stuck = Tracker(hd.arena, hd.model)
    stuck.process(hd.camera.render_scene(hd.arena, hd.poses(0.0)), 0.0)
    truth = hd.poses(0.1)
    out = stuck.process(moved.render_scene(hd.arena, truth), 0.1)
    stuck_error = max(math.hypot(m[0] - truth[n]["x_m"], m[1] - truth[n]["y_m"])
                      for n, m in out.measured.items())
    print(f"\ntable frame solved {len(solves)}x in 8 frames (camera moved 5 mm at frame 4); "
          f"worst position error {1e3 * max(errors[:4]):.2f} mm before, "
          f"{1e3 * max(errors[4:]):.2f} mm after ({1e3 * stuck_error:.2f} mm if never re-solved)")
    assert max(errors[4:]) < 0.5e-3
    assert stuck_error > 1e-3
