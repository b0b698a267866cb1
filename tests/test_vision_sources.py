"""Frame sources: image folders, video files, and the newest-frame capture thread."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from hil.errors import CameraError
from vision.sources import CaptureSource, ImageFolderSource, VideoFileSource, open_source


def frames(n: int) -> list[np.ndarray]:
    out = []
    for k in range(n):
        img = np.full((48, 64, 3), 40, np.uint8)
        cv2.putText(img, str(k), (5, 40), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (255, 255, 255), 2)
        out.append(img)
    return out


def write_video(path: Path, n: int, fps: float = 20.0) -> bool:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, (64, 48))
    if not writer.isOpened():
        return False
    for img in frames(n):
        writer.write(img)
    writer.release()
    return path.exists() and path.stat().st_size > 0


def test_image_folder(tmp_path: Path) -> None:
    for k, img in enumerate(frames(3)):
        cv2.imwrite(str(tmp_path / f"img_{k}.png"), img)
    (tmp_path / "notes.txt").write_text("not an image")
    with open_source(str(tmp_path), fps=5.0) as src:
        got = list(src)
    assert [f.index for f in got] == [0, 1, 2]
    assert [f.t_s for f in got] == pytest.approx([0.0, 0.2, 0.4])
    assert got[0].image.shape == (48, 64, 3)
    (tmp_path / "empty").mkdir()
    with pytest.raises(CameraError, match="no images"):
        ImageFolderSource(tmp_path / "empty")


def test_video_file(tmp_path: Path) -> None:
    path = tmp_path / "v.avi"
    if not write_video(path, 6):
        pytest.skip("no MJPG writer in this OpenCV build")
    with VideoFileSource(path) as src:
        got = list(src)
    assert len(got) == 6
    assert [f.t_s for f in got] == pytest.approx([k / 20.0 for k in range(6)])
    with pytest.raises(CameraError, match="no such file"):
        VideoFileSource(tmp_path / "missing.avi").open()


def test_capture_keeps_only_the_newest_frame(tmp_path: Path) -> None:
    path = tmp_path / "v.avi"
    if not write_video(path, 200):
        pytest.skip("no MJPG writer in this OpenCV build")
    # a video file opened as a capture: the grab thread drains it as fast as it decodes
    with CaptureSource(str(path), timeout_s=2.0) as src:
        first = src.read()
        time.sleep(0.05)
        second = src.read()
        assert first is not None and second is not None
        assert second.index > first.index + 1  # frames in between were dropped, not queued
        assert second.t_s > first.t_s  # monotonic arrival stamps
        latest = src.latest()
        assert latest is not None and latest.index >= second.index
    with pytest.raises(CameraError, match="cannot open"):
        CaptureSource(str(tmp_path / "nothing.avi")).open()
