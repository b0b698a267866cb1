"""e-puck link benchmark: exchange time under 115200-baud emulation vs the wire-time limit, and
four robots driven at 10 Hz from one process (missed periods counted by ``hil.clock.WallClock``).

Run: ``.venv/bin/python benchmarks/bench_epuck.py``; writes benchmarks/results/bench_epuck.json.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from pathlib import Path

from drivers import epuck_protocol as p
from drivers.epuck import EPuckRobot
from drivers.factory import open_device
from hil.clock import WallClock
from sim_backends.diffdrive import DiffDrive, geometry_for_model

OUT = Path(__file__).resolve().parent / "results" / "bench_epuck.json"

#: protocol → (model, request bytes, reply bytes) of the exchange set_wheel_speeds makes
EXCHANGES = {
    "binary": ("epuck1", 7, 4),         # BC l l r r BB 00 → E echo
    "ascii": ("epuck1", len(b"D,500,500\r"), 3),
    "packet": ("epuck2", 22, 103),
}


def _open(model: str, protocol: str, baud: bool, time_mode: str = "lockstep") -> EPuckRobot:
    plant = DiffDrive(geometry_for_model(model))
    dev = open_device(f"epuck+fake://?model={model}&protocol={protocol}"
                      f"&baud_emulation={int(baud)}&time={time_mode}", name=protocol, plant=plant)
    assert isinstance(dev, EPuckRobot)
    return dev


def bench_exchange(n: int = 200) -> list[dict[str, float | str]]:
    rows: list[dict[str, float | str]] = []
    for protocol, (model, tx, rx) in EXCHANGES.items():
        wire_ms = (tx + rx) * p.BYTE_TIME_S * 1000
        for baud in (False, True):
            dev = _open(model, protocol, baud)
            try:
                times = []
                for k in range(n):
                    w = 500 * p.RAD_PER_STEP * (1 if k % 2 else -1)
                    t0 = time.perf_counter()
                    dev.set_wheel_speeds_rad_s(w, w)
                    times.append((time.perf_counter() - t0) * 1000)
            finally:
                dev.close()
            times.sort()
            mean = statistics.fmean(times)
            rows.append({"protocol": protocol, "baud_emulation": "yes" if baud else "no",
                         "bytes": tx + rx, "wire_ms": wire_ms, "mean_ms": mean,
                         "p99_ms": times[int(0.99 * len(times)) - 1],
                         "ratio_to_wire": mean / wire_ms})
    return rows


def bench_four_robots(duration_s: float = 5.0, period_s: float = 0.1) -> dict[str, float]:
    devs = [_open("epuck1", "binary", True, time_mode="wall") for _ in range(4)]
    clock = WallClock()
    ticks = int(round(duration_s / period_s))
    busy = []
    try:
        for k in range(ticks):
            t0 = time.perf_counter()
            for i, dev in enumerate(devs):
                w = 2.0 * math.sin(0.5 * clock.now() + i)
                dev.set_wheel_speeds_rad_s(w, -w)
                dev.read()
            busy.append((time.perf_counter() - t0) * 1000)
            clock.sleep_until((k + 1) * period_s)
        stats = [d.link_stats() for d in devs]
    finally:
        for d in devs:
            d.close()
    return {"robots": 4, "period_s": period_s, "ticks": ticks,
            "missed_periods": clock.missed_deadlines,
            "tick_busy_mean_ms": statistics.fmean(busy), "tick_busy_max_ms": max(busy),
            "timeouts": sum(s["timeouts"] for s in stats),
            "exchanges": sum(s["exchanges"] for s in stats)}


def main() -> int:
    rows = bench_exchange()
    print(f"{'protocol':8} {'baud':5} {'bytes':>5} {'wire ms':>8} {'mean ms':>8} {'p99 ms':>8} "
          f"{'mean/wire':>9}")
    for r in rows:
        print(f"{r['protocol']:8} {r['baud_emulation']:5} {r['bytes']:>5} {r['wire_ms']:8.3f} "
              f"{r['mean_ms']:8.3f} {r['p99_ms']:8.3f} {r['ratio_to_wire']:9.2f}")
    four = bench_four_robots()
    print(f"\n4 robots at 10 Hz (binary, baud emulation, wall clock) for {four['ticks']} ticks: "
          f"{four['missed_periods']} missed periods, tick busy mean "
          f"{four['tick_busy_mean_ms']:.2f} ms / max {four['tick_busy_max_ms']:.2f} ms of 100 ms, "
          f"{four['timeouts']:.0f} timeouts")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"exchange": rows, "four_robots_10hz": four}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
