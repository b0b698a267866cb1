"""Device errors by kind, as python-can and pyserial split theirs: a caller catches what it can
handle.

=========================  =====================================================================
``DeviceOpenError``        the device cannot be opened: bad device string, no such port, no
                           answer to the handshake, wrong identity or units (raised by ``open``,
                           ``from_url`` and the factory)
``DeviceOperationError``   an opened device failed mid-run: a reply that does not parse, a lost
                           link that did not come back (raised by ``apply``, ``read``)
``DeviceTimeoutError``     no reply in time (also a ``TimeoutError``)
``SafetyStop``             the device put itself into a safe state (fault, limit switch, lost
                           link, quick stop): the runner stops every device and ends the run
                           ``failed``
=========================  =====================================================================

Every kind is a ``DeviceError``; ``str()`` is one line naming the device (and the byte or object
at fault where there is one).
"""

from __future__ import annotations


class DeviceError(Exception):
    """Base of every device error: ``str()`` is ``"<device>: <message>"``, one line."""

    def __init__(self, device: str, message: str) -> None:
        self.device, self.message = device, message
        super().__init__(f"{device}: {message}" if device else message)


class DeviceOpenError(DeviceError):
    """The device could not be opened (string, port, handshake, identity, configuration)."""


class DeviceOperationError(DeviceError):
    """An open device failed while operating (bad reply, link lost for good)."""


class DeviceTimeoutError(DeviceOperationError, TimeoutError):
    """The device did not answer in time."""


class SafetyStop(DeviceError):  # noqa: N818 - a stop, not an error: the run ends safely
    """The device has put itself in a safe state (fault, limit switch, lost link).

    The runner stops every device, records the event and ends the run as failed.
    """

    def __init__(self, device: str, reason: str) -> None:
        self.reason = reason
        super().__init__(device, reason)
