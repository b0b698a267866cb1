"""Ours beside the paper's: the terminal table, the checks, and the paper-style plots."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from hil.errors import HilError
from hil.experiment import Experiment, load_experiment
from hil.recorder import read_run
from hil.studies.base import RunSpec
from hil.summary import write_summary


def _num(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, int | float):
        v = float(value)
        if v == 0:
            return "0"
        if abs(v) >= 1000 or abs(v) < 0.01:
            return f"{v:.3e}"
        return f"{v:.4g}"
    return str(value)


def format_table(summary: dict[str, Any]) -> str:
    """One row per run and metric: ours, the paper's, and ours / paper."""
    rows = [("case", "controller", "metric", "ours", "paper", "ours/paper")]
    for run in summary.get("runs", []):
        metrics = run.get("metrics", {})
        paper = run.get("paper", {})
        for name in list(metrics) + [n for n in paper if n not in metrics]:
            ours, ref = metrics.get(name), paper.get(name)
            ratio = ours / ref if isinstance(ours, int | float) and isinstance(ref, int | float) \
                and ref != 0 else None
            rows.append((run["case"], run["controller"], name, _num(ours), _num(ref),
                         _num(ratio)))
    return "\n".join(_aligned(rows, left=3))


def _aligned(rows: list[Any], left: int, indent: str = "") -> list[str]:
    """``rows`` (the first: the header, ruled under) in columns, the first ``left`` flush left,
    the others flush right."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = []
    for i, row in enumerate(rows):
        lines.append(indent + "  ".join(c.ljust(w) if j < left else c.rjust(w)
                                        for j, (c, w) in enumerate(zip(row, widths,
                                                                       strict=True))))
        if i == 0:
            lines.append(indent + "  ".join("-" * w for w in widths))
    return lines


def format_check_table(table: dict[str, Any]) -> str:
    """A check's evidence table (``check["table"]``, e.g. P1's gain map), indented under it."""
    rows = [list(map(str, table.get("columns", [])))] + \
        [list(map(str, r)) for r in table.get("rows", [])]
    n = max((len(r) for r in rows), default=0)
    rows = [r + [""] * (n - len(r)) for r in rows]
    lines = [f"    {table.get('title', '')}", *_aligned(rows, left=n, indent="    ")]
    if table.get("caption"):
        lines.append(f"    {table['caption']}")
    return "\n".join(lines)


def format_checks(summary: dict[str, Any]) -> str:
    lines = []
    for check in summary.get("checks", []):
        mark = "PASS" if check["passed"] else "FAIL"
        lines.append(f"[{mark}] {check['name']}: {check['detail']}")
        if isinstance(check.get("table"), dict):
            lines.append(format_check_table(check["table"]))
    return "\n".join(lines)


def format_verifier(summary: dict[str, Any]) -> str:
    """One line per run: what the post-run verifier found (hil/verifier.py)."""
    lines = []
    for run in summary.get("runs", []):
        v = run.get("verifier")
        if not v:
            continue
        items = [f"closest {_num(v.get('closest_approach_m'))} m"]
        for key, label in (("periods_below_min_distance", "below min distance"),
                           ("robot_periods_outside_geofence", "outside geofence"),
                           ("stale_pose_periods", "stale poses"),
                           ("deadline_misses", "deadline misses"),
                           ("safety_stops", "safety stops"), ("agents_lost", "agents lost"),
                           ("agent_missed_ticks", "agent missed ticks")):
            if v.get(key):
                items.append(f"{label} {v[key]}")
        for key, label in (("safety_interventions", "safety"), ("link_faults", "link"),
                           ("bus_refusals", "bus refused")):
            if v.get(key):
                items.append(f"{label} " + ", ".join(f"{k} {n}" for k, n in v[key].items()))
        lines.append(f"  {run['case']}-{run['controller']}: " + "; ".join(items))
    return "verifier:\n" + "\n".join(lines) if lines else ""


def format_report(summary: dict[str, Any]) -> str:
    head = (f"{summary['experiment']} on the {summary['backend']} backend, seed "
            f"{summary['seed']}: {summary['status']}")
    parts = [head, "", format_table(summary)]
    verifier = format_verifier(summary)
    if verifier:
        parts += ["", verifier]
    checks = format_checks(summary)
    if checks:
        parts += ["", checks]
    return "\n".join(parts)


def make_plots(exp: Experiment, folder: Path, summary: dict[str, Any]) -> list[Path]:
    data = []
    for run in summary.get("runs", []):
        spec = RunSpec(run["case"], run["controller"])
        run_folder = folder / run.get("folder", spec.label)
        if (run_folder / "states.csv").exists():
            data.append(read_run(run_folder, spec))
    if not data:
        return []
    import matplotlib

    matplotlib.use("Agg")
    return exp.study.plots(data, folder)


def load_summary(folder: Path) -> dict[str, Any]:
    path = folder / "summary.json"
    if not path.exists():
        raise HilError(f"{folder}: no summary.json (is this a hil result folder?)")
    try:
        summary: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise HilError(f"{path}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    return summary


def regenerate(folder: Path) -> tuple[dict[str, Any], list[Path]]:
    """``hil report DIR``: recompute metrics and checks from the tables, redraw the plots.

    A killed or interrupted run is scored on what was recorded (its status stays what it
    was); runs of the study that never started are listed as ``missing``.
    """
    summary = load_summary(folder)
    original = Path(summary.get("experiment_file", ""))
    exp_path = original if original.is_file() else folder / "experiment.resolved.yaml"
    exp = load_experiment(exp_path)
    from hil.guardian import mark_interrupted
    from hil.studies.base import RunResult

    if mark_interrupted(folder / "summary.json"):  # its process is gone: it cannot be running
        summary = load_summary(folder)
    results = []
    listed = {(r["case"], r["controller"]) for r in summary.get("runs", [])}
    for spec in exp.study.runs():
        if (spec.case, spec.controller) not in listed:
            summary.setdefault("runs", []).append(
                {"case": spec.case, "controller": spec.controller, "metrics": {}, "paper": {},
                 "status": "missing", "folder": spec.label})
    for run in summary.get("runs", []):
        spec = RunSpec(run["case"], run["controller"])
        data = read_run(folder / run.get("folder", spec.label), spec)
        if data.states:
            run["metrics"] = exp.study.metrics(data)
        run["paper"] = exp.study.paper_values(spec)
        if run.get("status", "completed") == "completed":
            results.append(RunResult(spec, run["metrics"], run["paper"]))
    failed = [c for c in summary.get("checks", []) if c["name"].endswith("ran to the end")]
    summary["checks"] = [c.as_dict() for c in exp.study.checks(results)] + failed
    summary = write_summary(folder / "summary.json", summary)
    return summary, make_plots(exp, folder, summary)
