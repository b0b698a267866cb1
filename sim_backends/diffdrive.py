"""Differential-drive robot with a head point (paper P1), commanded by wheel speeds.

Centre (x, y), heading theta; wheels of radius r at half-axle l_w; the head point lies l_h ahead.
An additive disturbance velocity on the head point (P1's δ) can be drawn each step.
Optional step quantisation mimics the e-puck's stepper motors (1000 steps per revolution).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from sim_backends.base import Plant


@dataclass(frozen=True)
class DiffDriveGeometry:
    """Wheel radius [m], half the axle length [m], head-point offset [m], wheel limit [rad/s]."""

    wheel_radius_m: float = 0.029
    half_axle_m: float = 0.034
    head_offset_m: float = 0.04
    max_wheel_rad_s: float = math.inf


#: Paper P1's parameters (r = 0.029, l_w = 0.034, l_h = 0.04 m).
P1_GEOMETRY = DiffDriveGeometry()
#: The real e-puck: 4 cm wheels, 5.3 cm axle; 1000 steps/s limit (e-puck1) = 2π rad/s.
EPUCK_GEOMETRY = DiffDriveGeometry(wheel_radius_m=0.02, half_axle_m=0.0265, head_offset_m=0.04,
                                   max_wheel_rad_s=2 * math.pi)


class DiffDrive(Plant):
    """Unicycle kinematics from wheel speeds, integrated exactly over each step (arc motion)."""

    def __init__(self, geometry: DiffDriveGeometry, x_m: float = 0.0, y_m: float = 0.0,
                 theta_rad: float = 0.0,
                 disturbance: Callable[[], tuple[float, float]] | None = None) -> None:
        self.geometry = geometry
        self.x_m, self.y_m, self.theta_rad = float(x_m), float(y_m), float(theta_rad)
        self.left_rad_s = 0.0
        self.right_rad_s = 0.0
        self.left_angle_rad = 0.0
        self.right_angle_rad = 0.0
        self._disturbance = disturbance
        self.last_disturbance_m_s = (0.0, 0.0)

    @classmethod
    def from_head_point(cls, geometry: DiffDriveGeometry, xh_m: float, yh_m: float,
                        theta_rad: float = 0.0, **kw: object) -> DiffDrive:
        lh = geometry.head_offset_m
        return cls(geometry, xh_m - lh * math.cos(theta_rad), yh_m - lh * math.sin(theta_rad),
                   theta_rad, **kw)  # type: ignore[arg-type]

    def set_wheel_speeds(self, left_rad_s: float, right_rad_s: float) -> None:
        lim = self.geometry.max_wheel_rad_s
        self.left_rad_s = max(-lim, min(lim, float(left_rad_s)))
        self.right_rad_s = max(-lim, min(lim, float(right_rad_s)))

    def step(self, dt_s: float) -> None:
        g = self.geometry
        v = 0.5 * g.wheel_radius_m * (self.left_rad_s + self.right_rad_s)
        w = 0.5 * g.wheel_radius_m * (self.right_rad_s - self.left_rad_s) / g.half_axle_m
        th = self.theta_rad
        if abs(w) < 1e-12:
            dx, dy = v * dt_s * math.cos(th), v * dt_s * math.sin(th)
        else:
            dx = v / w * (math.sin(th + w * dt_s) - math.sin(th))
            dy = -v / w * (math.cos(th + w * dt_s) - math.cos(th))
        if self._disturbance is not None:
            d = self._disturbance()
            self.last_disturbance_m_s = d
            dx += d[0] * dt_s
            dy += d[1] * dt_s
        self.x_m += dx
        self.y_m += dy
        self.theta_rad = math.atan2(math.sin(th + w * dt_s), math.cos(th + w * dt_s))
        self.left_angle_rad += self.left_rad_s * dt_s
        self.right_angle_rad += self.right_rad_s * dt_s

    def head_point(self) -> tuple[float, float]:
        lh = self.geometry.head_offset_m
        return (self.x_m + lh * math.cos(self.theta_rad), self.y_m + lh * math.sin(self.theta_rad))

    def truth(self) -> dict[str, float]:
        return {"x_m": self.x_m, "y_m": self.y_m, "theta_rad": self.theta_rad}


#: e-puck2: same geometry, firmware clamp ±1100 steps/s.
EPUCK2_GEOMETRY = DiffDriveGeometry(wheel_radius_m=0.02, half_axle_m=0.0265, head_offset_m=0.04,
                                    max_wheel_rad_s=2.2 * math.pi)

#: Robot model name (experiment files' ``model:``) → geometry.
MODELS: dict[str, DiffDriveGeometry] = {
    "p1_paper": P1_GEOMETRY,
    "epuck1": EPUCK_GEOMETRY,
    "epuck2": EPUCK2_GEOMETRY,
}


def geometry_for_model(model: str) -> DiffDriveGeometry:
    try:
        return MODELS[model]
    except KeyError:
        raise ValueError(f"unknown robot model '{model}'; known: {', '.join(MODELS)}") from None
