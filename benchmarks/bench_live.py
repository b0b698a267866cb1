"""What ``--live`` costs the loop: P1 at its 100 ms period on the wall clock (``--realtime``),
with and without the Foxglove WebSocket server, a client subscribed to every channel.

Per mode: missed deadlines, and the tick time (from a tick's start to the loop's sleep: pose
read, bus, agents, devices, recorder and, with --live, the serving) at p50 / p99 / max. Runs
alternate (off, live, off, live, ...) so a machine's drift lands on both.
Run: ``.venv/bin/python -m benchmarks.bench_live [--repeats 2] [--camera]``.
"""

from __future__ import annotations

import argparse
import socket
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

import hil.runner as runner_mod
from benchmarks.report import emit
from hil.clock import WallClock
from hil.experiment import load_experiment
from hil.foxglove_channels import stop_live_servers
from hil.live_client import LiveClient
from hil.runner import Runner, RunOptions

ROOT = Path(__file__).resolve().parent.parent


class TimedClock(WallClock):
    """A wall clock that notes, per tick, the time from waking to the next ``sleep_until``."""

    work_s: list[float] = []

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self._woke = time.perf_counter()

    def sleep_until(self, deadline_s: float) -> bool:
        TimedClock.work_s.append(time.perf_counter() - self._woke)
        ok = super().sleep_until(deadline_s)
        self._woke = time.perf_counter()
        return ok


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Watcher(threading.Thread):
    """A Foxglove client that subscribes to every channel and counts what it receives."""

    def __init__(self, port: int, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.port, self.stop, self.messages, self.bytes = port, stop, 0, 0

    def run(self) -> None:
        client = None
        while client is None and not self.stop.is_set():
            try:
                client = LiveClient("127.0.0.1", self.port, timeout_s=1.0)
            except OSError:
                time.sleep(0.05)
        if client is None:
            return
        subscribed: set[str] = set()
        while not self.stop.is_set():
            client.wait_for_topics({"/never"}, timeout_s=0.05)  # take advertisements in
            new = sorted(set(client.topics()) - subscribed)
            if new:
                client.subscribe(new)
                subscribed.update(new)
            for _topic, _t, data in client.messages(timeout_s=0.2):
                self.messages += 1
                self.bytes += len(data)
        client.close()


def one_run(exp_path: Path, live: bool) -> dict[str, Any]:
    exp = load_experiment(exp_path)
    spec = next(iter(exp.study.runs()))
    port = _free_port()
    stop = threading.Event()
    watcher = Watcher(port, stop)
    if live:
        watcher.start()
    TimedClock.work_s = []
    runner_mod.WallClock = TimedClock  # type: ignore[misc]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            runner = Runner(exp, RunOptions(out=Path(tmp), realtime=True, progress=False,
                                            live=f"127.0.0.1:{port}" if live else None))
            outcome = runner.run_one(spec)
    finally:
        runner_mod.WallClock = WallClock  # type: ignore[misc]
        stop.set()
        if live:
            watcher.join(timeout=5)
        stop_live_servers()
    work = np.array(TimedClock.work_s) * 1e3
    return {"status": outcome.status, "missed": outcome.missed_deadlines, "ticks": len(work),
            "work_ms": work, "messages": watcher.messages, "bytes": watcher.bytes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=2, help="runs per mode (alternating)")
    ap.add_argument("--camera", action="store_true",
                    help="P1 with the camera in the loop (frames served as JPEG too)")
    args = ap.parse_args()
    name = "p1_formation_camera.yaml" if args.camera else "p1_formation.yaml"
    exp_path = ROOT / "experiments" / name
    period_ms = load_experiment(exp_path).period_s * 1e3
    runs: dict[str, list[dict[str, Any]]] = {"without --live": [], "with --live": []}
    for _ in range(args.repeats):
        runs["without --live"].append(one_run(exp_path, live=False))
        runs["with --live"].append(one_run(exp_path, live=True))
    rows = []
    for mode, results in runs.items():
        work = np.concatenate([r["work_ms"] for r in results])
        rows.append([mode, len(results), int(sum(r["ticks"] for r in results)),
                     int(sum(r["missed"] for r in results)), float(np.percentile(work, 50)),
                     float(np.percentile(work, 99)), float(work.max()),
                     int(sum(r["messages"] for r in results)),
                     float(sum(r["bytes"] for r in results)) / 1e6])
    emit("bench_live" + ("_camera" if args.camera else ""),
         ["mode", "runs", "ticks", "missed deadlines", "tick p50 [ms]", "tick p99 [ms]",
          "tick max [ms]", "client messages", "client MB"], rows,
         {"experiment": name, "period_ms": period_ms,
          "statuses": {m: [r["status"] for r in rs] for m, rs in runs.items()}})


if __name__ == "__main__":
    main()
