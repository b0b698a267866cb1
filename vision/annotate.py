"""Frames with the tracker's view drawn on them (markers, robot names, headings), for people."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from vision.tracker import Tracker, TrackOutput

VIDEO_SUFFIXES = {".mp4": "mp4v", ".avi": "MJPG"}


def draw(image: np.ndarray, out: TrackOutput, tracker: Tracker) -> np.ndarray:
    """A BGR copy of ``image`` with detections (green), poses and headings, stale in red."""
    img = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    if out.corners_px:
        ids = np.array(list(out.corners_px), dtype=np.int32)
        corners = [c.reshape(1, 4, 2).astype(np.float32) for c in out.corners_px.values()]
        cv2.aruco.drawDetectedMarkers(img, corners, ids, (0, 200, 0))
    frame = tracker.table_frame
    if frame is None:
        cv2.putText(img, "no table frame (corner markers not seen)", (10, 25),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 255), 2)
        return img
    for name, p in out.poses.items():
        h = tracker.arena.robots[name].height_m
        ends = np.array([[p.x_m, p.y_m, h],
                         [p.x_m + 0.05 * math.cos(p.theta_rad),
                          p.y_m + 0.05 * math.sin(p.theta_rad), h]])
        if not frame.has_pose:
            ends = ends[:, :2]
        a, b = frame.table_to_image(ends)
        colour = (0, 0, 255) if p.stale else (255, 128, 0)
        cv2.arrowedLine(img, tuple(int(v) for v in a), tuple(int(v) for v in b), colour, 2,
                        tipLength=0.3)
        cv2.putText(img, f"{name} {p.x_m:+.3f},{p.y_m:+.3f}", (int(a[0]) + 8, int(a[1]) - 8),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    cv2.putText(img, f"t {out.t_s:.2f} s", (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.7,
                (255, 255, 255), 2)
    return img


class Annotator:
    """Writes annotated frames into a folder (PNG per frame) or a video file (.mp4, .avi)."""

    def __init__(self, out: str | Path, fps: float = 10.0) -> None:
        self.out = Path(out)
        self.fps = fps
        self._writer: cv2.VideoWriter | None = None
        self._count = 0
        if self.out.suffix.lower() not in VIDEO_SUFFIXES:
            self.out.mkdir(parents=True, exist_ok=True)

    def write(self, image: np.ndarray, out: TrackOutput, tracker: Tracker) -> None:
        img = draw(image, out, tracker)
        suffix = self.out.suffix.lower()
        if suffix in VIDEO_SUFFIXES:
            if self._writer is None:
                self.out.parent.mkdir(parents=True, exist_ok=True)
                fourcc = cv2.VideoWriter.fourcc(*VIDEO_SUFFIXES[suffix])
                self._writer = cv2.VideoWriter(str(self.out), fourcc, self.fps,
                                               (img.shape[1], img.shape[0]))
            self._writer.write(img)
        else:
            cv2.imwrite(str(self.out / f"frame_{self._count:06d}.png"), img)
        self._count += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
