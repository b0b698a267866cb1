"""Real-time factor of paper P1 on the simulated backend (simulated s per wall s).

Compares the full loop (every state, aux and command crossing Zenoh, the recorder writing the
folder) against a baseline in the same process and run: the same agents and plants stepped by a
plain loop with no bus, no recorder. Run: ``.venv/bin/python -m benchmarks.bench_p1_rtf``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from benchmarks.report import emit
from drivers.factory import open_device
from hil.experiment import Experiment, load_experiment
from hil.pose_sources import TruthPoseSource
from hil.runner import Runner, RunOptions

ROOT = Path(__file__).resolve().parent.parent


def direct_loop(exp: Experiment) -> float:
    """Every run of the experiment without the bus; returns wall seconds."""
    import numpy as np

    t0 = time.perf_counter()
    for spec in exp.study.runs():
        world = exp.study.build_world(spec, np.random.default_rng(exp.seed))
        devices = {n: open_device(exp.sim_device[n], name=n, plant=world.plants[n], world=world)
                   for n in exp.robots}
        pose = TruthPoseSource(world)
        agents = exp.study.agents(spec)
        prev: dict[str, dict[str, float]] = {}
        try:
            for k in range(exp.ticks):
                t = k * exp.period_s
                reading = pose.read(t)
                for n in exp.robots:
                    prev[n] = {"tick": k, "t_s": t, **exp.study.state_from_reading(
                        n, reading[n], prev.get(n), exp.period_s)}
                inputs = {a.robot: {s: prev[s] for s in a.state_inputs} for a in agents}
                aux = {}
                for a in agents:
                    pre = a.pre(t, inputs[a.robot])
                    if pre is not None:
                        aux[a.robot] = {"tick": k, **pre}
                for a in agents:
                    cmd = a.command(t, inputs[a.robot], {s: aux[s] for s in a.aux_inputs
                                                         if s in aux})
                    devices[a.robot].apply(cmd)
                world.step(exp.period_s)
        finally:
            for d in devices.values():
                d.close()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--experiment", default=str(ROOT / "experiments" / "p1_formation.yaml"))
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    exp = load_experiment(args.experiment)
    sim_s = exp.duration_s * len(exp.study.runs())
    rows = []
    for i in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            Runner(exp, RunOptions(out=Path(tmp), progress=False)).run()
            full = time.perf_counter() - t0
        base = direct_loop(exp)
        rows.append([i, sim_s, full, sim_s / full, base, sim_s / base, full / base])
    best = min(rows, key=lambda r: r[2])
    emit("bench_p1_rtf", ["repeat", "sim_s", "bus_wall_s", "bus_rtf", "direct_wall_s",
                          "direct_rtf", "bus_over_direct"], rows,
         {"experiment": exp.name, "devices": sorted(set(exp.sim_device.values())),
          "best_bus_rtf": best[3]})


if __name__ == "__main__":
    main()
