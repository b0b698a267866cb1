"""Device exchanges of one tick overlapped: one I/O thread per linked device.

A serial or socket exchange mostly waits on the wire (0.955 ms per binary e-puck exchange at
115200 baud), so the tick's commands go out together and the tick costs the slowest link, not
the sum. Devices acting straight on a simulated plant (``SimulatedDevice``) are applied on the
calling thread in order: they do no I/O, and threads would only add switching. Results come
back in the order given, whatever order the links answer in, so what is recorded is the same.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor

from drivers.base import Device, SimulatedDevice

#: Most I/O threads one run keeps (beyond, links share threads).
MAX_IO_THREADS = 256

Applied = dict[str, float] | BaseException


def does_io(device: Device) -> bool:
    """True when ``apply`` talks to a link (a real device or a protocol fake)."""
    return not isinstance(device, SimulatedDevice)


class DeviceIO:
    """Apply commands to many devices at once; ``close()`` ends the threads."""

    def __init__(self, devices: Mapping[str, Device]) -> None:
        linked = sum(does_io(d) for d in devices.values())
        self._pool = (ThreadPoolExecutor(max_workers=min(linked, MAX_IO_THREADS),
                                         thread_name_prefix="hil-io")
                      if linked > 1 else None)

    def apply_all(self, jobs: Sequence[tuple[Device | None, Mapping[str, float]]]
                  ) -> list[Applied]:
        """``device.apply(command)`` for every job; each result (or the exception it raised)
        in the jobs' order. A job without a device applies nothing (``{}``)."""
        results: list[Future[dict[str, float]] | None] = []
        for device, cmd in jobs:
            if device is not None and self._pool is not None and does_io(device):
                results.append(self._pool.submit(device.apply, cmd))
            else:
                results.append(None)
        out: list[Applied] = []
        for (device, cmd), res in zip(jobs, results, strict=True):
            out.append(_outcome(device, cmd, res))
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


def _outcome(device: Device | None, cmd: Mapping[str, float],
             res: Future[dict[str, float]] | None) -> Applied:
    try:
        if isinstance(res, Future):
            return res.result()
        return device.apply(cmd) if device is not None else {}
    except Exception as exc:  # noqa: BLE001 - handed back, raised by the caller in order
        return exc
