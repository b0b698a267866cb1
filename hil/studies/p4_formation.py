"""Paper P4 (thesis §4): fuzzy leader-follower formation of turn-rate-limited vehicles.

Reads the sections ``vehicle, formation, tunings, controllers, cases, only_cases, paper,
checks`` (see experiments/p4_formation_linear.yaml for every key and the choices). Robots: one
leader and followers, model ``vehicle`` (sim device ``vehicle+sim://``); initial states are per
case (``cases.<case>.leader`` / ``followers``), not in ``robots.<name>.initial``.

Agents and the bus:
- the leader follows its case's path — linear: constant velocity (eqs. 33–34); sine:
  L_x = b t + L_x(0), L_y = (a/ω) sin ωt + L_y(0) (eqs. 35–37) — by commanding its vehicle
  the chord velocity to the path point one period ahead (``leader_path_error_max_m``
  reports how far its vehicle strays from the path);
- a follower subscribes to its own state and the leader's. The leader's samples arrive as the
  bus link delivers them (``bus.links.default.update_s: 2.0`` = the thesis' Δt, held in
  between; ``update_std_s`` for the random Δt of Table 20). With ``recompute: on_update`` (the
  thesis: the follower's velocity command is updated once per Δt) the follower recomputes its
  command only when a new leader sample (a new leader tick) arrives and holds it otherwise;
  ``every_tick`` recomputes each period from the held sample. The received leader tick is
  recorded in the command as ``leader_tick`` (diagnostic).
Metrics: final percent errors %e_DR = |e_DR|/|DR_des|·100, %e_CR = |e_CR|/|CR_des|·100 (eqs.
15–16) per follower at the last recorded tick (true states), plus the absolute errors [m].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hil.config import Node
from hil.control.formation_p4 import FormationFIS, Tuning, formation_command, leader_frame_errors
from hil.studies.base import AgentLogic, Check, RobotSpec, RunData, RunResult, RunSpec, State, Study
from sim_backends.base import World
from sim_backends.vehicle import Vehicle

MOTIONS = ("linear", "sine")


@dataclass(frozen=True)
class LeaderMotion:
    kind: str
    x0_m: float
    y0_m: float
    vx_m_s: float = 0.0        # linear
    vy_m_s: float = 0.0
    b_m_s: float = 0.0         # sine
    a_m_s: float = 0.0
    omega_rad_s: float = 0.0

    def velocity_m_s(self, t_s: float) -> tuple[float, float]:
        if self.kind == "linear":
            return self.vx_m_s, self.vy_m_s
        return self.b_m_s, self.a_m_s * math.cos(self.omega_rad_s * t_s)

    def position_m(self, t_s: float) -> tuple[float, float]:
        if self.kind == "linear":
            return self.x0_m + self.vx_m_s * t_s, self.y0_m + self.vy_m_s * t_s
        return (self.x0_m + self.b_m_s * t_s,
                self.y0_m + self.a_m_s / self.omega_rad_s * math.sin(self.omega_rad_s * t_s))


@dataclass(frozen=True)
class CaseSpec:
    name: str
    tuning: str
    leader: LeaderMotion
    followers: Mapping[str, tuple[float, float]]
    follower_velocity_m_s: tuple[float, float]
    controllers: tuple[str, ...]
    description: str = ""


@dataclass(frozen=True)
class Desired:
    dr_des_m: float
    cr_des_m: float


def _pair(node: Node) -> tuple[float, float]:
    a, b = node.as_floats(2)
    return a, b


def _parse_angle(node: Node) -> float:
    """A number or a string such as 'pi/200'."""
    if isinstance(node.value, str):
        text = node.value.replace(" ", "")
        try:
            if text.startswith("pi/"):
                return math.pi / float(text[3:])
            if text.endswith("*pi"):
                return float(text[:-3]) * math.pi
            if text == "pi":
                return math.pi
        except ValueError:
            pass
        raise node.error(f"expected a number or 'pi/N', got '{node.value}'")
    return node.as_float(positive=True)


class P4Formation(Study):
    """Paper P4 formation: a leader and followers under the DR/CR/Velocity FIS."""

    name = "p4_formation"
    sections = ("vehicle", "formation", "tunings", "controllers", "cases", "only_cases", "paper",
                "checks")

    def __init__(self) -> None:
        self.robots: dict[str, RobotSpec] = {}
        self.vehicle: dict[str, float] = {}
        self.leader = "L"
        self.followers: dict[str, Desired] = {}
        self.recompute = "on_update"
        self.guard = True
        self.tunings: dict[str, Tuning] = {}
        self.controllers: dict[str, bool] = {}     # name → elastic
        self.cases: dict[str, CaseSpec] = {}
        self.all_cases: tuple[str, ...] = ()
        self.paper: dict[str, dict[str, float]] = {}
        self.max_pct = 10.0
        self.invariant_pairs: list[tuple[str, str]] = []
        self.invariance_tol_pct = 0.01
        self.period_s = 1.0
        self._fis_cache: dict[tuple[str, str, str], FormationFIS] = {}

    # configure ---------------------------------------------------------------------------
    def configure(self, doc: Node, robots: Mapping[str, RobotSpec]) -> None:
        self.robots = dict(robots)
        self.period_s = doc["period_s"].as_float(positive=True)
        rnode_all = doc["robots"]
        for name, spec in robots.items():
            rnode = rnode_all[name]
            if spec.model != "vehicle":
                raise rnode["model"].error(f"unknown model '{spec.model}' (P4 robots are "
                                           "'vehicle')")
            if spec.initial:
                raise rnode["initial"].error("initial states are given per case "
                                             "(cases.<case>.leader / followers); leave {}")
        self._read_vehicle(doc.get("vehicle"))
        self._read_formation(doc["formation"])
        self._read_tunings(doc["tunings"])
        self._read_controllers(doc["controllers"])
        self._read_cases(doc["cases"])
        self.all_cases = tuple(self.cases)
        only = doc.get("only_cases")
        if only is not None:
            keep = []
            for item in only:
                c = str(item.value)
                if c not in self.cases:
                    raise item.error(f"unknown case '{c}' ({', '.join(self.cases)})")
                keep.append(c)
            self.cases = {c: self.cases[c] for c in keep}
        if (p := doc.get("paper")) is not None:
            self._read_paper(p)
        if (chk := doc.get("checks")) is not None:
            self._read_checks(chk)
        self._check_update_period(doc)

    def _check_update_period(self, doc: Node) -> None:
        bus = doc.get("bus")
        links = bus.get("links") if bus is not None else None
        if links is None:
            return
        for key, lnode in links.items():
            up = lnode.get("update_s") if lnode.is_map() else None
            if up is None or up.as_float(min=0) == 0:
                continue
            ratio = up.as_float() / self.period_s
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise up.error(f"the update time must be a whole number of periods "
                               f"(period_s {self.period_s:g} s)", field=f"bus.links.{key}.update_s")

    def _read_vehicle(self, node: Node | None) -> None:
        self.vehicle = {"r_limit_m": 20.0, "k_m_s_per_deg": 0.05, "min_turn_speed_m_s": 1.0}
        if node is None:
            return
        node.check_keys(tuple(self.vehicle))
        for key, item in node.items():
            self.vehicle[key] = item.as_float(positive=True)

    def _read_formation(self, node: Node) -> None:
        node.check_keys(("leader", "followers", "recompute", "guard"),
                        required=("leader", "followers"))
        lnode = node["leader"]
        self.leader = lnode.as_str()
        if self.leader not in self.robots:
            raise lnode.error(f"'{self.leader}' is not a robot of the file "
                              f"({', '.join(self.robots)})")
        if self.robots[self.leader].role != "leader":
            raise lnode.error(f"robot '{self.leader}' has role "
                              f"'{self.robots[self.leader].role}', expected 'leader'")
        fnode = node["followers"]
        if not fnode.is_map() or len(fnode) == 0:
            raise fnode.error("expected a mapping FOLLOWER: {dr_des_m, cr_des_m}")
        for name, item in fnode.items():
            if name not in self.robots or name == self.leader:
                raise item.error(f"'{name}' is not a follower robot of the file")
            item.check_keys(("dr_des_m", "cr_des_m"), required=("dr_des_m", "cr_des_m"))
            dr = item["dr_des_m"].as_float()
            cr = item["cr_des_m"].as_float()
            if dr == 0:
                raise item["dr_des_m"].error("must be non-zero (percent errors divide by it)")
            if cr == 0:
                raise item["cr_des_m"].error("must be non-zero (percent errors divide by it)")
            self.followers[str(name)] = Desired(dr, cr)
        for name in self.robots:
            if name != self.leader and name not in self.followers:
                raise fnode.error(f"robot '{name}' has no desired DR/CR position",
                                  field=f"{fnode.path}.{name}")
        if (r := node.get("recompute")) is not None:
            self.recompute = r.as_str(("on_update", "every_tick"))
        if (g := node.get("guard")) is not None:
            self.guard = g.as_bool()

    def _read_tunings(self, node: Node) -> None:
        if not node.is_map() or len(node) == 0:
            raise node.error("expected a mapping of tunings (e.g. a: {v_max_m_s: 10, ...})")
        keys = ("v_max_m_s", "v_min_m_s", "dr_range_m", "cr_range_m", "e_dr_range_m",
                "e_cr_range_m", "nz_fraction", "c_m", "c_h", "v_s_fraction",
                "symmetric_velocity_ends", "elastic_nz_fraction", "resolution")
        for name, item in node.items():
            item.check_keys(keys, required=("v_max_m_s",))
            vmax = item["v_max_m_s"].as_float(positive=True)
            kw: dict[str, Any] = {"v_max_m_s": vmax, "v_min_m_s": -vmax}
            if (n := item.get("v_min_m_s")) is not None:
                kw["v_min_m_s"] = n.as_float(max=-1e-9)
            for key in ("dr_range_m", "cr_range_m", "e_dr_range_m", "e_cr_range_m"):
                if (n := item.get(key)) is not None:
                    lo, hi = _pair(n)
                    if not lo < hi:
                        raise n.error("expected [min, max] with min < max")
                    if key.startswith("e_") and not lo < 0 < hi:
                        raise n.error("an error range must contain 0 strictly inside")
                    kw[key] = (lo, hi)
            for key in ("nz_fraction", "c_m", "c_h", "elastic_nz_fraction"):
                if (n := item.get(key)) is not None:
                    kw[key] = n.as_float(positive=True)
            if (n := item.get("v_s_fraction")) is not None:
                kw["v_s_center_m_s"] = n.as_float(positive=True, max=1.0) * vmax
            if (n := item.get("symmetric_velocity_ends")) is not None:
                kw["symmetric_velocity_ends"] = n.as_bool()
            if (n := item.get("resolution")) is not None:
                kw["resolution"] = n.as_int(min=11)
            tun = Tuning(**kw)
            for f, d in self.followers.items():
                try:   # build once to validate the sets (eqs. 17–29)
                    FormationFIS(replace(tun, dr_des_m=d.dr_des_m, cr_des_m=d.cr_des_m))
                except ValueError as exc:
                    raise item.error(f"follower {f}: {exc}") from None
            self.tunings[str(name)] = tun

    def _read_controllers(self, node: Node) -> None:
        if not node.is_map() or len(node) == 0:
            raise node.error("expected a mapping of controllers (e.g. fuzzy: {elastic: false})")
        for name, item in node.items():
            item.check_keys(("elastic",))
            el = item.get("elastic")
            self.controllers[str(name)] = el.as_bool() if el is not None else False

    def _read_cases(self, node: Node) -> None:
        if not node.is_map() or len(node) == 0:
            raise node.error("expected a mapping of cases (e.g. 1a: {...})")
        for cname, item in node.items():
            cname = str(cname)
            item.check_keys(("tuning", "leader", "followers", "follower_velocity_m_s",
                             "controllers", "description"),
                            required=("tuning", "leader", "followers", "follower_velocity_m_s"))
            tnode = item["tuning"]
            tuning = tnode.as_str(set(self.tunings))
            lnode = item["leader"]
            lnode.check_keys(("motion", "x_m", "y_m", "vx_m_s", "vy_m_s", "b_m_s", "a_m_s",
                              "omega_rad_s"), required=("motion", "x_m", "y_m"))
            kind = lnode["motion"].as_str(MOTIONS)
            x0, y0 = lnode["x_m"].as_float(), lnode["y_m"].as_float()
            if kind == "linear":
                lnode.check_keys(("motion", "x_m", "y_m", "vx_m_s", "vy_m_s"),
                                 required=("vx_m_s", "vy_m_s"))
                motion = LeaderMotion(kind, x0, y0, vx_m_s=lnode["vx_m_s"].as_float(),
                                      vy_m_s=lnode["vy_m_s"].as_float())
            else:
                lnode.check_keys(("motion", "x_m", "y_m", "b_m_s", "a_m_s", "omega_rad_s"),
                                 required=("b_m_s", "a_m_s", "omega_rad_s"))
                motion = LeaderMotion(kind, x0, y0, b_m_s=lnode["b_m_s"].as_float(),
                                      a_m_s=lnode["a_m_s"].as_float(),
                                      omega_rad_s=_parse_angle(lnode["omega_rad_s"]))
            vmax = self.tunings[tuning].v_max_m_s
            sp = max(math.hypot(*motion.velocity_m_s(t)) for t in np.linspace(0, 1000, 201))
            if sp > vmax:
                raise lnode.error(f"leader speed {sp:.3g} m/s exceeds the tuning's V_max "
                                  f"{vmax:g} m/s")
            fnode = item["followers"]
            fnode.check_keys(tuple(self.followers), required=tuple(self.followers))
            starts = {}
            for f, pn in fnode.items():
                pn.check_keys(("x_m", "y_m"), required=("x_m", "y_m"))
                starts[str(f)] = (pn["x_m"].as_float(), pn["y_m"].as_float())
            fv = _pair(item["follower_velocity_m_s"])
            ctrls = tuple(self.controllers)
            if (cn := item.get("controllers")) is not None:
                ctrls = tuple(c.as_str(set(self.controllers)) for c in cn)
            desc = item.get("description")
            self.cases[cname] = CaseSpec(cname, tuning, motion, starts, fv, ctrls,
                                         desc.as_str() if desc else "")

    def _read_paper(self, node: Node) -> None:
        for cname, cnode in node.items():
            if str(cname) not in self.cases:
                continue   # a case not run in this file (e.g. only_cases)
            cnode.check_keys(tuple(self.followers))
            vals: dict[str, float] = {}
            for f, fn in cnode.items():
                fn.check_keys(("dr_pct", "cr_pct"), required=("dr_pct", "cr_pct"))
                vals[f"{f}_dr_pct"] = fn["dr_pct"].as_float(min=0)
                vals[f"{f}_cr_pct"] = fn["cr_pct"].as_float(min=0)
            self.paper[str(cname)] = vals

    def _read_checks(self, node: Node) -> None:
        node.check_keys(("max_pct", "invariant_pairs", "invariance_tol_pct"))
        if (n := node.get("max_pct")) is not None:
            self.max_pct = n.as_float(positive=True)
        if (n := node.get("invariance_tol_pct")) is not None:
            self.invariance_tol_pct = n.as_float(positive=True)
        if (n := node.get("invariant_pairs")) is not None:
            for pn in n:
                items = [str(x.value) for x in pn]
                if len(items) != 2:
                    raise pn.error("a pair is [CASE, ROTATED_CASE]")
                for c in items:   # pairs of cases not run (only_cases) are skipped
                    if c not in self.all_cases:
                        raise pn.error(f"unknown case '{c}' ({', '.join(self.all_cases)})")
                self.invariant_pairs.append((items[0], items[1]))

    # runs and world ----------------------------------------------------------------------
    def runs(self) -> list[RunSpec]:
        return [RunSpec(c, k) for c, spec in self.cases.items() for k in spec.controllers]

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        case = self.cases[run.case]
        world = World()
        lvx, lvy = case.leader.velocity_m_s(0.0)
        world.add(self.leader, Vehicle(case.leader.x0_m, case.leader.y0_m, lvx, lvy,
                                       **self.vehicle))
        for f, (x, y) in case.followers.items():
            world.add(f, Vehicle(x, y, *case.follower_velocity_m_s, **self.vehicle))
        return world

    def initial_pose(self, robot: str) -> tuple[float, float, float]:
        case = next(iter(self.cases.values()))
        if robot == self.leader:
            vx, vy = case.leader.velocity_m_s(0.0)
            return case.leader.x0_m, case.leader.y0_m, math.atan2(vy, vx)
        x, y = case.followers[robot]
        vx, vy = case.follower_velocity_m_s
        return x, y, math.atan2(vy, vx)

    def fis(self, case: str, controller: str, follower: str) -> FormationFIS:
        key = (case, controller, follower)
        if key not in self._fis_cache:
            d = self.followers[follower]
            tun = replace(self.tunings[self.cases[case].tuning], dr_des_m=d.dr_des_m,
                          cr_des_m=d.cr_des_m, elastic=self.controllers[controller])
            self._fis_cache[key] = FormationFIS(tun)
        return self._fis_cache[key]

    def agents(self, run: RunSpec) -> list[AgentLogic]:
        case = self.cases[run.case]
        out: list[AgentLogic] = [LeaderAgent(self.leader, case.leader, self.period_s)]
        for f in self.followers:
            out.append(FollowerAgent(f, self.leader, self.fis(run.case, run.controller, f),
                                     self.recompute, self.guard))
        return out

    def state_from_reading(self, robot: str, reading: Mapping[str, float],
                           previous: Mapping[str, float] | None, dt_s: float) -> dict[str, float]:
        # the vehicle reports its own velocity; other pose sources get backward differences
        return super().state_from_reading(robot, reading, previous, dt_s)

    # metrics -----------------------------------------------------------------------------
    def final_errors(self, data: RunData) -> dict[str, float]:
        """Final DR/CR errors per follower from the recorded true states (last common tick)."""
        lead = data.states.get(self.leader)
        if lead is None:
            raise ValueError(f"run {data.spec.label}: no recorded states for {self.leader}")
        out: dict[str, float] = {}
        for f, d in self.followers.items():
            tab = data.states.get(f)
            if tab is None:
                raise ValueError(f"run {data.spec.label}: no recorded states for {f}")
            ticks = np.intersect1d(lead["tick"], tab["tick"])
            k = ticks[-1]
            i, j = int(np.searchsorted(lead["tick"], k)), int(np.searchsorted(tab["tick"], k))
            e_dr, e_cr, _, _ = leader_frame_errors(
                (float(tab["x_m"][j]), float(tab["y_m"][j])),
                (float(lead["x_m"][i]), float(lead["y_m"][i])),
                (float(lead["vx_m_s"][i]), float(lead["vy_m_s"][i])), d.dr_des_m, d.cr_des_m,
                float(lead["heading_rad"][i]) if "heading_rad" in lead else 0.0)
            out[f"{f}_e_dr_m"] = e_dr
            out[f"{f}_e_cr_m"] = e_cr
            out[f"{f}_dr_pct"] = abs(e_dr) / abs(d.dr_des_m) * 100.0
            out[f"{f}_cr_pct"] = abs(e_cr) / abs(d.cr_des_m) * 100.0
            out[f"{f}_speed_final_m_s"] = float(np.hypot(tab["vx_m_s"][j], tab["vy_m_s"][j]))
            out[f"{f}_speed_max_m_s"] = float(np.max(np.hypot(tab["vx_m_s"], tab["vy_m_s"])))
        return out

    def metrics(self, data: RunData) -> dict[str, float]:
        out = self.final_errors(data)
        lead = data.states[self.leader]
        case = self.cases.get(data.spec.case)
        if case is not None and len(lead["t"]) > 0:
            # the leader's vehicle tracks the case's path through its own dynamics
            ref = np.array([case.leader.position_m(float(t)) for t in lead["t"]])
            dev = np.hypot(lead["x_m"] - ref[:, 0], lead["y_m"] - ref[:, 1])
            out["leader_path_error_max_m"] = float(np.max(dev))
        for f in self.followers:
            cmd = data.commands.get(f, {})
            if "leader_tick" in cmd and len(cmd["leader_tick"]) > 0:
                lt = np.asarray(cmd["leader_tick"], dtype=float)
                changes = np.flatnonzero(np.diff(lt) != 0)
                out[f"{f}_leader_updates"] = float(len(changes) + 1)
                if len(changes) > 1:
                    out[f"{f}_update_interval_mean_s"] = float(np.mean(np.diff(changes))
                                                               * self.period_s)
            if "guard_scale" in cmd and len(cmd["guard_scale"]) > 0:
                # how often the safety net had to trim the CR part (the Velocity FIS did not)
                out[f"{f}_guard_acted"] = float(np.sum(np.asarray(cmd["guard_scale"]) < 1 - 1e-9))
            if "vx_cmd_m_s" in cmd and len(cmd["vx_cmd_m_s"]) > 0:
                out[f"{f}_cmd_speed_max_m_s"] = float(np.max(np.hypot(cmd["vx_cmd_m_s"],
                                                                      cmd["vy_cmd_m_s"])))
        return out

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        return dict(self.paper.get(run.case, {}))

    def checks(self, results: list[RunResult]) -> list[Check]:
        checks: list[Check] = []
        pct_keys = [f"{f}_{a}_pct" for f in self.followers for a in ("dr", "cr")]
        worst = []
        ok = True
        for r in results:
            vals = [r.metrics.get(k, math.inf) for k in pct_keys]
            m = max(vals)
            worst.append(f"{r.spec.label} {m:.3g}%")
            ok = ok and m < self.max_pct
        checks.append(Check(f"every case < {self.max_pct:g} % on DR and CR (Tables 17/19/21/25)",
                            ok and bool(results), "worst per run: " + ", ".join(worst)))
        by = {(r.spec.case, r.spec.controller): r for r in results}
        for a, b in self.invariant_pairs:
            for ctrl in self.controllers:
                ra, rb = by.get((a, ctrl)), by.get((b, ctrl))
                if ra is None or rb is None:
                    continue
                diff = max(abs(ra.metrics.get(k, math.nan) - rb.metrics.get(k, math.nan))
                           for k in pct_keys)
                checks.append(Check(
                    f"{b} = {a} (rotation/translation invariance, {ctrl})",
                    bool(diff <= self.invariance_tol_pct),
                    f"largest difference of the percent errors {diff:.3g} % points "
                    f"(tolerance {self.invariance_tol_pct:g})"))
        for f in self.followers:
            vmax_ok = True
            detail = []
            for r in results:
                vmax = self.tunings[self.cases[r.spec.case].tuning].v_max_m_s
                s = r.metrics.get(f"{f}_cmd_speed_max_m_s", 0.0)
                detail.append(f"{r.spec.label} {s:.3g}/{vmax:g}")
                vmax_ok = vmax_ok and s <= vmax * (1 + 1e-9)
            checks.append(Check(f"{f}: commanded |V_F| <= V_max", vmax_ok, ", ".join(detail)))
        return checks

    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        paths: list[Path] = []
        for d in data:
            fig, ax = plt.subplots(figsize=(6, 5))
            for name, tab in d.states.items():
                ax.plot(tab["x_m"], tab["y_m"], ls="--" if name == self.leader else "-",
                        label=name)
                ax.plot(tab["x_m"][0], tab["y_m"][0], "o", ms=3)
            ax.set_title(f"P4 case {d.spec.label}")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.axis("equal")
            ax.legend(fontsize=7)
            p = folder / f"p4_{d.spec.label}.png"
            fig.savefig(p, dpi=80)
            plt.close(fig)
            paths.append(p)
        # Figs. 55-58: each follower's DR and CR position in the leader's frame over time
        fig, axes = plt.subplots(2, len(self.followers), figsize=(5 * len(self.followers), 6),
                                 squeeze=False, sharex=True)
        for d in data:
            for j, f in enumerate(self.followers):
                cmd = d.commands.get(f, {})
                if "e_dr_m" not in cmd:
                    continue
                des = self.followers[f]
                axes[0][j].plot(cmd["t"], des.dr_des_m - np.asarray(cmd["e_dr_m"]),
                                label=d.spec.label)
                axes[1][j].plot(cmd["t"], des.cr_des_m - np.asarray(cmd["e_cr_m"]),
                                label=d.spec.label)
        for j, f in enumerate(self.followers):
            axes[0][j].set_ylabel(f"{f} DR (m)")
            axes[1][j].set_ylabel(f"{f} CR (m)")
            axes[1][j].set_xlabel("time (s)")
            axes[0][j].axhline(self.followers[f].dr_des_m, color="0.6", lw=0.8)
            axes[1][j].axhline(self.followers[f].cr_des_m, color="0.6", lw=0.8)
            axes[0][j].legend(fontsize=6)
        fig.tight_layout()
        p = folder / "p4_dr_cr_positions.png"
        fig.savefig(p, dpi=80)
        plt.close(fig)
        paths.append(p)
        return paths


# ---------------------------------------------------------------------------------------------
# agents


class LeaderAgent(AgentLogic):
    """The leader: follows its case's path P(t) (eqs. 33-36).

    It commands the chord velocity (P(t + T) − p)/T from its own position p to where the path
    is one period T later — on the path this is the secant of P, so a held command over the
    period neither lags the sine (as holding Ṗ(t) would, ≈ 10 m over a run) nor drifts.
    """

    def __init__(self, robot: str, motion: LeaderMotion, period_s: float) -> None:
        super().__init__(robot, (robot,))
        self.motion, self.period_s = motion, period_s

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        own = states.get(self.robot)
        nx, ny = self.motion.position_m(t_s + self.period_s)
        if own is None or "x_m" not in own:
            vx, vy = self.motion.velocity_m_s(t_s)
        else:
            vx = (nx - float(own["x_m"])) / self.period_s
            vy = (ny - float(own["y_m"])) / self.period_s
        return {"vx_cmd_m_s": vx, "vy_cmd_m_s": vy}


class FollowerAgent(AgentLogic):
    """A follower: DR/CR/Velocity FIS from its own state and the leader's delivered sample."""

    def __init__(self, robot: str, leader: str, fis: FormationFIS, recompute: str,
                 guard: bool) -> None:
        super().__init__(robot, (robot, leader))
        self.leader, self.fis, self.recompute, self.guard = leader, fis, recompute, guard
        self.last_leader_tick: float | None = None
        self.held: dict[str, float] | None = None

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        own = states[self.robot]
        lead = states.get(self.leader)
        if lead is None:  # nothing delivered yet: keep the current velocity
            return {"vx_cmd_m_s": float(own["vx_m_s"]), "vy_cmd_m_s": float(own["vy_m_s"]),
                    "leader_tick": -1.0, "updated": 0.0}
        tick = float(lead.get("tick", -1))
        fresh = tick != self.last_leader_tick
        if self.held is None or fresh or self.recompute == "every_tick":
            c = formation_command(self.fis, (float(own["x_m"]), float(own["y_m"])),
                                  (float(lead["x_m"]), float(lead["y_m"])),
                                  (float(lead["vx_m_s"]), float(lead["vy_m_s"])),
                                  float(lead.get("heading_rad", 0.0)), guard=self.guard)
            self.held = {"vx_cmd_m_s": c.vx_m_s, "vy_cmd_m_s": c.vy_m_s, "e_dr_m": c.e_dr_m,
                         "e_cr_m": c.e_cr_m, "v_fdr_m_s": c.v_fdr_m_s,
                         "v_fcr_m_s": c.v_fcr_m_s, "v_fcr_lim_m_s": c.v_fcr_limited_m_s,
                         "guard_scale": c.guard_scale}
        self.last_leader_tick = tick
        return dict(self.held, leader_tick=tick, updated=1.0 if fresh else 0.0)
