"""SYNC period at 5 ms in wall-clock mode: the SCARA driver's timer SYNC (``sync=timer``; on the
virtual bus, which has no timer of its own, the driver's deadline thread that skips missed slots;
on socketcan it would be canopen's ``network.sync.start`` = the kernel's BCM) and the old
SYNC-per-exchange from the control loop, each against a plain python-can periodic send
(``bus.send_periodic``, thread-based on the virtual bus) interleaved in the same run.

Every segment measures the SYNC frames (0x080) with a sniffer bus on the same virtual channel (the
virtual bus stamps a frame when it is sent) while a control loop runs the arm at 5 ms
(``hil.clock.WallClock``: read → PD → apply) and ``--load`` Python threads compete for the
interpreter, as a runner's other threads do. The plain segments run the same control loop on a
second arm in timer mode, so the load is the same; only the measured SYNC source differs.

Run: ``.venv/bin/python -m benchmarks.bench_sync [--wall-s 3] [--rounds 3] [--load 1]``.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import threading

import can
import numpy as np

from benchmarks.report import emit
from drivers.errors import SafetyStop
from drivers.factory import open_device
from drivers.scara_canopen import CanopenScara
from hil.clock import WallClock
from sim_backends.scara import ScaraPlant

PERIOD_S = 0.005
STOPS = {"timer": 0, "exchange": 0, "plain": 0}
_ids = itertools.count()


class _Sniffer:
    """Timestamps of every SYNC on a virtual channel, from a receive thread."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(channel=channel, interface="virtual")
        self.stamps: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None and msg.arbitration_id == 0x080:
                self.stamps.append(msg.timestamp)

    def stop(self) -> np.ndarray:
        self._stop.set()
        self._thread.join(1.0)
        self.bus.shutdown()
        return np.diff(np.array(self.stamps)) * 1e3


def _load(stop: threading.Event) -> None:
    x = 0
    while not stop.is_set():
        for i in range(20000):
            x += i * i
    del x


def _control_loop(dev, plant: ScaraPlant, wall_s: float) -> None:
    clock = WallClock(miss_tolerance_s=1.0)
    n = int(round(wall_s / PERIOD_S))
    for k in range(n):
        st = dev.read()
        dev.apply({"tau1_nm": -20.0 * st["q1_rad"] - 2.0 * st["dq1_rad_s"],
                   "tau2_nm": -10.0 * st["q2_rad"] - 1.0 * st["dq2_rad_s"]})
        plant.step(PERIOD_S)
        clock.sleep_until((k + 1) * PERIOD_S)


def segment(kind: str, wall_s: float) -> np.ndarray:
    """SYNC periods [ms] of one segment: 'timer', 'exchange' (the arm's SYNC) or 'plain'."""
    plant = ScaraPlant(q1_rad=0.1, q2_rad=-0.1)
    sync = "exchange" if kind == "exchange" else "timer"
    # tpdo_timeout_s=2: under load the interpreter can starve the receive thread for 0.2-0.5 s
    # (measured here); the benchmark measures SYNC timing, not that limit
    dev = open_device(f"scara+fake://?nodes=1,2&sync={sync}&sync_period_s={PERIOD_S}"
                      "&tpdo_timeout_s=2&heartbeat_timeout_s=3&host_timeout_ms=3000",
                      name="arm", plant=plant, clock=WallClock())
    plain_bus = task = None
    try:
        if kind == "plain":
            channel = f"bench-sync-plain-{next(_ids)}"
            plain_bus = can.Bus(channel=channel, interface="virtual")
            sniffer = _Sniffer(channel)
            task = plain_bus.send_periodic(can.Message(arbitration_id=0x080, data=b"",
                                                       is_extended_id=False), PERIOD_S)
        else:
            assert isinstance(dev, CanopenScara)
            sniffer = _Sniffer(dev.card.bus_kwargs["channel"])
        try:
            _control_loop(dev, plant, wall_s)
        except SafetyStop as stop:          # a stall beyond the wide timeouts: say so, go on
            print(f"segment {kind}: {stop}")
            STOPS[kind] += 1
        periods = sniffer.stop()
    finally:
        if task is not None:
            task.stop()
        if plain_bus is not None:
            plain_bus.shutdown()
        dev.close()
    return periods[1:]  # the first interval spans the segment's start-up


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--wall-s", type=float, default=3.0, help="seconds per segment")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds")
    ap.add_argument("--load", type=int, default=1, help="busy Python threads beside the loop")
    ap.add_argument("--switch-interval-ms", type=float, default=0.0,
                    help="sys.setswitchinterval for the run (0: Python's default, 5 ms): with busy "
                         "threads a waiting thread gets the interpreter only this often")
    args = ap.parse_args()
    if args.switch_interval_ms > 0:
        sys.setswitchinterval(args.switch_interval_ms / 1000.0)
    stop = threading.Event()
    loaders = [threading.Thread(target=_load, args=(stop,), daemon=True)
               for _ in range(args.load)]
    for t in loaders:
        t.start()
    got: dict[str, list[np.ndarray]] = {"timer": [], "exchange": [], "plain": []}
    try:
        for _ in range(args.rounds):
            for kind in ("plain", "timer", "exchange", "plain"):
                got[kind].append(segment(kind, args.wall_s))
    finally:
        stop.set()
    labels = {"plain": "python-can bus.send_periodic (reference)",
              "timer": "driver sync=timer (deadline thread)",
              "exchange": "driver sync=exchange (SYNC from the control loop)"}
    rows: list[list[object]] = []
    ref_p99 = float(np.percentile(np.concatenate(got["plain"]), 99))
    for kind in ("plain", "timer", "exchange"):
        p = np.concatenate(got[kind])
        p99 = float(np.percentile(p, 99))
        rows.append([labels[kind], len(p), float(np.percentile(p, 50)), p99,
                     float(np.percentile(p, 99.9)), float(p.max()),
                     float(np.mean(np.abs(p - PERIOD_S * 1e3) > 1.0)) * 100, p99 / ref_p99,
                     STOPS[kind]])
    emit("bench_sync", ["SYNC source", "periods", "p50_ms", "p99_ms", "p99.9_ms", "max_ms",
                        "pct_off_by_1ms", "p99_vs_plain", "stopped_segments"], rows,
         {"period_ms": PERIOD_S * 1e3, "wall_s": args.wall_s, "rounds": args.rounds,
          "load_threads": args.load, "switch_interval_ms": sys.getswitchinterval() * 1e3,
          "load_average": os.getloadavg()[0],
          "note": "periods between SYNC frames seen by a sniffer on the same virtual channel, "
                  "while a 5 ms WallClock control loop runs the arm; segments interleaved"})


if __name__ == "__main__":
    main()
