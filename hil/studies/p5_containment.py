"""Paper P5 (Vizuete et al. 2017): containment-based formation tracking of mobile manipulators.

Reads the sections ``hull, formation, graph, reference, controllers, arm, kinematics,
dynamics, start, metrics, plots`` of an experiment file (experiments/p5_containment.yaml has
every key and the reconstructions). 4 virtual leaders at the corners of a square inscribed in
a circle ride on the reference; 8 followers (Pioneer 3-DX + 3-DOF arm) run the containment law
(eq. 6) on their effectors, the pseudo-inverse kinematic controller and the platform's dynamic
compensation (eq. 15).

Virtual leaders: robots of the file with ``model: virtual`` whose plant
(``sim_backends.mobile_manipulator.VirtualLeader``) is its reference point plus the corner
offset, evaluated exactly at the world's time; their device (``manipulator+sim://`` on that
plant) ignores commands. They are agents too: their agent subscribes to nothing but its own
state and publishes no actuation. Their states cross the bus like everyone's, so a follower
reads leaders and neighbours only through the bus (``state_inputs`` = itself + graph
neighbours). The reference velocity of a leader is the central difference of the reference
expressions (step 1e-4 s).

Follower agent per tick: r_i, v_i = own effector position/velocity, neighbours' from the bus →
u_i (eq. 6, sigm or sgn) → velocity reference v_ref (``integrate``: v_ref += u_i dt, the
double integrator of Cao et al.; ``measured``: v_ref = v_i + u_i dt) → [u_c, ω_c, q̇] =
J# v_ref + null-space posture term → (u_c, ω_c) clamped to the Pioneer limits → eq. 15 with
v̇_c by backward difference → (u_ref, ω_ref) clamped → device.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hil.config import Node
from hil.control.containment_p5 import (
    ArmGeometry,
    ContainmentParams,
    ContainmentWeights,
    DynamicParams,
    KinematicParams,
    clamp_platform,
    containment_accel_m_s2,
    dynamic_compensation,
    kinematic_control,
    solve_containment_weights,
    total_variation,
)
from hil.control.expr import TimeExpression, compile_expression
from hil.studies.base import AgentLogic, Check, RobotSpec, RunData, RunResult, RunSpec, State, Study
from sim_backends.base import World
from sim_backends.mobile_manipulator import (
    ManipulatorGeometry,
    MobileManipulator,
    PlatformLimits,
    VirtualLeader,
)

MODELS = ("virtual", "pioneer3dx_arm")
INITIAL_KEYS = ("x_m", "y_m", "theta_rad", "q1_rad", "q2_rad", "q3_rad")
_DIFF_H_S = 1e-4


@dataclass(frozen=True)
class StartSpec:
    """Random follower starts: uniform in a square around a centre, min separation, posture."""

    centre_m: tuple[float, float] = (4.0, 0.0)
    half_width_m: float = 3.0
    min_separation_m: float = 0.8
    posture_rad: tuple[float, float, float] = (0.0, 0.3, -1.2)


@dataclass(frozen=True)
class MetricSpec:
    last_fraction: float = 0.5
    error_tol_m: float = 0.05
    centroid_tol_m: float = 0.02
    reach_tol_m: float = 0.1
    reach_time_s: float = 40.0
    smooth_ratio: float = 0.5


def _pos(node: Node, field: str) -> float:
    return node[field].as_float(positive=True)


class P5Containment(Study):
    """Paper P5: 4 virtual leaders + 8 mobile manipulators, containment with sigm vs sgn."""

    name = "p5_containment"
    sections = ("hull", "formation", "graph", "reference", "controllers", "arm", "kinematics",
                "dynamics", "start", "metrics", "plots")

    def __init__(self) -> None:
        self.robots: dict[str, RobotSpec] = {}
        self.leaders: tuple[str, ...] = ()
        self.followers: tuple[str, ...] = ()
        self.positions: dict[str, tuple[float, float]] = {}
        self.weights: ContainmentWeights | None = None
        self.reference: tuple[TimeExpression, ...] = ()
        self.controllers: dict[str, ContainmentParams] = {}
        self.arm = ArmGeometry()
        self.kin = KinematicParams()
        self.velocity_reference = "integrate"
        self.dyn = DynamicParams()
        self.max_joint_rate_rad_s = 2.0
        self.start = StartSpec()
        self.metric = MetricSpec()
        self.period_s = 0.1
        self.snapshots_s: tuple[float, ...] = ()

    # configure ---------------------------------------------------------------------------
    def configure(self, doc: Node, robots: Mapping[str, RobotSpec]) -> None:
        self.robots = dict(robots)
        self.period_s = doc["period_s"].as_float(positive=True)
        rnode = doc["robots"]
        leaders: list[str] = []
        followers: list[str] = []
        for name, spec in robots.items():
            node = rnode[name]
            if spec.role not in ("leader", "follower"):
                raise node["role"].error(f"'{spec.role}' is not one of follower, leader")
            want = "virtual" if spec.role == "leader" else "pioneer3dx_arm"
            if spec.model != want:
                raise node["model"].error(f"a {spec.role} has model '{want}' "
                                          f"(models: {', '.join(MODELS)})")
            for key in spec.initial:
                if key not in INITIAL_KEYS or spec.role == "leader":
                    allowed = "none: a virtual leader rides on the reference" \
                        if spec.role == "leader" else ", ".join(INITIAL_KEYS)
                    raise node["initial"].error(f"unknown key '{key}' ({allowed})",
                                                field=f"robots.{name}.initial.{key}")
            (leaders if spec.role == "leader" else followers).append(name)
        if len(leaders) < 3 or not followers:
            raise rnode.error("a containment formation needs >= 3 leaders and >= 1 follower")
        self.leaders, self.followers = tuple(leaders), tuple(followers)
        self._read_formation(doc["hull"], doc["formation"])
        self.weights = self._read_graph(doc["graph"])
        self._read_reference(doc["reference"])
        self._read_controllers(doc["controllers"])
        if (n := doc.get("arm")) is not None:
            n.check_keys(("a_m", "l1_m", "l2_m", "l3_m"), required=("a_m", "l1_m", "l2_m", "l3_m"))
            self.arm = ArmGeometry(n["a_m"].as_float(min=0), _pos(n, "l1_m"), _pos(n, "l2_m"),
                                   _pos(n, "l3_m"))
        if (n := doc.get("kinematics")) is not None:
            self._read_kinematics(n)
        if (n := doc.get("dynamics")) is not None:
            self._read_dynamics(n)
        if (n := doc.get("start")) is not None:
            self._read_start(n)
        if (n := doc.get("metrics")) is not None:
            self._read_metrics(n)
        if (n := doc.get("plots")) is not None:
            n.check_keys(("snapshots_s",))
            if (s := n.get("snapshots_s")) is not None:
                self.snapshots_s = tuple(s.as_floats())

    def _read_formation(self, hull: Node, node: Node) -> None:
        hull.check_keys(("radius_m", "first_corner_deg", "corners"),
                        required=("radius_m", "corners"))
        radius = hull["radius_m"].as_float(positive=True)
        first = hull["first_corner_deg"].as_float() if "first_corner_deg" in hull else 135.0
        corners = [c.as_str() for c in hull["corners"]]
        if sorted(corners) != sorted(self.leaders):
            raise hull["corners"].error(f"list every leader once ({', '.join(self.leaders)})")
        n = len(corners)
        for k, name in enumerate(corners):  # counter-clockwise, equally spaced
            ang = math.radians(first) + 2 * math.pi * k / n
            self.positions[name] = (radius * math.cos(ang), radius * math.sin(ang))
        if not node.is_map():
            raise node.error("expected a mapping FOLLOWER: {x_m, y_m}")
        for name, item in node.items():
            if name not in self.followers:
                raise item.error(f"'{name}' is not a follower ({', '.join(self.followers)})")
            item.check_keys(("x_m", "y_m"), required=("x_m", "y_m"))
            self.positions[str(name)] = (item["x_m"].as_float(), item["y_m"].as_float())
        for name in self.followers:
            if name not in self.positions:
                raise node.error(f"no desired position for follower '{name}'",
                                 field=f"{node.path}.{name}")

    @staticmethod
    def _parse_edge(item: Node) -> tuple[str, str]:
        text = item.as_str()
        for sep in ("->", "-"):
            a, found, b = text.partition(sep)
            if found:
                return a.strip(), b.strip()
        raise item.error("an edge is 'LEADER -> FOLLOWER' or 'FOLLOWER - FOLLOWER'")

    def _read_graph(self, node: Node) -> ContainmentWeights:
        node.check_keys(("edges", "pins", "tolerance_m"), required=("edges", "pins"))
        edges = []
        for item in node["edges"]:
            a, b = self._parse_edge(item)
            if b in self.leaders:
                raise item.error(f"leaders only transmit: no edge into {b}")
            if "->" in item.as_str() and a not in self.leaders:
                raise item.error(f"'{a}' is not a leader: follower links are undirected, "
                                 f"write '{a} - {b}'")
            if "->" not in item.as_str() and (a in self.leaders or b in self.leaders):
                raise item.error("a leader edge is directed: 'LEADER -> FOLLOWER'")
            edges.append((a, b))
        pins_node = node["pins"]
        if not pins_node.is_map() or len(pins_node) == 0:
            raise pins_node.error("pin at least one weight, e.g. {\"L2 -> F3\": 1.0}")
        pins: dict[tuple[str, str], float] = {}
        for key, val in pins_node.items():
            a, _, b = str(key).replace("->", "-").partition("-")
            pins[(a.strip(), b.strip())] = val.as_float(positive=True)
        tol = node["tolerance_m"].as_float(positive=True) if "tolerance_m" in node else 1e-6
        names = self.leaders + self.followers
        try:
            return solve_containment_weights(names, self.leaders, self.positions, edges, pins,
                                             tol_m=tol)
        except ValueError as exc:
            where = pins_node if "pinned" in str(exc) or "pin " in str(exc) else node["edges"]
            raise where.error(str(exc)) from None

    def _read_reference(self, node: Node) -> None:
        node.check_keys(("x_m", "y_m", "z_m"), required=("x_m", "y_m", "z_m"))
        exprs = []
        for key in ("x_m", "y_m", "z_m"):
            try:
                e = compile_expression(node[key].value)
                e(t=0.0)
            except ValueError as exc:
                raise node[key].error(str(exc)) from None
            exprs.append(e)
        self.reference = tuple(exprs)

    def _read_controllers(self, node: Node) -> None:
        if not node.is_map() or len(node) == 0:
            raise node.error("expected a mapping of controllers (e.g. sigm, sgn)")
        keys = ("alpha_s", "beta_m_s2", "gamma_1_s", "eps", "switch")
        for name, item in node.items():
            item.check_keys(keys, required=keys)
            sw = item["switch"].as_str(("sigm", "sgn"))
            self.controllers[str(name)] = ContainmentParams(
                alpha_s=_pos(item, "alpha_s"), beta_m_s2=item["beta_m_s2"].as_float(min=0),
                gamma_1_s=_pos(item, "gamma_1_s"), eps=_pos(item, "eps"),
                kind="sgn" if sw == "sgn" else "sigm")

    def _read_kinematics(self, n: Node) -> None:
        n.check_keys(("weights", "posture_rad", "posture_gain_1_s", "damping",
                      "velocity_reference"))
        kin = self.kin
        if (w := n.get("weights")) is not None:
            vals = w.as_floats(5)
            if any(v <= 0 for v in vals):
                raise w.error("every weight must be > 0")
            kin = replace(kin, weights=(vals[0], vals[1], vals[2], vals[3], vals[4]))
        if (p := n.get("posture_rad")) is not None:
            q = p.as_floats(3)
            kin = replace(kin, posture_rad=(q[0], q[1], q[2]))
        if (g := n.get("posture_gain_1_s")) is not None:
            kin = replace(kin, posture_gain_1_s=g.as_float(min=0))
        if (d := n.get("damping")) is not None:
            kin = replace(kin, damping=d.as_float(min=0))
        if (v := n.get("velocity_reference")) is not None:
            self.velocity_reference = v.as_str(("integrate", "measured"))
        self.kin = kin

    def _read_dynamics(self, n: Node) -> None:
        n.check_keys(("theta", "k_u", "k_w", "eps", "max_u_m_s", "max_w_rad_s",
                      "max_joint_rate_rad_s"))
        dyn = self.dyn
        if (t := n.get("theta")) is not None:
            th = t.as_floats(6)
            if th[0] <= 0 or th[1] <= 0:
                raise t.error("θ1 and θ2 (inertia terms) must be > 0")
            dyn = replace(dyn, theta=(th[0], th[1], th[2], th[3], th[4], th[5]))
        vals: dict[str, float] = {k: _pos(n, k) for k in ("k_u", "k_w", "eps", "max_u_m_s",
                                                          "max_w_rad_s") if k in n}
        dyn = replace(dyn, k_u=vals.get("k_u", dyn.k_u), k_w=vals.get("k_w", dyn.k_w),
                      eps=vals.get("eps", dyn.eps),
                      max_u_m_s=vals.get("max_u_m_s", dyn.max_u_m_s),
                      max_w_rad_s=vals.get("max_w_rad_s", dyn.max_w_rad_s))
        if "max_joint_rate_rad_s" in n:
            self.max_joint_rate_rad_s = _pos(n, "max_joint_rate_rad_s")
        self.dyn = dyn

    def _read_start(self, n: Node) -> None:
        n.check_keys(("centre_m", "half_width_m", "min_separation_m", "posture_rad"))
        st = self.start
        if (c := n.get("centre_m")) is not None:
            xy = c.as_floats(2)
            st = replace(st, centre_m=(xy[0], xy[1]))
        if "half_width_m" in n:
            st = replace(st, half_width_m=_pos(n, "half_width_m"))
        if "min_separation_m" in n:
            st = replace(st, min_separation_m=n["min_separation_m"].as_float(min=0))
        if (p := n.get("posture_rad")) is not None:
            q = p.as_floats(3)
            st = replace(st, posture_rad=(q[0], q[1], q[2]))
        area = (2 * st.half_width_m) ** 2
        if len(self.followers) * st.min_separation_m ** 2 > 0.5 * area:
            raise (n["min_separation_m"] if "min_separation_m" in n else n).error(
                "the start square is too small for this separation")
        self.start = st

    def _read_metrics(self, n: Node) -> None:
        fields = ("last_fraction", "error_tol_m", "centroid_tol_m", "reach_tol_m",
                  "reach_time_s", "smooth_ratio")
        n.check_keys(fields)
        m = self.metric
        for key in fields:
            if key in n:
                m = replace(m, **{key: n[key].as_float(positive=True,
                                                       max=1.0 if key == "last_fraction"
                                                       else None)})
        self.metric = m

    # runs and world ----------------------------------------------------------------------
    def runs(self) -> list[RunSpec]:
        return [RunSpec("circle", c) for c in self.controllers]

    def reference_at(self, t_s: float) -> tuple[list[float], list[float]]:
        """The reference point [m] and its velocity [m/s] (central difference)."""
        h = _DIFF_H_S
        pos = [e(t=t_s) for e in self.reference]
        vel = [(e(t=t_s + h) - e(t=t_s - h)) / (2 * h) for e in self.reference]
        return pos, vel

    def _starts(self, rng: np.random.Generator) -> dict[str, tuple[float, float, float]]:
        st = self.start
        out: dict[str, tuple[float, float, float]] = {}
        placed: list[tuple[float, float]] = []
        for name in self.followers:
            for _ in range(10000):
                x, y = rng.uniform(-st.half_width_m, st.half_width_m, 2) + st.centre_m
                if all(math.hypot(x - a, y - b) >= st.min_separation_m for a, b in placed):
                    break
            psi = float(rng.uniform(-math.pi, math.pi))
            placed.append((float(x), float(y)))
            out[name] = (float(x), float(y), psi)
        return out

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        world = World()
        starts = self._starts(rng)
        geom = ManipulatorGeometry(self.arm.a_m, self.arm.l1_m, self.arm.l2_m, self.arm.l3_m)
        limits = PlatformLimits(self.dyn.max_u_m_s, self.dyn.max_w_rad_s,
                                self.max_joint_rate_rad_s)
        for name in self.leaders:
            px, py = self.positions[name]
            world.add(name, VirtualLeader(self.reference_at, (px, py, 0.0)))
        for name in self.followers:
            init = self.robots[name].initial
            x, y, psi = starts[name]
            q = self.start.posture_rad
            world.add(name, MobileManipulator(
                geom, self.dyn.theta, limits, x_m=init.get("x_m", x), y_m=init.get("y_m", y),
                psi_rad=init.get("theta_rad", psi),
                q_rad=(init.get("q1_rad", q[0]), init.get("q2_rad", q[1]),
                       init.get("q3_rad", q[2]))))
        return world

    def state_from_reading(self, robot: str, reading: Mapping[str, float],
                           previous: Mapping[str, float] | None, dt_s: float) -> dict[str, float]:
        """Pass the plant's effector state; without ``hv*`` (a camera) difference ``h*``."""
        state = dict(reading)
        for key in ("x", "y", "z"):
            p, v = f"h{key}_m", f"hv{key}_m_s"
            if p in state and v not in state:
                state[v] = 0.0 if previous is None or p not in previous \
                    else (state[p] - previous[p]) / dt_s
        return state

    # agents ------------------------------------------------------------------------------
    def agents(self, run: RunSpec) -> list[AgentLogic]:
        w = self.weights
        assert w is not None
        out: list[AgentLogic] = [VirtualLeaderAgent(n) for n in self.leaders]
        params = self.controllers[run.controller]
        for f in self.followers:
            nbrs = w.neighbours(f)
            i = w.names.index(f)
            a_row = tuple(float(w.A[i, w.names.index(n)]) for n in nbrs)
            out.append(FollowerAgent(f, nbrs, a_row, params, self.arm, self.kin, self.dyn,
                                     self.velocity_reference, self.period_s))
        return out

    # metrics -----------------------------------------------------------------------------
    def desired_matrix(self) -> np.ndarray:
        """D (followers × leaders) with r_f* = D r_l = −L_ff⁻¹ L_fl r_l (the containment goal)."""
        w = self.weights
        assert w is not None
        L = w.laplacian
        fi = [w.names.index(n) for n in self.followers]
        li = [w.names.index(n) for n in self.leaders]
        return np.asarray(-np.linalg.solve(L[np.ix_(fi, fi)], L[np.ix_(fi, li)]))

    def _tracks(self, data: RunData) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """t, follower effectors (T, F, 3), leader points (T, Lc, 3), desired (T, F, 3)."""
        def eff(n: str) -> np.ndarray:
            tab = data.states[n]
            return np.stack([tab["hx_m"], tab["hy_m"], tab["hz_m"]], axis=1)

        n_t = min(len(data.states[n]["t"]) for n in self.leaders + self.followers)
        t = np.asarray(data.states[self.followers[0]]["t"][:n_t], dtype=float)
        H = np.stack([eff(n)[:n_t] for n in self.followers], axis=1)
        Lp = np.stack([eff(n)[:n_t] for n in self.leaders], axis=1)
        D = self.desired_matrix()
        return t, H, Lp, np.einsum("fl,tlk->tfk", D, Lp)

    def metrics(self, data: RunData) -> dict[str, float]:
        from scipy.spatial import Delaunay

        t, H, Lp, Hd = self._tracks(data)
        E = H - Hd
        err = np.linalg.norm(E, axis=2)
        last = t >= t[-1] - self.metric.last_fraction * (t[-1] - t[0])
        inside = np.zeros(err.shape, dtype=bool)
        for k in range(len(t)):
            inside[k] = Delaunay(Lp[k, :, :2]).find_simplex(H[k, :, :2]) >= 0
        worst = err.max(axis=1)
        above = np.flatnonzero(worst >= self.metric.reach_tol_m)
        # never settled: the run's end (the check then fails on ``reached``)
        reached = above.size == 0 or above[-1] + 1 < len(t)
        reach = float(t[0]) if above.size == 0 else \
            float(t[above[-1] + 1]) if reached else float(t[-1])
        cen = np.linalg.norm(E.mean(axis=1), axis=1)
        tv_u = tv_w = tv_u_all = tv_w_all = 0.0
        max_u = max_w = 0.0
        n_last = int(last.sum())
        for f in self.followers:
            c = data.commands.get(f, {})
            if "u_m_s" not in c:
                continue
            u = np.asarray(c.get("applied_u_m_s", c["u_m_s"]), dtype=float)
            w = np.asarray(c.get("applied_w_rad_s", c["w_rad_s"]), dtype=float)
            tc = np.asarray(c["t"], dtype=float)
            sel = tc >= t[-1] - self.metric.last_fraction * (t[-1] - t[0])
            tv_u += total_variation(u[sel])
            tv_w += total_variation(w[sel])
            tv_u_all += total_variation(u)
            tv_w_all += total_variation(w)
            max_u, max_w = max(max_u, float(np.abs(u).max())), max(max_w, float(np.abs(w).max()))
        span = max(self.metric.last_fraction * (t[-1] - t[0]), 1e-9)
        nf = len(self.followers)
        return {
            "final_error_max_m": float(err[-1].max()),
            "final_error_mean_m": float(err[-1].mean()),
            "steady_error_max_m": float(err[last].max()) if n_last else math.nan,
            "hull_fraction_last": float(inside[last].mean()) if n_last else math.nan,
            "reach_time_s": reach,
            "reached": 1.0 if reached else 0.0,
            "centroid_error_final_m": float(cen[-1]),
            "centroid_error_steady_max_m": float(cen[last].max()) if n_last else math.nan,
            "tv_u_last_m_s_per_s": tv_u / span / nf,
            "tv_w_last_rad_s_per_s": tv_w / span / nf,
            "tv_u_total_m_s": tv_u_all / nf,
            "tv_w_total_rad_s": tv_w_all / nf,
            "max_abs_u_m_s": max_u,
            "max_abs_w_rad_s": max_w,
        }

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        # Figures only (Figs. 6-13); the Pioneer limits are the paper's numbers.
        return {"max_abs_u_m_s": 1.2, "max_abs_w_rad_s": 5.24}

    def checks(self, results: list[RunResult]) -> list[Check]:
        m = self.metric
        by = {r.spec.controller: r.metrics for r in results}
        kinds = {name: p.kind for name, p in self.controllers.items()}
        out: list[Check] = []
        for name, met in by.items():
            if kinds.get(name) != "sigm":
                continue
            out.append(Check(
                f"{name}: followers reach their places inside the hull quickly",
                met["reached"] > 0 and met["reach_time_s"] <= m.reach_time_s
                and met["hull_fraction_last"] >= 1.0,
                f"all within {m.reach_tol_m:g} m after {met['reach_time_s']:.1f} s "
                f"(≤ {m.reach_time_s:g} s); inside the hull {100 * met['hull_fraction_last']:.1f}"
                " % of the last part"))
            out.append(Check(
                f"{name}: effector errors stay in a small ball",
                met["steady_error_max_m"] < m.error_tol_m,
                f"max error over the last part {met['steady_error_max_m']:.4f} m "
                f"(< {m.error_tol_m:g} m), final {met['final_error_max_m']:.4f} m"))
            out.append(Check(
                f"{name}: centroid error ~0",
                met["centroid_error_steady_max_m"] < m.centroid_tol_m,
                f"{met['centroid_error_steady_max_m']:.4f} m over the last part "
                f"(< {m.centroid_tol_m:g} m)"))
            for other, om in by.items():
                if kinds.get(other) != "sgn":
                    continue
                tv = met["tv_u_last_m_s_per_s"] + met["tv_w_last_rad_s_per_s"]
                tv_o = om["tv_u_last_m_s_per_s"] + om["tv_w_last_rad_s_per_s"]
                out.append(Check(
                    f"{name}: commands smoother than {other} (no chattering)",
                    tv < m.smooth_ratio * tv_o,
                    f"total variation of u, ω per follower per s {tv:.4g} vs {tv_o:.4g} "
                    f"(ratio {tv / tv_o if tv_o > 0 else math.inf:.3g} < {m.smooth_ratio:g})"))
        for name, met in by.items():
            ok = met["max_abs_u_m_s"] <= self.dyn.max_u_m_s + 1e-9 and \
                met["max_abs_w_rad_s"] <= self.dyn.max_w_rad_s + 1e-9
            out.append(Check(f"{name}: commands within the Pioneer 3-DX limits", ok,
                             f"max |u| {met['max_abs_u_m_s']:.3f} m/s (≤ {self.dyn.max_u_m_s:g}),"
                             f" max |ω| {met['max_abs_w_rad_s']:.3f} rad/s "
                             f"(≤ {self.dyn.max_w_rad_s:g})"))
        return out

    # plots -------------------------------------------------------------------------------
    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        folder.mkdir(parents=True, exist_ok=True)
        paths: list[Path] = []
        runs = [d for d in data if all(n in d.states for n in self.leaders + self.followers)]
        if not runs:
            return paths
        cmap = plt.get_cmap("tab10")
        colors = {f: cmap(i % 10) for i, f in enumerate(self.followers)}
        # Fig. 6 style: x-y effector trajectories with the leaders' hull at snapshots
        fig, axes = plt.subplots(1, len(runs), figsize=(6.5 * len(runs), 6), squeeze=False)
        for ax, d in zip(axes[0], runs, strict=True):
            t, H, Lp, _ = self._tracks(d)
            snaps = self.snapshots_s or (t[0], t[len(t) // 2], t[-1])
            for k_f, f in enumerate(self.followers):
                ax.plot(H[:, k_f, 0], H[:, k_f, 1], color=colors[f], lw=1.0, label=f)
            for ts in snaps:
                k = int(np.argmin(np.abs(t - ts)))
                poly = np.vstack([Lp[k, :, :2], Lp[k, :1, :2]])
                ax.plot(poly[:, 0], poly[:, 1], color="0.4", lw=0.8, ls="--")
                ax.plot(H[k, :, 0], H[k, :, 1], "o", ms=3, color="k")
                ax.annotate(f"t={t[k]:.0f}s", Lp[k, 0, :2], fontsize=7, color="0.3")
            ax.plot(Lp[:, 0, 0], Lp[:, 0, 1], color="0.7", lw=0.6)
            ax.set_title(f"{d.spec.label}: effector trajectories, leaders' hull")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.axis("equal")
            ax.legend(fontsize=7, ncol=2)
        fig.tight_layout()
        p = folder / "p5_xy.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
        # Figs. 7-11: z of the effectors, x/y/z errors, centroid error
        for d in runs:
            t, H, Lp, Hd = self._tracks(d)
            E = H - Hd
            fig, axes = plt.subplots(5, 1, figsize=(9, 13), sharex=True)
            for k_f, f in enumerate(self.followers):
                axes[0].plot(t, H[:, k_f, 2], color=colors[f], label=f)
                for ax_i in range(3):
                    axes[ax_i + 1].plot(t, E[:, k_f, ax_i], color=colors[f], label=f)
            axes[0].plot(t, Lp[:, 0, 2], "k--", lw=0.8, label="reference")
            axes[0].set_ylabel("z (m)")
            for ax_i, lab in enumerate(("x", "y", "z")):
                axes[ax_i + 1].set_ylabel(f"{lab} error (m)")
                axes[ax_i + 1].axhline(0, color="0.7", lw=0.6)
            axes[4].plot(t, np.linalg.norm(E.mean(axis=1), axis=1), color="k")
            axes[4].set_ylabel("centroid error (m)")
            axes[4].set_xlabel("time (s)")
            axes[0].legend(fontsize=7, ncol=3)
            fig.suptitle(f"{d.spec.label}: effector height and errors")
            fig.tight_layout()
            p = folder / f"p5_{d.spec.label}_errors.png"
            fig.savefig(p, dpi=90)
            plt.close(fig)
            paths.append(p)
        # Figs. 12-13: linear and rotational velocity commands, per controller
        fig, axes = plt.subplots(2, len(runs), figsize=(6.5 * len(runs), 7), squeeze=False,
                                 sharex=True)
        for col, d in enumerate(runs):
            for f in self.followers:
                c = d.commands.get(f, {})
                if "u_m_s" not in c:
                    continue
                axes[0][col].plot(c["t"], c.get("applied_u_m_s", c["u_m_s"]), color=colors[f],
                                  lw=0.8, label=f)
                axes[1][col].plot(c["t"], c.get("applied_w_rad_s", c["w_rad_s"]),
                                  color=colors[f], lw=0.8)
            axes[0][col].set_title(f"{d.spec.label}: platform commands")
            axes[0][col].set_ylabel("u (m/s)")
            axes[1][col].set_ylabel("ω (rad/s)")
            axes[1][col].set_xlabel("time (s)")
            axes[0][col].legend(fontsize=7, ncol=4)
        fig.tight_layout()
        p = folder / "p5_commands.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
        return paths


# ---------------------------------------------------------------------------------------------
# agents


class VirtualLeaderAgent(AgentLogic):
    """A virtual leader: not actuated; its plant rides on the reference (the world steps it)."""

    def __init__(self, robot: str) -> None:
        super().__init__(robot, (robot,))

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        return {"virtual": 1.0}


def _vec(state: State, prefix: str, suffix: str) -> np.ndarray:
    return np.array([state[f"{prefix}x{suffix}"], state[f"{prefix}y{suffix}"],
                     state[f"{prefix}z{suffix}"]], dtype=float)


class FollowerAgent(AgentLogic):
    """A follower: containment law → kinematic control → dynamic compensation."""

    def __init__(self, robot: str, neighbours: tuple[str, ...], a_row: tuple[float, ...],
                 params: ContainmentParams, arm: ArmGeometry, kin: KinematicParams,
                 dyn: DynamicParams, velocity_reference: str, period_s: float) -> None:
        super().__init__(robot, (robot,) + neighbours)
        self.nbrs, self.a_row = neighbours, np.asarray(a_row, dtype=float)
        self.params, self.arm, self.kin, self.dyn = params, arm, kin, dyn
        self.velocity_reference, self.period_s = velocity_reference, period_s
        self.v_ref: np.ndarray | None = None
        self.vc_prev: np.ndarray | None = None
        self.last_t: float | None = None

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        dt = self.period_s if self.last_t is None or t_s <= self.last_t else t_s - self.last_t
        own = states[self.robot]
        r, v = _vec(own, "h", "_m"), _vec(own, "hv", "_m_s")
        nb = [n for n in self.nbrs if n in states]
        a = self.a_row[[self.nbrs.index(n) for n in nb]]
        acc = containment_accel_m_s2(r, v, [_vec(states[n], "h", "_m") for n in nb],
                                     [_vec(states[n], "hv", "_m_s") for n in nb], a, self.params)
        if self.velocity_reference == "measured" or self.v_ref is None:
            base = v
        else:
            base = self.v_ref
        self.v_ref = base + acc * dt
        q = (own["q1_rad"], own["q2_rad"], own["q3_rad"])
        qd = kinematic_control(own["theta_rad"], q, self.v_ref, self.arm, self.kin)
        vc = np.array(clamp_platform(float(qd[0]), float(qd[1]), self.dyn.max_u_m_s,
                                     self.dyn.max_w_rad_s))
        vdot = np.zeros(2) if self.vc_prev is None else (vc - self.vc_prev) / dt
        self.vc_prev = vc
        ref = dynamic_compensation(vc, vdot, (own["u_m_s"], own["w_rad_s"]), self.dyn)
        self.last_t = t_s
        return {"u_m_s": float(ref[0]), "w_rad_s": float(ref[1]),
                "q1_rate_rad_s": float(qd[2]), "q2_rate_rad_s": float(qd[3]),
                "q3_rate_rad_s": float(qd[4]), "u_c_m_s": float(vc[0]),
                "w_c_rad_s": float(vc[1]), "ax_m_s2": float(acc[0]), "ay_m_s2": float(acc[1]),
                "az_m_s2": float(acc[2]), "vx_ref_m_s": float(self.v_ref[0]),
                "vy_ref_m_s": float(self.v_ref[1]), "vz_ref_m_s": float(self.v_ref[2])}
