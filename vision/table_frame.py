"""The table frame seen by the camera: a homography, and the camera pose when intrinsics are known.

With a camera model, image points are undistorted (``cv2.undistortPoints``) and their rays are
intersected with the plane z = h of the marker: exact for any marker height.
Without intrinsics only the table-plane homography (z = 0, raw pixels, no undistortion) exists:
a marker at height h then reads displaced away from the camera's nadir by r·h/(H − h)
(r its distance from the nadir, H the camera height) — 26 mm at H = 1 m, h = 5 cm, r = 0.5 m —
because the camera's position is unknown, so no height correction is made; calibrate intrinsics.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from hil.config import load_file
from vision.camera_model import CameraModel

#: undistortPoints with 10 fixed iterations (its default of 5 leaves ~1e-4 px with a webcam's
#: mild distortion and more toward the corners of strong lenses; 10 leave ~1e-9 px here, and
#: an EPS test would cost a re-projection per iteration)
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT, 10, 0.0)


def marker_corners_3d(cx_m: float, cy_m: float, size_m: float, theta_rad: float = np.pi / 2,
                      z_m: float = 0.0) -> np.ndarray:
    """Table-frame corners (TL, TR, BR, BL) of a flat marker whose top edge points along theta."""
    h = size_m / 2
    # marker frame: forward = top of the marker, left = its left side
    local = np.array([[h, h], [h, -h], [-h, -h], [-h, h]])
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    rot = np.array([[c, -s], [s, c]])
    xy = local @ rot.T + [cx_m, cy_m]
    return np.column_stack([xy, np.full(4, z_m)])


@dataclass
class TableFrame:
    """Mapping between image pixels and the table frame.

    ``homography``: table (x, y, 1) at z = 0 → image pixel (undistorted pixels when a camera model
    is known, raw pixels otherwise). ``rvec``, ``tvec``: table → camera (OpenCV convention).
    """

    homography: np.ndarray
    camera: CameraModel | None = None
    rvec: np.ndarray | None = None
    tvec: np.ndarray | None = None
    rms_px: float = float("nan")

    def __post_init__(self) -> None:
        self._h_inv = np.linalg.inv(self.homography)
        self._R: np.ndarray | None = None
        self._centre: np.ndarray | None = None
        if self.rvec is not None and self.tvec is not None:
            R, _ = cv2.Rodrigues(np.asarray(self.rvec, dtype=float))
            self._R = np.asarray(R)
            self._centre = (-R.T @ np.asarray(self.tvec, dtype=float).reshape(3))

    @property
    def has_pose(self) -> bool:
        return self._R is not None and self.camera is not None

    @property
    def camera_position_m(self) -> np.ndarray | None:
        """The camera's optical centre in the table frame [m]."""
        return None if self._centre is None else self._centre.copy()

    def image_to_table(self, pts_px: np.ndarray, z_m: float | np.ndarray = 0.0) -> np.ndarray:
        """Table (x, y) [m] of image points lying on the plane z = z_m (a height per point, or
        one for all)."""
        pts: np.ndarray = np.asarray(pts_px, dtype=np.float64).reshape(-1, 1, 2)
        if self.has_pose:
            assert self.camera is not None and self._R is not None and self._centre is not None
            n = cv2.undistortPoints(pts, self.camera.camera_matrix, self.camera.dist_coeffs,
                                    None, None, None, UNDISTORT_CRITERIA).reshape(-1, 2)
            rays = np.column_stack([n, np.ones(len(n))]) @ self._R  # = (R.T @ d).T
            s = (np.asarray(z_m, dtype=np.float64) - self._centre[2]) / rays[:, 2]
            return (self._centre[None, :] + s[:, None] * rays)[:, :2]
        if self.camera is not None:
            pts = np.asarray(cv2.undistortPoints(pts, self.camera.camera_matrix,
                                                 self.camera.dist_coeffs,
                                                 P=self.camera.camera_matrix))
        return cv2.perspectiveTransform(pts, self._h_inv).reshape(-1, 2)

    def table_to_image(self, pts_m: np.ndarray) -> np.ndarray:
        """Image pixels of table-frame points (x, y, z) [m] (z = 0 if only x, y are given)."""
        p = np.asarray(pts_m, dtype=np.float64)
        if p.shape[-1] == 2:
            p = np.column_stack([p, np.zeros(len(p))])
        if self.has_pose:
            assert self.camera is not None and self.rvec is not None and self.tvec is not None
            img, _ = cv2.projectPoints(p.reshape(-1, 1, 3), self.rvec, self.tvec,
                                       self.camera.camera_matrix, self.camera.dist_coeffs)
            return img.reshape(-1, 2)
        return cv2.perspectiveTransform(p[:, None, :2], self.homography).reshape(-1, 2)

    # persistence ---------------------------------------------------------------------------
    def save(self, path: str | Path, residuals_mm: Mapping[int, float] | None = None) -> None:
        doc: dict[str, object] = {
            "homography": [[float(v) for v in row] for row in self.homography],
            "homography_pixels": "undistorted" if self.camera is not None else "raw",
            "rms_px": float(self.rms_px),
        }
        if self.camera is not None:
            doc["camera"] = self.camera.to_ros_dict()
        if self.rvec is not None and self.tvec is not None:
            doc["rvec"] = [float(v) for v in np.asarray(self.rvec).reshape(3)]
            doc["tvec_m"] = [float(v) for v in np.asarray(self.tvec).reshape(3)]
            pos = self.camera_position_m
            assert pos is not None
            doc["camera_position_m"] = [round(float(v), 6) for v in pos]
        if residuals_mm:
            doc["residual_mm"] = {int(k): round(float(v), 4) for k, v in residuals_mm.items()}
        Path(path).write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None),
                              encoding="utf-8")


def load_table_frame(path: str | Path, camera: CameraModel | None = None) -> TableFrame:
    """Read a table frame written by ``hil calibrate arena``.

    The camera model stored with it is used unless ``camera`` is given.
    """
    from vision.camera_model import camera_from_node

    root = load_file(path)
    root.check_keys({"homography", "homography_pixels", "rms_px", "camera", "rvec", "tvec_m",
                     "camera_position_m", "residual_mm"}, required={"homography"})
    rows = root["homography"].as_list()
    if len(rows) != 3:
        raise root["homography"].error("expected 3 rows of 3 numbers")
    H = np.array([r.as_floats(3) for r in rows])
    cam = camera
    if cam is None and "camera" in root:
        cam = camera_from_node(root["camera"])
    rvec = tvec = None
    if "rvec" in root and "tvec_m" in root and cam is not None:
        rvec = np.array(root["rvec"].as_floats(3))
        tvec = np.array(root["tvec_m"].as_floats(3))
    rms_node = root.get("rms_px", float("nan"))
    assert rms_node is not None
    return TableFrame(H, cam, rvec, tvec, float(rms_node.value))


def solve_table_frame(corner_obs: Mapping[int, np.ndarray], positions: Mapping[int, tuple[float,
                      float]], size_m: float, camera: CameraModel | None,
                      guess: TableFrame | None = None) -> TableFrame | None:
    """Table frame from detected corner markers ``{id: 4×2 image corners}``; None if too few.

    ``guess``: the previous frame's solution; refined from it (Levenberg-Marquardt only) when
    given, and solved afresh if that leaves more than 1 px RMS (the camera moved).
    """
    ids = [i for i in corner_obs if i in positions]
    if not ids:
        return None
    obj = np.concatenate([marker_corners_3d(*positions[i], size_m) for i in ids])
    img = np.concatenate([np.asarray(corner_obs[i], dtype=np.float64).reshape(4, 2)
                          for i in ids])
    if camera is None:
        H, _ = cv2.findHomography(obj[:, :2], img, 0)
        if H is None:
            return None
        proj = cv2.perspectiveTransform(obj[:, None, :2], H).reshape(-1, 2)
        rms = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1))))
        return TableFrame(H, None, rms_px=rms)
    K, d = camera.camera_matrix, camera.dist_coeffs

    def rms_of(rvec: np.ndarray, tvec: np.ndarray) -> float:
        proj, _ = cv2.projectPoints(obj, rvec, tvec, K, d)
        return float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))

    rms = math.inf
    if guess is not None and guess.rvec is not None and guess.tvec is not None:
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, d, guess.rvec.reshape(3, 1).copy(),
                                          guess.tvec.reshape(3, 1).copy())
        rms = rms_of(rvec, tvec)
    if rms > 1.0:
        # IPPE: the planar-target solver (any ≥ 4 coplanar points), then LM refinement
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, d, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, d, rvec, tvec)
        rms = rms_of(rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    H = K @ np.column_stack([R[:, 0], R[:, 1], tvec.reshape(3)])
    H = H / H[2, 2]
    return TableFrame(H, camera, rvec.reshape(3), tvec.reshape(3), rms)
