"""Paper P3: SCARA joint tracking under PD, FLC (eq. 10) and ANFC (adaptive FLC + ANN feed-forward).

Sections: ``reference`` (θ_d = A sin(2π f t) on both joints); ``controllers`` (name → kind
pd | flc | anfc and gains; ``enabled: false`` leaves one out); ``feedforward`` (path of the
trained 4-10-2 network, relative to the YAML); ``cases`` (name → plant parameter overrides);
``paper`` (how the paper scores: ``emax_after_s``; figures only, so no published numbers).
Metrics per run: RMS_joint{1,2}_rad over the whole run and emax_joint{1,2}_rad after
``emax_after_s``; checks: PD > FLC > ANFC on each.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil.config import Node
from hil.control.feedforward import FeedForwardNet
from hil.control.scara import (
    AdaptiveGain,
    FlcGains,
    PdGains,
    SineReference,
    anfc_init,
    anfc_step,
    errors,
    flc_step,
    pd_step,
)
from hil.studies.base import AgentLogic, Check, RobotSpec, RunData, RunResult, RunSpec, State, Study
from sim_backends.base import World
from sim_backends.scara import ScaraParams, ScaraPlant

KINDS = ("pd", "flc", "anfc")
METRICS = ("RMS_joint1_rad", "RMS_joint2_rad", "emax_joint1_rad", "emax_joint2_rad")


@dataclass(frozen=True)
class ControllerSpec:
    name: str
    kind: str
    pd: PdGains | None = None
    flc: FlcGains | None = None
    adapt: AdaptiveGain | None = None


class ScaraAgent(AgentLogic):
    """The arm's agent: θ_d(t), the measured joint state → joint torques (+ diagnostics)."""

    def __init__(self, robot: str, ctrl: ControllerSpec, ref: SineReference,
                 ff: FeedForwardNet | None) -> None:
        super().__init__(robot, (robot,))
        self.ctrl, self.ref, self.ff = ctrl, ref, ff
        self.anfc = anfc_init(ctrl.flc) if ctrl.kind == "anfc" and ctrl.flc else None
        self.t_prev: float | None = None
        self.last_state: State | None = None

    def command(self, t_s: float, states: Mapping[str, State],
                aux: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
        s = states.get(self.robot, self.last_state)
        if s is None:  # wall-clock run: the first state has not arrived yet — no torque
            return {"tau1_nm": 0.0, "tau2_nm": 0.0}
        self.last_state = s  # a late state (wall clock) is replaced by the last one delivered
        q = np.array([s["q1_rad"], s["q2_rad"]])
        dq = np.array([s["dq1_rad_s"], s["dq2_rad_s"]])
        qd, dqd, _ = self.ref.at(t_s)
        e, de = errors(q, dq, qd, dqd)
        dt = 0.0 if self.t_prev is None else max(0.0, t_s - self.t_prev)
        self.t_prev = t_s
        out: dict[str, float] = {}
        c = self.ctrl
        if c.kind == "pd":
            assert c.pd is not None
            tau = pd_step(e, de, c.pd)
        elif c.kind == "flc":
            assert c.flc is not None
            tau = flc_step(e, de, c.flc)
        else:
            assert c.flc is not None and c.adapt is not None and self.anfc is not None
            # on-line the network is fed the desired trajectory (θ_d, θ̇_d), as in the paper
            x = np.array([qd[0], dqd[0], qd[1], dqd[1]])
            ff = self.ff(x) if self.ff is not None else np.zeros(2)
            k_used = self.anfc.k
            tau, u_fb, self.anfc = anfc_step(e, de, ff, self.anfc, c.flc, c.adapt, dt)
            out.update(tau_ff1_nm=float(ff[0]), tau_ff2_nm=float(ff[1]),
                       tau_fb1_nm=float(u_fb[0]), tau_fb2_nm=float(u_fb[1]),
                       k1_nm=float(k_used[0]), k2_nm=float(k_used[1]))
        out = {"tau1_nm": float(tau[0]), "tau2_nm": float(tau[1]),
               "q1_ref_rad": float(qd[0]), "q2_ref_rad": float(qd[1]),
               "e1_rad": float(e[0]), "e2_rad": float(e[1]), **out}
        return out


def _pair(node: Node, key: str) -> tuple[float, float]:
    """A per-joint value: one number for both joints or a list of two."""
    n = node[key]
    if n.is_list():
        a, b = n.as_floats(2)
        return a, b
    v = n.as_float()
    return v, v


class P3Scara(Study):
    name = "p3_scara"
    sections = ("reference", "controllers", "feedforward", "cases", "paper")

    def __init__(self) -> None:
        self.ref = SineReference()
        self.controllers: list[ControllerSpec] = []
        self.cases: dict[str, dict[str, float]] = {}
        self.robot = "arm"
        self.initial: dict[str, float] = {}
        self.ff: FeedForwardNet | None = None
        self.ff_path: Path | None = None
        self.emax_after_s = 2.0

    # configuration ------------------------------------------------------------------------
    def configure(self, doc: Node, robots: Mapping[str, RobotSpec]) -> None:
        if len(robots) != 1:
            raise doc["robots"].error("P3 drives exactly one arm") if "robots" in doc else \
                doc.error("P3 needs robots: {arm: {role: arm, model: scara}}")
        (name, spec), = robots.items()
        rnode = doc["robots"][name]
        if spec.model != "scara":
            raise rnode["model"].error(f"P3 needs model 'scara', got '{spec.model}'")
        self.robot = name
        init = dict(spec.initial)
        bad = sorted(set(init) - {"q1_rad", "q2_rad", "dq1_rad_s", "dq2_rad_s"})
        if bad:
            raise rnode["initial"].error(f"unknown initial quantity '{bad[0]}' (q1_rad, q2_rad, "
                                         "dq1_rad_s, dq2_rad_s)")
        self.initial = {k: float(v) for k, v in init.items()}

        ref = doc["reference"]
        ref.check_keys({"amplitude_deg", "frequency_hz", "offset_deg"})
        amp, freq, off = (ref.get(k, d) for k, d in (("amplitude_deg", 50.0),
                                                      ("frequency_hz", 0.056),
                                                      ("offset_deg", 0.0)))
        assert amp is not None and freq is not None and off is not None
        self.ref = SineReference(amplitude_rad=math.radians(amp.as_float(min=0, max=135)),
                                 frequency_hz=freq.as_float(positive=True),
                                 offset_rad=math.radians(off.as_float(min=-135, max=135)))

        ctrls = doc["controllers"]
        self.controllers = []
        for cname, c in ctrls.items():
            kind = c["kind"].as_str(set(KINDS))
            allowed = {"pd": {"kind", "kp", "kd"}, "flc": {"kind", "k", "a1", "a2"},
                       "anfc": {"kind", "k", "a1", "a2", "gamma", "lambda", "k_min", "k_max"}}
            c.check_keys(allowed[kind] | {"enabled"}, required=allowed[kind])
            enabled = c.get("enabled", True)
            if enabled is not None and not enabled.as_bool():
                continue  # a sibling file can run a subset (e.g. PD only, to train the ANN)
            if kind == "pd":
                self.controllers.append(ControllerSpec(str(cname), kind,
                                                       pd=PdGains(_pair(c, "kp"), _pair(c, "kd"))))
                continue
            flc = FlcGains(_pair(c, "k"), _pair(c, "a1"), _pair(c, "a2"))
            adapt = None
            if kind == "anfc":
                adapt = AdaptiveGain(_pair(c, "gamma"), _pair(c, "lambda"), _pair(c, "k_min"),
                                     _pair(c, "k_max"))
                if any(lo > k or k > hi for lo, k, hi in zip(adapt.k_min, flc.k, adapt.k_max,
                                                              strict=True)):
                    raise c["k"].error("k must lie within [k_min, k_max]")
            self.controllers.append(ControllerSpec(str(cname), kind, flc=flc, adapt=adapt))
        if not self.controllers:
            raise ctrls.error("no controllers")

        self.ff = None
        if any(c.kind == "anfc" for c in self.controllers):
            ffn = doc["feedforward"]
            ffn.check_keys({"path"}, required={"path"})
            path = Path(ffn["path"].as_str())
            if not path.is_absolute():  # relative to the file that names it (extends-safe)
                path = Path(ffn["path"].file).parent / path
            self.ff_path = path
            if not path.is_file():
                raise ffn["path"].error(f"no feed-forward file '{path}': make one with "
                                        "`hil train-feedforward PD_RUN_DIR -o FILE`")
            try:
                self.ff = FeedForwardNet.load(path)
            except (OSError, ValueError) as exc:
                raise ffn["path"].error(f"cannot load '{path}': {exc}") from None

        self.cases = {}
        cases = doc.get("cases", {"paper": {}})
        assert cases is not None
        for case_name, case in cases.items():
            overrides: dict[str, float] = {}
            if case.value:
                case.check_keys({"plant"})
                plant = case.get("plant", {})
                assert plant is not None
                for key, v in plant.items():
                    if key not in ScaraParams.__dataclass_fields__:
                        raise v.error(f"unknown SCARA parameter "
                                      f"(known: {', '.join(ScaraParams.__dataclass_fields__)})")
                    overrides[str(key)] = v.as_float()
            self.cases[str(case_name)] = overrides

        paper = doc.get("paper", {})
        assert paper is not None
        if paper.value:
            paper.check_keys({"emax_after_s", "figures", "claim"})
            if "emax_after_s" in paper:
                self.emax_after_s = paper["emax_after_s"].as_float(min=0)

    # runs ----------------------------------------------------------------------------------
    def runs(self) -> list[RunSpec]:
        return [RunSpec(case, c.name) for case in self.cases for c in self.controllers]

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        world = World()
        params = ScaraParams.from_options(self.cases.get(run.case, {}))
        world.add(self.robot, ScaraPlant(params, **self.initial))
        return world

    def _ctrl(self, name: str) -> ControllerSpec:
        return next(c for c in self.controllers if c.name == name)

    def agents(self, run: RunSpec) -> list[AgentLogic]:
        return [ScaraAgent(self.robot, self._ctrl(run.controller), self.ref, self.ff)]

    def state_from_reading(self, robot: str, reading: Mapping[str, float],
                           previous: Mapping[str, float] | None, dt_s: float) -> dict[str, float]:
        state = {k: float(v) for k, v in reading.items()}
        for j in ("1", "2"):
            if f"dq{j}_rad_s" not in state:  # no tachometer: backward difference
                q = state[f"q{j}_rad"]
                state[f"dq{j}_rad_s"] = 0.0 if previous is None else \
                    (q - previous[f"q{j}_rad"]) / dt_s
        return state

    # scoring -------------------------------------------------------------------------------
    def tracking_errors(self, data: RunData) -> tuple[np.ndarray, np.ndarray]:
        """(t, e) with e of shape (2, N): θ_d − θ per joint at every recorded tick."""
        s = data.states[self.robot]
        t = np.asarray(s["t"], dtype=float)
        qd, _, _ = self.ref.at(t)
        e = qd - np.vstack([s["q1_rad"], s["q2_rad"]])
        return t, e

    def metrics(self, data: RunData) -> dict[str, float]:
        if self.robot not in data.states:
            return {}
        t, e = self.tracking_errors(data)
        late = t >= self.emax_after_s
        out: dict[str, float] = {}
        for j in range(2):
            out[f"RMS_joint{j + 1}_rad"] = float(np.sqrt(np.mean(e[j] ** 2)))
            out[f"emax_joint{j + 1}_rad"] = float(np.max(np.abs(e[j][late]))) if late.any() \
                else math.nan
        return out

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        return {}  # the paper gives bar charts only (Figs. 21-22)

    def checks(self, results: list[RunResult]) -> list[Check]:
        order = [next((c.name for c in self.controllers if c.kind == k), None) for k in KINDS]
        if None in order:
            return []
        checks: list[Check] = []
        for case in self.cases:
            by = {r.spec.controller: r.metrics for r in results if r.spec.case == case}
            if not all(name in by for name in order):
                continue
            for m in METRICS:
                vals = [by[str(name)].get(m, math.nan) for name in order]
                ok = all(a > b for a, b in zip(vals, vals[1:], strict=False))
                detail = " > ".join(f"{n} {v:.4g}" for n, v in zip(order, vals, strict=True))
                checks.append(Check(f"{case}: {m} decreases PD > FLC > ANFC", ok, detail))
        return checks

    # figures -------------------------------------------------------------------------------
    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        folder.mkdir(parents=True, exist_ok=True)
        paths: list[Path] = []
        for case in self.cases:
            runs = [d for d in data if d.spec.case == case and self.robot in d.states]
            if not runs:
                continue
            # Figs. 8, 9, 13: desired (solid) and actual (dashed) per joint and controller
            fig, axs = plt.subplots(len(runs), 2, figsize=(10, 2.6 * len(runs)), squeeze=False)
            for row, d in enumerate(runs):
                s = d.states[self.robot]
                t = s["t"]
                qd, _, _ = self.ref.at(t)
                for j in range(2):
                    ax = axs[row][j]
                    ax.plot(t, np.degrees(qd[j]), "-", label="desired")
                    ax.plot(t, np.degrees(s[f"q{j + 1}_rad"]), "--", label="actual")
                    ax.set_title(f"{d.spec.controller}: joint {j + 1}")
                    ax.set_ylabel("θ [deg]")
                    ax.grid(True, alpha=0.3)
            axs[-1][0].set_xlabel("t [s]")
            axs[-1][1].set_xlabel("t [s]")
            axs[0][0].legend()
            paths.append(self._save(fig, folder / f"p3_{case}_tracking.png"))
            # Figs. 10, 14, 19, 20: errors of the controllers per joint
            fig, axs1 = plt.subplots(1, 2, figsize=(10, 3.2), squeeze=False)
            for d in runs:
                t, e = self.tracking_errors(d)
                for j in range(2):
                    axs1[0][j].plot(t, e[j], label=d.spec.controller)
            for j in range(2):
                axs1[0][j].set_title(f"tracking error, joint {j + 1}")
                axs1[0][j].set_xlabel("t [s]")
                axs1[0][j].set_ylabel("θ_d − θ [rad]")
                axs1[0][j].grid(True, alpha=0.3)
                axs1[0][j].legend()
            paths.append(self._save(fig, folder / f"p3_{case}_errors.png"))
            # Figs. 11, 12, 15-17: torques (total, and the ANFC's fuzzy / feed-forward parts)
            fig, axs = plt.subplots(len(runs), 2, figsize=(10, 2.6 * len(runs)), squeeze=False)
            for row, d in enumerate(runs):
                c = d.commands.get(self.robot, {})
                for j in range(2):
                    ax = axs[row][j]
                    key = f"applied_tau{j + 1}_nm" if f"applied_tau{j + 1}_nm" in c \
                        else f"tau{j + 1}_nm"
                    if key in c:
                        ax.plot(c["t"], c[key], label="total")
                    for part, lab in ((f"tau_fb{j + 1}_nm", "fuzzy"),
                                      (f"tau_ff{j + 1}_nm", "feed-forward")):
                        if part in c:
                            ax.plot(c["t"], c[part], label=lab, alpha=0.8)
                    ax.set_title(f"{d.spec.controller}: torque joint {j + 1}")
                    ax.set_ylabel("τ [N·m]")
                    ax.grid(True, alpha=0.3)
                    ax.legend(fontsize=7)
            paths.append(self._save(fig, folder / f"p3_{case}_torques.png"))
            # Fig. 18: the adapted gains
            gains = [d for d in runs if "k1_nm" in d.commands.get(self.robot, {})]
            if gains:
                fig, ax = plt.subplots(figsize=(6, 3))
                for d in gains:
                    c = d.commands[self.robot]
                    ax.plot(c["t"], c["k1_nm"], label=f"{d.spec.controller} k1")
                    ax.plot(c["t"], c["k2_nm"], label=f"{d.spec.controller} k2")
                ax.set_xlabel("t [s]")
                ax.set_ylabel("k [N·m]")
                ax.set_title("adapted fuzzy gain")
                ax.grid(True, alpha=0.3)
                ax.legend()
                paths.append(self._save(fig, folder / f"p3_{case}_gain.png"))
            # Figs. 21, 22: RMS and e_max bars
            ms = [self.metrics(d) for d in runs]
            fig, axs2 = plt.subplots(1, 2, figsize=(10, 3.2), squeeze=False)
            for col, stem in enumerate(("RMS", "emax")):
                ax = axs2[0][col]
                x = np.arange(len(runs))
                for j in range(2):
                    ax.bar(x + (j - 0.5) * 0.38, [m[f"{stem}_joint{j + 1}_rad"] for m in ms],
                           0.38, label=f"joint {j + 1}")
                ax.set_xticks(x, [d.spec.controller for d in runs])
                ax.set_ylabel(f"{'RMS' if stem == 'RMS' else 'e_max'} [rad]")
                ax.set_title("RMS error" if stem == "RMS"
                             else f"maximum error after {self.emax_after_s:g} s")
                ax.legend()
            paths.append(self._save(fig, folder / f"p3_{case}_bars.png"))
        return paths

    @staticmethod
    def _save(fig: Any, path: Path) -> Path:
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        import matplotlib.pyplot as plt

        plt.close(fig)
        return path
