"""Bus latency: a state through hil's bus (JSON, link schedule, lockstep wait) against plain
zenoh-python pub/sub between the same two loopback sessions, in the same run.

Run: ``.venv/bin/python -m benchmarks.bench_bus [--samples N]``.
"""

from __future__ import annotations

import argparse
import queue
import time

import numpy as np
import zenoh

from benchmarks.report import emit
from hil.bus import AgentPort, BusEndpoints, RunBus, free_port, zenoh_config


def _stats(lat_s: list[float]) -> tuple[float, float, float]:
    a = np.asarray(lat_s) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99)), float(a.mean())


def plain(bus: RunBus, n: int) -> list[float]:
    q: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    with zenoh.open(zenoh_config(bus.peer_endpoints())) as other:
        sub = other.declare_subscriber("bench/plain", lambda s: q.put(s.payload.to_bytes()))
        pub = bus.session.declare_publisher("bench/plain",
                                            congestion_control=zenoh.CongestionControl.BLOCK)
        time.sleep(0.3)
        out = []
        payload = b"x" * 160  # about the size of one JSON state
        for _ in range(n):
            t0 = time.perf_counter()
            pub.put(payload)
            q.get(timeout=5)
            out.append(time.perf_counter() - t0)
        pub.undeclare()
        sub.undeclare()
    return out


def ours(bus: RunBus, n: int) -> list[float]:
    port = AgentPort("F", bus.peer_endpoints(), bus.prefix, state_inputs=("L",))
    try:
        while not port.states.joined():
            bus.put(bus.key("state", "L"), {"robot": "L", "hello": True, "tick": -1, "t_s": 0})
            time.sleep(0.005)
        out = []
        for k in range(n):
            msg = {"robot": "L", "tick": k, "t_s": k * 0.1, "x_m": 0.1 * k, "y_m": 0.2,
                   "theta_rad": 0.3, "vx_m_s": 0.1, "vy_m_s": 0.04, "xh_m": 0.1, "yh_m": 0.2}
            t0 = time.perf_counter()
            bus.put(bus.key("state", "L"), msg)
            port.states.wait_tick(k, 5.0)
            port.states.delivered(k * 0.1)
            out.append(time.perf_counter() - t0)
        return out
    finally:
        port.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=2000)
    args = ap.parse_args()
    with RunBus("hil/bench", BusEndpoints(listen=[f"tcp/127.0.0.1:{free_port()}"])) as bus:
        base = _stats(plain(bus, args.samples))
        mine = _stats(ours(bus, args.samples))
    rows = [["plain zenoh pub/sub", *base, 1.0],
            ["hil bus (state → agent)", *mine, mine[0] / base[0]]]
    emit("bench_bus", ["path", "p50_us", "p99_us", "mean_us", "p50_ratio"], rows,
         {"samples": args.samples})


if __name__ == "__main__":
    main()
