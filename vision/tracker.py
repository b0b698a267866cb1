"""ArUco marker tracker: image → each robot's pose (x, y [m], heading [rad]) in the table frame.

Per frame: ``ArucoDetector`` with sub-pixel corner refinement → keep whitelisted ids (arena's
corner and robot markers) → reject duplicated ids (keep the one nearest the robot's prediction,
else drop all) → corner markers update the table frame (unless a stored one is given) → each
robot marker's corners are undistorted and their rays intersected with the plane z = h of the
marker (see ``vision.table_frame``) → markers whose side differs from the configured size by more
than ``max_size_error`` are rejected → an alpha-beta filter per robot carries the pose through
missed detections and marks it stale ``stale_after_s`` after the last detection (then holds it).

Heading: the direction from the marker's centre to the midpoint of its top edge (corners 0→1),
estimated from all four edges: (up + left-rotated right vector)/2 — same convention, less noise.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from vision.arena import Arena, TrackerOptions
from vision.camera_model import CameraModel
from vision.table_frame import TableFrame, solve_table_frame

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrackedPose:
    """A robot's filtered pose in the table frame; ``seen``: measured in this frame."""

    x_m: float
    y_m: float
    theta_rad: float
    stale: bool
    seen: bool
    age_s: float

    def reading(self) -> dict[str, float]:
        return {"x_m": self.x_m, "y_m": self.y_m, "theta_rad": self.theta_rad,
                "stale": 1.0 if self.stale else 0.0}


@dataclass
class TrackOutput:
    """One frame's result: filtered poses, raw measurements, and what was detected."""

    t_s: float
    poses: dict[str, TrackedPose] = field(default_factory=dict)
    measured: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    corners_px: dict[int, np.ndarray] = field(default_factory=dict)
    rejected: list[tuple[int, str]] = field(default_factory=list)
    table_frame_ok: bool = False


def make_detector(dictionary: int, subpix_window: float = 1.0) -> cv2.aruco.ArucoDetector:
    """ArucoDetector with sub-pixel corner refinement (window relative to the module size)."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.relativeCornerRefinmentWinSize = float(subpix_window)
    params.cornerRefinementWinSize = 5
    params.cornerRefinementMaxIterations = 30
    params.cornerRefinementMinAccuracy = 0.01
    # bit sampling: 10 px per module and a 30 % ignored margin per cell decode small (3-4 px per
    # module) markers far more reliably than the defaults (4, 0.13): 93 % -> 99 % of 5 cm markers
    # found at 640x480 over 1 m, for ~no time (whitelist and size checks guard false ids)
    params.perspectiveRemovePixelPerCell = 10
    params.perspectiveRemoveIgnoredMarginPerCell = 0.3
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(dictionary), params,
                                   cv2.aruco.RefineParameters())


class AlphaBeta:
    """Constant-velocity alpha-beta filter on (x, y, unwrapped heading)."""

    def __init__(self, alpha: float, beta: float) -> None:
        self.alpha, self.beta = alpha, beta
        self.x: np.ndarray | None = None
        self.v = np.zeros(3)
        self.t_s = 0.0
        self.t_meas_s = -math.inf

    def predict(self, t_s: float, coast: bool) -> np.ndarray:
        assert self.x is not None
        dt = t_s - self.t_s
        return self.x + self.v * dt if coast else self.x.copy()

    def update(self, t_s: float, z: np.ndarray, reset: bool) -> None:
        if self.x is None or reset:
            self.x, self.v, self.t_s, self.t_meas_s = z.copy(), np.zeros(3), t_s, t_s
            return
        dt = t_s - self.t_s
        z = z.copy()
        pred = self.x + self.v * dt
        z[2] = pred[2] + math.remainder(z[2] - pred[2], math.tau)
        r = z - pred
        self.x = pred + self.alpha * r
        if dt > 1e-9:
            self.v = self.v + (self.beta / dt) * r
        self.t_s = self.t_meas_s = t_s


class Tracker:
    """Marker tracker for the robots of an arena.

    ``table_frame``: a stored frame (``hil calibrate arena``); without one, the frame is solved
    from the corner markers of every frame where at least ``min_corner_markers`` are seen, and the
    last solution is kept while they are hidden.
    """

    def __init__(self, arena: Arena, camera: CameraModel | None = None,
                 table_frame: TableFrame | None = None,
                 options: TrackerOptions | None = None) -> None:
        self.arena = arena
        self.camera = camera
        self.options = options or arena.tracker
        self.detector = make_detector(arena.dictionary_id(), self.options.subpix_window)
        self.fixed_frame = table_frame is not None
        self.table_frame = table_frame
        self._robots = arena.robot_by_id()
        self._whitelist = set(self._robots) | set(arena.corners)
        self._filters = {r.name: AlphaBeta(self.options.alpha, self.options.beta)
                         for r in arena.robots.values()}
        self._warned_no_height = False
        self.stats = {"frames": 0, "duplicates": 0, "not_whitelisted": 0, "bad_size": 0,
                      "gated": 0}

    def detect(self, image: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self.detector.detectMarkers(gray)
        ids_arr = np.asarray(ids if ids is not None else [], dtype=int).reshape(-1)
        return [np.asarray(c, dtype=np.float64).reshape(4, 2) for c in corners], ids_arr

    def _prediction(self, name: str, t_s: float) -> np.ndarray | None:
        f = self._filters[name]
        if f.x is None:
            return None
        return f.predict(t_s, coast=t_s - f.t_meas_s <= self.options.stale_after_s)

    def process(self, image: np.ndarray, t_s: float) -> TrackOutput:
        """Track one frame taken at ``t_s``."""
        self.stats["frames"] += 1
        out = TrackOutput(t_s)
        corners, ids = self.detect(image)
        by_id: dict[int, list[np.ndarray]] = {}
        for c, i in zip(corners, ids, strict=True):
            if int(i) not in self._whitelist:
                self.stats["not_whitelisted"] += 1
                continue
            by_id.setdefault(int(i), []).append(c)

        chosen: dict[int, np.ndarray] = {}
        for mid, found in by_id.items():
            if len(found) == 1:
                chosen[mid] = found[0]
                continue
            self.stats["duplicates"] += 1
            pick = self._resolve_duplicate(mid, found, t_s)
            if pick is None:
                out.rejected.append((mid, "duplicate id"))
            else:
                chosen[mid] = pick
        out.corners_px = chosen

        if not self.fixed_frame:
            obs = {i: c for i, c in chosen.items() if i in self.arena.corners}
            if len(obs) >= min(self.options.min_corner_markers, len(self.arena.corners)):
                frame = solve_table_frame(obs, self.arena.corners, self.arena.corner_size_m,
                                          self.camera)
                if frame is not None:
                    self.table_frame = frame
        out.table_frame_ok = self.table_frame is not None

        if self.table_frame is not None:
            for mid, c in chosen.items():
                robot = self._robots.get(mid)
                if robot is None:
                    continue
                meas = self._measure(c, robot.height_m, robot.size_m)
                if meas is None:
                    self.stats["bad_size"] += 1
                    out.rejected.append((mid, "marker size"))
                    continue
                pred = self._prediction(robot.name, t_s)
                stale = t_s - self._filters[robot.name].t_meas_s > self.options.stale_after_s + 1e-9
                if pred is not None and not stale and \
                        math.hypot(meas[0] - pred[0], meas[1] - pred[1]) > self.options.gate_m:
                    self.stats["gated"] += 1
                    out.rejected.append((mid, "jump beyond gate"))
                    continue
                out.measured[robot.name] = meas
                self._filters[robot.name].update(t_s, np.array(meas), reset=stale)

        for name, f in self._filters.items():
            if f.x is None:
                continue  # never seen: left out
            age = t_s - f.t_meas_s
            stale = age > self.options.stale_after_s + 1e-9
            p = f.predict(t_s, coast=not stale) if name not in out.measured else f.x
            if stale:
                # hold the last coasted pose, do not drift further
                p = f.predict(f.t_meas_s + self.options.stale_after_s, coast=True)
            out.poses[name] = TrackedPose(float(p[0]), float(p[1]),
                                          float(math.remainder(p[2], math.tau)), stale,
                                          name in out.measured, float(age))
        return out

    def _resolve_duplicate(self, mid: int, found: list[np.ndarray], t_s: float) \
            -> np.ndarray | None:
        robot = self._robots.get(mid)
        if robot is None or self.table_frame is None:
            return None
        pred = self._prediction(robot.name, t_s)
        if pred is None:
            return None
        best, best_d = None, math.inf
        for c in found:
            m = self._measure(c, robot.height_m, robot.size_m)
            if m is None:
                continue
            d = math.hypot(m[0] - pred[0], m[1] - pred[1])
            if d < best_d:
                best, best_d = c, d
        return best if best_d <= self.options.gate_m else None

    def _measure(self, corners_px: np.ndarray, height_m: float, size_m: float) \
            -> tuple[float, float, float] | None:
        """(x, y, heading) of a marker at ``height_m``; None if its size is implausible."""
        frame = self.table_frame
        assert frame is not None
        if not frame.has_pose and height_m > 0 and not self._warned_no_height:
            log.warning("no camera intrinsics: marker height %.3f m is not corrected "
                        "(positions read too far from the camera's nadir)", height_m)
            self._warned_no_height = True
        p = frame.image_to_table(corners_px, height_m)
        sides = np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1)
        if np.any(np.abs(sides / size_m - 1.0) > self.options.max_size_error):
            return None
        centre = p.mean(axis=0)
        up = 0.5 * ((p[0] - p[3]) + (p[1] - p[2]))
        right = 0.5 * ((p[1] - p[0]) + (p[2] - p[3]))
        v = up + np.array([-right[1], right[0]])  # right rotated +90° is up
        return float(centre[0]), float(centre[1]), float(math.atan2(v[1], v[0]))
