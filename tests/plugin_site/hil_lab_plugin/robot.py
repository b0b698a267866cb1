"""``crawler+sim://``: a one-dimensional crawler commanded by its speed."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from drivers.base import Device, DeviceURL, SimulatedDevice
from sim_backends.base import Plant


class CrawlerPlant(Plant):
    def __init__(self, x_m: float) -> None:
        self.x_m, self.v_m_s = x_m, 0.0

    def step(self, dt_s: float) -> None:
        self.x_m += self.v_m_s * dt_s

    def truth(self) -> dict[str, float]:
        return {"x_m": self.x_m}


class SimCrawler(SimulatedDevice, Device):
    kind = "crawler"
    command_keys = ("speed_m_s",)

    def __init__(self, name: str, plant: CrawlerPlant) -> None:
        super().__init__(name)
        self.plant = plant

    @classmethod
    def from_url(cls, url: DeviceURL, *, name: str, **context: Any) -> SimCrawler:
        return cls(name, cls.plant_from(url, context, CrawlerPlant, "needs a CrawlerPlant"))

    def stop(self) -> None:
        self.plant.v_m_s = 0.0

    def apply(self, command: Mapping[str, float]) -> dict[str, float]:
        self.plant.v_m_s = max(-1.0, min(1.0, float(command["speed_m_s"])))
        return {"speed_m_s": self.plant.v_m_s}
