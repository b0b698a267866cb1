"""ArUco marker tracker: image → each robot's pose (x, y [m], heading [rad]) in the table frame.

Per frame: ``ArucoDetector`` → corners refined (``corner_refinement``, default ``edge``: each
side of the black square fitted as a line, see ``vision.corner_refine``) → keep whitelisted ids
(arena's corner and robot markers) → reject duplicated ids (keep the one nearest the robot's
prediction, else drop all) → corner markers update the table frame (unless a stored one is
given) → each robot marker's corners are undistorted and their rays intersected with the plane
z = h of the marker (see ``vision.table_frame``) → markers whose side differs from the configured
size by more than ``max_size_error`` are rejected → an alpha-beta filter per robot.

A robot missed in a frame is predicted (coasted on the filter's velocity) for up to ``coast_s``
after its last measurement, then held. Every pose says whether it was ``measured`` in this frame
and its ``age_s`` (time since its last measurement); it is marked ``stale`` once the age exceeds
``stale_after_s`` (default 0.15 s: one missed frame at 10 Hz is not stale, two are), so a
coasted pose is never passed off as a measurement for longer than that.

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
from vision.corner_refine import refine_corners
from vision.table_frame import TableFrame, solve_table_frame

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrackedPose:
    """A robot's filtered pose in the table frame.

    ``seen``: measured in this frame (else predicted or held); ``age_s``: time since its last
    measurement [s] (0 when seen); ``stale``: ``age_s`` beyond the tracker's ``stale_after_s``.
    """

    x_m: float
    y_m: float
    theta_rad: float
    stale: bool
    seen: bool
    age_s: float

    @property
    def measured(self) -> bool:
        return self.seen

    def reading(self) -> dict[str, float]:
        """The loop's reading: pose, ``stale`` and ``measured`` as 0/1, ``age_s``."""
        return {"x_m": self.x_m, "y_m": self.y_m, "theta_rad": self.theta_rad,
                "stale": 1.0 if self.stale else 0.0, "measured": 1.0 if self.seen else 0.0,
                "age_s": self.age_s}


@dataclass
class TrackOutput:
    """One frame's result: filtered poses, raw measurements, and what was detected."""

    t_s: float
    poses: dict[str, TrackedPose] = field(default_factory=dict)
    measured: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    corners_px: dict[int, np.ndarray] = field(default_factory=dict)
    rejected: list[tuple[int, str]] = field(default_factory=list)
    table_frame_ok: bool = False


CORNER_REFINEMENTS = ("edge", "subpix", "none")
#: corner markers whose corners moved less than this on average since the table frame was solved
#: keep it [px]: the mean, not the largest, as the noise of the 16 corners alone moves the largest
#: by ~0.1-0.2 px from frame to frame (on the reference renders; the mean by ~0.05 px), while a
#: camera that moved shifts them all
SAME_VIEW_PX = 0.1
#: rows times a marker's 4 table-frame corners: its 4 sides (corner i → i+1), its centre, its up
#: vector (mean of the left and right sides, toward corners 0-1) and right vector (mean of the
#: top and bottom sides)
_MARKER_ROWS = np.array([[-1, 1, 0, 0], [0, -1, 1, 0], [0, 0, -1, 1], [1, 0, 0, -1],
                         [0.25, 0.25, 0.25, 0.25], [0.5, 0.5, -0.5, -0.5],
                         [-0.5, 0.5, 0.5, -0.5]])


def make_detector(dictionary: int, refinement: str = "edge",
                  subpix_window: float = 0.3) -> cv2.aruco.ArucoDetector:
    """The ArucoDetector the tracker runs (``edge``: no refinement inside OpenCV, the edges are
    fitted afterwards; ``subpix``: OpenCV's, window ``subpix_window`` modules, at most 5 px)."""
    params = cv2.aruco.DetectorParameters()
    if refinement == "subpix":
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.relativeCornerRefinmentWinSize = float(subpix_window)
        params.cornerRefinementWinSize = 5
        params.cornerRefinementMaxIterations = 30
        params.cornerRefinementMinAccuracy = 0.01
    elif refinement in ("edge", "none"):
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
    else:
        raise ValueError(f"corner refinement '{refinement}' is not one of {CORNER_REFINEMENTS}")
    # bit sampling: 10 px per module and a 30 % ignored margin per cell decode small (3-4 px per
    # module) markers far more reliably than the defaults (4, 0.13): 93 % -> 99 % of 5 cm markers
    # found at 640x480 over 1 m, for ~no time (whitelist and size checks guard false ids)
    params.perspectiveRemovePixelPerCell = 10
    params.perspectiveRemoveIgnoredMarginPerCell = 0.3
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(dictionary), params,
                                   cv2.aruco.RefineParameters())


class MarkerDetector:
    """Detection and corner refinement: ``detect(image) -> ([4×2 corners px], ids)``.

    ``detector`` is the ``cv2.aruco.ArucoDetector`` used (for a like-for-like baseline)."""

    def __init__(self, dictionary: int, refinement: str = "edge", subpix_window: float = 0.3,
                 camera: CameraModel | None = None) -> None:
        self.refinement = refinement
        self.detector = make_detector(dictionary, refinement, subpix_window)
        self.modules = int(cv2.aruco.getPredefinedDictionary(dictionary).markerSize) + 2
        self.camera = camera

    def detect(self, image: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self.detector.detectMarkers(gray)
        ids_arr = np.asarray(ids if ids is not None else [], dtype=int).reshape(-1)
        if not len(corners):
            return [], ids_arr
        found = np.array(corners, dtype=np.float64).reshape(-1, 4, 2)
        if self.refinement == "edge":
            camera = self.camera
            if camera is not None and camera.size != (gray.shape[1], gray.shape[0]):
                camera = None  # intrinsics of another resolution: fit in image pixels
            found = refine_corners(gray, found, self.modules, camera)
        return list(found), ids_arr


Vec3 = tuple[float, float, float]


class AlphaBeta:
    """Constant-velocity alpha-beta filter on (x, y, unwrapped heading) (plain floats: three
    numbers are cheaper in Python than in numpy)."""

    def __init__(self, alpha: float, beta: float) -> None:
        self.alpha, self.beta = alpha, beta
        self.x: Vec3 | None = None
        self.v: Vec3 = (0.0, 0.0, 0.0)
        self.t_s = 0.0
        self.t_meas_s = -math.inf

    def predict(self, t_s: float, coast: bool) -> Vec3:
        assert self.x is not None
        if not coast:
            return self.x
        dt = t_s - self.t_s
        (x, y, h), (vx, vy, vh) = self.x, self.v
        return x + vx * dt, y + vy * dt, h + vh * dt

    def update(self, t_s: float, z: Vec3, reset: bool) -> None:
        if self.x is None or reset:
            self.x, self.v, self.t_s, self.t_meas_s = z, (0.0, 0.0, 0.0), t_s, t_s
            return
        dt = t_s - self.t_s
        px, py, ph = self.predict(t_s, coast=True)
        rx, ry = z[0] - px, z[1] - py
        rh = (ph + math.remainder(z[2] - ph, math.tau)) - ph
        a = self.alpha
        self.x = px + a * rx, py + a * ry, ph + a * rh
        if dt > 1e-9:
            b = self.beta / dt
            vx, vy, vh = self.v
            self.v = vx + b * rx, vy + b * ry, vh + b * rh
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
        self.markers = MarkerDetector(arena.dictionary_id(), self.options.corner_refinement,
                                      self.options.subpix_window, camera)
        self.detector = self.markers.detector
        self.fixed_frame = table_frame is not None
        self.table_frame = table_frame
        self._robots = arena.robot_by_id()
        self._whitelist = set(self._robots) | set(arena.corners)
        self._filters = {r.name: AlphaBeta(self.options.alpha, self.options.beta)
                         for r in arena.robots.values()}
        self._warned_no_height = False
        self._frame_obs: dict[int, np.ndarray] = {}  # corner markers the frame was solved from
        self._frame_obs_px = np.empty((0, 2))  # ... their corners, in the dict's order
        self.stats = {"frames": 0, "duplicates": 0, "not_whitelisted": 0, "bad_size": 0,
                      "gated": 0}

    def detect(self, image: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        return self.markers.detect(image)

    def _prediction(self, name: str, t_s: float) -> Vec3 | None:
        f = self._filters[name]
        if f.x is None:
            return None
        return f.predict(t_s, coast=t_s - f.t_meas_s <= self.options.coast_s)

    def process(self, image: np.ndarray, t_s: float) -> TrackOutput:
        """Track one frame taken at ``t_s``."""
        self.stats["frames"] += 1
        out = TrackOutput(t_s)
        corners, ids = self.detect(image)
        by_id: dict[int, list[np.ndarray]] = {}
        for c, i in zip(corners, ids.tolist(), strict=True):
            if i not in self._whitelist:
                self.stats["not_whitelisted"] += 1
                continue
            by_id.setdefault(i, []).append(c)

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
            if len(obs) >= min(self.options.min_corner_markers, len(self.arena.corners)) \
                    and not self._same_view(obs):
                frame = solve_table_frame(obs, self.arena.corners, self.arena.corner_size_m,
                                          self.camera, self.table_frame)
                if frame is not None:
                    self.table_frame = frame
                    self._frame_obs = obs
                    self._frame_obs_px = np.concatenate(list(obs.values()))
        out.table_frame_ok = self.table_frame is not None

        if self.table_frame is not None:
            mine = [(mid, c, self._robots[mid]) for mid, c in chosen.items()
                    if mid in self._robots]
            measured = self._measure_many([c for _, c, _ in mine],
                                          [r.height_m for _, _, r in mine],
                                          [r.size_m for _, _, r in mine])
            for (mid, _, robot), meas in zip(mine, measured, strict=True):
                if meas is None:
                    self.stats["bad_size"] += 1
                    out.rejected.append((mid, "marker size"))
                    continue
                pred = self._prediction(robot.name, t_s)
                lost = t_s - self._filters[robot.name].t_meas_s > self.options.coast_s + 1e-9
                if pred is not None and not lost and \
                        math.hypot(meas[0] - pred[0], meas[1] - pred[1]) > self.options.gate_m:
                    self.stats["gated"] += 1
                    out.rejected.append((mid, "jump beyond gate"))
                    continue
                out.measured[robot.name] = meas
                self._filters[robot.name].update(t_s, meas, reset=lost)

        o = self.options
        for name, f in self._filters.items():
            if f.x is None:
                continue  # never seen: left out
            if name in out.measured:
                p, age = f.x, 0.0
            else:
                age = t_s - f.t_meas_s
                # coasted on the velocity up to coast_s after the last measurement, then held
                p = f.predict(min(t_s, f.t_meas_s + o.coast_s), coast=True)
            out.poses[name] = TrackedPose(float(p[0]), float(p[1]),
                                          float(math.remainder(p[2], math.tau)),
                                          age > o.stale_after_s + 1e-9, name in out.measured,
                                          float(age))
        return out

    def _same_view(self, obs: dict[int, np.ndarray]) -> bool:
        """The corner markers the frame was last solved from, their corners within
        ``SAME_VIEW_PX`` on average: re-solving would give the same frame within the noise."""
        last = self._frame_obs
        if self.table_frame is None or obs.keys() != last.keys():
            return False
        d = np.concatenate([obs[i] for i in last]) - self._frame_obs_px
        return float(np.hypot(d[:, 0], d[:, 1]).mean()) < SAME_VIEW_PX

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
        return self._measure_many([corners_px], [height_m], [size_m])[0]

    def _measure_many(self, corners_px: list[np.ndarray], heights_m: list[float],
                      sizes_m: list[float]) -> list[tuple[float, float, float] | None]:
        """``_measure`` of several markers in one pass."""
        if not corners_px:
            return []
        frame = self.table_frame
        assert frame is not None
        if not frame.has_pose and max(heights_m) > 0 and not self._warned_no_height:
            log.warning("no camera intrinsics: marker height %.3f m is not corrected "
                        "(positions read too far from the camera's nadir)", max(heights_m))
            self._warned_no_height = True
        n = len(corners_px)
        z = np.repeat(heights_m, 4)
        p = frame.image_to_table(np.concatenate(corners_px), z).reshape(n, 4, 2)
        g = _MARKER_ROWS @ p  # n × 7 × 2: sides, centre, up, right
        sides = np.hypot(g[:, :4, 0], g[:, :4, 1])
        bad = (np.abs(sides / np.asarray(sizes_m)[:, None] - 1.0)
               > self.options.max_size_error).any(axis=1).tolist()
        # heading of up + right rotated +90° (which is up too)
        heading = np.arctan2(g[:, 5, 1] + g[:, 6, 0], g[:, 5, 0] - g[:, 6, 1]).tolist()
        cx, cy = g[:, 4, 0].tolist(), g[:, 4, 1].tolist()
        return [None if bad[k] else (cx[k], cy[k], heading[k]) for k in range(n)]
