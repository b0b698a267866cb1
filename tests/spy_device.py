"""A simulated robot that remembers every wheel command, and one that faults on cue (tests)."""

from __future__ import annotations

from drivers.errors import SafetyStop
from drivers.sim_diffdrive import SimDiffDriveRobot

LOG: dict[str, list[tuple[float, float]]] = {}


class SpyRobot(SimDiffDriveRobot):
    fault_at_call: int | None = None

    def set_wheel_speeds_rad_s(self, left_rad_s, right_rad_s):
        log = LOG.setdefault(self.name, [])
        log.append((left_rad_s, right_rad_s))
        if self.fault_at_call is not None and len(log) == self.fault_at_call:
            self.emit("fault", "simulated following error")
            raise SafetyStop(self.name, "simulated following error")
        return super().set_wheel_speeds_rad_s(left_rad_s, right_rad_s)


class FaultyRobot(SpyRobot):
    fault_at_call = 4
