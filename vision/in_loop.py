"""Camera pose sources for the runner: the real tracker on rendered frames (sim backend) or on
a live capture (hardware). The experiment/lab glue that builds them is ``hil/pose_camera.py``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.interfaces import PoseSource
from vision.arena import Arena
from vision.camera_model import CameraModel
from vision.synthetic import SyntheticCamera
from vision.tracker import Tracker, TrackOutput


@dataclass(frozen=True)
class CameraView:
    """The last frame the tracker saw, for the recording and the live view: the image, what was
    detected on it, the intrinsics and (when known) the table → camera pose (OpenCV convention:
    ``x_cam = R(rvec) x_table + tvec``)."""

    t_s: float
    image: np.ndarray
    output: TrackOutput
    model: CameraModel | None
    rvec: np.ndarray | None = None
    tvec: np.ndarray | None = None
    arena: Arena | None = None


def _tracker_events(tracker: Tracker, source: Any) -> list[tuple[str, str, str]]:
    """A marker id seen more than once since the last call: one event (the tracker kept the
    copy nearest the robot's prediction, or refused them all)."""
    seen = int(tracker.stats.get("duplicates", 0))
    new, source._duplicates_seen = seen - source._duplicates_seen, seen
    out = source.last_output
    refused = sorted({mid for mid, why in (out.rejected if out is not None else [])
                      if why == "duplicate id"})
    if new <= 0:
        return []
    detail = (f"{new} frame(s) with a marker id seen twice; kept the copy nearest the robot's "
              "prediction" + (f", refused id(s) {refused}" if refused else ""))
    return [("", "tracker_duplicate_id", detail)]


def _readings(out: TrackOutput) -> dict[str, dict[str, float]]:
    return {name: p.reading() for name, p in out.poses.items()}


class SyntheticCameraPoseSource(PoseSource):
    """Renders the world with a synthetic camera each read and runs the tracker on the frame."""

    def __init__(self, world: Any, arena: Arena, camera: SyntheticCamera,
                 tracker: Tracker) -> None:
        self.world, self.arena, self.camera, self.tracker = world, arena, camera, tracker
        self.last_image: np.ndarray | None = None
        self.last_output: TrackOutput | None = None
        self.render_s = 0.0
        self.track_s = 0.0
        self.frames = 0
        #: robots whose marker also lies on the table (a duplicate id for the tracker)
        self.duplicate_markers: set[str] = set()
        self._duplicates_seen = 0

    def _duplicates(self) -> list[tuple[int, float, float]]:
        xy = np.array(list(self.arena.corners.values()), dtype=float)
        cx, cy = xy.mean(axis=0) if len(xy) else (0.0, 0.0)
        return [(self.arena.robots[n].marker_id, float(cx), float(cy))
                for n in sorted(self.duplicate_markers) if n in self.arena.robots]

    def read(self, t_s: float) -> dict[str, dict[str, float]]:
        t0 = time.perf_counter()
        image = self.camera.render_world(self.arena, self.world, self._duplicates())
        t1 = time.perf_counter()
        out = self.tracker.process(image, t_s)
        self.render_s += t1 - t0
        self.track_s += time.perf_counter() - t1
        self.frames += 1
        self.last_image, self.last_output = image, out
        return _readings(out)

    def drain_events(self) -> list[tuple[str, str, str]]:
        return _tracker_events(self.tracker, self)

    def camera_view(self) -> CameraView | None:
        """The frame of the last ``read`` (None before the first)."""
        if self.last_image is None or self.last_output is None:
            return None
        cam = self.camera
        return CameraView(self.last_output.t_s, self.last_image, self.last_output, cam.model,
                          cam.rvec, cam.tvec, self.arena)


class CapturePoseSource(PoseSource):
    """A live camera: the newest frame, stamped on arrival, mapped to run time."""

    def __init__(self, source: Any, tracker: Tracker) -> None:
        self.source, self.tracker = source, tracker
        self._last_index = -1
        self._last: dict[str, dict[str, float]] = {}
        self._view: CameraView | None = None
        self._duplicates_seen = 0
        self.last_output: TrackOutput | None = None

    def open(self) -> None:
        self.source.open()

    def close(self) -> None:
        self.source.close()

    def read(self, t_s: float) -> dict[str, dict[str, float]]:
        frame = self.source.latest() or self.source.read()
        if frame.index == self._last_index:
            return self._last  # no newer frame this tick: the last poses stand
        # the frame's arrival (monotonic) expressed in run time
        t_frame = t_s - (time.monotonic() - frame.t_s)
        self._last_index = frame.index
        out = self.tracker.process(frame.image, t_frame)
        self.last_output = out
        table = self.tracker.table_frame
        self._view = CameraView(t_frame, frame.image, out, self.tracker.camera,
                                None if table is None else table.rvec,
                                None if table is None else table.tvec, self.tracker.arena)
        self._last = _readings(out)
        return self._last

    def camera_view(self) -> CameraView | None:
        """The newest processed frame (None before the first)."""
        return self._view

    def drain_events(self) -> list[tuple[str, str, str]]:
        return _tracker_events(self.tracker, self)


def auto_camera_pose(arena: Arena, model: CameraModel) -> tuple[list[float], list[float]]:
    """Above the corner markers' centre, high enough to see them all, tilted ~10° along y."""
    xy = np.array(list(arena.corners.values()))
    lo, hi = xy.min(axis=0) - arena.corner_size_m, xy.max(axis=0) + arena.corner_size_m
    centre = (lo + hi) / 2
    span = hi - lo
    h = 1.15 * max(span[0] * model.fx / model.width, span[1] * model.fy / model.height)
    return [float(centre[0]), float(centre[1] - 0.18 * h), float(h)], \
        [float(centre[0]), float(centre[1]), 0.0]
