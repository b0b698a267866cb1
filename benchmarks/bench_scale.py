"""Scale of one ``hil run``: a P1-style formation of N followers (benchmarks/scale_experiment.py)
with every agent in the one process, sharing one Zenoh session.

Three series, each point in its own subprocess (its own fd table and peak RSS), bounded in time:

* ``fakes``: protocol-exact fake e-pucks on ptys (``epuck+fake://``), 100 ms wall clock, 10 s;
  status, missed deadlines, peak open fds and peak RSS per N, and the linear fit of both in N.
* ``realtime``: sim devices (``diffdrive+sim://``), 6 neighbours each, 100 ms wall clock: missed
  deadlines per N, and the largest N of those tried with none.
* ``lockstep``: the same as fast as it goes: real-time factor of the loop (simulated s per wall
  s from tick 0 to the last tick) and of the whole run (set-up and scoring included).

Run: ``.venv/bin/python -m benchmarks.bench_scale [--fakes 16,64,200] [--realtime 100,200,300]
[--lockstep 10,100,500] [--duration 10]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import emit

ROOT = Path(__file__).resolve().parent.parent
FAKE = "epuck+fake://?model={model}"
SIM = "diffdrive+sim://"


def _fd_watch(peak: list[int], stop: threading.Event) -> None:
    while not stop.is_set():
        peak[0] = max(peak[0], len(os.listdir("/proc/self/fd")))
        stop.wait(0.02)


def point(n: int, device: str, realtime: bool, duration_s: float,
          procs: int | None = None) -> dict[str, Any]:
    """One run of N followers in this process (its agents inline, or in ``procs`` agent
    processes): its figures."""
    from benchmarks.scale_experiment import formation_experiment
    from hil.runner import Runner, RunOptions

    peak, stop = [len(os.listdir("/proc/self/fd"))], threading.Event()
    watcher = threading.Thread(target=_fd_watch, args=(peak, stop), daemon=True)
    watcher.start()
    with tempfile.TemporaryDirectory(prefix="hil-scale-") as tmp:
        exp = formation_experiment(Path(tmp), n, device=device, duration_s=duration_s)
        runner = Runner(exp, RunOptions(out=Path(tmp) / "out", progress=False,
                                        realtime=realtime,
                                        agents="process" if procs else "inline",
                                        agent_processes=procs))
        ticks: list[float] = []
        runner.on_tick = lambda spec, k: ticks.append(time.perf_counter())
        t0 = time.perf_counter()
        summary = runner.run()
        wall = time.perf_counter() - t0
    stop.set()
    watcher.join()
    run = summary["runs"][0]
    loop_s = ticks[-1] - ticks[0] if len(ticks) > 1 else float("nan")
    gaps = np.diff(ticks) * 1e3 if len(ticks) > 2 else np.array([float("nan")])
    return {"n": n, "device": device, "realtime": realtime, "agent_processes": procs or 0,
            "status": run["status"],
            "detail": run.get("detail", ""), "missed": run["missed_deadlines"],
            "ticks": len(ticks), "fds_peak": peak[0],
            "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "wall_s": wall, "run_wall_s": run["wall_time_s"], "loop_s": loop_s,
            "loop_rtf": (len(ticks) - 1) * exp.period_s / loop_s if len(ticks) > 1 else 0.0,
            "run_rtf": duration_s / wall, "tick_p50_ms": float(np.median(gaps)),
            "tick_max_ms": float(np.max(gaps))}


def _spawn(n: int, device: str, realtime: bool, duration_s: float, timeout_s: float,
           procs: int | None = None) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "benchmarks.bench_scale", "--point", str(n), "--device",
           device, "--duration", str(duration_s)] + (["--rt"] if realtime else []) + \
        (["--procs", str(procs)] if procs else [])
    try:
        out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s,
                             check=False)
    except subprocess.TimeoutExpired:
        return {"n": n, "device": device, "realtime": realtime, "status": "timeout",
                "detail": f"over {timeout_s:.0f} s"}
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
    if out.returncode != 0 or not lines:
        return {"n": n, "device": device, "realtime": realtime, "status": "crashed",
                "detail": (out.stderr.strip().splitlines() or ["?"])[-1][:200]}
    res: dict[str, Any] = json.loads(lines[-1])
    return res


def _fit(points: list[dict[str, Any]], key: str) -> dict[str, float]:
    ok = [p for p in points if key in p]
    if len(ok) < 2:
        return {}
    x = np.array([p["n"] for p in ok], float)
    y = np.array([p[key] for p in ok], float)
    slope, icpt = np.polyfit(x, y, 1)
    quad = np.polyfit(x, y, 2)[0] if len(ok) > 2 else 0.0
    resid = y - (slope * x + icpt)
    return {"per_robot": float(slope), "intercept": float(icpt), "quadratic_term": float(quad),
            "max_abs_residual": float(np.max(np.abs(resid)))}


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--fakes", default="16,64,200")
    ap.add_argument("--realtime", default="100,200,300")
    ap.add_argument("--lockstep", default="10,100,500")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--procs", type=int,
                    help="also run the realtime series with the agents in this many agent "
                         "processes (default 2; 0: not)")
    ap.add_argument("--timeout", type=float, default=240.0, help="per point [s]")
    ap.add_argument("--point", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--device", default=SIM, help=argparse.SUPPRESS)
    ap.add_argument("--rt", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.point is not None:
        print(json.dumps(point(args.point, args.device, args.rt, args.duration,
                               args.procs or None)))
        return
    series: list[tuple[str, str, bool, int, int | None]] = [
        ("fakes", FAKE, True, n, None) for n in _ints(args.fakes)]
    procs = 2 if args.procs is None else args.procs
    for n in _ints(args.realtime):  # inline and agent processes interleaved, point by point
        series.append(("realtime", SIM, True, n, None))
        if procs:
            series.append((f"realtime_{procs}proc", SIM, True, n, procs))
    series += [("lockstep", SIM, False, n, None) for n in _ints(args.lockstep)]
    results = []
    for name, device, rt, n, procs in series:
        res = {"series": name, **_spawn(n, device, rt, args.duration, args.timeout, procs)}
        print(f"  {name} N={n}: {res.get('status')} missed={res.get('missed')} "
              f"fds={res.get('fds_peak')} rss={res.get('rss_mb', 0):.0f} MB "
              f"loop_rtf={res.get('loop_rtf', 0):.3g}", flush=True)
        results.append(res)
    header = ["series", "n", "status", "missed", "ticks", "fds_peak", "rss_mb", "tick_p50_ms",
              "tick_max_ms", "loop_rtf", "run_rtf", "wall_s"]
    rows = [[r.get(h, "") for h in header] for r in results]
    fakes = [r for r in results if r["series"] == "fakes" and r.get("status") == "completed"]
    held = {name: max([r["n"] for r in results if r["series"] == name
                       and r.get("status") == "completed" and r.get("missed") == 0],
                      default=None)
            for name in dict.fromkeys(r["series"] for r in results if
                                      r["series"].startswith("realtime"))}
    emit("bench_scale", header, rows,
         {"duration_s": args.duration, "period_s": 0.1, "neighbours": 6,
          "fit_fds": _fit(fakes, "fds_peak"), "fit_rss_mb": _fit(fakes, "rss_mb"),
          "max_n_realtime_no_miss": held, "load_avg_1min": os.getloadavg()[0],
          "points": results})


if __name__ == "__main__":
    main()
