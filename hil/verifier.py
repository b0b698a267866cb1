"""The post-run verifier, as the Robotarium runs on its users' submissions: what happened to the
robots, read back from the recorded tables — independent of the controller's own claims.

Per run: the closest approach of any two planar robots and the periods below the safety
distance (collisions), periods outside the geofence, safety interventions by kind, periods with
a stale pose, missed deadlines, and link faults by kind.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from hil.safety import SafetySection
from hil.studies.base import RunData

#: Event kinds the runner itself writes (everything else in events.csv came from a device).
_RUNNER_EVENTS = {"deadline_miss", "late_state", "interrupted", "stop", "safety_stop", "error",
                  "clamp", "agent_lost", "agent_missed_tick", "agent_clock"}


def _events(folder: Path) -> list[dict[str, str]]:
    path = folder / "events.csv"
    if not path.exists():
        return []
    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _planar(data: RunData) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {r: (s["x_m"], s["y_m"]) for r, s in data.states.items()
            if "x_m" in s and "y_m" in s and r}


def _distances(data: RunData, limits: SafetySection) -> dict[str, Any]:
    planar = _planar(data)
    names = sorted(planar)
    closest, below = math.inf, 0
    n = min((len(planar[r][0]) for r in names), default=0)
    per_tick = np.full(n, math.inf)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            d = np.hypot(planar[a][0][:n] - planar[b][0][:n], planar[a][1][:n] - planar[b][1][:n])
            per_tick = np.fmin(per_tick, d)
    if n and len(names) > 1:
        closest = float(np.nanmin(per_tick))
        if limits.min_distance_m is not None:
            below = int(np.sum(per_tick < limits.min_distance_m))
    out: dict[str, Any] = {"closest_approach_m": closest if math.isfinite(closest) else None}
    if limits.min_distance_m is not None:
        out["periods_below_min_distance"] = below
    fence = limits.geofence_m
    if fence is not None:
        outside = 0
        for x, y in planar.values():
            outside += int(np.sum((x < fence[0]) | (x > fence[2]) | (y < fence[1]) |
                                  (y > fence[3])))
        out["robot_periods_outside_geofence"] = outside
    return out


def verify(data: RunData, limits: SafetySection) -> dict[str, Any]:
    """The verifier's section for one run (``data.folder`` holds its tables)."""
    events = _events(data.folder) if data.folder is not None else []
    kinds = Counter(e.get("kind", "") for e in events)
    stale = 0
    for s in data.states.values():
        if "stale" in s:
            stale += int(np.sum(s["stale"] >= 1.0))
    return {
        **_distances(data, limits),
        "safety_interventions": {k.removeprefix("safety_"): n for k, n in sorted(kinds.items())
                                 if k.startswith("safety_") and k != "safety_stop"},
        "safety_stops": kinds.get("safety_stop", 0),
        "stale_pose_periods": stale,
        "deadline_misses": kinds.get("deadline_miss", 0),
        "late_states": kinds.get("late_state", 0),
        "agents_lost": kinds.get("agent_lost", 0),
        "agent_missed_ticks": kinds.get("agent_missed_tick", 0),
        "bus_refusals": {k: n for k, n in sorted(kinds.items()) if k.startswith("bus_")},
        "link_faults": {k: n for k, n in sorted(kinds.items())
                        if k not in _RUNNER_EVENTS and not k.startswith(("safety_", "bus_"))},
    }
