"""Paper P3's speed through the CAN stack (the driver, canopen + python-can virtual bus, the
simulated CiA 402 drives), each figure against the same loop straight on the plant in the same
repetition:

* ``loop``: the bare control loop in lockstep (read → PD → apply → plant step), simulated s per
  wall s, through CAN and on a direct plant;
* ``runner``: P3 (PD, ``--sim-s`` simulated s) through hil's ``Runner`` in lockstep, the loop's
  real-time factor (tick 0 to the last tick), with the CAN arm (``scara+fake``) and with an arm
  on the plant without CAN (``scara+plant``, a motion card acting on the plant, defined here);
  its time split into parts, each counted once (as ``bench_p1_rtf``): ``can`` the device
  exchange (RPDOs, SYNC, the wait for the TPDOs), ``read`` the arm's ``read()`` (pose source),
  ``plant`` the world's step, ``bus`` Zenoh puts and the lockstep waits, ``recorder``,
  ``controllers``, ``other`` (the rest of the loop);
* ``wall clock``: period jitter at 1 ms and 5 ms (hil.clock.WallClock) of the bare loop.

With ``--before-rev REV`` the CAN measurements are also made on a copy of this working tree
whose P3 files (``P3_FILES``) are as at commit REV: before and after in the same repetition,
interleaved. Every measurement runs in its own process; repetitions are interleaved, each ratio
taken within its repetition, reported as median, min and max over ``--reps``.

Run: ``.venv/bin/python -m benchmarks.bench_scara [--before-rev REV] [--reps 5] [--sim-s 10]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
#: the files issue 14's P3 work changed: reverted to ``--before-rev`` in the "before" tree
P3_FILES = ("drivers/scara_canopen.py", "drivers/scara_drive_sim.py", "drivers/cia402.py",
            "drivers/motion_card.py", "sim_backends/scara.py", "hil/studies/p3_scara/__init__.py",
            "hil/studies/p3_scara/agents.py", "hil/studies/p3_scara/config.py",
            "hil/studies/p3_scara/plots.py", "hil/studies/p3_scara/scoring.py",
            "hil/studies/p3_scara/study.py")
RUNNER_PARTS = ("can", "read", "plant", "bus", "recorder", "controllers", "other")


# the measurements (in a child process, its tree first on sys.path) ------------------------------
def _command(t: float, s: Mapping[str, float]) -> dict[str, float]:
    import numpy as np

    from hil.control.scara import PdGains, SineReference, errors, pd_step

    qd, dqd, _ = SineReference().at(t)
    e, de = errors(np.array([s["q1_rad"], s["q2_rad"]]),
                   np.array([s["dq1_rad_s"], s["dq2_rad_s"]]), qd, dqd)
    tau = pd_step(e, de, PdGains(kp=(20.0, 10.0), kd=(2.0, 1.0)))
    return {"tau1_nm": float(tau[0]), "tau2_nm": float(tau[1]), "q1_ref_rad": float(qd[0]),
            "q2_ref_rad": float(qd[1])}


def _loop(through_can: bool) -> tuple[Callable[[float], None], Any, Callable[[], None]]:
    """One control tick (read → PD → apply; the caller steps the plant), the plant, a closer."""
    from drivers.factory import open_device
    from sim_backends.scara import ScaraPlant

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


def loop_rtf(through_can: bool, sim_s: float, dt: float = 0.005) -> dict[str, float]:
    tick, plant, close = _loop(through_can)
    n = int(round(sim_s / dt))
    try:
        cpu0, t0 = time.process_time(), time.perf_counter()
        for k in range(n):
            tick(k * dt)
            plant.step(dt)
        wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    finally:
        close()
    return {"rtf": sim_s / wall, "ms_per_tick": wall / n * 1e3, "cpu_ms_per_tick": cpu / n * 1e3}


def _plant_arm_class() -> type:
    """``scara+plant://``: the SCARA arm on a motion card that acts on the plant directly (the
    same ScaraArm safety logic, no CAN): the runner's direct baseline."""
    import math

    from drivers.motion_card import AxisStatus, MotionCard, ScaraArm

    class PlantCard(MotionCard):
        counts_per_rev = (4000.0, 4000.0)

        def __init__(self, plant: Any) -> None:
            self.plant = plant

        @property
        def n_axes(self) -> int:
            return 2

        def open(self) -> None: ...
        def close(self) -> None: ...
        def enable(self, axis: int) -> None: ...
        def disable(self, axis: int) -> None: ...
        def exchange(self) -> None: ...
        def home(self, axis: int) -> bool: return True
        def reset_fault(self, axis: int) -> None: ...

        def set_torque_nm(self, axis: int, tau_nm: float) -> float:
            return float(self.plant.set_torque(axis, tau_nm))

        def kill(self, axis: int | None = None) -> bool:
            for a in range(2) if axis is None else [axis]:
                self.plant.set_torque(a, 0.0)
            return True

        def status(self, axis: int) -> AxisStatus:
            per_rad = self.counts_per_rev[axis] / (2 * math.pi)
            return AxisStatus(round(float(self.plant.x[axis]) * per_rad),
                              float(self.plant.x[2 + axis]) * per_rad, True, "", False, False,
                              False)

    class PlantArm(ScaraArm):
        @classmethod
        def from_url(cls, url: Any, *, name: str, **context: Any) -> PlantArm:
            return cls(name, PlantCard(context["plant"]))

    return PlantArm


def _timed_parts(timers: Any) -> list[tuple[Any, str, Any]]:
    from hil.bus import Inbox, RunBus
    from hil.device_io import DeviceIO
    from hil.pose_sources import DevicePoseSource
    from hil.recorder import RunRecorder
    from hil.runner import _Tap
    from sim_backends.base import World

    saved = []
    for cls, name, part in ((DeviceIO, "apply_all", "can"), (DevicePoseSource, "read", "read"),
                            (World, "step", "plant"), (RunBus, "put", "bus"),
                            (Inbox, "wait_tick", "bus"), (_Tap, "wait_counts", "bus"),
                            (RunRecorder, "record", "recorder"),
                            (RunRecorder, "flush", "recorder")):
        saved.append((cls, name, cls.__dict__[name]))
        setattr(cls, name, timers.wrap(part, cls.__dict__[name]))
    return saved


def runner_rtf(through_can: bool, sim_s: float) -> dict[str, Any]:
    """P3 with PD for ``sim_s`` through Runner in lockstep: loop RTF and its parts [ms/tick]."""
    from benchmarks.bench_p1_rtf import Timers
    from drivers.factory import register_scheme
    from hil.experiment import load_experiment
    from hil.runner import Runner, RunOptions

    main = sys.modules["__main__"]
    main.PlantArm = _plant_arm_class()  # type: ignore[attr-defined]
    register_scheme("scara+plant", "__main__:PlantArm")
    device = "scara+fake://?nodes=1,2" if through_can else "scara+plant://"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench_p3.yaml"
        path.write_text(f"extends: {Path.cwd() / 'experiments' / 'p3_scara.yaml'}\n"
                        f"experiment: bench_p3\nduration_s: {sim_s}\n"
                        "controllers: {FLC: {enabled: false}, ANFC: {enabled: false}}\n"
                        f"sim: {{device: '{device}'}}\n")
        exp = load_experiment(path)
        timers = Timers()
        timers.total = dict.fromkeys(RUNNER_PARTS, 0.0)
        exp.study.agents = _timed_agents(timers, exp.study.agents)  # type: ignore[method-assign]
        saved = _timed_parts(timers)
        marks: dict[str, float] = {}
        try:
            runner = Runner(exp, RunOptions(out=Path(tmp) / "out", progress=False))

            def on_tick(spec: Any, k: int) -> None:
                marks.setdefault("t0", time.perf_counter())
                marks.setdefault("cpu0", time.process_time())
                marks["t"], marks["cpu"] = time.perf_counter(), time.process_time()
            runner.on_tick = on_tick
            (spec,) = exp.study.runs()
            outcome = runner.run_one(spec)
        finally:
            for cls, name, fn in saved:
                setattr(cls, name, fn)
    loop, ticks = marks["t"] - marks["t0"], exp.ticks
    timers.total["other"] = max(0.0, loop - sum(timers.total.values()))
    return {"rtf": ticks * exp.period_s / loop, "ms_per_tick": loop / ticks * 1e3,
            "cpu_ms_per_tick": (marks["cpu"] - marks["cpu0"]) / ticks * 1e3,
            "status": outcome.status, "metrics": outcome.metrics,
            "parts_ms_per_tick": {p: v / ticks * 1e3 for p, v in timers.total.items()}}


def _timed_agents(timers: Any, build: Callable[..., Any]) -> Callable[..., Any]:
    def agents(spec: Any) -> Any:
        out = build(spec)
        for a in out:
            a.command = timers.wrap("controllers", a.command)
        return out
    return agents


def child(kind: str, through_can: bool, sim_s: float) -> dict[str, Any]:
    return runner_rtf(through_can, sim_s) if kind == "runner" else loop_rtf(through_can, sim_s)


# the parent: trees, interleaved repetitions, the table ------------------------------------------
def tree_before(rev: str, dest: Path) -> Path:
    """This working tree's tracked files as they are on disk, with ``P3_FILES`` as at ``rev``."""
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    for name in files:
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    for name in P3_FILES:
        old = subprocess.run(["git", "show", f"{rev}:{name}"], cwd=ROOT, capture_output=True)
        if old.returncode == 0:
            (dest / name).write_bytes(old.stdout)
        else:
            (dest / name).unlink(missing_ok=True)
    return dest


def measure(tree: Path, kind: str, through_can: bool, sim_s: float) -> dict[str, Any]:
    """One measurement in a fresh process, ``tree``'s packages first on its path."""
    code = ("import json, sys; sys.path.insert(0, sys.argv[1]); "
            "sys.path.insert(1, sys.argv[2]); import runpy; "
            "m = runpy.run_path(sys.argv[3], run_name='bench_scara_child'); "
            "print(json.dumps(m['child'](sys.argv[4], sys.argv[5] == '1', float(sys.argv[6]))))")
    env = {**os.environ, "PYTHONPATH": ""}
    out = subprocess.run([sys.executable, "-c", code, str(tree), str(ROOT), __file__, kind,
                          "1" if through_can else "0", str(sim_s)], cwd=tree, env=env,
                         capture_output=True, text=True, check=True)
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def wall_clock(through_can: bool, wall_s: float, dt: float) -> tuple[float, float, float, int]:
    import numpy as np

    from hil.clock import WallClock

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


def _spread(values: list[float]) -> tuple[float, float, float]:
    return statistics.median(values), min(values), max(values)


def _reps(trees: dict[str, Path], reps: int, sim_s: float) -> dict[str, list[dict[str, Any]]]:
    """Every (kind, path, tree) once per repetition, in that order, repetitions interleaved."""
    plan = [("loop", False, "after"), ("loop", True, "after"), ("runner", False, "after"),
            ("runner", True, "after")]
    if "before" in trees:
        plan += [("loop", False, "before"), ("loop", True, "before"),
                 ("runner", True, "before")]
    out: dict[str, list[dict[str, Any]]] = {}
    for rep in range(reps):
        for kind, can, which in plan:
            key = f"{kind}/{'CAN CiA 402' if can else 'direct plant'}/{which}"
            r = measure(trees[which], kind, can, sim_s)
            out.setdefault(key, []).append(r)
            print(f"rep {rep + 1}/{reps} {key}: {r['rtf']:.2f}x real time", flush=True)
    return out


def _rows(res: dict[str, list[dict[str, Any]]]) -> list[list[object]]:
    rows: list[list[object]] = []
    for key, runs in res.items():
        kind, path, which = key.split("/")
        base = res[f"{kind}/direct plant/{'after' if kind == 'runner' else which}"]
        rtf = [r["rtf"] for r in runs]
        ratio = [r["rtf"] / b["rtf"] for r, b in zip(runs, base, strict=True)]
        rows.append([f"{kind} lockstep", path, which, *_spread(rtf), *_spread(ratio),
                     statistics.median(r["ms_per_tick"] for r in runs),
                     statistics.median(r["cpu_ms_per_tick"] for r in runs), "", "", "", ""])
    return rows


def main() -> None:
    from benchmarks.report import emit

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sim-s", type=float, default=10.0, help="simulated seconds per measurement")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--before-rev", default="", help="commit whose P3 files are 'before'")
    ap.add_argument("--wall-s", type=float, default=2.0, help="wall seconds per paced run")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"after": ROOT}
        if args.before_rev:
            trees["before"] = tree_before(args.before_rev, Path(tmp))
        load0 = os.getloadavg()
        res = _reps(trees, args.reps, args.sim_s)
        load1 = os.getloadavg()
    rows = _rows(res)
    for dt in (0.001, 0.005):
        b, c = wall_clock(False, args.wall_s, dt), wall_clock(True, args.wall_s, dt)
        label = f"wall clock {dt * 1e3:g} ms"
        rows.append([label, "direct plant", "after", *[""] * 8, *b])
        rows.append([label, "CAN CiA 402", "after", *[""] * 8, *c])
    speedup = {kind: _spread([a["rtf"] / b["rtf"] for a, b in
                              zip(res[f"{kind}/CAN CiA 402/after"],
                                  res[f"{kind}/CAN CiA 402/before"], strict=True)])
               for kind in ("loop", "runner") if f"{kind}/CAN CiA 402/before" in res}
    parts = {key: {p: statistics.median(r["parts_ms_per_tick"][p] for r in runs)
                   for p in RUNNER_PARTS}
             for key, runs in res.items() if key.startswith("runner/")}
    emit("bench_scara", ["mode", "path", "code", "rtf_median", "rtf_min", "rtf_max",
                         "ratio_median", "ratio_min", "ratio_max", "ms_per_tick",
                         "cpu_ms_per_tick", "jitter_p50_us", "jitter_p99_us", "lateness_p99_us",
                         "missed_deadlines"], rows,
         {"sim_s": args.sim_s, "reps": args.reps, "before_rev": args.before_rev,
          "can_speedup_after_over_before": {k: dict(zip(("median", "min", "max"), v, strict=True))
                                            for k, v in speedup.items()},
          "load_average_1min": [load0[0], load1[0]],
          "runner_parts_ms_per_tick_median": parts,
          "per_rep": {k: [{x: v for x, v in r.items() if x != "metrics"} for r in runs]
                      for k, runs in res.items()},
          "note": "rtf: simulated s per wall s; ratio: that rtf over the direct-plant rtf of "
                  "the same repetition and code (runner, before: the current direct run); "
                  "cpu_ms_per_tick: the process's CPU time (all its threads) per tick"})
    for key, p in parts.items():
        print(key, " ".join(f"{k} {v:.3f}" for k, v in p.items()), "ms/tick")
    for kind, (med, lo, hi) in speedup.items():
        print(f"{kind}: CAN after/before {med:.2f}x (min {lo:.2f}, max {hi:.2f}), paired per rep")


if __name__ == "__main__":
    main()
