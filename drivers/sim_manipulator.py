"""A simulated mobile manipulator on its plant (``manipulator+sim://``), paper P5.

No wire protocol: commands go straight to the plant. Command keys: ``u_m_s``, ``w_rad_s``
(the Pioneer's velocity commands), ``q1_rate_rad_s``, ``q2_rate_rad_s``, ``q3_rate_rad_s``;
each is clamped to the plant's limits (a clamp is reported once per run as an event).
On a ``VirtualLeader`` plant the device is not actuated: ``apply`` ignores commands.
Query: ``max_u_m_s``, ``max_w_rad_s`` (tighter clamps than the plant's, optional).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from drivers.base import Device, DeviceURL, SimulatedDevice
from sim_backends.mobile_manipulator import MobileManipulator, VirtualLeader

JOINT_KEYS = ("q1_rate_rad_s", "q2_rate_rad_s", "q3_rate_rad_s")


class SimMobileManipulator(SimulatedDevice, Device):
    kind = "manipulator"
    command_keys = ("u_m_s", "w_rad_s")  # joint rates may be left out (arm held still)

    def __init__(self, name: str, plant: MobileManipulator | VirtualLeader,
                 max_u_m_s: float = math.inf, max_w_rad_s: float = math.inf) -> None:
        super().__init__(name)
        self.plant = plant
        self.max_u_m_s, self.max_w_rad_s = max_u_m_s, max_w_rad_s
        self._clamped = False

    @property
    def virtual(self) -> bool:
        return isinstance(self.plant, VirtualLeader)

    def required_command_keys(self) -> tuple[str, ...]:
        return () if self.virtual else self.command_keys  # a virtual leader takes no command

    @classmethod
    def from_url(cls, url: DeviceURL, *, name: str, **context: Any) -> SimMobileManipulator:
        plant = cls.plant_from(url, context, (MobileManipulator, VirtualLeader),
                               "a simulated manipulator needs a mobile-manipulator or "
                               "virtual-leader plant")
        return cls(name, plant, url.q_float("max_u_m_s", math.inf),
                   url.q_float("max_w_rad_s", math.inf))


    def stop(self) -> None:
        if isinstance(self.plant, MobileManipulator):
            self.plant.set_command(0.0, 0.0, (0.0, 0.0, 0.0))

    def apply(self, command: Mapping[str, float]) -> dict[str, float]:
        if not isinstance(self.plant, MobileManipulator):
            return {}
        try:
            u = float(command["u_m_s"])
            w = float(command["w_rad_s"])
            rates = [float(command.get(k, 0.0)) for k in JOINT_KEYS]
        except KeyError as exc:
            raise ValueError(f"{self.name}: manipulator command lacks {exc}") from None
        if not all(math.isfinite(v) for v in (u, w, *rates)):
            raise ValueError(f"{self.name}: non-finite manipulator command {dict(command)}")
        u_c = max(-self.max_u_m_s, min(self.max_u_m_s, u))
        w_c = max(-self.max_w_rad_s, min(self.max_w_rad_s, w))
        u_a, w_a, rates_a = self.plant.set_command(u_c, w_c, rates)
        if not self._clamped and (u_a != u or w_a != w or tuple(rates) != rates_a):
            self._clamped = True
            self.emit("clamp", f"command clamped to the limits (u {u:.3f} -> {u_a:.3f} m/s, "
                      f"w {w:.3f} -> {w_a:.3f} rad/s)")
        return {"u_m_s": u_a, "w_rad_s": w_a,
                **{k: v for k, v in zip(JOINT_KEYS, rates_a, strict=True)}}

    def read(self) -> dict[str, float]:
        return self.plant.truth()
