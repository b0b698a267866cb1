"""Where paper P1's loop spends its time, on the simulated backend (lockstep, as fast as it goes).

Every run of the experiment through ``Runner`` with timers on the loop's parts, each time counted
once (a part called inside another is taken out of the outer one):

* ``bus``: states, commands and events put (encode, sign, put), the agents' lockstep waits
  (their inbox until the tick's samples are in), the recorder's barrier (``wait_counts``);
* ``devices``: the tick's device exchanges (``DeviceIO.apply_all``: the fake e-pucks' protocol
  over their ptys) and the world's step;
* ``recorder``: ``record`` and ``flush`` (tables, MCAP, Foxglove channels);
* ``controllers``: the agents' ``pre`` and ``command``;
* ``other``: the rest of the loop (faults, safety, pose source, bookkeeping);
* ``setup+teardown``: the run's wall time outside the loop (bus, devices, scoring, plots).

The real-time factor (simulated s per wall s) is given per repetition (median, min, max), not
the best. Run: ``.venv/bin/python -m benchmarks.bench_p1_rtf [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.report import emit
from hil.bus import Inbox, RunBus
from hil.device_io import DeviceIO
from hil.experiment import load_experiment
from hil.recorder import RunRecorder
from hil.runner import Runner, RunOptions, _Tap
from sim_backends.base import World

ROOT = Path(__file__).resolve().parent.parent
PARTS = ("bus", "devices", "recorder", "controllers", "other", "setup+teardown")


class Timers:
    """Exclusive time per part: nested timed calls are subtracted from the caller's part."""

    def __init__(self) -> None:
        self.total: dict[str, float] = dict.fromkeys(PARTS, 0.0)
        self._stack: list[float] = []  # time spent in children of each open call

    def wrap(self, part: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*a: Any, **kw: Any) -> Any:
            self._stack.append(0.0)
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                dt = time.perf_counter() - t0
                inner = self._stack.pop()
                self.total[part] += dt - inner
                if self._stack:
                    self._stack[-1] += dt
        return timed


def _patch(timers: Timers) -> list[tuple[Any, str, Any]]:
    saved = []
    for cls, name, part in ((RunBus, "put", "bus"), (Inbox, "wait_tick", "bus"),
                            (_Tap, "wait_counts", "bus"), (DeviceIO, "apply_all", "devices"),
                            (World, "step", "devices"), (RunRecorder, "record", "recorder"),
                            (RunRecorder, "flush", "recorder")):
        saved.append((cls, name, cls.__dict__[name]))
        setattr(cls, name, timers.wrap(part, cls.__dict__[name]))
    return saved


def _agents(timers: Timers, build: Callable[..., Any]) -> Callable[..., Any]:
    def agents(spec: Any) -> Any:
        out = build(spec)
        for a in out:
            a.pre = timers.wrap("controllers", a.pre)
            a.command = timers.wrap("controllers", a.command)
        return out
    return agents


def one(path: str) -> tuple[dict[str, float], float, float, float]:
    """One pass over every run: exclusive seconds per part, loop s, wall s, simulated s."""
    exp = load_experiment(path)
    timers = Timers()
    saved = _patch(timers)
    exp.study.agents = _agents(timers, exp.study.agents)  # type: ignore[method-assign]
    ticks: list[float] = []
    loops = 0.0
    try:
        with tempfile.TemporaryDirectory() as tmp:
            runner = Runner(exp, RunOptions(out=Path(tmp), progress=False))
            last: dict[str, float] = {}

            def on_tick(spec: Any, k: int) -> None:
                now = time.perf_counter()
                if k == 0:
                    last["t0"] = now
                last["t"] = now
            runner.on_tick = on_tick
            t0 = time.perf_counter()
            for spec in exp.study.runs():
                last.clear()
                runner.run_one(spec)
                loops += last["t"] - last["t0"]
                ticks.append(exp.ticks)
            wall = time.perf_counter() - t0
    finally:
        for cls, name, fn in saved:
            setattr(cls, name, fn)
    timed = sum(timers.total.values())
    timers.total["other"] = max(0.0, loops - timed)
    timers.total["setup+teardown"] = wall - loops
    return timers.total, loops, wall, exp.duration_s * len(ticks)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--experiment", default=str(ROOT / "experiments" / "p1_formation.yaml"))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    reps = [one(args.experiment) for _ in range(args.repeat)]
    exp = load_experiment(args.experiment)
    ticks = exp.ticks * len(exp.study.runs())
    rows = []
    for part in PARTS:
        s = [r[0][part] for r in reps]
        loop = [r[1] for r in reps]
        share = [x / (lp if part != "setup+teardown" else r[2]) for x, lp, r in
                 zip(s, loop, reps, strict=True)]
        rows.append([part, float(np.median(s)), float(np.median(s)) / ticks * 1e3,
                     float(np.median(share)), min(share), max(share)])
    loop_rtf = [r[3] / r[1] for r in reps]
    run_rtf = [r[3] / r[2] for r in reps]
    rows.append(["loop (all parts)", float(np.median([r[1] for r in reps])),
                 float(np.median([r[1] for r in reps])) / ticks * 1e3, 1.0, 1.0, 1.0])
    emit("bench_p1_rtf", ["part", "seconds", "ms_per_tick", "share_of_loop", "share_min",
                          "share_max"], rows,
         {"experiment": exp.name, "runs": len(exp.study.runs()), "ticks_per_run": exp.ticks,
          "robots": len(exp.robots), "devices": sorted(set(exp.sim_device.values())),
          "loop_rtf": {"median": float(np.median(loop_rtf)), "min": min(loop_rtf),
                       "max": max(loop_rtf), "per_rep": loop_rtf},
          "run_rtf": {"median": float(np.median(run_rtf)), "min": min(run_rtf),
                      "max": max(run_rtf), "per_rep": run_rtf},
          "note": "share_of_loop for setup+teardown is its share of the whole wall time"})
    print(f"loop RTF median {np.median(loop_rtf):.3g} (min {min(loop_rtf):.3g}, max "
          f"{max(loop_rtf):.3g}); whole-run RTF median {np.median(run_rtf):.3g}")


if __name__ == "__main__":
    main()
