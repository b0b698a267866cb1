"""Calibration: camera intrinsics from ChArUco views, and the table frame from corner markers.

Intrinsics: ``CharucoDetector.detectBoard`` per view → ``board.matchImagePoints`` →
``cv2.calibrateCameraExtended`` (started from an intrinsic guess: OpenCV 5's solver can reach bad
minima from scratch). The result carries the RMS and per-view reprojection errors, a coverage
report (corners per image region, board tilt per view) and advice when coverage is poor, so a
weak calibration is never silent.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from hil.errors import HilError
from vision.arena import Arena
from vision.camera_model import CameraModel
from vision.table_frame import TableFrame, solve_table_frame
from vision.tracker import MarkerDetector

GRID = 3  # coverage regions per image side
REGION_NAMES = [["top-left", "top", "top-right"], ["left", "centre", "right"],
                ["bottom-left", "bottom", "bottom-right"]]


def parse_squares(text: str) -> tuple[int, int]:
    """'7x5' → (7 columns, 5 rows)."""
    try:
        a, b = text.lower().split("x")
        nx, ny = int(a), int(b)
    except ValueError:
        raise HilError(f"--squares: expected COLSxROWS such as 7x5, got '{text}'") from None
    if nx < 2 or ny < 2:
        raise HilError(f"--squares: need at least 2x2 squares, got '{text}'")
    return nx, ny


def charuco_board(squares: tuple[int, int], square_m: float, marker_m: float,
                  dictionary: str, legacy: bool = False) -> cv2.aruco.CharucoBoard:
    if not 0 < marker_m < square_m:
        raise HilError(f"--marker-m ({marker_m:g}) must be smaller than --square-m "
                       f"({square_m:g})")
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    need = squares[0] * squares[1] // 2
    if d.bytesList.shape[0] < need:
        raise HilError(f"{dictionary} has {d.bytesList.shape[0]} markers, the board needs {need}")
    board = cv2.aruco.CharucoBoard(squares, square_m, marker_m, d)
    board.setLegacyPattern(legacy)
    return board


@dataclass
class ViewResult:
    name: str
    corners: int
    used: bool
    reason: str = ""
    error_px: float = float("nan")
    tilt_deg: float = float("nan")


@dataclass
class IntrinsicsResult:
    camera: CameraModel
    rms_px: float
    views: list[ViewResult]
    coverage: np.ndarray  # GRID×GRID fraction of corners per region
    std_intrinsics: np.ndarray
    advice: list[str] = field(default_factory=list)

    @property
    def poor(self) -> bool:
        return bool(self.advice)

    def report(self) -> str:
        c = self.camera
        lines = [f"RMS reprojection error: {self.rms_px:.3f} px over "
                 f"{sum(v.used for v in self.views)} views",
                 f"fx {c.fx:.2f}  fy {c.fy:.2f}  cx {c.cx:.2f}  cy {c.cy:.2f} px  "
                 f"(±{self.std_intrinsics[0]:.2f}, ±{self.std_intrinsics[1]:.2f}, "
                 f"±{self.std_intrinsics[2]:.2f}, ±{self.std_intrinsics[3]:.2f})",
                 "distortion: " + " ".join(f"{v:+.4f}" for v in c.dist_coeffs),
                 "per view:"]
        for v in self.views:
            if v.used:
                lines.append(f"  {v.name}: {v.corners} corners, error {v.error_px:.3f} px, "
                             f"tilt {v.tilt_deg:.0f} deg")
            else:
                lines.append(f"  {v.name}: rejected ({v.reason})")
        lines.append("coverage (share of corners per image region):")
        for row in self.coverage:
            lines.append("  " + "  ".join(f"{100 * x:5.1f}%" for x in row))
        tilts = [v.tilt_deg for v in self.views if v.used]
        if tilts:
            lines.append(f"board tilts: {min(tilts):.0f}..{max(tilts):.0f} deg")
        if self.advice:
            lines.append("advice (coverage is poor):")
            lines.extend(f"  - {a}" for a in self.advice)
        else:
            lines.append("coverage: good")
        return "\n".join(lines)


def detect_charuco(board: cv2.aruco.CharucoBoard, image: np.ndarray,
                   detector: cv2.aruco.CharucoDetector | None = None) \
        -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(object points N×3, image points N×2, corner ids N) of one view; None without corners."""
    det = detector or cv2.aruco.CharucoDetector(board)
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    ch_corners, ch_ids, _, _ = det.detectBoard(gray)
    if ch_ids is None or len(ch_ids) == 0:
        return None
    obj, img = board.matchImagePoints(ch_corners, ch_ids)  # type: ignore[call-overload]
    if obj is None or len(obj) == 0:
        return None
    return (obj.reshape(-1, 3).astype(np.float32), img.reshape(-1, 2).astype(np.float32),
            np.asarray(ch_ids, dtype=np.int32).reshape(-1))


def calibrate_intrinsics(views: Iterable[tuple[str, np.ndarray]],
                         board: cv2.aruco.CharucoBoard, *, min_corners: int = 8,
                         rational: bool = False) -> IntrinsicsResult:
    """Calibrate from named images; raises HilError when fewer than 3 views are usable."""
    det = cv2.aruco.CharucoDetector(board)
    results: list[ViewResult] = []
    objs: list[np.ndarray] = []
    imgs: list[np.ndarray] = []
    size: tuple[int, int] | None = None
    for name, image in views:
        h, w = image.shape[:2]
        if size is None:
            size = (w, h)
        elif size != (w, h):
            results.append(ViewResult(name, 0, False, f"size {w}x{h} differs from {size}"))
            continue
        found = detect_charuco(board, image, det)
        n = 0 if found is None else len(found[0])
        if found is None or n < min_corners:
            results.append(ViewResult(name, n, False, f"{n} corners < {min_corners}"))
            continue
        if board.checkCharucoCornersCollinear(found[2].reshape(-1, 1)):
            results.append(ViewResult(name, n, False, "corners on one line"))
            continue
        results.append(ViewResult(name, n, True))
        objs.append(found[0])
        imgs.append(found[1])
    if size is None:
        raise HilError("no images to calibrate from")
    if len(objs) < 3:
        raise HilError(f"only {len(objs)} usable views (of {len(results)}): need at least 3 "
                       f"with >= {min_corners} ChArUco corners; check --squares, --dictionary "
                       f"and --legacy")
    w, h = size
    K0 = np.array([[max(w, h), 0, (w - 1) / 2], [0, max(w, h), (h - 1) / 2], [0, 0, 1]], float)
    n_dist = 8 if rational else 5
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | (cv2.CALIB_RATIONAL_MODEL if rational else 0)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, K, dist, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
        objs, imgs, size, K0, np.zeros(n_dist), flags=flags, criteria=criteria)
    dist = np.asarray(dist).reshape(-1)[:n_dist]
    camera = CameraModel(w, h, K, dist, "rational_polynomial" if rational else "plumb_bob")

    used = [v for v in results if v.used]
    coverage = np.zeros((GRID, GRID))
    for v, img, rvec, err in zip(used, imgs, rvecs, np.asarray(per_view).reshape(-1),
                                 strict=True):
        R, _ = cv2.Rodrigues(rvec)
        v.tilt_deg = math.degrees(math.acos(min(1.0, abs(R[2, 2]))))
        v.error_px = float(err)
        gx = np.clip((img[:, 0] / w * GRID).astype(int), 0, GRID - 1)
        gy = np.clip((img[:, 1] / h * GRID).astype(int), 0, GRID - 1)
        np.add.at(coverage, (gy, gx), 1)
    coverage /= max(coverage.sum(), 1)
    std = np.asarray(std_in).reshape(-1)
    result = IntrinsicsResult(camera, float(rms), results, coverage, std[:4])
    result.advice = _advice(result)
    return result


def _advice(r: IntrinsicsResult) -> list[str]:
    advice = []
    used = [v for v in r.views if v.used]
    if len(used) < 10:
        advice.append(f"only {len(used)} usable views: take 15-25 views of the whole board")
    empty = [REGION_NAMES[i][j] for i in range(GRID) for j in range(GRID)
             if r.coverage[i, j] < 0.02]
    if empty:
        advice.append("no (or almost no) board corners in the " + ", ".join(empty) +
                      " of the image: move the board there — lens distortion is measured at "
                      "the image edges")
    tilts = np.array([v.tilt_deg for v in used])
    if np.sum(tilts >= 20) < 3:
        advice.append(f"only {int(np.sum(tilts >= 20))} views tilted >= 20 deg (max "
                      f"{tilts.max():.0f}): tilt the board 30-45 deg toward each side — "
                      "face-on views leave the focal length undetermined")
    fx, fy = r.camera.fx, r.camera.fy
    rel = max(r.std_intrinsics[0] / fx, r.std_intrinsics[1] / fy)
    if not math.isfinite(rel) or rel > 0.005:
        advice.append(f"focal length uncertain (±{100 * rel:.2f} %): add tilted views")
    if r.rms_px > 1.0:
        advice.append(f"RMS {r.rms_px:.2f} px is high: check --square-m/--marker-m against the "
                      "printed board, focus and motion blur")
    return advice


# arena ------------------------------------------------------------------------------------

@dataclass
class ArenaCalibration:
    frame: TableFrame
    found: list[int]
    missing: list[int]
    residual_px: dict[int, float]
    residual_mm: dict[int, float]

    def report(self) -> str:
        f = self.frame
        lines = [f"corner markers found: {sorted(self.found)}"
                 + (f", missing: {sorted(self.missing)}" if self.missing else ""),
                 f"table frame: {'camera pose + homography' if f.has_pose else 'homography only'}"
                 f" (RMS {f.rms_px:.3f} px)"]
        pos = f.camera_position_m
        if pos is not None:
            lines.append("camera at x {:.3f} y {:.3f} z {:.3f} m (table frame)".format(*pos))
        else:
            lines.append("no camera intrinsics: marker heights above the table cannot be "
                         "corrected; calibrate intrinsics and pass --camera")
        lines.append("residual per corner marker:")
        for i in sorted(self.residual_px):
            lines.append(f"  id {i}: {self.residual_px[i]:.3f} px, {self.residual_mm[i]:.3f} mm")
        return "\n".join(lines)


def calibrate_arena(image: np.ndarray, arena: Arena,
                    camera: CameraModel | None) -> ArenaCalibration:
    """Solve the table frame from the arena's corner markers seen in one image."""
    if camera is not None and (image.shape[1], image.shape[0]) != camera.size:
        camera = camera.scaled(image.shape[1], image.shape[0])
    det = MarkerDetector(arena.dictionary_id(), arena.tracker.corner_refinement,
                         arena.tracker.subpix_window, camera)
    corners, ids_arr = det.detect(image)
    obs: dict[int, np.ndarray] = {}
    dup: set[int] = set()
    for c, i in zip(corners, ids_arr, strict=True):
        if int(i) in arena.corners:
            if int(i) in obs:
                dup.add(int(i))
            obs[int(i)] = np.asarray(c, dtype=np.float64).reshape(4, 2)
    for i in dup:
        del obs[i]
    missing = [i for i in arena.corners if i not in obs]
    if not obs:
        raise HilError(f"found none of the corner markers {sorted(arena.corners)} "
                       f"({arena.dictionary}); check the dictionary and the lighting")
    frame = solve_table_frame(obs, arena.corners, arena.corner_size_m, camera)
    if frame is None:
        raise HilError("could not solve the table frame from the corner markers")
    from vision.table_frame import marker_corners_3d

    res_px: dict[int, float] = {}
    res_mm: dict[int, float] = {}
    for i, c in obs.items():
        obj = marker_corners_3d(*arena.corners[i], arena.corner_size_m)
        proj = frame.table_to_image(obj)
        res_px[i] = float(np.sqrt(np.mean(np.sum((proj - c) ** 2, axis=1))))
        back = frame.image_to_table(c, 0.0)
        res_mm[i] = 1000 * float(np.sqrt(np.mean(np.sum((back - obj[:, :2]) ** 2, axis=1))))
    return ArenaCalibration(frame, list(obs), missing, res_px, res_mm)

