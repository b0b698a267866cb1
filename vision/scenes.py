"""Reference scenes for tests and benchmarks: a tilted camera at 1 m over robots with 5 cm markers.

The camera sits 1 m above the table, 0.45 m behind the arena's centre, looking at it (a ~24°
tilt), with mild barrel distortion; 8 robots drive round an ellipse at ~0.1 m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vision.arena import Arena, RobotMarker, TrackerOptions
from vision.camera_model import CameraModel
from vision.synthetic import RenderOptions, SyntheticCamera

CAMERA_POSITION_M = [0.0, -0.45, 1.0]
LOOK_AT_M = [0.0, 0.1, 0.0]


@dataclass
class Scene:
    arena: Arena
    model: CameraModel
    camera: SyntheticCamera

    def poses(self, t_s: float) -> dict[str, dict[str, float]]:
        return robot_poses(len(self.arena.robots), t_s)


def reference_arena(n_robots: int = 8, marker_m: float = 0.05, height_m: float = 0.05,
                    dictionary: str = "DICT_4X4_50") -> Arena:
    corners = {0: (-0.5, -0.27), 1: (0.5, -0.27), 2: (0.6, 0.52), 3: (-0.6, 0.52)}
    robots = {f"r{i}": RobotMarker(f"r{i}", 10 + i, marker_m, height_m) for i in range(n_robots)}
    return Arena(dictionary, 0.06, corners, robots, tracker=TrackerOptions())


def robot_poses(n: int, t_s: float) -> dict[str, dict[str, float]]:
    """Robots spaced round an ellipse (0.38 × 0.25 m), moving CCW at ~0.1 m/s, facing along it."""
    out = {}
    for i in range(n):
        a = 2 * math.pi * i / n + 0.3 * t_s
        out[f"r{i}"] = {"x_m": 0.38 * math.cos(a), "y_m": 0.12 + 0.25 * math.sin(a),
                        "theta_rad": math.atan2(0.25 * math.cos(a), -0.38 * math.sin(a))}
    return out


def reference_camera(width: int = 1280, height: int = 720, distortion: bool = True) \
        -> CameraModel:
    """A webcam-like lens: 70° horizontal field of view, principal point off-centre."""
    model = CameraModel.from_fov(width, height, 70.0,
                                 [-0.12, 0.05, 0.0005, -0.0003, 0.0] if distortion else None)
    model.camera_matrix[0, 2] += width * 0.006
    model.camera_matrix[1, 2] -= height * 0.008
    return model


def reference_scene(width: int = 1280, height: int = 720, *, n_robots: int = 8,
                    height_m: float = 0.05, options: RenderOptions | None = None,
                    distortion: bool = True) -> Scene:
    model = reference_camera(width, height, distortion)
    opts = options or RenderOptions(blur_sigma_px=0.6, noise_sigma=2.0, gradient=0.15,
                                    vignette=0.15, seed=1)
    cam = SyntheticCamera.looking_at(model, CAMERA_POSITION_M, LOOK_AT_M, opts)
    return Scene(reference_arena(n_robots, height_m=height_m), model, cam)
