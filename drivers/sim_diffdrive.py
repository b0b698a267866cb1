"""A simulated differential-drive robot acting directly on its plant (``diffdrive+sim://``).

No wire protocol: use it for the pure-simulation baseline; ``epuck+fake://`` crosses the bytes.
Query: ``max_wheel_rad_s`` (clamp, default: the plant's).
"""

from __future__ import annotations

from typing import Any

from drivers.base import DeviceURL, DiffDriveRobot, SimulatedDevice
from sim_backends.diffdrive import DiffDrive


class SimDiffDriveRobot(SimulatedDevice, DiffDriveRobot):
    def __init__(self, name: str, plant: DiffDrive, max_wheel_rad_s: float | None = None) -> None:
        super().__init__(name)
        self.plant = plant
        g = plant.geometry
        self.wheel_radius_m, self.half_axle_m = g.wheel_radius_m, g.half_axle_m
        self.max_wheel_rad_s = g.max_wheel_rad_s if max_wheel_rad_s is None else max_wheel_rad_s

    @classmethod
    def from_url(cls, url: DeviceURL, *, name: str, **context: Any) -> SimDiffDriveRobot:
        plant = cls.plant_from(url, context, DiffDrive,
                               "a simulated robot needs a differential-drive plant")
        lim = url.q_float("max_wheel_rad_s", plant.geometry.max_wheel_rad_s)
        return cls(name, plant, lim)


    def set_wheel_speeds_rad_s(self, left_rad_s: float, right_rad_s: float) -> tuple[float, float]:
        lim = self.max_wheel_rad_s
        left = max(-lim, min(lim, left_rad_s))
        right = max(-lim, min(lim, right_rad_s))
        self.plant.set_wheel_speeds(left, right)
        return left, right

    def read(self) -> dict[str, float]:
        return {"wheel_left_rad": self.plant.left_angle_rad,
                "wheel_right_rad": self.plant.right_angle_rad}
