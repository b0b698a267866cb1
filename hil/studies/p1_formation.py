"""Paper P1 (Lin et al. 2013): leader-follower formation of e-pucks under CA, NFC and ANFFC.

Reads the sections ``graph, formation, controllers, agents, cases, uncertainty, paper, metrics,
plots`` of an experiment file (see experiments/p1_formation.yaml for every key and the
reconstructions), builds head-point differential-drive plants, one agent per robot, the
paper's ITSE/ITAE indices, its claims as checks and figures in the style of Figs. 5-6.

Agents and the bus (two-phase protocol, eq. 35):
- the leader follows its case's head-point velocity profile; in ``pre()`` it publishes its
  commanded velocity (``ux_m_s``, ``uy_m_s``) for the followers it pins (the paper's u_n);
- a follower subscribes to its own state and its graph neighbours' (``state_inputs``);
- ANFFC with ``coupling: solve``: in ``pre()`` each follower publishes its local bracket
  R_i = û_NFC + u_c − c2 e_i + c1 b_i u_n (own and neighbours' states, own adaptive state);
  in ``command()`` it solves c1(L̄+B)U = R for its connected follower component from the aux
  of the other members (``aux_inputs``) and keeps its own row. A member whose aux did not
  arrive this tick is replaced by its last received bracket (or, if none yet, the follower
  falls back to the local row with previous commands);
- ``coupling: previous``: fully local eq. 21 with the neighbours' last commands (published in
  ``pre()``), i.e. one period of lag on the coupling term.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil.config import Node
from hil.control import graph as gr
from hil.control.expr import TimeExpression, compile_expression
from hil.control.formation_p1 import (
    ANFFCLocal,
    ANFFCParams,
    ANFFCState,
    CAParams,
    IntegralState,
    NFCParams,
    SaturationKind,
    anffc_local,
    ca_velocity_m_s,
    formation_error_m,
    formation_errors_m,
    head_point_m,
    integrate_error,
    local_command_m_s,
    nfc_output,
    nfc_step,
    saturate_wheels,
    sliding_variable,
    solve_coupled_m_s,
    wheel_speeds_rad_s,
)
from hil.studies.base import AgentLogic, Check, RobotSpec, RunData, RunResult, RunSpec, State, Study
from sim_backends.base import World
from sim_backends.diffdrive import DiffDrive, DiffDriveGeometry, geometry_for_model

CONTROLLERS = ("CA", "NFC", "ANFFC")
INDICES = ("ITSE", "ITAE")
_FUZZY_N = 6


# ---------------------------------------------------------------------------------------------
# configuration


@dataclass(frozen=True)
class Topology:
    """Robots and links: ``A_ff`` (followers × followers), ``b`` pinning to the leader."""

    leader: str
    followers: tuple[str, ...]
    A_ff: np.ndarray
    b: np.ndarray
    components: tuple[tuple[str, ...], ...]

    def index(self, name: str) -> int:
        return self.followers.index(name)

    def neighbours(self, name: str) -> tuple[str, ...]:
        i = self.index(name)
        return tuple(f for j, f in enumerate(self.followers) if self.A_ff[i, j] > 0)

    def component(self, name: str) -> tuple[str, ...]:
        for comp in self.components:
            if name in comp:
                return comp
        raise KeyError(name)


@dataclass(frozen=True)
class AgentOptions:
    """How followers meet the wheel limit and learn u_n (section ``agents``).

    ``anti_windup``: in a period whose command saturates a wheel, the error integral of S and
    the ANFFC's adaptive laws are not advanced (conditional integration) — not in the paper,
    whose simulation has no wheel limit; without it S and θ̂ wind up on an e-puck.
    """

    saturation: SaturationKind = "scale"
    leader_velocity: str = "broadcast"   # or "measured"
    anti_windup: bool = True


@dataclass(frozen=True)
class CaseSpec:
    name: str
    vx: TimeExpression
    vy: TimeExpression
    description: str = ""


def _floats(node: Node, n: int) -> tuple[float, ...]:
    """A number (repeated n times) or a list of n numbers."""
    if node.is_list():
        return tuple(node.as_floats(n))
    return (node.as_float(),) * n


def _read_floats(node: Node, n: int, positive: bool = False) -> tuple[float, ...]:
    vals = _floats(node, n)
    if positive and any(v <= 0 for v in vals):
        raise node.error("every value must be > 0")
    return vals


class P1Formation(Study):
    """Paper P1: 3 followers + 1 leader, head-point control, CA vs NFC vs ANFFC."""

    name = "p1_formation"
    sections = ("graph", "formation", "controllers", "agents", "cases", "uncertainty", "paper",
                "metrics", "plots")

    def __init__(self) -> None:
        self.robots: dict[str, RobotSpec] = {}
        self.geometry: dict[str, DiffDriveGeometry] = {}
        self.topology: Topology | None = None
        self.offsets: dict[str, tuple[float, float]] = {}
        self.controllers: dict[str, Any] = {}
        self.coupling = "solve"
        self.options = AgentOptions()
        self.cases: dict[str, CaseSpec] = {}
        self.uncertainty_amplitude_m_s = 0.0
        self.uncertainty_robots: tuple[str, ...] = ()
        self.paper: dict[str, dict[str, dict[str, dict[str, float]]]] = {}
        self.paper_compare = "table2"
        self.period_s = 0.1
        self.integration = "trapezoid"
        self.converge_window_s = 1.0
        self.converge_ratio = 0.2
        self.snapshots_s: tuple[float, ...] = (0.0, 5.0, 10.0)

    # configure ---------------------------------------------------------------------------
    def configure(self, doc: Node, robots: Mapping[str, RobotSpec]) -> None:
        self.robots = dict(robots)
        period = doc.get("period_s")
        if period is not None:
            self.period_s = period.as_float(positive=True)
        robots_node = doc["robots"]
        for name, spec in robots.items():
            rnode = robots_node[name] if name in robots_node else robots_node
            try:
                self.geometry[name] = geometry_for_model(spec.model)
            except ValueError as exc:
                raise (rnode["model"] if "model" in rnode else rnode).error(str(exc)) from None
            for key in spec.initial:
                if key not in ("x_m", "y_m", "theta_rad"):
                    raise rnode["initial"].error(
                        f"unknown key '{key}' (the initial head point is x_m, y_m, theta_rad)",
                        field=f"robots.{name}.initial.{key}")
            for key in ("x_m", "y_m"):
                if key not in spec.initial:
                    raise rnode["initial"].error("missing required field",
                                                 field=f"robots.{name}.initial.{key}")
        self.topology = self._read_graph(doc["graph"])
        self.offsets = self._read_formation(doc["formation"])
        self._read_controllers(doc["controllers"])
        agents_node = doc.get("agents")
        if agents_node is not None:
            self._read_agents(agents_node)
        self.cases = self._read_cases(doc["cases"])
        unc = doc.get("uncertainty")
        if unc is not None:
            self._read_uncertainty(unc)
        paper = doc.get("paper")
        if paper is not None:
            self._read_paper(paper)
        metrics = doc.get("metrics")
        if metrics is not None:
            metrics.check_keys(("integration", "converge_window_s", "converge_ratio"))
            if (n := metrics.get("integration")) is not None:
                self.integration = n.as_str(("trapezoid", "rectangle"))
            if (n := metrics.get("converge_window_s")) is not None:
                self.converge_window_s = n.as_float(positive=True)
            if (n := metrics.get("converge_ratio")) is not None:
                self.converge_ratio = n.as_float(positive=True)
        plots = doc.get("plots")
        if plots is not None:
            plots.check_keys(("snapshots_s",))
            if (n := plots.get("snapshots_s")) is not None:
                self.snapshots_s = tuple(n.as_floats())

    def _read_graph(self, node: Node) -> Topology:
        node.check_keys(("leader", "followers", "adjacency", "edges"),
                        required=("leader", "followers"))
        leader_node = node["leader"]
        leader = leader_node.as_str()
        if leader not in self.robots:
            raise leader_node.error(f"'{leader}' is not a robot of the file "
                                    f"({', '.join(self.robots)})")
        followers_node = node["followers"]
        followers: list[str] = []
        for item in followers_node:
            f = item.as_str()
            if f not in self.robots:
                raise item.error(f"'{f}' is not a robot of the file ({', '.join(self.robots)})")
            if f == leader or f in followers:
                raise item.error(f"'{f}' is listed twice (as leader or follower)")
            followers.append(f)
        if not followers:
            raise followers_node.error("at least one follower is needed")
        names = followers + [leader]
        for name in self.robots:
            if name not in names:
                raise followers_node.error(f"robot '{name}' is neither the leader nor a follower")
        for name in followers:
            if self.robots[name].role != "follower":
                raise followers_node.error(f"robot '{name}' has role "
                                           f"'{self.robots[name].role}', expected 'follower'")
        if self.robots[leader].role != "leader":
            raise leader_node.error(f"robot '{leader}' has role '{self.robots[leader].role}', "
                                    "expected 'leader'")
        has_adj, has_edges = "adjacency" in node, "edges" in node
        if has_adj == has_edges:
            raise node.error("give exactly one of 'adjacency' (rows in the order followers, "
                             "leader) or 'edges' ('SENDER -> RECEIVER')")
        try:
            if has_adj:
                where = node["adjacency"]
                rows = []
                for row in where:
                    if not row.is_list():
                        raise row.error("each adjacency row is a list of numbers")
                    rows.append(row.as_floats(len(names)))
                A = gr.adjacency_from_matrix(rows, names)
            else:
                where = node["edges"]
                edges: list[tuple[str, str] | tuple[str, str, float]] = []
                for item in where:
                    text = item.as_str()
                    src, sep, dst = text.partition("->")
                    if not sep:
                        raise item.error("an edge is 'SENDER -> RECEIVER'")
                    edges.append((src.strip(), dst.strip()))
                A = gr.adjacency_from_edges(names, edges)
            idx_f = list(range(len(followers)))
            idx_l = len(followers)
            gr.check_leader_follower(A, idx_f, [idx_l], names)
        except ValueError as exc:
            raise where.error(str(exc)) from None
        comps = gr.follower_components(A, idx_f)
        return Topology(leader=leader, followers=tuple(followers),
                        A_ff=A[np.ix_(idx_f, idx_f)].copy(),
                        b=gr.pinning(A, idx_f, [idx_l])[:, 0].copy(),
                        components=tuple(tuple(followers[i] for i in c) for c in comps))

    def _read_formation(self, node: Node) -> dict[str, tuple[float, float]]:
        assert self.topology is not None
        names = self.topology.followers + (self.topology.leader,)
        if not node.is_map():
            raise node.error("expected a mapping ROBOT: {x_m, y_m}")
        offsets: dict[str, tuple[float, float]] = {}
        for name, item in node.items():
            if name not in names:
                raise item.error(f"'{name}' is not a robot of the graph ({', '.join(names)})")
            item.check_keys(("x_m", "y_m"), required=("x_m", "y_m"))
            offsets[str(name)] = (item["x_m"].as_float(), item["y_m"].as_float())
        for name in names:
            if name not in offsets:
                raise node.error(f"no formation offset for robot '{name}'",
                                 field=f"{node.path}.{name}")
        return offsets

    def _read_controllers(self, node: Node) -> None:
        if not node.is_map() or len(node) == 0:
            raise node.error(f"expected a mapping of controllers ({', '.join(CONTROLLERS)})")
        node.check_keys(CONTROLLERS)
        for name, item in node.items():
            if name == "CA":
                item.check_keys(("k_1_s",), required=("k_1_s",))
                self.controllers[name] = CAParams(k_1_s=item["k_1_s"].as_float(positive=True))
            elif name == "NFC":
                self.controllers[name] = self._read_nfc(item)
            else:
                self.controllers[name] = self._read_anffc(item)

    @staticmethod
    def _fuzzy_sets(item: Node, c_key: str, s_key: str, t_key: str) \
            -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        centres = _read_floats(item[c_key], _FUZZY_N)
        if any(b <= a for a, b in zip(centres, centres[1:], strict=False)):
            raise item[c_key].error("centres must increase (NB … PB)")
        sigmas = _read_floats(item[s_key], _FUZZY_N, positive=True)
        theta = _read_floats(item[t_key], _FUZZY_N)
        return centres, sigmas, theta

    def _read_nfc(self, item: Node) -> NFCParams:
        keys = ("c1", "c2", "centres", "sigmas", "theta", "output_scale_m_s", "law", "normalise")
        item.check_keys(keys, required=keys[:5])
        centres, sigmas, theta = self._fuzzy_sets(item, "centres", "sigmas", "theta")
        scale = item.get("output_scale_m_s")
        law = item.get("law")
        norm = item.get("normalise")
        return NFCParams(c1=item["c1"].as_float(positive=True),
                         c2=item["c2"].as_float(min=0), centres=centres, sigmas=sigmas,
                         theta=theta,
                         output_scale_m_s=scale.as_float(positive=True) if scale else 1.0,
                         law="eq21" if law and law.as_str(("direct", "eq21")) == "eq21"
                         else "direct",
                         normalise=norm.as_bool() if norm is not None else True)

    def _read_anffc(self, item: Node) -> ANFFCParams:
        keys = ("c1", "c2", "r1", "r2", "r3", "r4", "E0", "centres0", "sigmas0", "theta0",
                "robust", "sigma_min", "coupling")
        item.check_keys(keys, required=keys[:10])
        centres, sigmas, theta = self._fuzzy_sets(item, "centres0", "sigmas0", "theta0")
        robust_kind, width = "sgn", 0.05
        robust = item.get("robust")
        if robust is not None:
            robust.check_keys(("kind", "boundary_width"), required=("kind",))
            robust_kind = robust["kind"].as_str(("sgn", "boundary"))
            if (w := robust.get("boundary_width")) is not None:
                width = w.as_float(positive=True)
            elif robust_kind == "boundary":
                raise robust.error("missing required field", field=f"{robust.path}.boundary_width")
        sig_min = item.get("sigma_min")
        coupling = item.get("coupling")
        if coupling is not None:
            self.coupling = coupling.as_str(("solve", "previous"))
        return ANFFCParams(
            c1=item["c1"].as_float(positive=True), c2=item["c2"].as_float(min=0),
            r1=item["r1"].as_float(min=0), r2=item["r2"].as_float(min=0),
            r3=item["r3"].as_float(min=0), r4=item["r4"].as_float(min=0),
            E0=item["E0"].as_float(min=0), centres0=centres, sigmas0=sigmas, theta0=theta,
            robust="boundary" if robust_kind == "boundary" else "sgn", boundary_width=width,
            sigma_min=sig_min.as_float(positive=True) if sig_min else 0.05)

    def _read_agents(self, node: Node) -> None:
        node.check_keys(("saturation", "leader_velocity", "anti_windup"))
        sat = node.get("saturation")
        lv = node.get("leader_velocity")
        aw = node.get("anti_windup")
        kind = sat.as_str(("scale", "clip", "none")) if sat else "scale"
        self.options = AgentOptions(
            saturation="clip" if kind == "clip" else "none" if kind == "none" else "scale",
            leader_velocity=lv.as_str(("broadcast", "measured")) if lv else "broadcast",
            anti_windup=aw.as_bool() if aw is not None else True)

    def _read_cases(self, node: Node) -> dict[str, CaseSpec]:
        if not node.is_map() or len(node) == 0:
            raise node.error("expected a mapping of cases (e.g. C1, C2)")
        cases: dict[str, CaseSpec] = {}
        for name, item in node.items():
            if not isinstance(name, str) or not name.isidentifier():
                raise item.error("case names must be identifiers (e.g. C1)")
            item.check_keys(("leader_velocity", "description"), required=("leader_velocity",))
            lv = item["leader_velocity"]
            lv.check_keys(("x_m_s", "y_m_s"), required=("x_m_s", "y_m_s"))
            exprs = []
            for key in ("x_m_s", "y_m_s"):
                enode = lv[key]
                try:
                    expr = compile_expression(enode.value)
                    expr(t=0.0)
                except ValueError as exc:
                    raise enode.error(str(exc)) from None
                exprs.append(expr)
            desc = item.get("description")
            cases[name] = CaseSpec(name, exprs[0], exprs[1], desc.as_str() if desc else "")
        return cases

    def _read_uncertainty(self, node: Node) -> None:
        node.check_keys(("amplitude_m_s", "robots", "distribution"), required=("amplitude_m_s",))
        self.uncertainty_amplitude_m_s = node["amplitude_m_s"].as_float(min=0)
        if (d := node.get("distribution")) is not None:
            d.as_str(("uniform",))
        rob = node.get("robots")
        if rob is None:
            self.uncertainty_robots = tuple(self.robots)
            return
        names = []
        for item in rob:
            r = item.as_str()
            if r not in self.robots:
                raise item.error(f"'{r}' is not a robot of the file ({', '.join(self.robots)})")
            names.append(r)
        self.uncertainty_robots = tuple(names)

    def _read_paper(self, node: Node) -> None:
        tables = [k for k in node.keys() if k != "compare"]
        node.check_keys(set(tables) | {"compare"})
        for tname in tables:
            tnode = node[tname]
            table: dict[str, dict[str, dict[str, float]]] = {}
            for case, cnode in tnode.items():
                if case not in self.cases:
                    raise cnode.error(f"unknown case '{case}' ({', '.join(self.cases)})")
                cnode.check_keys(CONTROLLERS)
                table[case] = {}
                for ctrl, vnode in cnode.items():
                    vnode.check_keys(INDICES)
                    table[case][ctrl] = {k: v.as_float(min=0) for k, v in vnode.items()}
            self.paper[str(tname)] = table
        comp = node.get("compare")
        if comp is not None:
            self.paper_compare = comp.as_str(set(self.paper))
        elif self.paper and self.paper_compare not in self.paper:
            self.paper_compare = next(iter(self.paper))

    # runs and world ----------------------------------------------------------------------
    def runs(self) -> list[RunSpec]:
        return [RunSpec(case, ctrl) for case in self.cases for ctrl in self.controllers]

    def _uncertainty(self, robot: str, seed: int) -> Any:
        """δ = amplitude·rand(), rand ∈ [−1, 1] uniform per axis per step, own stream per robot."""
        amp = self.uncertainty_amplitude_m_s
        child = np.random.default_rng([seed, zlib.crc32(robot.encode())])

        def draw() -> tuple[float, float]:
            d = child.uniform(-1.0, 1.0, 2) * amp
            return float(d[0]), float(d[1])

        return draw

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        world = World()
        # One draw from the run's generator seeds every robot's child stream (keyed by name),
        # so δ does not depend on the order in which robots are built or stepped.
        seed = int(rng.integers(0, 2**63 - 1))
        for name, spec in self.robots.items():
            dist = None
            if self.uncertainty_amplitude_m_s > 0 and name in self.uncertainty_robots:
                dist = self._uncertainty(name, seed)
            plant = DiffDrive.from_head_point(self.geometry[name], spec.initial["x_m"],
                                              spec.initial["y_m"],
                                              spec.initial.get("theta_rad", 0.0),
                                              disturbance=dist)
            world.add(name, plant)
        return world

    def initial_pose(self, robot: str) -> tuple[float, float, float]:
        """The centre pose behind the experiment file's initial head point."""
        spec = self.robots[robot]
        plant = DiffDrive.from_head_point(self.geometry[robot], spec.initial["x_m"],
                                          spec.initial["y_m"], spec.initial.get("theta_rad", 0.0))
        return plant.x_m, plant.y_m, plant.theta_rad

    # agents ------------------------------------------------------------------------------
    def agents(self, run: RunSpec) -> list[AgentLogic]:
        topo = self.topology
        assert topo is not None
        case = self.cases[run.case]
        params = self.controllers[run.controller]
        out: list[AgentLogic] = [LeaderAgent(topo.leader, case, self.geometry[topo.leader],
                                             self.options)]
        for f in topo.followers:
            out.append(FollowerAgent(f, topo, self.offsets, run.controller, params,
                                     self.geometry[f], self.options, self.coupling,
                                     self.period_s))
        return out

    def state_from_reading(self, robot: str, reading: Mapping[str, float],
                           previous: Mapping[str, float] | None, dt_s: float) -> dict[str, float]:
        state = super().state_from_reading(robot, reading, previous, dt_s)
        geom = self.geometry.get(robot)
        if geom is None or not all(k in state for k in ("x_m", "y_m", "theta_rad")):
            return state
        xh, yh = head_point_m(state["x_m"], state["y_m"], state["theta_rad"],
                              geom.head_offset_m)
        state["xh_m"], state["yh_m"] = xh, yh
        prev_h = None
        if previous is not None:
            if "xh_m" in previous and "yh_m" in previous:
                prev_h = (previous["xh_m"], previous["yh_m"])
            elif all(k in previous for k in ("x_m", "y_m", "theta_rad")):
                prev_h = head_point_m(previous["x_m"], previous["y_m"], previous["theta_rad"],
                                      geom.head_offset_m)
        if prev_h is None or dt_s <= 0:
            state["vxh_m_s"], state["vyh_m_s"] = 0.0, 0.0
        else:
            state["vxh_m_s"] = (xh - prev_h[0]) / dt_s
            state["vyh_m_s"] = (yh - prev_h[1]) / dt_s
        return state

    # metrics -----------------------------------------------------------------------------
    def _errors(self, data: RunData) -> tuple[np.ndarray, np.ndarray]:
        """Time [s] and formation errors (ticks, followers, 2) from the recorded head points."""
        topo = self.topology
        assert topo is not None
        names = topo.followers + (topo.leader,)
        tables = {}
        for n in names:
            if n not in data.states:
                raise ValueError(f"run {data.spec.label}: no recorded states for robot {n}")
            tables[n] = data.states[n]
        key = "tick" if all("tick" in tables[n] for n in names) else None
        if key is not None:
            common = tables[names[0]][key]
            for n in names[1:]:
                common = np.intersect1d(common, tables[n][key])
        else:
            common = np.arange(min(len(tables[n]["t"]) for n in names))
        heads = {}
        t = None
        for n in names:
            tab = tables[n]
            rows = (np.searchsorted(tab[key], common) if key is not None
                    else common.astype(int))
            if "xh_m" in tab and "yh_m" in tab:
                xy = np.stack([tab["xh_m"][rows], tab["yh_m"][rows]], axis=-1)
            else:
                lh = self.geometry[n].head_offset_m
                th = tab["theta_rad"][rows]
                xy = np.stack([tab["x_m"][rows] + lh * np.cos(th),
                               tab["y_m"][rows] + lh * np.sin(th)], axis=-1)
            heads[n] = xy
            if t is None:
                t = tab["t"][rows]
        assert t is not None
        Z = np.stack([heads[f] for f in topo.followers], axis=1)
        P = np.array([self.offsets[f] for f in topo.followers])
        E = formation_errors_m(Z, P, topo.A_ff, topo.b, heads[topo.leader],
                               np.array(self.offsets[topo.leader]))
        return np.asarray(t, dtype=float), E

    def _integrate(self, y: np.ndarray, t: np.ndarray) -> float:
        if len(t) < 2:
            return 0.0
        if self.integration == "trapezoid":
            return float(np.trapezoid(y, t))
        return float(np.sum(y[:-1] * np.diff(t)))   # left rectangle at the period

    def metrics(self, data: RunData) -> dict[str, float]:
        t, E = self._errors(data)
        sq = np.sum(E**2, axis=(1, 2))
        ab = np.sum(np.abs(E), axis=(1, 2))
        rms = np.sqrt(np.mean(E**2, axis=(1, 2)))
        final = t >= (t[-1] - self.converge_window_s + 1e-9)
        out = {"ITSE": self._integrate(t * sq, t), "ITAE": self._integrate(t * ab, t),
               "e_rms_initial_m": float(rms[0]), "e_rms_final_m": float(np.mean(rms[final])),
               "e_max_final_m": float(np.max(np.abs(E[final])))}
        sat = []
        for f in self.topology.followers if self.topology else ():
            cmd = data.commands.get(f, {})
            if "saturated" in cmd:
                sat.append(np.asarray(cmd["saturated"], dtype=float))
        if sat:
            out["saturated_fraction"] = float(np.mean(np.concatenate(sat)))
        return out

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        table = self.paper.get(self.paper_compare, {})
        return dict(table.get(run.case, {}).get(run.controller, {}))

    def checks(self, results: list[RunResult]) -> list[Check]:
        by = {(r.spec.case, r.spec.controller): r for r in results}
        checks: list[Check] = []
        for case in self.cases:
            for idx in INDICES:
                vals = {c: by[(case, c)].metrics.get(idx) for c in CONTROLLERS
                        if (case, c) in by}
                name = f"{case}: {idx} ANFFC < NFC < CA"
                if len(vals) < 3 or any(v is None for v in vals.values()):
                    checks.append(Check(name, False, "not every controller was run"))
                    continue
                v = {c: float(x) for c, x in vals.items() if x is not None}
                ok = v["ANFFC"] < v["NFC"] < v["CA"]
                detail = (f"ours CA {v['CA']:.3g}, NFC {v['NFC']:.3g}, ANFFC {v['ANFFC']:.3g} "
                          f"(NFC/CA {v['NFC'] / v['CA']:.3g}, ANFFC/CA {v['ANFFC'] / v['CA']:.3g})")
                paper = self.paper.get(self.paper_compare, {}).get(case, {})
                if all(c in paper and idx in paper[c] for c in CONTROLLERS):
                    p = {c: paper[c][idx] for c in CONTROLLERS}
                    detail += (f"; paper {self.paper_compare} CA {p['CA']:g}, NFC {p['NFC']:g}, "
                               f"ANFFC {p['ANFFC']:g} (NFC/CA {p['NFC'] / p['CA']:.3g}, "
                               f"ANFFC/CA {p['ANFFC'] / p['CA']:.3g})")
                checks.append(Check(name, ok, detail))
            r = by.get((case, "ANFFC"))
            name = f"{case}: ANFFC formation error converges"
            if r is None:
                checks.append(Check(name, False, "ANFFC was not run"))
                continue
            e0 = r.metrics.get("e_rms_initial_m", math.nan)
            ef = r.metrics.get("e_rms_final_m", math.nan)
            ok = bool(e0 > 0 and ef < self.converge_ratio * e0)
            checks.append(Check(name, ok, f"RMS error {e0:.3g} m at start, {ef:.3g} m over the "
                                          f"last {self.converge_window_s:g} s (must be < "
                                          f"{self.converge_ratio:g} × start)"))
        return checks

    # plots -------------------------------------------------------------------------------
    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        topo = self.topology
        assert topo is not None
        folder.mkdir(parents=True, exist_ok=True)
        paths: list[Path] = []
        by_case: dict[str, list[RunData]] = {}
        for d in data:
            by_case.setdefault(d.spec.case, []).append(d)
        colors = {f: c for f, c in zip(topo.followers + (topo.leader,),
                                       ("tab:blue", "tab:orange", "tab:green", "k",
                                        "tab:purple", "tab:brown", "tab:pink"), strict=False)}
        ctrl_style = {"CA": "tab:red", "NFC": "tab:olive", "ANFFC": "tab:blue"}
        for case, runs in by_case.items():
            runs = sorted(runs, key=lambda d: CONTROLLERS.index(d.spec.controller)
                          if d.spec.controller in CONTROLLERS else 99)
            # Fig. 5/6 style: per controller, trajectories + x error + y error.
            fig, axes = plt.subplots(len(runs), 3, figsize=(13, 3.6 * len(runs)), squeeze=False)
            errs = {}
            for row, d in enumerate(runs):
                t, E = self._errors(d)
                errs[d.spec.controller] = (t, E)
                ax = axes[row][0]
                for n in topo.followers + (topo.leader,):
                    tab = d.states[n]
                    xh = tab["xh_m"] if "xh_m" in tab else tab["x_m"]
                    yh = tab["yh_m"] if "yh_m" in tab else tab["y_m"]
                    ax.plot(xh, yh, color=colors.get(n), lw=1.2,
                            ls="--" if n == topo.leader else "-", label=n)
                    ax.plot(xh[0], yh[0], "o", color=colors.get(n), ms=4)
                for ts in self.snapshots_s:
                    k = int(np.argmin(np.abs(d.states[topo.leader]["t"] - ts)))
                    pts = []
                    for n in topo.followers + (topo.leader,):
                        tab = d.states[n]
                        if k < len(tab["t"]):
                            pts.append((tab.get("xh_m", tab["x_m"])[k],
                                        tab.get("yh_m", tab["y_m"])[k]))
                    if len(pts) >= 3:
                        poly = np.array(pts + [pts[0]])
                        ax.plot(poly[:, 0], poly[:, 1], color="0.6", lw=0.8)
                ax.set_title(f"{case} {d.spec.controller}: trajectories")
                ax.set_xlabel("X-axis (m)")
                ax.set_ylabel("Y-axis (m)")
                ax.axis("equal")
                ax.legend(fontsize=7)
                for col, axis_name in ((1, "X"), (2, "Y")):
                    ax = axes[row][col]
                    for i, f in enumerate(topo.followers):
                        ax.plot(t, E[:, i, col - 1], color=colors.get(f), label=f)
                    ax.axhline(0, color="0.7", lw=0.6)
                    ax.set_ylim(-0.6, 0.6)
                    ax.set_xlabel("time (s)")
                    ax.set_ylabel(f"{axis_name}-axis error (m)")
                    ax.legend(fontsize=7)
            fig.tight_layout()
            p = folder / f"p1_{case}_runs.png"
            fig.savefig(p, dpi=90)
            plt.close(fig)
            paths.append(p)
            # comparison: each follower's x/y error under every controller
            nf = len(topo.followers)
            fig, axes = plt.subplots(nf, 2, figsize=(10, 2.6 * nf), squeeze=False, sharex=True)
            for ctrl, (t, E) in errs.items():
                for i in range(nf):
                    for col in (0, 1):
                        axes[i][col].plot(t, E[:, i, col], color=ctrl_style.get(ctrl),
                                          label=ctrl)
            for i, f in enumerate(topo.followers):
                for col, axis_name in ((0, "x"), (1, "y")):
                    ax = axes[i][col]
                    ax.axhline(0, color="0.7", lw=0.6)
                    ax.set_ylabel(f"{f} e_{axis_name} (m)")
                    ax.legend(fontsize=7)
            for col in (0, 1):
                axes[-1][col].set_xlabel("time (s)")
            fig.suptitle(f"{case}: formation errors, CA vs NFC vs ANFFC")
            fig.tight_layout()
            p = folder / f"p1_{case}_errors.png"
            fig.savefig(p, dpi=90)
            plt.close(fig)
            paths.append(p)
        return paths


# ---------------------------------------------------------------------------------------------
# agents


def _dt(last_t: float | None, t_s: float, nominal_s: float) -> float:
    """The period actually elapsed (nominal on the first tick or if time did not advance)."""
    if last_t is None:
        return nominal_s
    dt = t_s - last_t
    return dt if dt > 0 else nominal_s


def _to_wheels(robot: str, ux: float, uy: float, state: State, geom: DiffDriveGeometry,
               saturation: SaturationKind) -> dict[str, float]:
    theta = float(state.get("theta_rad", 0.0))
    left, right = wheel_speeds_rad_s(ux, uy, theta, geom.wheel_radius_m, geom.half_axle_m,
                                     geom.head_offset_m)
    left, right, sat = saturate_wheels(left, right, geom.max_wheel_rad_s, saturation)
    return {"wheel_left_rad_s": left, "wheel_right_rad_s": right, "ux_m_s": ux, "uy_m_s": uy,
            "saturated": 1.0 if sat else 0.0}


class LeaderAgent(AgentLogic):
    """The leader: head-point velocity (u_x4(t), u_y4(t)) of its case, no feedback."""

    def __init__(self, robot: str, case: CaseSpec, geometry: DiffDriveGeometry,
                 options: AgentOptions) -> None:
        super().__init__(robot, (robot,))
        self.case, self.geometry, self.options = case, geometry, options

    def velocity_m_s(self, t_s: float) -> tuple[float, float]:
        return self.case.vx(t=t_s), self.case.vy(t=t_s)

    def pre(self, t_s: float, states: Mapping[str, State]) -> dict[str, float] | None:
        ux, uy = self.velocity_m_s(t_s)
        return {"ux_m_s": ux, "uy_m_s": uy}

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        ux, uy = self.velocity_m_s(t_s)
        own = states.get(self.robot, {})
        return _to_wheels(self.robot, ux, uy, own, self.geometry, self.options.saturation)


class FollowerAgent(AgentLogic):
    """A follower under CA, NFC or ANFFC; computes only from delivered states and aux."""

    def __init__(self, robot: str, topo: Topology, offsets: Mapping[str, tuple[float, float]],
                 controller: str, params: Any, geometry: DiffDriveGeometry,
                 options: AgentOptions, coupling: str, period_s: float) -> None:
        self.topo, self.controller, self.params = topo, controller, params
        self.geometry, self.options, self.period_s = geometry, options, period_s
        self.i = topo.index(robot)
        self.b_i = float(topo.b[self.i])
        self.nbrs = topo.neighbours(robot)
        self.a_row = np.array([topo.A_ff[self.i, topo.index(n)] for n in self.nbrs])
        self.offsets = {n: np.asarray(p, dtype=float) for n, p in offsets.items()}
        inputs = (robot,) + self.nbrs + ((topo.leader,) if self.b_i > 0 else ())
        self.coupled = controller == "ANFFC" or (controller == "NFC" and
                                                 getattr(params, "law", "") == "eq21")
        self.coupling = coupling if self.coupled else "none"
        aux_in: tuple[str, ...] = ()
        pinned_here = self.b_i > 0
        if self.coupling == "solve":
            comp = topo.component(robot)
            aux_in = tuple(n for n in comp if n != robot)
            pinned_here = any(topo.b[topo.index(n)] > 0 for n in comp)
        elif self.coupling == "previous":
            aux_in = self.nbrs
        if self.coupled and pinned_here and options.leader_velocity == "broadcast":
            aux_in = aux_in + (topo.leader,)
        super().__init__(robot, inputs, aux_in)
        if controller == "ANFFC":
            self.anffc_state: ANFFCState = ANFFCState.initial(params)
        self.int_state = IntegralState.zero()
        self.last_t: float | None = None
        self.last_u = np.zeros(2)
        self._tick: _Tick | None = None
        self.last_brackets: dict[str, np.ndarray] = {}

    # pieces --------------------------------------------------------------------------------
    @staticmethod
    def _head(state: State) -> np.ndarray:
        return np.array([state["xh_m"], state["yh_m"]], dtype=float)

    def error_m(self, states: Mapping[str, State]) -> np.ndarray:
        own = self._head(states[self.robot])
        nb = [(float(a), self._head(states[n]), self.offsets[n])
              for a, n in zip(self.a_row, self.nbrs, strict=True)]
        lead = self._head(states[self.topo.leader]) if self.b_i > 0 else None
        return formation_error_m(own, self.offsets[self.robot], nb, self.b_i, lead,
                                 self.offsets[self.topo.leader])

    def _measured_leader_velocity(self, states: Mapping[str, State]) -> np.ndarray:
        if self.b_i <= 0:
            return np.zeros(2)
        ls = states[self.topo.leader]
        return np.array([ls.get("vxh_m_s", 0.0), ls.get("vyh_m_s", 0.0)], dtype=float)

    def _broadcast_leader_velocity(self, aux: Mapping[str, Mapping[str, float]]) \
            -> np.ndarray | None:
        if self.options.leader_velocity != "broadcast":
            return None
        msg = aux.get(self.topo.leader)
        if msg is None or "ux_m_s" not in msg:
            return None
        return np.array([msg["ux_m_s"], msg["uy_m_s"]], dtype=float)

    def _local(self, t_s: float, states: Mapping[str, State]) -> _Tick:
        """This tick's error, bracket without the leader term R0 and the next state (cached)."""
        if self._tick is not None and self._tick.t_s == t_s:
            return self._tick
        dt = _dt(self.last_t, t_s, self.period_s)
        e = self.error_m(states)
        c1 = getattr(self.params, "c1", 0.0)
        lead = c1 * self.b_i * self._measured_leader_velocity(states)
        if self.controller == "ANFFC":
            local = anffc_local(self.anffc_state, e, self.b_i, np.zeros(2), self.params, dt)
            tick = _Tick(t_s, dt, e, local.S, local.bracket_m_s, lead, local, None)
        elif self.coupled:
            p: NFCParams = self.params
            integral = integrate_error(self.int_state.integral_m_s, e, dt)
            S = sliding_variable(e, integral, p.c1, p.c2)
            R0 = nfc_output(S, p) - p.c2 * e
            tick = _Tick(t_s, dt, e, S, R0, lead, None, IntegralState(integral))
        else:
            tick = _Tick(t_s, dt, e, e, np.zeros(2), lead, None, None)
        self._tick = tick
        return tick

    # bus phases ------------------------------------------------------------------------------
    def pre(self, t_s: float, states: Mapping[str, State]) -> dict[str, float] | None:
        """Phase 1 of eq. 35: the local bracket (without the leader term) and the last command."""
        if not self.coupled:
            return None
        tk = self._local(t_s, states)
        return {"R0x_m_s": float(tk.R0[0]), "R0y_m_s": float(tk.R0[1]),
                "Lx_m_s": float(tk.lead_meas[0]), "Ly_m_s": float(tk.lead_meas[1]),
                "ux_prev_m_s": float(self.last_u[0]), "uy_prev_m_s": float(self.last_u[1])}

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        diag: dict[str, float] = {}
        next_int: IntegralState | None = None
        next_anffc: ANFFCState | None = None
        if not self.coupled:
            dt = _dt(self.last_t, t_s, self.period_s)
            e = self.error_m(states)
            if self.controller == "CA":
                u = ca_velocity_m_s(e, self.params)
                S = e
            else:
                u, S, next_int = nfc_step(self.int_state, e, self.params, dt,
                                          degree=self.b_i + float(self.a_row.sum()))
        else:
            tk = self._local(t_s, states)
            e, S = tk.e, tk.S
            u = self._solve(tk, aux)
            if tk.local is not None:
                next_anffc = tk.local.next_state
                diag.update({"unfc_x_m_s": float(tk.local.u_nfc_m_s[0]),
                             "unfc_y_m_s": float(tk.local.u_nfc_m_s[1]),
                             "uc_x_m_s": float(tk.local.u_c_m_s[0]),
                             "uc_y_m_s": float(tk.local.u_c_m_s[1])})
            next_int = tk.nfc_state
        self._tick = None
        self.last_t = t_s
        self.last_u = np.asarray(u, dtype=float)
        cmd = _to_wheels(self.robot, float(u[0]), float(u[1]), states[self.robot],
                         self.geometry, self.options.saturation)
        # Conditional integration: a saturated period advances neither ∫e nor the estimates.
        frozen = self.options.anti_windup and cmd["saturated"] > 0
        if not frozen:
            if next_int is not None:
                self.int_state = next_int
            if next_anffc is not None:
                self.anffc_state = next_anffc
        if self.controller == "ANFFC":
            diag.update({"Ehat_x": float(self.anffc_state.E_hat[0]),
                         "Ehat_y": float(self.anffc_state.E_hat[1])})
        diag["adapt_frozen"] = 1.0 if frozen else 0.0
        cmd.update({"ex_m": float(e[0]), "ey_m": float(e[1]), "S_x": float(S[0]),
                    "S_y": float(S[1])})
        cmd.update(diag)
        return cmd

    def _member_bracket(self, name: str, msg: Mapping[str, float] | None,
                        u_bcast: np.ndarray | None) -> np.ndarray | None:
        """R_j = R0_j + c1 b_j u_n of a component member (held if this tick's aux is missing)."""
        if msg is not None and "R0x_m_s" in msg:
            R0 = np.array([msg["R0x_m_s"], msg["R0y_m_s"]], dtype=float)
            b_j = float(self.topo.b[self.topo.index(name)])
            if u_bcast is not None:
                lead = self.params.c1 * b_j * u_bcast
            else:
                lead = np.array([msg["Lx_m_s"], msg["Ly_m_s"]], dtype=float)
            self.last_brackets[name] = R0 + lead
        return self.last_brackets.get(name)

    def _solve(self, tk: _Tick, aux: Mapping[str, Mapping[str, float]]) -> np.ndarray:
        c1 = self.params.c1
        u_bcast = self._broadcast_leader_velocity(aux)
        own_lead = c1 * self.b_i * u_bcast if u_bcast is not None else tk.lead_meas
        own_R = tk.R0 + own_lead
        if self.coupling == "solve":
            comp = self.topo.component(self.robot)
            R: list[np.ndarray] = []
            for n in comp:
                r = own_R if n == self.robot else self._member_bracket(n, aux.get(n), u_bcast)
                if r is None:
                    break
                R.append(r)
            else:
                idx = [self.topo.index(n) for n in comp]
                U = solve_coupled_m_s(self.topo.A_ff[np.ix_(idx, idx)], self.topo.b[idx], c1,
                                      np.array(R))
                return np.asarray(U[comp.index(self.robot)])
        # fully local row of eq. 21 with the neighbours' previous commands
        u_nb = []
        for n in self.nbrs:
            msg = aux.get(n)
            if msg is not None and "ux_prev_m_s" in msg:
                u_nb.append([msg["ux_prev_m_s"], msg["uy_prev_m_s"]])
            else:
                u_nb.append([0.0, 0.0])
        return local_command_m_s(own_R, c1, self.a_row, self.b_i,
                                 np.array(u_nb, dtype=float).reshape(len(self.nbrs), 2))


@dataclass(frozen=True)
class _Tick:
    """A follower's per-tick intermediate results, shared by ``pre`` and ``command``."""

    t_s: float
    dt_s: float
    e: np.ndarray
    S: np.ndarray
    R0: np.ndarray            # bracket of eq. 21 without the leader term c1 b_i u_n
    lead_meas: np.ndarray     # c1 b_i u_n with the leader velocity measured from its state
    local: ANFFCLocal | None
    nfc_state: IntegralState | None
