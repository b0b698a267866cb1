"""Bus delivery latency: a state through hil's bus against plain zenoh-python pub/sub with the
same JSON payload, between the same sessions, interleaved (plain, hil, plain, …, 10 ms apart).

hil's path: the runner's router session encodes and puts a state; the reading agent's session
decodes and checks it, hands it to the port's inbox through its link schedule, and the agent's
``wait_tick`` returns (then ``delivered``). The plain paths: the same router session puts
``json.dumps`` of the same message through a declared publisher (the same congestion control
as hil's, BLOCK); a plain subscriber ``json.loads`` it.

Two placements, as hil places agents:

* ``in-process``: the agent on the runner's own session and thread, as ``hil run``'s inline
  agents (put, then the agent reads). hil reads a pulled channel (``hil.bus.Pulled``). Two plain
  baselines: ``callback`` (a callback subscriber handing the message to a queue the thread
  reads: the usual zenoh-python code) and ``channel`` (a FifoChannel subscriber the thread
  receives from: the mechanism hil uses, so that ratio is hil's own work per sample).
* ``cross-process``: the agent's client session in a child process, as ``hil agent``
  (callbacks on both paths; arrival − send on the shared monotonic clock).

Each placement runs ``--reps`` repetitions; the table gives p50/p99 per path and the ratio
hil/plain per repetition, with its spread (min–max over repetitions).

Run: ``.venv/bin/python -m benchmarks.bench_bus [--samples 200] [--reps 3]``.
"""

from __future__ import annotations

import argparse
import functools
import json
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from benchmarks.report import emit
from hil.bus import AgentPort, AgentSession, BusEndpoints, RunAuth, RunBus, free_port

ROOT = Path(__file__).resolve().parent.parent
GAP_S = 0.010


def _state(k: int) -> dict[str, Any]:
    return {"robot": "L", "tick": k, "t_s": k * 0.1, "x_m": 0.1 * k, "y_m": 0.2,
            "theta_rad": 0.3, "vx_m_s": 0.1, "vy_m_s": 0.04, "xh_m": 0.1, "yh_m": 0.2,
            "sent_s": 0.0}


class _Receiver:
    """The agents' side: a hil port reading L and a plain subscriber of ``<prefix>/aux/plain``
    (``channel``: a FifoChannel received from, else a callback handing to a queue)."""

    def __init__(self, endpoints: BusEndpoints, prefix: str, session: Any = None,
                 channel: bool = False) -> None:
        self.shared = AgentSession(endpoints, prefix, session=session)
        self.port = AgentPort("F", endpoints, prefix, state_inputs=("L",), session=self.shared)
        self.plain: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        key = f"{prefix}/aux/plain"
        self._sub: Any = self.shared.session.declare_subscriber(
            key, zenoh.handlers.FifoChannel(64) if channel else
            (lambda s: self.plain.put(json.loads(s.payload.to_bytes()))))
        self._channel = channel

    def hil(self, k: int) -> float:
        """Arrival time of tick ``k`` through the port (minus its send time)."""
        if self.port.states.wait_tick(k, 5.0):
            raise TimeoutError(f"tick {k} not delivered")
        msg = self.port.states.delivered(k * 0.1)["L"]
        return time.perf_counter() - float(msg["sent_s"])

    def plain_one(self) -> float:
        """Arrival through the plain subscriber, when the reading thread has it (as ``hil``)."""
        if self._channel:
            msg = json.loads(self._sub.recv().payload.to_bytes())
        else:
            msg = self.plain.get(timeout=5.0)
        return time.perf_counter() - float(msg["sent_s"])

    def close(self) -> None:
        self._sub.undeclare()
        self.port.close()
        self.shared.close()


def _plain_publisher(bus: RunBus) -> Any:
    return bus.session.declare_publisher(bus.key("aux", "plain"),
                                         congestion_control=zenoh.CongestionControl.BLOCK)


def _put_plain(plain_pub: Any, k: int) -> None:
    msg = _state(k)
    msg["sent_s"] = time.perf_counter()
    plain_pub.put(json.dumps(msg, separators=(",", ":")).encode())


def _put_hil(bus: RunBus, k: int) -> None:
    msg = _state(k)
    msg["sent_s"] = time.perf_counter()
    bus.put(bus.key("state", "L"), msg)


def _send_pair(bus: RunBus, plain_pub: Any, k: int) -> None:
    _put_plain(plain_pub, k)
    time.sleep(GAP_S)
    _put_hil(bus, k)
    time.sleep(GAP_S)


def _join(bus: RunBus, ready: Any) -> None:
    deadline = time.monotonic() + 10
    while not ready():
        bus.put(bus.key("state", "L"), {"robot": "L", "hello": True, "tick": -1, "t_s": 0})
        time.sleep(0.005)
        if time.monotonic() > deadline:
            raise TimeoutError("the receiver did not join")


def _lines(stream: Any, out: queue.SimpleQueue[str]) -> None:
    for line in stream:
        out.put(line)


def in_process(bus: RunBus, plain_pub: Any, n: int, rep: int,
               channel: bool) -> tuple[list[float], list[float]]:
    """The runner's thread puts and its inline agent reads, as in ``hil run``."""
    rx = _Receiver(bus.peer_endpoints().for_user("agent_F"), bus.prefix, bus.session, channel)
    try:
        _join(bus, rx.port.states.joined)
        plain, hil = [], []
        for i in range(n):
            k = rep * n + i
            _put_plain(plain_pub, k)
            plain.append(rx.plain_one())
            time.sleep(GAP_S)
            _put_hil(bus, k)
            hil.append(rx.hil(k))
            time.sleep(GAP_S)
        return plain, hil
    finally:
        rx.close()


def cross_process(bus: RunBus, plain_pub: Any, n: int, rep: int) -> tuple[list[float], list[float]]:
    peer = bus.peer_endpoints().for_user("agent_F")
    assert peer.auth is not None
    spec = {"connect": peer.connect, "prefix": bus.prefix, "n": n, "first": rep * n,
            "logins": {r: list(v) for r, v in peer.auth.logins.items()},
            "secret": peer.auth.secret.hex()}
    child = subprocess.Popen([sys.executable, "-m", "benchmarks.bench_bus", "--child"],
                             cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert child.stdin is not None and child.stdout is not None
    child.stdin.write(json.dumps(spec) + "\n")
    child.stdin.flush()
    lines: queue.SimpleQueue[str] = queue.SimpleQueue()
    threading.Thread(target=_lines, args=(child.stdout, lines), daemon=True).start()
    _join(bus, lambda: not lines.empty())  # the child prints "joined" first
    lines.get(timeout=30)
    for i in range(n):
        _send_pair(bus, plain_pub, rep * n + i)
        # the child took both before the next pair (a child left behind would see the next
        # tick ahead of its clock's window, and drop it)
        if lines.get(timeout=30).strip() != "got":
            raise RuntimeError("the child did not take its pair")
    out = lines.get(timeout=30)
    child.wait(timeout=30)
    res = json.loads(out)
    return res["plain"], res["hil"]


def _child() -> None:
    spec = json.loads(sys.stdin.readline())
    auth = RunAuth(logins={r: (u, p) for r, (u, p) in spec["logins"].items()},
                   secret=bytes.fromhex(spec["secret"]))
    endpoints = BusEndpoints(connect=spec["connect"], mode="client", auth=auth).for_user(
        "agent_F")
    rx = _Receiver(endpoints, spec["prefix"])
    try:
        while not rx.port.states.joined():
            time.sleep(0.002)
        print("joined", flush=True)
        plain, hil = [], []
        for i in range(spec["n"]):
            plain.append(rx.plain_one())
            hil.append(rx.hil(spec["first"] + i))
            print("got", flush=True)
        print(json.dumps({"plain": plain, "hil": hil}), flush=True)
    finally:
        rx.close()


def _pct(a: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(a) * 1e6, q))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=200, help="per repetition and path")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        _child()
        return
    rows, detail = [], []
    placements: list[tuple[str, str, Callable[..., tuple[list[float], list[float]]]]] = [
        ("in-process", "callback", functools.partial(in_process, channel=False)),
        ("in-process", "channel", functools.partial(in_process, channel=True)),
        ("cross-process", "callback", cross_process)]
    with RunBus("hil/bench", BusEndpoints(listen=[f"tcp/127.0.0.1:{free_port()}"])) as bus:
        plain_pub = _plain_publisher(bus)
        for i, (place, baseline, fn) in enumerate(placements):
            reps = [fn(bus, plain_pub, args.samples, i * args.reps + r) for r in range(args.reps)]
            r50 = [_pct(h, 50) / _pct(p, 50) for p, h in reps]
            r99 = [_pct(h, 99) / _pct(p, 99) for p, h in reps]
            plain = [x for p, _ in reps for x in p]
            hil = [x for _, h in reps for x in h]
            rows.append([place, baseline, _pct(plain, 50), _pct(plain, 99), _pct(hil, 50),
                         _pct(hil, 99), float(np.median(r50)), min(r50), max(r50),
                         float(np.median(r99)), min(r99), max(r99)])
            detail.append({"placement": place, "baseline": baseline,
                           "ratio_p50_per_rep": r50, "ratio_p99_per_rep": r99})
    emit("bench_bus", ["placement", "plain", "plain_p50_us", "plain_p99_us", "hil_p50_us",
                       "hil_p99_us", "p50_ratio", "p50_ratio_min", "p50_ratio_max",
                       "p99_ratio", "p99_ratio_min", "p99_ratio_max"], rows,
         {"samples_per_rep": args.samples, "reps": args.reps, "gap_s": GAP_S,
          "payload": "the same JSON state for both paths", "per_rep": detail})


if __name__ == "__main__":
    main()
