"""One factory opens every device from a string; backends are imported only when asked for, and
other packages add schemes through the ``hil.devices`` entry-point group (``hil.plugins``).

Schemes (module:Class, imported lazily so a missing vendor library breaks only its backend):
  diffdrive+sim://          a simulated robot straight on its plant (no wire protocol)
  linear+sim://             a simulated linear agent (paper P2's per-axis model)
  manipulator+sim://        a simulated mobile manipulator (paper P5: unicycle + 3-DOF arm)
  vehicle+sim://            a simulated turn-rate-limited vehicle (paper P4)
  epuck:///dev/rfcomm0      e-puck over a serial device (Bluetooth rfcomm, USB, pty)
  epuck+tcp://HOST:PORT     e-puck over TCP (a serial bridge or the e-puck2 WiFi port 1000)
  epuck+fake://             a protocol-exact fake e-puck on a pty, backed by a plant
  scara+canopen://IFACE/CHANNEL?nodes=1,2   SCARA motion card over CAN (CiA 402)
  scara+fake://             the same driver against simulated CiA 402 drives on a virtual bus
"""

from __future__ import annotations

from typing import Any

from drivers.base import Device, DeviceURL
from drivers.errors import DeviceOpenError
from hil.plugins import PluginError, Registry

DEVICES = Registry("device scheme", "hil.devices", {
    "diffdrive+sim": "drivers.sim_diffdrive:SimDiffDriveRobot",
    "linear+sim": "drivers.sim_linear:SimLinearAgent",
    "manipulator+sim": "drivers.sim_manipulator:SimMobileManipulator",
    "vehicle+sim": "drivers.sim_vehicle:SimVehicle",
    "epuck": "drivers.epuck:EPuckRobot",
    "epuck+tcp": "drivers.epuck:EPuckRobot",
    "epuck+wifi": "drivers.epuck:EPuckRobot",
    "epuck+fake": "drivers.epuck:EPuckRobot",
    "scara+canopen": "drivers.scara_canopen:CanopenScara",
    "scara+fake": "drivers.scara_canopen:CanopenScara",
})


def register_scheme(scheme: str, target: str) -> None:
    """Add a backend: ``target`` is ``"package.module:Class"``."""
    DEVICES.register(scheme.lower(), target)


def schemes() -> list[str]:
    return DEVICES.names()


def device_class(scheme: str) -> type[Device]:
    """The Device class for ``scheme``; :raises DeviceOpenError: unknown or not importable."""
    try:
        cls: type[Device] = DEVICES.load(scheme.lower())
    except PluginError as exc:
        raise DeviceOpenError("", str(exc)) from None
    return cls


def open_device(url: str, *, name: str = "", **context: Any) -> Device:
    """Build and open the device named by ``url``. ``context``: ``plant=``, ``clock=`` for fakes.

    :raises DeviceOpenError: a bad string, an unknown scheme, or a device that will not open.
    """
    try:
        parsed = DeviceURL.parse(url)
    except ValueError as exc:
        raise DeviceOpenError(name, str(exc)) from None
    device = device_class(parsed.scheme).from_url(parsed, name=name or url, **context)
    return device.open()
