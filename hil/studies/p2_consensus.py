"""Paper P2 (Sheng & Pan 2009): consensus of networked linear agents under a 1 s network delay.

Reads the sections ``references, model, cases, controllers, metrics, plots`` of an experiment
file (experiments/p2_three_robots.yaml explains every key and the reconstruction), builds one
linear agent per robot (sim_backends/linear_agent.py) riding on its reference line, one
controller agent per robot, the consensus metrics, the paper's claims as checks and figures in
the style of its Figs. 6-14.

The delay is the bus's: each agent subscribes to its own state and its graph neighbours'
(``state_inputs``); the runner's per-link schedules hand it the neighbours' samples τ late
(``bus.links``). The agent computes eq. 2 from exactly what was delivered and records the tick
and age of every neighbour sample it used (``tick_<robot>``, ``age_<robot>_s`` in commands.csv).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.config import Node
from hil.control.consensus_p2 import (
    AgentGains,
    CouplingForm,
    NeighbourGains,
    RepulsionParams,
    consensus_input,
    interconnection,
    repulsion,
)
from hil.errors import HilError
from hil.studies.base import AgentLogic, Check, RobotSpec, RunData, RunResult, RunSpec, State, Study
from sim_backends.base import World
from sim_backends.linear_agent import LinearAgent, MovingReference

CONTROLLERS = ("delayed_consensus", "no_collision_avoidance")
MODEL_KEYS = ("A_ii", "A_ij", "B", "K_ii", "K_ij")
_SHAPES = {"A_ii": (2, 2), "A_ij": (2, 2), "B": (2,), "K_ii": (2,), "K_ij": (2,)}
_ERR_KEYS = (("ex_m", "ex2_m_s"), ("ey_m", "ey2_m_s"))


# ---------------------------------------------------------------------------------------------
# configuration


@dataclass(frozen=True)
class Line:
    """Reference line y = slope·x + intercept_m [table frame]."""

    slope: float
    intercept_m: float

    def y_at(self, x_m: float) -> float:
        return self.slope * x_m + self.intercept_m


@dataclass
class CaseData:
    """One case: who talks to whom and every robot's eq. 1/2 matrices."""

    name: str
    description: str
    neighbours: dict[str, tuple[str, ...]]
    A_ii: dict[str, np.ndarray]
    B: dict[str, np.ndarray]
    K_ii: dict[str, np.ndarray]
    A_ij: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    K_ij: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)

    def gains(self, robot: str) -> AgentGains:
        nbs = tuple(NeighbourGains(j, self.A_ij[(robot, j)], self.K_ij[(robot, j)])
                    for j in self.neighbours[robot])
        return AgentGains(K_ii=self.K_ii[robot], B=self.B[robot], neighbours=nbs)


@dataclass(frozen=True)
class ControllerSpec:
    name: str
    coupling: CouplingForm = "relative"
    ca_enabled: bool = True
    ca: RepulsionParams = RepulsionParams()
    safety_distance_m: float = 0.1
    position_estimate: str = "extrapolated"   # or "delayed"
    fresh_only: bool = True


def _array(node: Node, shape: tuple[int, ...]) -> np.ndarray:
    """A 2-vector or a 2×2 matrix (list of rows) of numbers."""
    if not node.is_list():
        raise node.error(f"expected {'a list of 2 numbers' if len(shape) == 1 else '2 rows'}")
    if len(shape) == 1:
        return np.array(node.as_floats(shape[0]), dtype=float)
    rows = []
    items = list(node)
    if len(items) != shape[0]:
        raise node.error(f"expected {shape[0]} rows of {shape[1]} numbers, got {len(items)} rows")
    for row in items:
        if not row.is_list():
            raise row.error(f"each row is a list of {shape[1]} numbers")
        rows.append(row.as_floats(shape[1]))
    return np.array(rows, dtype=float)


def _pair_key(text: str, item: Node, robots: Mapping[str, Any]) -> tuple[str, str]:
    """``"R2<-R1"`` → ("R2", "R1"): what R2 applies to R1's delayed state."""
    i, sep, j = text.partition("<-")
    i, j = i.strip(), j.strip()
    if not sep or i not in robots or j not in robots or i == j:
        raise item.error(f"a link gain is named 'Ri<-Rj' with two robots of the file "
                         f"({', '.join(robots)}), got '{text}'")
    return i, j


class P2Consensus(Study):
    """Paper P2: n linear agents, reference lines, delayed neighbour states from the bus."""

    name = "p2_consensus"
    sections = ("references", "model", "cases", "controllers", "metrics", "plots")

    def __init__(self) -> None:
        self.robots: dict[str, RobotSpec] = {}
        self.period_s = 0.1
        self.tau_s = 0.0
        self.lines: dict[str, Line] = {}
        self.references: dict[str, MovingReference] = {}
        self.speed_m_s = 0.05
        self.cases: dict[str, CaseData] = {}
        self.controllers: dict[str, ControllerSpec] = {}
        self.threshold_m = 0.01
        self.window_s = 2.0
        self.collision_distance_m = 0.075
        self.velocity_tolerance_m_s = 0.01
        self.snapshots_s: tuple[float, ...] = (0.0, 4.0, 8.0)

    # configure ---------------------------------------------------------------------------
    def configure(self, doc: Node, robots: Mapping[str, RobotSpec]) -> None:
        self.robots = dict(robots)
        self.period_s = doc["period_s"].as_float(positive=True)
        robots_node = doc["robots"]
        for name, spec in robots.items():
            rnode = robots_node[name]
            inode = rnode["initial"]
            inode.check_keys(("x_m", "y_m", "ex2_m_s", "ey2_m_s"), required=("x_m", "y_m"))
            if spec.model != "linear":
                raise rnode["model"].error(f"'{spec.model}' is not a P2 model (use 'linear'; "
                                           "the matrices are in 'model' and 'cases')")
        self._read_bus(doc)
        self._read_references(doc["references"])
        defaults = self._read_model(doc["model"], {})
        self.cases = self._read_cases(doc["cases"], defaults)
        self._read_controllers(doc["controllers"])
        metrics = doc.get("metrics")
        if metrics is not None:
            metrics.check_keys(("threshold_m", "window_s", "collision_distance_m",
                                "velocity_tolerance_m_s"))
            if (n := metrics.get("threshold_m")) is not None:
                self.threshold_m = n.as_float(positive=True)
            if (n := metrics.get("window_s")) is not None:
                self.window_s = n.as_float(positive=True)
            if (n := metrics.get("collision_distance_m")) is not None:
                self.collision_distance_m = n.as_float(min=0)
            if (n := metrics.get("velocity_tolerance_m_s")) is not None:
                self.velocity_tolerance_m_s = n.as_float(positive=True)
        plots = doc.get("plots")
        if plots is not None:
            plots.check_keys(("snapshots_s",))
            if (n := plots.get("snapshots_s")) is not None:
                self.snapshots_s = tuple(n.as_floats())

    def _read_bus(self, doc: Node) -> None:
        """τ lives on the bus; it must be a whole number of periods (the runner samples there)."""
        bus = doc.get("bus")
        links = bus.get("links") if bus is not None and bus.is_map() else None
        if links is None or not links.is_map():
            return
        for key, lnode in links.items():
            if not lnode.is_map() or "delay_s" not in lnode:
                continue
            dnode = lnode["delay_s"]
            delay = dnode.as_float(min=0)
            ratio = delay / self.period_s
            if abs(ratio - round(ratio)) > 1e-6:
                raise dnode.error(f"the delay {delay:g} s is not a whole number of periods "
                                  f"(period_s {self.period_s:g} s)")
            if key == "default":
                self.tau_s = delay

    def _read_references(self, node: Node) -> None:
        node.check_keys(("speed_m_s", "start", "x0_m", "lines"), required=("lines",))
        if (n := node.get("speed_m_s")) is not None:
            self.speed_m_s = n.as_float(min=0)
        start = node["start"].as_str(("own_x", "common_x")) if "start" in node else "own_x"
        x0 = node.get("x0_m")
        if start == "common_x" and x0 is None:
            raise node.error("missing required field (start: common_x needs it)",
                             field=f"{node.path}.x0_m")
        lines_node = node["lines"]
        if not lines_node.is_map():
            raise lines_node.error("expected a mapping ROBOT: {slope, intercept_m}")
        for name, item in lines_node.items():
            if name not in self.robots:
                raise item.error(f"'{name}' is not a robot of the file ({', '.join(self.robots)})")
            item.check_keys(("slope", "intercept_m"), required=("slope", "intercept_m"))
            self.lines[str(name)] = Line(item["slope"].as_float(), item["intercept_m"].as_float())
        for name, spec in self.robots.items():
            if name not in self.lines:
                raise lines_node.error(f"no reference line for robot '{name}'",
                                       field=f"{lines_node.path}.{name}")
            line = self.lines[name]
            xs = spec.initial["x_m"] if start == "own_x" else (x0.as_float() if x0 else 0.0)
            norm = math.hypot(1.0, line.slope)
            self.references[name] = MovingReference(
                xs, line.y_at(xs), self.speed_m_s / norm, self.speed_m_s * line.slope / norm)

    def _read_model(self, node: Node, base: Mapping[str, Any]) -> dict[str, Any]:
        """Model keys over ``base``: {key: ("all", value) | ("per", {name: value}, default)}."""
        out = dict(base)
        for key in MODEL_KEYS:
            item = node.get(key)
            if item is None:
                continue
            shape = _SHAPES[key]
            if item.is_map():
                per: dict[Any, np.ndarray] = {}
                default = None
                for k, v in item.items():
                    if k == "default":
                        default = _array(v, shape)
                    elif key in ("A_ij", "K_ij"):
                        per[_pair_key(str(k), v, self.robots)] = _array(v, shape)
                    else:
                        if k not in self.robots:
                            raise v.error(f"'{k}' is not a robot of the file "
                                          f"({', '.join(self.robots)})")
                        per[str(k)] = _array(v, shape)
                prev = base.get(key)
                if default is None and prev is not None and prev[0] == "all":
                    default = prev[1]
                out[key] = ("per", per, default, item)
            else:
                out[key] = ("all", _array(item, shape), item)
        return out

    def _read_cases(self, node: Node, defaults: Mapping[str, Any]) -> dict[str, CaseData]:
        if not node.is_map() or len(node) == 0:
            raise node.error("expected a mapping of cases (e.g. closed_chain, open_chain)")
        cases: dict[str, CaseData] = {}
        for cname, item in node.items():
            if not isinstance(cname, str) or not cname.isidentifier():
                raise item.error("case names must be identifiers (e.g. closed_chain)")
            item.check_keys(("description", "links") + MODEL_KEYS, required=("links",))
            links_node = item["links"]
            nbrs: dict[str, list[str]] = {r: [] for r in self.robots}
            pairs: set[tuple[str, str]] = set()
            for ln in links_node:
                text = ln.as_str()
                a, sep, b = text.partition("-")
                a, b = a.strip(), b.strip()
                if not sep or a not in self.robots or b not in self.robots or a == b:
                    raise ln.error(f"a link is 'Ri-Rj' with two different robots of the file "
                                   f"({', '.join(self.robots)}), got '{text}'")
                if (a, b) in pairs:
                    raise ln.error(f"link {a}-{b} given twice")
                pairs |= {(a, b), (b, a)}
                nbrs[a].append(b)
                nbrs[b].append(a)
            for r, ns in nbrs.items():
                if not ns:
                    raise links_node.error(f"robot '{r}' has no link: it cannot reach consensus")
            model = self._read_model(item, defaults)
            desc = item.get("description")
            case = CaseData(cname, desc.as_str() if desc else "",
                            {r: tuple(sorted(ns, key=list(self.robots).index))
                             for r, ns in nbrs.items()}, {}, {}, {})
            for key in ("A_ii", "B", "K_ii"):
                getattr(case, key).update(self._resolve(model, key, list(self.robots), item))
            for key in ("A_ij", "K_ij"):
                getattr(case, key).update(self._resolve(model, key, sorted(pairs), item))
            cases[cname] = case
        return cases

    @staticmethod
    def _resolve(model: Mapping[str, Any], key: str, names: list[Any], case: Node) \
            -> dict[Any, np.ndarray]:
        entry = model.get(key)
        if entry is None:
            raise case.error(f"no '{key}' in the case or in 'model'", field=f"{case.path}.{key}")
        if entry[0] == "all":
            return {n: entry[1] for n in names}
        _, per, default, where = entry
        out: dict[Any, np.ndarray] = {}
        for n in names:
            if n in per:
                out[n] = per[n]
            elif default is not None:
                out[n] = default
            else:
                label = f"{n[0]}<-{n[1]}" if isinstance(n, tuple) else n
                raise where.error(f"no value for {label} (give it or a 'default')")
        for n in per:
            if n not in names:
                raise where.error(f"{n[0]}<-{n[1]} is not a link of case '{case.path}'"
                                  if isinstance(n, tuple) else f"unknown robot {n}")
        return out

    def _read_controllers(self, node: Node) -> None:
        if not node.is_map() or len(node) == 0:
            raise node.error(f"expected a mapping of controllers ({', '.join(CONTROLLERS)})")
        node.check_keys(CONTROLLERS)
        for name, item in node.items():
            item.check_keys(("coupling", "collision_avoidance"))
            coupling: CouplingForm = "relative"
            if (c := item.get("coupling")) is not None:
                coupling = "absolute" if c.as_str(("relative", "absolute")) == "absolute" \
                    else "relative"
            spec = ControllerSpec(str(name), coupling, ca_enabled=name != "no_collision_avoidance")
            ca = item.get("collision_avoidance")
            if ca is not None:
                ca.check_keys(("enabled", "L", "influence_m", "safety_distance_m",
                               "position_estimate", "fresh_samples_only"))
                enabled = ca["enabled"].as_bool() if "enabled" in ca else spec.ca_enabled
                if name == "no_collision_avoidance" and enabled:
                    raise ca["enabled"].error("no_collision_avoidance runs without repulsion")
                L = ca["L"].as_float(min=0) if "L" in ca else 0.1
                infl = ca["influence_m"].as_float(positive=True) if "influence_m" in ca else 0.15
                ds = (ca["safety_distance_m"].as_float(positive=True)
                      if "safety_distance_m" in ca else 0.1)
                if enabled and ds >= infl:
                    raise ca["safety_distance_m"].error(
                        f"must be below influence_m ({infl:g} m): the repulsion must act "
                        "before the safety distance is reached")
                est = (ca["position_estimate"].as_str(("extrapolated", "delayed"))
                       if "position_estimate" in ca else "extrapolated")
                fresh = (ca["fresh_samples_only"].as_bool()
                         if "fresh_samples_only" in ca else True)
                spec = ControllerSpec(str(name), coupling, enabled, RepulsionParams(L, infl),
                                      ds, est, fresh)
            self.controllers[str(name)] = spec

    # runs and world ----------------------------------------------------------------------
    def runs(self) -> list[RunSpec]:
        return [RunSpec(case, ctrl) for case in self.cases for ctrl in self.controllers]

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        case = self.cases[run.case]
        world = World()
        for name, spec in self.robots.items():
            x2 = (spec.initial.get("ex2_m_s", 0.0), spec.initial.get("ey2_m_s", 0.0))
            world.add(name, LinearAgent(case.A_ii[name], case.B[name], self.references[name],
                                        spec.initial["x_m"], spec.initial["y_m"], x2))
        return world

    def initial_pose(self, robot: str) -> tuple[float, float, float]:
        spec = self.robots[robot]
        return spec.initial["x_m"], spec.initial["y_m"], 0.0

    def agents(self, run: RunSpec) -> list[AgentLogic]:
        case = self.cases[run.case]
        ctrl = self.controllers[run.controller]
        return [ConsensusAgent(r, case.gains(r), ctrl) for r in self.robots]

    def state_from_reading(self, robot: str, reading: Mapping[str, float],
                           previous: Mapping[str, float] | None, dt_s: float) -> dict[str, float]:
        state = super().state_from_reading(robot, reading, previous, dt_s)
        missing = [k for pair in _ERR_KEYS for k in pair if k not in state]
        if missing:
            raise HilError(f"robot {robot}: the pose source gives no {', '.join(missing)}; P2 "
                           "needs the error state (pose_source truth or device)")
        return state

    # metrics -----------------------------------------------------------------------------
    def _tables(self, data: RunData) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
        names = list(self.robots)
        for n in names:
            if n not in data.states:
                raise ValueError(f"run {data.spec.label}: no recorded states for robot {n}")
        common = data.states[names[0]]["tick"]
        for n in names[1:]:
            common = np.intersect1d(common, data.states[n]["tick"])
        out: dict[str, dict[str, np.ndarray]] = {}
        for n in names:
            tab = data.states[n]
            rows = np.searchsorted(tab["tick"], common)
            out[n] = {k: v[rows] for k, v in tab.items()}
        return out[names[0]]["t"], out

    def metrics(self, data: RunData) -> dict[str, float]:
        t, tabs = self._tables(data)
        names = list(self.robots)
        E = np.stack([np.stack([tabs[n]["ex_m"], tabs[n]["ey_m"]], axis=-1) for n in names],
                     axis=1)                                   # (ticks, robots, 2)
        err = np.max(np.abs(E), axis=(1, 2))
        above = np.flatnonzero(err >= self.threshold_m)
        if len(above) == 0:
            t_cons = float(t[0])
        elif above[-1] + 1 < len(t):
            t_cons = float(t[above[-1] + 1])
        else:
            t_cons = -1.0                                      # not reached
        P = np.stack([np.stack([tabs[n]["x_m"], tabs[n]["y_m"]], axis=-1) for n in names],
                     axis=1)
        V = np.stack([np.stack([tabs[n]["vx_m_s"], tabs[n]["vy_m_s"]], axis=-1) for n in names],
                     axis=1)
        dmin = math.inf
        spread = np.zeros(len(t))
        for i in range(len(names)):
            for j in range(i + 1, len(names)):
                dmin = min(dmin, float(np.min(np.linalg.norm(P[:, i] - P[:, j], axis=-1))))
                spread = np.maximum(spread, np.linalg.norm(V[:, i] - V[:, j], axis=-1))
        last = t >= t[-1] - self.window_s + 1e-9
        out = {"initial_error_m": float(err[0]), "final_error_m": float(err[-1]),
               "consensus_reached": 1.0 if t_cons >= 0 else 0.0,
               "time_to_consensus_s": t_cons, "min_distance_m": dmin,
               "velocity_spread_final_m_s": float(np.mean(spread[last]))}
        u_max = ca_max = age_max = 0.0
        for n in names:
            cmd = data.commands.get(n, {})
            # commands.csv has a column per neighbour of anyone: NaN in other robots' rows
            for key, col in cmd.items():
                vals = np.abs(col[np.isfinite(col)])
                if not len(vals):
                    continue
                if key in ("ux", "uy"):
                    u_max = max(u_max, float(vals.max()))
                elif key in ("ca_x", "ca_y"):
                    ca_max = max(ca_max, float(vals.max()))
                elif key.startswith("age_"):
                    age_max = max(age_max, float(vals.max()))
        out.update({"max_abs_u": u_max, "max_abs_u_ca": ca_max, "neighbour_age_max_s": age_max})
        return out

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        return {}   # the paper gives figures only

    def checks(self, results: list[RunResult]) -> list[Check]:
        checks: list[Check] = []
        by = {(r.spec.case, r.spec.controller): r for r in results}
        ctrl = "delayed_consensus" if "delayed_consensus" in self.controllers \
            else next(iter(self.controllers))
        ds = self.controllers[ctrl].safety_distance_m
        for case in self.cases:
            r = by.get((case, ctrl))
            if r is None:
                checks.append(Check(f"{case}: {ctrl} ran", False, "no completed run"))
                continue
            m = r.metrics
            ok = m.get("consensus_reached", 0.0) > 0 and m["final_error_m"] < self.threshold_m
            checks.append(Check(
                f"{case}: consensus (offsets < {self.threshold_m:g} m for good)", bool(ok),
                f"max offset {m['initial_error_m']:.3g} m at start, {m['final_error_m']:.2g} m "
                f"at the end; below {self.threshold_m:g} m from t = "
                f"{m['time_to_consensus_s']:.1f} s"))
            checks.append(Check(
                f"{case}: common velocity", m["velocity_spread_final_m_s"]
                < self.velocity_tolerance_m_s,
                f"largest pairwise velocity difference {m['velocity_spread_final_m_s']:.2g} m/s "
                f"over the last {self.window_s:g} s (< {self.velocity_tolerance_m_s:g})"))
            checks.append(Check(
                f"{case}: minimum distance > safety distance d_s", m["min_distance_m"] > ds,
                f"min pairwise distance {m['min_distance_m']:.3f} m, d_s = {ds:g} m"))
            checks.append(Check(
                f"{case}: no collision", m["min_distance_m"] > self.collision_distance_m,
                f"min pairwise distance {m['min_distance_m']:.3f} m > robot diameter "
                f"{self.collision_distance_m:g} m"))
            if self.tau_s > 0:
                age = m.get("neighbour_age_max_s", 0.0)
                checks.append(Check(
                    f"{case}: neighbour states arrive τ late (bus)",
                    abs(age - self.tau_s) < 0.5 * self.period_s,
                    f"oldest neighbour sample used {age:.2f} s old, τ = {self.tau_s:g} s"))
        return checks

    # plots -------------------------------------------------------------------------------
    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        folder.mkdir(parents=True, exist_ok=True)
        names = list(self.robots)
        colors = dict(zip(names, ("tab:blue", "tab:red", "tab:green", "tab:purple",
                                  "tab:orange", "tab:brown"), strict=False))
        paths: list[Path] = []
        for d in data:
            t, tabs = self._tables(d)
            fig, axes = plt.subplots(2, 2, figsize=(12, 9))
            ax = axes[0][0]
            allx = np.concatenate([tabs[n]["x_m"] for n in names])
            xs = np.array([allx.min() - 0.1, allx.max() + 0.1])
            for n in names:
                line = self.lines[n]
                ax.plot(xs, line.slope * xs + line.intercept_m, ls="--", lw=0.8,
                        color=colors.get(n))
                ax.plot(tabs[n]["x_m"], tabs[n]["y_m"], color=colors.get(n), lw=1.2, label=n)
                ax.plot(tabs[n]["x_m"][0], tabs[n]["y_m"][0], "o", color=colors.get(n), ms=4)
            for ts in self.snapshots_s:
                k = int(np.argmin(np.abs(t - ts)))
                pts = np.array([[tabs[n]["x_m"][k], tabs[n]["y_m"][k]] for n in names])
                ax.plot(pts[:, 0], pts[:, 1], "s", color="0.4", ms=3)
                ax.annotate(f"{t[k]:g}s", pts[0], fontsize=6, color="0.4")
            ax.set_title(f"{d.spec.case} ({d.spec.controller}): group movement "
                         "(dashed: references)")
            ax.set_xlabel("X (m)")
            ax.set_ylabel("Y (m)")
            ax.axis("equal")
            ax.legend(fontsize=7)
            for col, (key, label) in enumerate((("ex_m", "X"), ("ey_m", "Y"))):
                ax = axes[0][1] if col == 0 else axes[1][0]
                for n in names:
                    ax.plot(t, tabs[n][key], color=colors.get(n), label=n)
                ax.axhline(0, color="0.7", lw=0.6)
                ax.set_xlabel("time (s)")
                ax.set_ylabel(f"{label}-axis error (m)")
                ax.legend(fontsize=7)
            ax = axes[1][1]
            for i in range(len(names)):
                for j in range(i + 1, len(names)):
                    dist = np.hypot(tabs[names[i]]["x_m"] - tabs[names[j]]["x_m"],
                                    tabs[names[i]]["y_m"] - tabs[names[j]]["y_m"])
                    ax.plot(t, dist, lw=1, label=f"{names[i]}-{names[j]}")
            ds = self.controllers[d.spec.controller].safety_distance_m \
                if d.spec.controller in self.controllers else 0.0
            ax.axhline(ds, color="k", ls=":", label=f"d_s = {ds:g} m")
            ax.set_yscale("log")
            ax.set_xlabel("time (s)")
            ax.set_ylabel("pairwise distance (m)")
            ax.legend(fontsize=7, ncol=2)
            fig.tight_layout()
            p = folder / f"p2_{d.spec.case}_{d.spec.controller}.png"
            fig.savefig(p, dpi=90)
            plt.close(fig)
            paths.append(p)
        return paths


# ---------------------------------------------------------------------------------------------
# agents


def _error_state(state: State) -> np.ndarray:
    """(2 axes, 2 states) from a published state."""
    return np.array([[state[a], state[b]] for a, b in _ERR_KEYS], dtype=float)


class ConsensusAgent(AgentLogic):
    """One robot's eq. 2 from its own (undelayed) state and its neighbours' as delivered."""

    def __init__(self, robot: str, gains: AgentGains, ctrl: ControllerSpec) -> None:
        super().__init__(robot, (robot,) + tuple(nb.name for nb in gains.neighbours))
        self.gains, self.ctrl = gains, ctrl
        self._last_tick: dict[str, float] = {}

    # A neighbour's position enters the repulsion only in a period that brought a new sample of
    # it (fresh_samples_only): the sample the bus holds before the first delayed one is due
    # (constant initial history) says where the neighbour *started*, not where it is.
    def neighbour_position_m(self, t_s: float, msg: State) -> np.ndarray:
        """Where neighbour j is believed to be now, from its delivered sample."""
        p = np.array([msg["x_m"], msg["y_m"]], dtype=float)
        if self.ctrl.position_estimate == "extrapolated":
            age = t_s - float(msg["t_s"])
            p = p + age * np.array([msg.get("vx_m_s", 0.0), msg.get("vy_m_s", 0.0)])
        return p

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        own = states[self.robot]
        x_i = _error_state(own)
        diag: dict[str, float] = {}
        used: list[NeighbourGains] = []
        x_js: list[np.ndarray] = []
        p_js: list[np.ndarray] = []
        for nb in self.gains.neighbours:
            msg = states.get(nb.name)
            if msg is None:                      # nothing delivered yet (wall clock only)
                diag[f"tick_{nb.name}"] = -1.0
                continue
            used.append(nb)
            x_js.append(_error_state(msg))
            fresh = float(msg["tick"]) > self._last_tick.get(nb.name, -1.0)
            self._last_tick[nb.name] = float(msg["tick"])
            if fresh or not self.ctrl.fresh_only:
                p_js.append(self.neighbour_position_m(t_s, msg))
            diag[f"tick_{nb.name}"] = float(msg["tick"])
            diag[f"age_{nb.name}_s"] = t_s - float(msg["t_s"])
        gains = AgentGains(self.gains.K_ii, self.gains.B, tuple(used))
        p_i = np.array([own["x_m"], own["y_m"]], dtype=float)
        u_ca = repulsion(p_i, p_js, self.ctrl.ca) if self.ctrl.ca_enabled else np.zeros(2)
        cmd: dict[str, float] = {}
        for a, (u_key, w1, w2) in enumerate((("ux", "wx_m_s", "wx_m_s2"),
                                             ("uy", "wy_m_s", "wy_m_s2"))):
            xj_axis = [xj[a] for xj in x_js]
            u = consensus_input(x_i[a], xj_axis, gains, self.ctrl.coupling) + float(u_ca[a])
            w = interconnection(x_i[a], xj_axis, gains, self.ctrl.coupling)
            cmd[u_key] = u
            cmd[w1], cmd[w2] = float(w[0]), float(w[1])
        cmd["ca_x"], cmd["ca_y"] = float(u_ca[0]), float(u_ca[1])
        cmd.update(diag)
        return cmd
