"""A simulated P2 linear agent acting directly on its plant (``linear+sim://``).

Commands per axis (x, y): ``ux``/``uy`` — the control along B [m/s² when B = [0, 1]ᵀ, m/s when
B = [1, 0]ᵀ]; ``wx_m_s``, ``wx_m_s2`` / ``wy_m_s``, ``wy_m_s2`` — the interconnection input of
eq. 1 on the two state components (absent keys count as 0). ``read()`` gives the plant's state
(table position ``x_m``, ``y_m`` and the error state ``ex_m``, ``ex2_m_s``, ``ey_m``, ``ey2_m_s``).
Query: ``max_u`` clamps |u| per axis (default: no limit); a clamp is reported as an event once
per run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from drivers.base import Device, DeviceURL, SimulatedDevice
from sim_backends.linear_agent import LinearAgent

_W_KEYS = (("wx_m_s", "wx_m_s2"), ("wy_m_s", "wy_m_s2"))


class SimLinearAgent(SimulatedDevice, Device):
    kind = "linear"
    command_keys = ("ux", "uy")  # wx/wy (the reference's feed-forward) may be left out

    def __init__(self, name: str, plant: LinearAgent, max_u: float = math.inf) -> None:
        super().__init__(name)
        self.plant = plant
        self.max_u = max_u
        self._clamp_reported = False

    @classmethod
    def from_url(cls, url: DeviceURL, *, name: str, **context: Any) -> SimLinearAgent:
        plant = cls.plant_from(url, context, LinearAgent,
                               "a simulated linear agent needs a LinearAgent plant")
        max_u = url.q_float("max_u", math.inf)
        if not max_u > 0:
            raise ValueError(f"{url.raw}: max_u must be > 0")
        return cls(name, plant, max_u)


    def stop(self) -> None:
        for axis in (0, 1):
            self.plant.set_input(axis, 0.0, (0.0, 0.0))

    def apply(self, command: Mapping[str, float]) -> dict[str, float]:
        applied: dict[str, float] = {}
        for axis, (u_key, w_keys) in enumerate(zip(("ux", "uy"), _W_KEYS, strict=True)):
            u = float(command.get(u_key, 0.0))
            w = (float(command.get(w_keys[0], 0.0)), float(command.get(w_keys[1], 0.0)))
            if not all(math.isfinite(v) for v in (u, *w)):
                raise ValueError(f"{self.name}: non-finite command {dict(command)}")
            if abs(u) > self.max_u:
                u = math.copysign(self.max_u, u)
                if not self._clamp_reported:
                    self._clamp_reported = True
                    self.emit("clamp", f"|{u_key}| limited to {self.max_u:g}", key=u_key)
            self.plant.set_input(axis, u, w)
            applied[u_key] = u
        return applied

    def read(self) -> dict[str, float]:
        return self.plant.truth()
