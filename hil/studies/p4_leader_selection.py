"""Paper P4 (thesis §3): fuzzy leader selection among three vehicles, 1-, 2- and 3-input FIS.

Sections ``vehicle, selection, cases, fis, paper`` (see experiments/p4_leader_selection.yaml).
Runs = case × FIS for the (case, FIS) pairs the thesis evaluates. Vehicles are paper-P4
turn-rate-limited plants (``vehicle+sim://``); every agent subscribes to all vehicles' states
(all-to-all), computes every vehicle's leader capability LC_i with the run's FIS from what the
bus delivered, and publishes its vote in its command (``lc_V1`` …, ``pick`` = 1-based index,
``tie``, ``tied_V1`` …) beside its velocity command. The motion is the thesis's testing
algorithm (Fig. 9): each vehicle keeps its speed and turns toward the line of travel
(``motion: turn_to_line``), or keeps its initial velocity (``hold``).
The pick compared with the thesis is the agents' vote at ``decide_at`` (``initial``: the first
tick, the states that name the cases of Tables 4/6/9; ``final``: the last tick).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.config import Node
from hil.control.leader_selection import (
    INPUTS,
    FISSpec,
    SetSpec,
    VariableSpec,
    build_fis,
    capabilities,
    line_metrics,
    select_leader,
)
from hil.control.mamdani import DEFUZZ, MF, MF_KINDS, MamdaniFIS, Rule
from hil.studies.base import AgentLogic, Check, RobotSpec, RunData, RunResult, RunSpec, State, Study
from sim_backends.base import World
from sim_backends.vehicle import Vehicle

CASE_KEYS = ("x_m", "y_m", "vx_m_s", "vy_m_s")
DONT_CARE = "-"


@dataclass(frozen=True)
class SelectionOptions:
    """How the metrics and the pick are formed (section ``selection``)."""

    line_of_travel_rad: float = math.pi / 4
    ddof: int = 0
    tie_tol: float = 0.01
    decide_at: str = "initial"
    motion: str = "turn_to_line"


def _read_set(node: Node) -> SetSpec:
    items = node.as_list()
    if not items:
        raise node.error("expected [kind, numbers...]")
    kind = items[0].as_str(MF_KINDS)
    return SetSpec(kind, tuple(i.as_float() for i in items[1:]))


def _read_variable(name: str, node: Node) -> VariableSpec:
    node.check_keys(("range", "sets"), required=("range", "sets"))
    lo, hi = node["range"].as_floats(2)
    if not hi > lo:
        raise node["range"].error(f"empty range [{lo:g}, {hi:g}]")
    sets_node = node["sets"]
    sets = {str(k): _read_set(v) for k, v in sets_node.items()}
    if not sets:
        raise sets_node.error("at least one set is needed")
    spec = VariableSpec(name, lo, hi, sets)
    for sname, snode in sets_node.items():   # validate each set where it is written
        try:
            MF(spec.sets[str(sname)].kind, spec.sets[str(sname)].params)
        except ValueError as exc:
            raise snode.error(str(exc)) from None
    return spec


def read_fis(node: Node) -> FISSpec:
    """One FIS of the ``fis`` section (every error names its file, line and field)."""
    node.check_keys(("label", "weighted", "defuzz", "resolution", "inputs", "output", "rules"),
                    required=("inputs", "output", "rules"))
    inputs_node = node["inputs"]
    inputs_node.check_keys(INPUTS)   # an unknown input is reported where its name is written
    inputs = [_read_variable(str(name), vnode) for name, vnode in inputs_node.items()]
    if not inputs:
        raise inputs_node.error("at least one input is needed")
    output = _read_variable("LC", node["output"])
    rules: list[Rule] = []
    rules_node = node["rules"]
    for rnode in rules_node:
        words = [w.as_str() for w in rnode]
        if len(words) != len(inputs) + 1:
            raise rnode.error(f"expected {len(inputs) + 1} names (a set or '-' per input "
                              f"{', '.join(v.name for v in inputs)}, then the output set)")
        when = []
        for var, word in zip(inputs, words[:-1], strict=True):
            if word == DONT_CARE:
                continue
            if word not in var.sets:
                raise rnode.error(f"input '{var.name}' has no set '{word}' "
                                  f"(sets: {', '.join(var.sets)})")
            when.append((var.name, word))
        if not when:
            raise rnode.error("a rule needs at least one input set")
        if words[-1] not in output.sets:
            raise rnode.error(f"output has no set '{words[-1]}' (sets: {', '.join(output.sets)})")
        rules.append(Rule(tuple(when), words[-1]))
    if not rules:
        raise rules_node.error("at least one rule is needed")
    get = node.get
    weighted = n.as_bool() if (n := get("weighted")) is not None else True
    defuzz = n.as_str(DEFUZZ) if (n := get("defuzz")) is not None else "mom"
    resolution = n.as_int(min=11) if (n := get("resolution")) is not None else 1001
    label = n.as_str() if (n := get("label")) is not None else ""
    return FISSpec(tuple(inputs), output, tuple(rules), weighted=weighted, defuzz=defuzz,
                   resolution=resolution, label=label)


class P4LeaderSelection(Study):
    """Paper P4 leader selection: which of three vehicles leads, by fuzzy leader capability."""

    name = "p4_leader_selection"
    sections = ("vehicle", "selection", "cases", "fis", "paper")

    def __init__(self) -> None:
        self.vehicles: tuple[str, ...] = ()
        self.vehicle_options: dict[str, float] = {}
        self.options = SelectionOptions()
        self.cases: dict[str, dict[str, tuple[float, float, float, float]]] = {}
        self.case_descriptions: dict[str, str] = {}
        self.fis_specs: dict[str, FISSpec] = {}
        self.fis: dict[str, MamdaniFIS] = {}
        #: published pick(s) per case and FIS: 1-based vehicle indices (two or more = a tie)
        self.paper: dict[str, dict[str, tuple[int, ...]]] = {}

    # configure ---------------------------------------------------------------------------
    def configure(self, doc: Node, robots: Mapping[str, RobotSpec]) -> None:
        robots_node = doc["robots"]
        for name, spec in robots.items():
            if spec.model != "vehicle":
                raise robots_node[name]["model"].error(
                    f"unknown robot model '{spec.model}' (this study simulates 'vehicle')")
            if spec.initial:
                raise robots_node[name]["initial"].error(
                    "leave empty: every case gives the vehicles' positions and velocities")
        self.vehicles = tuple(robots)
        if len(self.vehicles) < 2:
            raise robots_node.error("leader selection needs at least two vehicles")
        if (n := doc.get("vehicle")) is not None:
            n.check_keys(("r_limit_m", "k_m_s_per_deg", "min_turn_speed_m_s"))
            self.vehicle_options = {str(k): v.as_float(positive=True) for k, v in n.items()}
        if (n := doc.get("selection")) is not None:
            self.options = self._read_selection(n)
        self._read_cases(doc["cases"])
        fis_node = doc["fis"]
        for name, fnode in fis_node.items():
            fis_spec = read_fis(fnode)
            try:
                self.fis[str(name)] = build_fis(fis_spec)
            except ValueError as exc:
                raise fnode.error(str(exc)) from None
            self.fis_specs[str(name)] = fis_spec
        if not self.fis:
            raise fis_node.error("at least one FIS is needed")
        self._read_paper(doc["paper"])

    def _read_selection(self, node: Node) -> SelectionOptions:
        node.check_keys(("line_of_travel_deg", "ddof", "tie_tol", "decide_at", "motion"))
        o = SelectionOptions()
        get = node.get
        line = (math.radians(n.as_float()) if (n := get("line_of_travel_deg"))
                else o.line_of_travel_rad)
        ddof = n.as_int(min=0, max=1) if (n := get("ddof")) else o.ddof
        tol = n.as_float(min=0) if (n := get("tie_tol")) else o.tie_tol
        decide = n.as_str(("initial", "final")) if (n := get("decide_at")) else o.decide_at
        motion = n.as_str(("turn_to_line", "hold")) if (n := get("motion")) else o.motion
        return SelectionOptions(line, ddof, tol, decide, motion)

    def _read_cases(self, node: Node) -> None:
        for cname, cnode in node.items():
            cnode.check_keys(("description", "vehicles"), required=("vehicles",))
            vnode = cnode["vehicles"]
            vnode.check_keys(self.vehicles, required=self.vehicles)
            case = {}
            for vname in self.vehicles:
                one = vnode[vname]
                one.check_keys(CASE_KEYS, required=CASE_KEYS)
                x, y, vx, vy = (one[k].as_float() for k in CASE_KEYS)
                if math.hypot(vx, vy) == 0:
                    raise one["vx_m_s"].error("a vehicle at rest has no heading (α undefined)")
                case[vname] = (x, y, vx, vy)
            self.cases[str(cname)] = case
            if (d := cnode.get("description")) is not None:
                self.case_descriptions[str(cname)] = d.as_str()
        if not self.cases:
            raise node.error("at least one case is needed")

    def _read_paper(self, node: Node) -> None:
        for fname, fnode in node.items():
            if fname not in self.fis:
                raise fnode.error(f"unknown FIS '{fname}' (the fis section has "
                                  f"{', '.join(self.fis)})")
            picks: dict[str, tuple[int, ...]] = {}
            for cname, pnode in fnode.items():
                if cname not in self.cases:
                    raise pnode.error(f"unknown case '{cname}' (cases: {', '.join(self.cases)})")
                names = [p.as_str() for p in pnode] if pnode.is_list() else [pnode.as_str()]
                for v in names:
                    if v not in self.vehicles:
                        raise pnode.error(f"'{v}' is not a vehicle ({', '.join(self.vehicles)})")
                picks[str(cname)] = tuple(sorted(self.vehicles.index(v) + 1 for v in names))
            self.paper[str(fname)] = picks

    # runs and world ---------------------------------------------------------------------------
    def runs(self) -> list[RunSpec]:
        """Every case under every FIS the thesis evaluates it with (all FIS if ``paper`` is empty
        for it), in case order then FIS order."""
        out = []
        for case in self.cases:
            for fis in self.fis:
                if not self.paper.get(fis) or case in self.paper[fis]:
                    out.append(RunSpec(case, fis))
        return out

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        world = World()
        for name, (x, y, vx, vy) in self.cases[run.case].items():
            world.add(name, Vehicle(x, y, vx, vy, **self.vehicle_options))
        return world

    def initial_pose(self, robot: str) -> tuple[float, float, float]:
        x, y, vx, vy = next(iter(self.cases.values()))[robot]
        return x, y, math.atan2(vy, vx)

    def agents(self, run: RunSpec) -> list[AgentLogic]:
        return [VoterAgent(v, self.vehicles, self.fis[run.controller],
                           self.fis_specs[run.controller], self.options)
                for v in self.vehicles]

    # results -----------------------------------------------------------------------------------
    def metrics(self, data: RunData) -> dict[str, float]:
        """The vote at ``decide_at`` (first / last tick with a vote): pick (1-based), tie flag,
        every LC and tied flag, whether all agents voted alike at every tick, the final pick and
        how often the pick changed during the run."""
        votes = [data.commands[v] for v in self.vehicles if v in data.commands]
        voted = (np.flatnonzero(np.isfinite(np.asarray(votes[0]["pick"], dtype=float)))
                 if votes and "pick" in votes[0] else np.array([], dtype=int))
        if voted.size == 0:
            return {"pick": float("nan"), "tie": float("nan"), "agree": 0.0}
        # a tick without a vote (a vehicle not heard from yet) does not count
        row = int(voted[0] if self.options.decide_at == "initial" else voted[-1])
        first = votes[0]
        m: dict[str, float] = {"pick": float(first["pick"][row]), "tie": float(first["tie"][row])}
        for v in self.vehicles:
            m[f"lc_{v}"] = float(first[f"lc_{v}"][row])
            m[f"tied_{v}"] = float(first[f"tied_{v}"][row])
        m["agree"] = float(all(np.array_equal(np.asarray(c.get("pick", []), dtype=float),
                                              np.asarray(first["pick"], dtype=float),
                                              equal_nan=True) for c in votes))
        picks = np.asarray(first["pick"], dtype=float)[voted]
        m["pick_final"] = float(picks[-1])
        m["pick_changes"] = float(np.count_nonzero(np.diff(picks)))
        return m

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        picks = self.paper.get(run.controller, {}).get(run.case)
        if not picks:
            return {}
        return {"pick": float(picks[0]), "tie": float(len(picks) > 1)}

    def checks(self, results: list[RunResult]) -> list[Check]:
        out = []
        for r in results:
            picks = self.paper.get(r.spec.controller, {}).get(r.spec.case)
            if not picks:
                continue
            ours = tuple(i + 1 for i, v in enumerate(self.vehicles)
                         if r.metrics.get(f"tied_{v}", 0.0) > 0)
            want = "/".join(self.vehicles[i - 1] for i in picks)
            got = "/".join(self.vehicles[i - 1] for i in ours) or "none"
            lcs = ", ".join(f"{v} {r.metrics.get(f'lc_{v}', float('nan')):.3f}"
                            for v in self.vehicles)
            kind = "tie " if len(picks) > 1 else ""
            out.append(Check(f"{r.spec.case} {r.spec.controller}: picks {kind}{want}",
                             ours == picks,
                             f"ours {got} (LC {lcs}; tie within {self.options.tie_tol:g}); "
                             f"published {want}"))
        agree = [r for r in results if r.metrics.get("agree", 0.0) < 1]
        out.append(Check("every agent votes the same leader at every tick", not agree,
                         "disagreeing runs: " + (", ".join(r.spec.label for r in agree)
                                                 or "none")))
        return out

    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        """One figure per FIS, one panel per case: trajectories (as Figs. 10-12, 19-22, 29-33),
        the centroid line of the decision tick, and each vehicle's LC with the pick marked."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        folder.mkdir(parents=True, exist_ok=True)
        row = 0 if self.options.decide_at == "initial" else -1
        u = np.array([math.cos(self.options.line_of_travel_rad),
                      math.sin(self.options.line_of_travel_rad)])
        paths: list[Path] = []
        for fis in self.fis:
            runs = [d for d in data if d.spec.controller == fis]
            if not runs:
                continue
            fig, axes = plt.subplots(1, len(runs), figsize=(3.6 * len(runs), 3.8), squeeze=False)
            for ax, d in zip(axes[0], runs, strict=True):
                votes = d.commands.get(self.vehicles[0], {})
                pos = []
                for v in self.vehicles:
                    st = d.states.get(v, {})
                    if "x_m" not in st or len(st["x_m"]) == 0:
                        continue
                    x, y = np.asarray(st["x_m"]), np.asarray(st["y_m"])
                    pos.append((x[row], y[row]))
                    lc = votes.get(f"lc_{v}")
                    tied = votes.get(f"tied_{v}")
                    lead = tied is not None and len(tied) and tied[row] > 0
                    label = f"{v}" + (f" LC {lc[row]:.2f}" if lc is not None and len(lc) else "")
                    ax.plot(x, y, "-", lw=2 if lead else 1, label=label + (" *" if lead else ""))
                    ax.plot(x[0], y[0], "o", color=ax.lines[-1].get_color())
                if pos:
                    c = np.mean(pos, axis=0)
                    span = 400.0
                    ax.plot([c[0] - span * u[0], c[0] + span * u[0]],
                            [c[1] - span * u[1], c[1] + span * u[1]], "k--", lw=0.7,
                            label="centroid line")
                ax.set_title(d.spec.case, fontsize=9)
                ax.set_xlabel("x [m]")
                ax.set_ylabel("y [m]")
                ax.set_aspect("equal", adjustable="datalim")
                ax.legend(fontsize=7)
            fig.suptitle(f"{self.fis_specs[fis].label or fis}: leader capability "
                         f"({self.options.decide_at} vote; * = pick)", fontsize=9)
            fig.tight_layout()
            path = folder / f"leader_selection_{fis}.png"
            fig.savefig(path, dpi=100)
            plt.close(fig)
            paths.append(path)
        return paths


class VoterAgent(AgentLogic):
    """One vehicle: reads every vehicle's state, computes all LC_i with the FIS and votes."""

    def __init__(self, robot: str, vehicles: tuple[str, ...], fis: MamdaniFIS, spec: FISSpec,
                 options: SelectionOptions) -> None:
        others = tuple(v for v in vehicles if v != robot)
        super().__init__(robot, (robot, *others))
        self.vehicles = vehicles
        self.fis, self.spec, self.options = fis, spec, options
        self.last: dict[str, tuple[float, float, float, float]] = {}
        self.hold: tuple[float, float] | None = None

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        for v in self.vehicles:
            s = states.get(v)
            if s is not None:
                self.last[v] = (s["x_m"], s["y_m"], s["vx_m_s"], s["vy_m_s"])
        own = states[self.robot]
        cmd = self._motion(own)
        if any(v not in self.last for v in self.vehicles):
            return cmd   # a vehicle never heard from: no vote yet
        arr = np.array([self.last[v] for v in self.vehicles], dtype=float)
        m = line_metrics(arr[:, :2], arr[:, 2:], self.options.line_of_travel_rad,
                         self.options.ddof)
        sel = select_leader(capabilities(self.fis, m, self.spec.weighted), self.options.tie_tol)
        i = self.vehicles.index(self.robot)
        cmd.update({"pick": float(sel.pick + 1), "tie": float(sel.is_tie),
                    "alpha_deg": math.degrees(float(m.alpha_rad[i])),
                    "d_per_m": float(m.d_per_m[i]), "d_par_m": float(m.d_par_m[i]),
                    "w_par": float(m.w_par[i]), "d_pern": float(m.d_pern[i]),
                    "d_parn": float(m.d_parn[i])})
        for j, v in enumerate(self.vehicles):
            cmd[f"lc_{v}"] = sel.lc[j]
            cmd[f"tied_{v}"] = float(j in sel.tied)
        return cmd

    def _motion(self, own: State) -> dict[str, float]:
        """The testing algorithm's motion: constant speed, heading toward the line of travel."""
        vx, vy = own["vx_m_s"], own["vy_m_s"]
        if self.options.motion == "hold":
            if self.hold is None:
                self.hold = (vx, vy)
            vx, vy = self.hold
        else:
            speed = math.hypot(vx, vy)
            line = self.options.line_of_travel_rad
            vx, vy = speed * math.cos(line), speed * math.sin(line)
        return {"vx_cmd_m_s": vx, "vy_cmd_m_s": vy}
