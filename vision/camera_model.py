"""Camera intrinsics in the ROS ``camera_info`` YAML layout: read, write, scale to a resolution.

The file is the one ``camera_calibration`` (ROS) writes, so labs can share it between tools::

    image_width: 1280
    image_height: 720
    camera_name: webcam
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob            # k1 k2 p1 p2 k3 (rational_polynomial: 8 terms)
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}
    projection_matrix: {rows: 3, cols: 4, data: [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]}

OpenCV's coefficient order equals ROS's for both models. Fisheye (``equidistant``) is refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from hil.config import Node, load_file

#: ROS distortion model name → number of OpenCV coefficients.
DISTORTION_MODELS = {"plumb_bob": 5, "rational_polynomial": 8}


@dataclass
class CameraModel:
    """Pinhole intrinsics [px] and lens distortion of one camera at one resolution."""

    width: int
    height: int
    camera_matrix: np.ndarray  # 3×3
    dist_coeffs: np.ndarray = field(default_factory=lambda: np.zeros(5))
    distortion_model: str = "plumb_bob"
    name: str = "camera"

    def __post_init__(self) -> None:
        self.camera_matrix = np.asarray(self.camera_matrix, dtype=np.float64).reshape(3, 3)
        self.dist_coeffs = np.asarray(self.dist_coeffs, dtype=np.float64).reshape(-1)

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float,
                 dist_coeffs: list[float] | np.ndarray | None = None,
                 name: str = "camera") -> CameraModel:
        """An ideal camera: square pixels, principal point at the image centre."""
        f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
        K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
        d = np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, dtype=float)
        model = "plumb_bob" if d.size <= 5 else "rational_polynomial"
        if d.size < DISTORTION_MODELS[model]:
            d = np.concatenate([d, np.zeros(DISTORTION_MODELS[model] - d.size)])
        return cls(width, height, K, d, model, name)

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.camera_matrix[1, 2])

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    def has_distortion(self) -> bool:
        return bool(np.any(self.dist_coeffs != 0))

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same lens at another capture resolution (same field of view, pixel-centre aware)."""
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        K = self.camera_matrix.copy()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return CameraModel(width, height, K, self.dist_coeffs.copy(), self.distortion_model,
                           self.name)

    # ROS layout ----------------------------------------------------------------------------
    def to_ros_dict(self) -> dict[str, object]:
        K = self.camera_matrix
        P = np.zeros((3, 4))
        P[:, :3] = K
        return {
            "image_width": int(self.width),
            "image_height": int(self.height),
            "camera_name": self.name,
            "camera_matrix": _mat(K),
            "distortion_model": self.distortion_model,
            "distortion_coefficients": _mat(self.dist_coeffs.reshape(1, -1)),
            "rectification_matrix": _mat(np.eye(3)),
            "projection_matrix": _mat(P),
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_ros_dict(), sort_keys=False,
                                             default_flow_style=None), encoding="utf-8")


def _mat(a: np.ndarray) -> dict[str, object]:
    a = np.atleast_2d(a)
    return {"rows": int(a.shape[0]), "cols": int(a.shape[1]),
            "data": [float(round(v, 10)) for v in a.reshape(-1)]}


def _read_matrix(node: Node, rows: int | None, cols: int | None) -> np.ndarray:
    node.check_keys({"rows", "cols", "data"}, required={"rows", "cols", "data"})
    r = node["rows"].as_int(min=1)
    c = node["cols"].as_int(min=1)
    if rows is not None and r != rows:
        raise node["rows"].error(f"expected {rows}, got {r}")
    if cols is not None and c != cols:
        raise node["cols"].error(f"expected {cols}, got {c}")
    data = node["data"].as_floats(r * c)
    return np.array(data, dtype=np.float64).reshape(r, c)


def camera_from_node(root: Node) -> CameraModel:
    """Build a ``CameraModel`` from a parsed camera_info document (errors name file:line:field)."""
    root.check_keys({"image_width", "image_height", "camera_name", "camera_matrix",
                     "distortion_model", "distortion_coefficients", "rectification_matrix",
                     "projection_matrix"},
                    required={"image_width", "image_height", "camera_matrix"})
    width = root["image_width"].as_int(min=1)
    height = root["image_height"].as_int(min=1)
    name_node = root.get("camera_name")
    name = name_node.as_str() if name_node is not None and name_node.value is not None \
        else "camera"
    K = _read_matrix(root["camera_matrix"], 3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise root["camera_matrix"]["data"].error("focal lengths (data[0], data[4]) must be > 0")
    model_node = root.get("distortion_model", "plumb_bob")
    assert model_node is not None
    if model_node.value in ("equidistant", "fisheye"):
        raise model_node.error("fisheye (equidistant) lenses are not supported; "
                               "calibrate with plumb_bob or rational_polynomial")
    model = model_node.as_str(set(DISTORTION_MODELS))
    n = DISTORTION_MODELS[model]
    dist = np.zeros(n)
    dnode = root.get("distortion_coefficients")
    if dnode is not None:
        d = _read_matrix(dnode, 1, None).reshape(-1)
        if d.size > n:
            raise dnode["data"].error(f"{model} takes at most {n} coefficients, got {d.size}")
        dist[: d.size] = d
    for key in ("rectification_matrix", "projection_matrix"):
        sub = root.get(key)
        if sub is not None:
            _read_matrix(sub, 3, 3 if key == "rectification_matrix" else 4)
    return CameraModel(width, height, K, dist, model, name)


def load_camera(path: str | Path) -> CameraModel:
    """Read a ROS camera_info YAML file."""
    return camera_from_node(load_file(path))
