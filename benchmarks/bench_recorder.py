"""The recorder's CPU per tick: ``RunRecorder.record`` of every message of a tick and the
period's ``flush``, then ``close``, on synthetic runs shaped like the experiments':

* ``p3``: one SCARA arm, a state (14 numbers) and a command (11) per tick, 5 ms period, the
  stop row at the end (a new column: commands.csv is rewritten, as in every real run);
* ``p1``: four robots in formation (experiments/p1_formation.yaml: arena outline, references),
  a state, an aux and a command per robot per tick: the Foxglove scene every period.

With ``--before-rev REV`` the same runs are also made on a copy of this working tree whose
recorder files (``RECORDER_FILES``) are as at REV; before and after alternate within each
repetition, each in its own process, and the ratio is taken per repetition (median, min, max).
Both must write the same bytes: every file of the result folder is hashed and compared.

Run: ``.venv/bin/python -m benchmarks.bench_recorder [--before-rev REV] [--reps 5]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.report import emit

ROOT = Path(__file__).resolve().parent.parent
RECORDER_FILES = ("hil/recorder.py", "hil/foxglove_channels.py")
WORKLOADS = {"p3": 6000, "p1": 1500}  # ticks


# the measurement (in a child process, its tree first on sys.path) ------------------------------
def _p3_tick(k: int, t: float) -> list[tuple[str, dict[str, Any]]]:
    q = [0.17 * math.cos(0.35 * t + j) for j in range(2)]
    state = {"robot": "arm", "tick": k, "t_s": t}
    for j in (1, 2):
        state.update({f"q{j}_rad": q[j - 1], f"dq{j}_rad_s": 0.06 * math.sin(t + j),
                      f"q{j}_counts": float(round(q[j - 1] * 640)), f"limit{j}_neg": 0.0,
                      f"limit{j}_pos": 0.0, f"home{j}": 0.0, f"statusword{j}": 567.0})
    cmd: dict[str, Any] = {"robot": "arm", "tick": k, "t_s": t}
    cmd.update({f"tau{j}_nm": -2.87 * q[j - 1] / 0.17 for j in (1, 2)})
    cmd.update({f"q{j}_ref_rad": 0.87 * math.sin(0.35 * t) for j in (1, 2)})
    cmd.update({f"e{j}_rad": q[j - 1] - 0.87 * math.sin(0.35 * t) for j in (1, 2)})
    cmd.update({f"applied_tau{j}_nm": round(cmd[f"tau{j}_nm"], 6) for j in (1, 2)})
    return [("state", state), ("cmd", cmd)]


def _p1_tick(k: int, t: float) -> list[tuple[str, dict[str, Any]]]:
    out: list[tuple[str, dict[str, Any]]] = []
    for i, robot in enumerate(("F1", "F2", "F3", "L")):
        x, y, th = 0.3 * i + 0.01 * t, 0.2 * math.sin(0.1 * t + i), 0.05 * t + i
        out.append(("state", {"robot": robot, "tick": k, "t_s": t, "x_m": x, "y_m": y,
                              "theta_rad": th, "xh_m": x + 0.03 * math.cos(th),
                              "yh_m": y + 0.03 * math.sin(th), "v_m_s": 0.05, "w_rad_s": 0.1,
                              "stale": 0.0}))
    for i, robot in enumerate(("F1", "F2", "F3", "L")):
        out.append(("aux", {"robot": robot, "tick": k, "t_s": t, "dhat": 0.01 * i}))
    for i, robot in enumerate(("F1", "F2", "F3", "L")):
        cmd = {"robot": robot, "tick": k, "t_s": t, "wheel_left_rad_s": 1.2 * math.sin(t + i),
               "wheel_right_rad_s": -1.1 * math.cos(t + i), "saturated": 0.0}
        if robot != "L":  # the leader's commands lack the formation terms (the general path)
            cmd.update({"ex_m": 0.01 * i, "ey_m": 0.4 - 0.001 * t, "ux_m_s": -0.27,
                        "uy_m_s": -0.27 + 1e-4 * t, "S_x": 0.0, "S_y": 1.28})
        out.append(("cmd", cmd))
    return out


def run_once(workload: str, out: str) -> dict[str, Any]:
    """One run's recording: CPU seconds of the loop and close, and the result files' hash."""
    from hil.experiment import load_experiment
    from hil.recorder import RunRecorder
    from hil.studies.base import RunSpec

    ticks = WORKLOADS[workload]
    period = 0.005 if workload == "p3" else 0.1
    make = _p3_tick if workload == "p3" else _p1_tick
    exp = load_experiment(ROOT / "experiments" / "p1_formation.yaml") if workload == "p1" \
        else None
    # messages and their bus bytes made before the clock starts: only the recorder is timed
    ticks_msgs = [[(kind, msg, json.dumps(msg, separators=(",", ":")).encode())
                   for kind, msg in make(k, round(k * period, 9))] for k in range(ticks)]
    stop = {"robot": "arm" if workload == "p3" else "L", "tick": ticks - 1,
            "t_s": (ticks - 1) * period, "stop": 1.0, "stop_sent": 1.0}
    event = {"robot": "", "tick": 0, "t_s": 0.0, "kind": "start", "detail": "a, \"quoted\"\n"}
    folder = Path(out)
    rec = RunRecorder(folder, RunSpec("C1", "bench"), {"period_s": period, "seed": 1},
                      experiment=exp)
    c0 = time.process_time()
    rec.record("event", event)
    for msgs in ticks_msgs:
        for kind, msg, raw in msgs:
            rec.record(kind, msg, raw)
        rec.flush()
    rec.record("cmd", stop)
    rec.flush()
    rec.close()
    cpu = time.process_time() - c0
    digest = hashlib.sha256()
    for f in sorted(folder.iterdir()):
        digest.update(f.name.encode() + f.read_bytes())
    return {"cpu_s": cpu, "us_per_tick": cpu / ticks * 1e6, "sha256": digest.hexdigest()}


# the parent: trees, interleaved repetitions, the table ------------------------------------------
def tree_before(rev: str, dest: Path) -> Path:
    """This working tree's tracked files as they are on disk, ``RECORDER_FILES`` as at ``rev``."""
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    for name in files:
        if (ROOT / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    for name in RECORDER_FILES:
        old = subprocess.run(["git", "show", f"{rev}:{name}"], cwd=ROOT, capture_output=True,
                             check=True)
        (dest / name).write_bytes(old.stdout)
    return dest


def measure(tree: Path, workload: str, out: Path) -> dict[str, Any]:
    """One run in a fresh process, ``tree``'s packages first on its path."""
    code = ("import json, sys; sys.path.insert(0, sys.argv[1]); import runpy; "
            "m = runpy.run_path(sys.argv[2], run_name='bench_recorder_child'); "
            "print(json.dumps(m['run_once'](sys.argv[3], sys.argv[4])))")
    env = {**os.environ, "PYTHONPATH": ""}
    res = subprocess.run([sys.executable, "-c", code, str(tree), __file__, workload, str(out)],
                         cwd=tree, env=env, capture_output=True, text=True, check=True)
    return dict(json.loads(res.stdout.strip().splitlines()[-1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before-rev", default="", help="commit whose recorder files are 'before'")
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"after": ROOT}
        if args.before_rev:
            trees["before"] = tree_before(args.before_rev, Path(tmp) / "before")
        res: dict[str, list[dict[str, Any]]] = {}
        for rep in range(args.reps):
            for workload in WORKLOADS:
                for which, tree in trees.items():
                    r = measure(tree, workload, Path(tmp) / f"out-{which}-{workload}")
                    res.setdefault(f"{workload}/{which}", []).append(r)
                    print(f"rep {rep + 1}/{args.reps} {workload}/{which}: "
                          f"{r['us_per_tick']:.1f} µs/tick", flush=True)
    rows: list[list[object]] = []
    ratios: dict[str, dict[str, float]] = {}
    for workload in WORKLOADS:
        after = res[f"{workload}/after"]
        before = res.get(f"{workload}/before")
        row: list[object] = [workload, WORKLOADS[workload],
                             statistics.median(r["us_per_tick"] for r in after)]
        if before is not None:
            per_rep = [b["us_per_tick"] / a["us_per_tick"]
                       for a, b in zip(after, before, strict=True)]
            same = all(a["sha256"] == b["sha256"] for a, b in zip(after, before, strict=True))
            ratios[workload] = {"median": statistics.median(per_rep), "min": min(per_rep),
                                "max": max(per_rep)}
            row += [statistics.median(r["us_per_tick"] for r in before),
                    ratios[workload]["median"], min(per_rep), max(per_rep),
                    "yes" if same else "NO"]
        rows.append(row)
    header = ["workload", "ticks", "after µs/tick"]
    if args.before_rev:
        header += ["before µs/tick", "before/after", "min", "max", "same bytes"]
    emit("bench_recorder", header, rows,
         {"reps": args.reps, "before_rev": args.before_rev, "speedup": ratios,
          "note": "process CPU of record+flush per tick and close, each run in its own "
                  "process; before and after alternate within a repetition, ratios paired"})


if __name__ == "__main__":
    main()
