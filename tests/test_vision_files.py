"""Arena and camera files: round trips, and every error is one line naming file:line:field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hil.errors import ConfigError
from vision.arena import load_arena
from vision.camera_model import CameraModel, load_camera
from vision.table_frame import load_table_frame, solve_table_frame

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"

GOOD = """\
dictionary: DICT_4X4_50
corner_markers:
  size_m: 0.08
  positions: {0: [-0.5, -0.3], 1: [0.5, -0.3], 2: [0.5, 0.3]}
robot_markers: {size_m: 0.05, height_m: 0.05}
robots:
  F1: 10
  L: {id: 13, height_m: 0.06}
camera: cam.yaml
tracker: {stale_after_s: 0.5}
"""


def test_example_files_load() -> None:
    arena = load_arena(EXPERIMENTS / "arena.example.yaml")
    assert set(arena.robots) == {"F1", "F2", "F3", "L"}
    assert arena.camera_path is not None and arena.camera_path.exists()
    cam = load_camera(arena.camera_path)
    assert cam.size == (1280, 720) and cam.distortion_model == "plumb_bob"


def test_arena_fields(tmp_path: Path) -> None:
    (tmp_path / "arena.yaml").write_text(GOOD)
    arena = load_arena(tmp_path / "arena.yaml")
    assert arena.corners[1] == (0.5, -0.3)
    assert arena.robots["L"].height_m == 0.06 and arena.robots["F1"].height_m == 0.05
    assert arena.camera_path == tmp_path / "cam.yaml"
    assert arena.tracker.stale_after_s == 0.5


@pytest.mark.parametrize(("old", "new", "where"), [
    ("DICT_4X4_50", "DICT_4X4_51", ":1: dictionary: 'DICT_4X4_51' is not one of"),
    ("size_m: 0.08", "size_m: -1", ":3: corner_markers.size_m: must be > 0"),
    ("2: [0.5, 0.3]", "2: [0.5]", ":4: corner_markers.positions.2: expected 2 numbers"),
    ("2: [0.5, 0.3]", "77: [0.5, 0.3]", ":4: corner_markers.positions.77: id 77 is not in"),
    ("F1: 10", "F1: 13", ":8: robots.L.id: id 13 is already used by robot 'F1'"),
    ("F1: 10", "F1: 2", ":7: robots.F1: id 2 is also a corner marker"),
    ("F1: 10", "F1: ten", ":7: robots.F1: expected an integer"),
    ("stale_after_s: 0.5", "stale_after: 0.5", "tracker.stale_after: unknown key (did you mean"),
    ("robot_markers", "robot_marker", ":5: robot_marker: unknown key (did you mean"),
])
def test_arena_errors_are_one_line(tmp_path: Path, old: str, new: str, where: str) -> None:
    path = tmp_path / "arena.yaml"
    path.write_text(GOOD.replace(old, new))
    with pytest.raises(ConfigError) as info:
        load_arena(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(path))
    assert where in msg, msg


def test_camera_round_trip_and_errors(tmp_path: Path) -> None:
    cam = CameraModel.from_fov(640, 480, 60, [-0.1, 0.02, 0, 0, 0.001], name="c")
    cam.save(tmp_path / "c.yaml")
    back = load_camera(tmp_path / "c.yaml")
    assert np.allclose(back.camera_matrix, cam.camera_matrix)
    assert np.allclose(back.dist_coeffs, cam.dist_coeffs)
    half = back.scaled(320, 240)
    assert half.fx == pytest.approx(cam.fx / 2) and half.cx == pytest.approx(159.5)

    text = (tmp_path / "c.yaml").read_text()
    bad = text.replace("distortion_model: plumb_bob", "distortion_model: equidistant")
    (tmp_path / "bad.yaml").write_text(bad)
    with pytest.raises(ConfigError, match=r"bad.yaml:\d+: distortion_model: fisheye"):
        load_camera(tmp_path / "bad.yaml")
    bad = text.replace("rows: 3\n  cols: 3", "rows: 2\n  cols: 3", 1)
    (tmp_path / "bad2.yaml").write_text(bad)
    with pytest.raises(ConfigError, match=r"bad2.yaml:\d+: camera_matrix.rows: expected 3"):
        load_camera(tmp_path / "bad2.yaml")


def test_table_frame_round_trip(tmp_path: Path) -> None:
    from vision.scenes import reference_scene

    scene = reference_scene(640, 480)
    img_pts = {i: scene.camera.project(np.column_stack([
        np.array([[x - 0.03, y + 0.03], [x + 0.03, y + 0.03], [x + 0.03, y - 0.03],
                  [x - 0.03, y - 0.03]]), np.zeros(4)]))
        for i, (x, y) in scene.arena.corners.items()}
    frame = solve_table_frame(img_pts, scene.arena.corners, 0.06, scene.model)
    assert frame is not None and frame.rms_px < 1e-3
    frame.save(tmp_path / "t.yaml")
    back = load_table_frame(tmp_path / "t.yaml")
    assert back.has_pose
    p = np.array([[0.1, 0.2, 0.05]])
    assert np.allclose(back.image_to_table(frame.table_to_image(p), 0.05), p[:, :2], atol=1e-6)


def test_table_frame_default_beside_the_arena_and_missing_named_file(tmp_path: Path) -> None:
    from vision.arena import default_table_frame_path

    path = tmp_path / "arena.yaml"
    path.write_text(GOOD)
    assert load_arena(path).table_frame_path is None  # none written yet: solved live
    default = default_table_frame_path(path)
    assert default == tmp_path / "arena.table.yaml"
    default.write_text("homography: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n")
    assert load_arena(path).table_frame_path == default  # found without a table_frame key
    path.write_text(GOOD + "table_frame: null\n")
    assert load_arena(path).table_frame_path is None  # explicitly none
    path.write_text(GOOD + "table_frame: frames/table.yaml\n")
    with pytest.raises(ConfigError) as info:
        load_arena(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{path}:11: table_frame: no such file")
    assert "hil calibrate arena" in msg
    # `hil calibrate arena` loads it before the file exists
    assert load_arena(path, require_table_frame=False).table_frame_path == \
        tmp_path / "frames" / "table.yaml"
