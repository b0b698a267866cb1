"""SCARA control rate through the CAN stack (canopen + python-can virtual bus + simulated CiA 402
drives): lockstep speed (simulated s per wall s) and wall-clock period jitter at 1 ms and 5 ms
(hil.clock.WallClock), each against the same loop straight on the plant in the same run.

Run: ``.venv/bin/python -m benchmarks.bench_scara [--sim-s 10] [--wall-s 2]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from benchmarks.report import emit
from drivers.factory import open_device
from hil.clock import WallClock
from hil.control.scara import PdGains, SineReference, errors, pd_step
from sim_backends.scara import ScaraPlant

GAINS = PdGains(kp=(20.0, 10.0), kd=(2.0, 1.0))
REF = SineReference()


def _command(t: float, s: dict[str, float]) -> dict[str, float]:
    qd, dqd, _ = REF.at(t)
    e, de = errors(np.array([s["q1_rad"], s["q2_rad"]]), np.array([s["dq1_rad_s"],
                                                                  s["dq2_rad_s"]]), qd, dqd)
    tau = pd_step(e, de, GAINS)
    return {"tau1_nm": float(tau[0]), "tau2_nm": float(tau[1]), "q1_ref_rad": float(qd[0]),
            "q2_ref_rad": float(qd[1])}


def _loop(through_can: bool) \
        -> tuple[Callable[[float], None], ScaraPlant, Callable[[], None]]:
    """One control tick (read → PD → apply; the caller steps the plant), the plant, a closer."""
    plant = ScaraPlant(q1_rad=0.1745, q2_rad=-0.1745)
    if not through_can:
        def tick_direct(t: float) -> None:
            c = _command(t, plant.truth())
            plant.set_torques(c["tau1_nm"], c["tau2_nm"])
        return tick_direct, plant, lambda: None
    dev = open_device("scara+fake://?nodes=1,2", name="arm", plant=plant)

    def tick_can(t: float) -> None:
        dev.apply(_command(t, dev.read()))

    return tick_can, plant, dev.close


def lockstep(through_can: bool, sim_s: float, dt: float) -> float:
    tick, plant, close = _loop(through_can)
    n = int(round(sim_s / dt))
    try:
        t0 = time.perf_counter()
        for k in range(n):
            tick(k * dt)
            plant.step(dt)
        wall = time.perf_counter() - t0
    finally:
        close()
    return sim_s / wall


def wall_clock(through_can: bool, wall_s: float, dt: float) -> tuple[float, float, float, int]:
    tick, plant, close = _loop(through_can)
    n = int(round(wall_s / dt))
    starts = np.empty(n)
    try:
        clock = WallClock()
        for k in range(n):
            starts[k] = clock.now()
            tick(starts[k])
            plant.step(dt)
            clock.sleep_until((k + 1) * dt)
        missed = clock.missed_deadlines
    finally:
        close()
    jitter_us = np.abs(np.diff(starts) - dt) * 1e6
    late_us = (starts - np.arange(n) * dt) * 1e6
    return (float(np.percentile(jitter_us, 50)), float(np.percentile(jitter_us, 99)),
            float(np.percentile(late_us, 99)), missed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sim-s", type=float, default=10.0, help="simulated seconds in lockstep")
    ap.add_argument("--wall-s", type=float, default=2.0, help="wall seconds per paced run")
    args = ap.parse_args()
    rows: list[list[object]] = []
    base = lockstep(False, args.sim_s, 0.005)
    can = lockstep(True, args.sim_s, 0.005)
    rows.append(["lockstep 5 ms", "direct plant", base, "", "", "", "", 1.0])
    rows.append(["lockstep 5 ms", "CAN CiA 402", can, "", "", "", "", can / base])
    for dt in (0.001, 0.005):
        b = wall_clock(False, args.wall_s, dt)
        c = wall_clock(True, args.wall_s, dt)
        label = f"wall clock {dt * 1e3:g} ms"
        rows.append([label, "direct plant", "", *b, 1.0])
        rows.append([label, "CAN CiA 402", "", *c, c[1] / b[1] if b[1] else float("nan")])
    emit("bench_scara", ["mode", "path", "sim_s_per_wall_s", "jitter_p50_us", "jitter_p99_us",
                         "lateness_p99_us", "missed_deadlines", "ratio"], rows,
         {"sim_s": args.sim_s, "wall_s": args.wall_s,
          "note": "ratio: lockstep speed vs direct; wall clock: jitter p99 vs direct"})


if __name__ == "__main__":
    main()
