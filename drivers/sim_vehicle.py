"""A simulated paper-P4 vehicle acting directly on its plant (``vehicle+sim://``).

Commands: ``vx_cmd_m_s``, ``vy_cmd_m_s`` — the commanded velocity (absent keys count as 0; other
keys such as diagnostics are ignored). ``read()`` gives ``x_m``, ``y_m``, ``vx_m_s``, ``vy_m_s``,
``speed_m_s``, ``heading_rad`` (the plant's true state). Query: ``max_speed_m_s`` clamps the
commanded speed (default: no limit); a clamp is reported as an event once per run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from drivers.base import Device, DeviceURL, SimulatedDevice
from sim_backends.vehicle import Vehicle


class SimVehicle(SimulatedDevice, Device):
    kind = "vehicle"
    command_keys = ("vx_cmd_m_s", "vy_cmd_m_s")

    def __init__(self, name: str, plant: Vehicle, max_speed_m_s: float = math.inf) -> None:
        super().__init__(name)
        self.plant = plant
        self.max_speed_m_s = max_speed_m_s
        self._clamp_reported = False

    @classmethod
    def from_url(cls, url: DeviceURL, *, name: str, **context: Any) -> SimVehicle:
        plant = cls.plant_from(url, context, Vehicle,
                               "a simulated vehicle needs a Vehicle plant")
        vmax = url.q_float("max_speed_m_s", math.inf)
        if not vmax > 0:
            raise ValueError(f"{url.raw}: max_speed_m_s must be > 0")
        return cls(name, plant, vmax)


    def stop(self) -> None:
        # a vehicle cannot stop at once: command zero speed, the plant ramps down
        self.plant.set_command(0.0, 0.0)

    def apply(self, command: Mapping[str, float]) -> dict[str, float]:
        vx = float(command.get("vx_cmd_m_s", 0.0))
        vy = float(command.get("vy_cmd_m_s", 0.0))
        if not (math.isfinite(vx) and math.isfinite(vy)):
            raise ValueError(f"{self.name}: non-finite command {dict(command)}")
        speed = math.hypot(vx, vy)
        if speed > self.max_speed_m_s:
            scale = self.max_speed_m_s / speed
            vx, vy = vx * scale, vy * scale
            if not self._clamp_reported:
                self._clamp_reported = True
                self.emit("clamp", f"commanded speed limited to {self.max_speed_m_s:g} m/s",
                          key="speed")
        self.plant.set_command(vx, vy)
        return {"vx_cmd_m_s": vx, "vy_cmd_m_s": vy}

    def read(self) -> dict[str, float]:
        return self.plant.truth()
