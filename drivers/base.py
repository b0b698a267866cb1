"""Abstract devices: lifecycle, safe stop, events and link statistics; kinds fill in hooks.

Every device is a context manager; ``close()`` commands a stop first and is safe to call twice.
"""

from __future__ import annotations

import math
import threading
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar
from urllib.parse import parse_qs, urlsplit

from drivers.errors import DeviceOperationError


@dataclass(frozen=True)
class DeviceURL:
    """A parsed device string ``scheme://host[:port]/path?key=value``."""

    raw: str
    scheme: str
    host: str
    port: int | None
    path: str
    query: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def parse(cls, raw: str) -> DeviceURL:
        parts = urlsplit(raw)
        if not parts.scheme:
            raise ValueError(f"device string {raw!r} has no scheme (e.g. 'epuck:///dev/rfcomm0')")
        query = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
        return cls(raw, parts.scheme.lower(), parts.hostname or "", parts.port, parts.path, query)

    def q_float(self, key: str, default: float) -> float:
        value = self.query.get(key)
        if value is None:
            return default
        try:
            return float(value)
        except ValueError:
            raise ValueError(f"device string {self.raw!r}: {key}={value!r} is not a number") \
                from None


@dataclass
class DeviceEvent:
    """Something the runner must record: a reconnect, a clamp, a fault, a stop."""

    kind: str
    detail: str
    data: dict[str, Any] = field(default_factory=dict)


class Device(ABC):
    """A controllable device. Subclasses implement ``_open``, ``_close``, ``stop``, ``apply``."""

    #: What the runner may command: "diffdrive", "arm", …
    kind: ClassVar[str] = "device"
    #: The quantities every command must carry (other keys are optional or diagnostics).
    command_keys: ClassVar[tuple[str, ...]] = ()

    def __init__(self, name: str) -> None:
        self.name = name
        self._events: list[DeviceEvent] = []
        self._events_lock = threading.Lock()
        self._is_open = False

    # lifecycle ---------------------------------------------------------------------------
    @classmethod
    @abstractmethod
    def from_url(cls, url: DeviceURL, *, name: str, **context: Any) -> Device:
        """Build (not open) the device from its string; ``context`` carries sim plants, clocks."""

    def open(self) -> Device:
        if not self._is_open:
            self._open()
            self._is_open = True
        return self

    def close(self) -> None:
        if not self._is_open:
            return
        try:
            self.stop()
        finally:
            self._is_open = False
            self._close()

    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _close(self) -> None: ...

    def __enter__(self) -> Device:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # control ------------------------------------------------------------------------------
    @abstractmethod
    def stop(self) -> None:
        """Safe stop: zero actuation (wheels stopped, torque off). Must not raise on a dead link."""

    @abstractmethod
    def apply(self, command: Mapping[str, float]) -> dict[str, float]:
        """Send a command given as named quantities; return what was actually applied."""

    def fault_kinds(self) -> tuple[str, ...]:
        """The faults ``inject_fault`` can make happen here (a fake's; a real device: none)."""
        return ()

    def inject_fault(self, kind: str) -> None:
        """Make ``kind`` happen (experiment ``faults:``); :raises DeviceOperationError: when this
        device cannot (see ``fault_kinds``)."""
        raise DeviceOperationError(self.name, f"cannot inject '{kind}' (it takes: "
                                   f"{', '.join(self.fault_kinds()) or 'none'})")

    def required_command_keys(self) -> tuple[str, ...]:
        """The keys every command must carry; the runner checks agents against them."""
        return self.command_keys

    def read(self) -> dict[str, float]:
        """Device-side measurements (encoders, battery …) as named quantities."""
        return {}

    # bookkeeping -------------------------------------------------------------------------
    def emit(self, kind: str, detail: str, **data: Any) -> None:
        with self._events_lock:
            self._events.append(DeviceEvent(kind, detail, dict(data)))

    def drain_events(self) -> list[DeviceEvent]:
        with self._events_lock:
            events, self._events = self._events, []
        return events

    def link_stats(self) -> dict[str, float]:
        """Link statistics for the recording (exchanges, timeouts, …); empty when not a link."""
        return {}


class SimulatedDevice:
    """Mixin of devices acting straight on a sim-backend plant: nothing to open or close."""

    def _open(self) -> None:
        pass

    def _close(self) -> None:
        pass

    @staticmethod
    def plant_from(url: DeviceURL, context: Mapping[str, Any], kinds: type | tuple[type, ...],
                   what: str) -> Any:
        """The ``plant=`` the runner passed, checked to be one of ``kinds``."""
        plant = context.get("plant")
        if not isinstance(plant, kinds):
            raise ValueError(f"{url.raw}: {what}")
        return plant


class DiffDriveRobot(Device):
    """A two-wheeled robot commanded by wheel speeds.

    Commands: ``wheel_left_rad_s``, ``wheel_right_rad_s``. Geometry in metres, see attributes.
    """

    kind = "diffdrive"
    command_keys = ("wheel_left_rad_s", "wheel_right_rad_s")
    wheel_radius_m: float = 0.02
    half_axle_m: float = 0.0265
    max_wheel_rad_s: float = math.inf

    @abstractmethod
    def set_wheel_speeds_rad_s(self, left_rad_s: float, right_rad_s: float) -> tuple[float, float]:
        """Command wheel speeds [rad/s]; return the speeds actually applied (after clamping)."""

    def apply(self, command: Mapping[str, float]) -> dict[str, float]:
        left, right = self.set_wheel_speeds_rad_s(float(command["wheel_left_rad_s"]),
                                                  float(command["wheel_right_rad_s"]))
        return {"wheel_left_rad_s": left, "wheel_right_rad_s": right}

    def stop(self) -> None:
        self.set_wheel_speeds_rad_s(0.0, 0.0)
