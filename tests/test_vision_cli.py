"""The vision commands on rendered files: board, markers, calibrate intrinsics/arena, track."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from hil.cli import main
from vision.calibrate import charuco_board
from vision.camera_model import load_camera
from vision.scenes import reference_camera, reference_scene
from vision.synthetic import charuco_views


def write_arena(folder: Path, camera: str | None = "camera.yaml") -> Path:
    scene = reference_scene(1280, 720)
    corners = "\n".join(f"    {i}: [{x}, {y}]" for i, (x, y) in scene.arena.corners.items())
    robots = "\n".join(f"  {r.name}: {r.marker_id}" for r in scene.arena.robots.values())
    text = (f"dictionary: {scene.arena.dictionary}\ncorner_markers:\n  size_m: "
            f"{scene.arena.corner_size_m}\n  positions:\n{corners}\n"
            f"robot_markers: {{size_m: 0.05, height_m: 0.05}}\nrobots:\n{robots}\n")
    if camera:
        text += f"camera: {camera}\n"
    path = folder / "arena.yaml"
    path.write_text(text)
    scene.model.save(folder / "camera.yaml")
    return path


def _pdf_pages(path: Path) -> tuple[list[list[float]], bytes]:
    """The MediaBoxes [pt] of a PDF and its decompressed content streams."""
    import zlib

    raw = path.read_bytes()
    boxes = [[float(v) for v in m.group(1).split()]
             for m in re.finditer(rb"/MediaBox\s*\[([^\]]*)\]", raw)]
    streams = b""
    for m in re.finditer(rb"stream\r?\n(.*?)endstream", raw, re.S):
        try:
            streams += zlib.decompress(m.group(1))
        except zlib.error:
            streams += m.group(1)
    return boxes, streams


def test_board_sheet_is_vector_on_the_paper(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["board", "--squares", "7x5", "--square-m", "0.03", "--marker-m", "0.022",
                 "--paper", "A4", "-o", str(tmp_path / "board.pdf")]) == 0
    boxes, streams = _pdf_pages(tmp_path / "board.pdf")
    # A4 turned landscape (the 210 x 150 mm board needs 230 mm across with margins)
    assert boxes == [[0.0, 0.0, pytest.approx(297 / 25.4 * 72), pytest.approx(210 / 25.4 * 72)]]
    raw = (tmp_path / "board.pdf").read_bytes()
    assert b"/Subtype /Image" not in raw  # no raster
    assert streams.count(b"h\n\nf") > 100  # filled closed paths: the squares and modules
    png = cv2.imread(str(tmp_path / "board.png"), cv2.IMREAD_GRAYSCALE)
    assert png is not None and png.shape[1] == pytest.approx(297 / 25.4 * 300, abs=2)
    # true size: the 22 mm markers measure 22 mm on the 300-dpi preview
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100))
    corners, ids, _ = det.detectMarkers(png)
    assert sorted(np.asarray(ids).reshape(-1)) == list(range(17))
    sides = [np.linalg.norm(np.diff(c.reshape(4, 2), axis=0, append=c.reshape(4, 2)[:1]),
                            axis=1).mean() for c in corners]
    assert float(np.mean(sides)) * 25.4 / 300 == pytest.approx(22.0, abs=0.1)
    assert "wrote" in capsys.readouterr().out

    # inverted: white on black, found only by detectInvertedMarker
    assert main(["board", "--inverted", "--paper", "Letter", "-o", str(tmp_path / "inv.pdf")]) == 0
    inv = cv2.imread(str(tmp_path / "inv.png"), cv2.IMREAD_GRAYSCALE)
    assert inv is not None
    _, ids, _ = det.detectMarkers(inv)
    assert ids is None or len(ids) < 3
    params = cv2.aruco.DetectorParameters()
    params.detectInvertedMarker = True
    inv_det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100),
                                      params)
    _, ids, _ = inv_det.detectMarkers(inv)
    assert sorted(np.asarray(ids).reshape(-1)) == list(range(17))


def test_board_that_does_not_fit_is_an_error_naming_sizes(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["board", "--squares", "5x7", "--square-m", "0.04", "--marker-m", "0.03",
                 "--paper", "A4", "-o", str(tmp_path / "b.pdf")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "board 200 x 280 mm" in err and "A4 (210 x 297 mm" in err
    assert not (tmp_path / "b.pdf").exists()
    assert main(["board", "--squares", "5x7", "--square-m", "0.04", "--marker-m", "0.03",
                 "--paper", "A3", "-o", str(tmp_path / "b.pdf")]) == 0
    assert main(["board", "--paper", "B5", "-o", str(tmp_path / "c.pdf")]) == 2
    assert "--paper: paper 'B5' is not one of" in capsys.readouterr().err


def test_marker_sheet_is_vector_and_true_size(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    arena = write_arena(tmp_path)
    assert main(["markers", "--arena", str(arena), "--paper", "200x250",
                 "-o", str(tmp_path / "m.pdf")]) == 0
    boxes, _ = _pdf_pages(tmp_path / "m.pdf")
    assert boxes and all(b[2:] == [pytest.approx(200 / 25.4 * 72), pytest.approx(250 / 25.4 * 72)]
                         for b in boxes)
    assert b"/Subtype /Image" not in (tmp_path / "m.pdf").read_bytes()
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    found, sides = [], {}
    for page in sorted(tmp_path.glob("m*.png")):
        img = cv2.imread(str(page), cv2.IMREAD_GRAYSCALE)
        assert img is not None
        corners, ids, _ = det.detectMarkers(img)
        for c, i in zip(corners, np.asarray(ids).reshape(-1), strict=True):
            found.append(int(i))
            q = c.reshape(4, 2)
            sides[int(i)] = np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1).mean() * 25.4 / 300
    assert sorted(found) == [0, 1, 2, 3, *range(10, 18)]
    assert sides[0] == pytest.approx(60.0, abs=0.15)  # corner markers 6 cm
    assert sides[10] == pytest.approx(50.0, abs=0.15)  # robot markers 5 cm
    assert main(["markers", "--ids", "0", "--size-m", "0.3", "-o", str(tmp_path / "x.pdf")]) == 2
    assert "marker 0 of 300 mm" in capsys.readouterr().err


def test_calibrate_intrinsics_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = reference_camera(960, 540)
    board = charuco_board((7, 5), 0.03, 0.022, "DICT_5X5_100")
    views = tmp_path / "views"
    views.mkdir()
    for i, img in enumerate(charuco_views(truth, board, 12, seed=7)):
        cv2.imwrite(str(views / f"view_{i:02d}.png"), img)
    out = tmp_path / "camera.yaml"
    assert main(["calibrate", "intrinsics", str(views), "--squares", "7x5", "--square-m", "0.03",
                 "--marker-m", "0.022", "--dictionary", "DICT_5X5_100", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "RMS reprojection error" in text and "per view:" in text and "coverage" in text
    cam = load_camera(out)
    assert cam.fx == pytest.approx(truth.fx, rel=0.01)
    assert cam.cy == pytest.approx(truth.cy, rel=0.01)


def test_calibrate_arena_and_track(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    arena = write_arena(tmp_path)
    scene = reference_scene(1280, 720)
    cv2.imwrite(str(tmp_path / "empty.png"), scene.camera.render_scene(scene.arena, {}))
    assert main(["calibrate", "arena", str(tmp_path / "empty.png"), "--arena", str(arena),
                 "-o", str(tmp_path / "table.yaml")]) == 0
    text = capsys.readouterr().out
    assert "residual per corner marker" in text and "camera at x" in text
    assert (tmp_path / "table.yaml").exists()
    assert "uses it once the arena says `table_frame:" in text  # not where track looks

    frames = tmp_path / "frames"
    frames.mkdir()
    truths = []
    for k in range(4):
        truth = scene.poses(0.1 * k)
        truths.append(truth)
        cv2.imwrite(str(frames / f"f{k:03d}.png"), scene.camera.render_scene(scene.arena, truth))
    assert main(["track", str(frames), "--arena", str(arena), "--json", "--annotate",
                 str(tmp_path / "ann")]) == 0
    captured = capsys.readouterr()
    assert "table frame:" not in captured.err  # none beside the arena: solved live
    lines = [json.loads(x) for x in captured.out.splitlines()]
    assert [x["frame"] for x in lines] == [0, 1, 2, 3]
    assert lines[2]["t"] == pytest.approx(0.2)
    for rec, truth in zip(lines, truths, strict=True):
        assert set(rec["robots"]) == set(truth)
        for name, p in rec["robots"].items():
            assert math.hypot(p["x"] - truth[name]["x_m"], p["y"] - truth[name]["y_m"]) < 0.003
            assert p["stale"] is False and p["measured"] is True and p["age_s"] == 0.0
    assert len(list((tmp_path / "ann").glob("*.png"))) == 4

    assert main(["track", str(frames), "--arena", str(arena)]) == 0  # live table
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:2] == ["t_s", "frame"] and len(table) == 5


def test_bad_arena_is_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    arena = write_arena(tmp_path)
    arena.write_text(arena.read_text().replace("DICT_4X4_50", "DICT_4X4_5O"))
    assert main(["track", str(tmp_path), "--arena", str(arena)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "arena.yaml:1: dictionary:" in err


def test_calibrate_intrinsics_from_video_prints_advice(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    truth = reference_camera(640, 360)
    board = charuco_board((7, 5), 0.03, 0.022, "DICT_5X5_100")
    video = tmp_path / "views.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 5.0, (640, 360))
    if not writer.isOpened():
        pytest.skip("no MJPG writer in this OpenCV build")
    for img in charuco_views(truth, board, 5, seed=8, poor=True):
        writer.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    writer.release()
    out = tmp_path / "camera.yaml"
    assert main(["calibrate", "intrinsics", str(video), "--every", "1", "--strict",
                 "-o", str(out)]) == 1
    text = capsys.readouterr().out
    assert "views.avi#4" in text
    assert "advice (coverage is poor):" in text and "tilt the board" in text
    assert out.exists()


def test_calibrated_table_frame_is_found_by_track(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    arena = write_arena(tmp_path)
    scene = reference_scene(1280, 720)
    cv2.imwrite(str(tmp_path / "empty.png"), scene.camera.render_scene(scene.arena, {}))
    assert main(["calibrate", "arena", str(tmp_path / "empty.png"), "--arena", str(arena)]) == 0
    assert (tmp_path / "arena.table.yaml").exists()
    assert "uses it (found beside the arena)" in capsys.readouterr().out
    frames = tmp_path / "frames"
    frames.mkdir()
    truth = scene.poses(0.0)
    hidden = dict(truth)
    del hidden["r2"]
    # frames of the robots only (no corner markers): only the stored table frame places them
    planes = scene.camera.scene_planes(scene.arena, truth)[len(scene.arena.corners):]
    cv2.imwrite(str(frames / "f000.png"), scene.camera.render_planes(planes))
    planes = scene.camera.scene_planes(scene.arena, hidden)[len(scene.arena.corners):]
    cv2.imwrite(str(frames / "f001.png"), scene.camera.render_planes(planes))
    assert main(["track", str(frames), "--arena", str(arena), "--json"]) == 0
    captured = capsys.readouterr()
    assert f"table frame: {tmp_path / 'arena.table.yaml'}" in captured.err
    first, second = (json.loads(x) for x in captured.out.splitlines())
    for name, p in first["robots"].items():
        assert math.hypot(p["x"] - truth[name]["x_m"], p["y"] - truth[name]["y_m"]) < 0.003
    r2 = second["robots"]["r2"]
    assert r2["measured"] is False and r2["age_s"] == pytest.approx(0.1)
    assert r2["stale"] is False  # one missed frame (0.1 s <= stale_after_s 0.15 s)


def test_missing_table_frame_named_in_arena_is_one_line_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    arena = write_arena(tmp_path)
    arena.write_text(arena.read_text() + "table_frame: lost.yaml\n")
    assert main(["track", str(tmp_path), "--arena", str(arena)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert f"arena.yaml:{len(arena.read_text().splitlines())}: table_frame: no such file" in err
