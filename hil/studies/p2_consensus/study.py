"""Paper P2 as the runner sees it: one linear agent per robot riding on its reference line, one
consensus agent per robot, τ delivered by the bus."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hil.control.consensus_p2 import AgentGains
from hil.errors import ConfigError, HilError
from hil.studies.base import AgentLogic, Check, RunData, RunResult, RunSpec, Setup, Study
from hil.studies.p2_consensus.agents import ERR_KEYS, ConsensusAgent, ControllerSpec
from hil.studies.p2_consensus.analysis import (
    delay_replay,
    disagreement_m,
    isolated_disagreement_m,
    isolated_offsets_m,
)
from hil.studies.p2_consensus.certificate import ModelCertificate, case_certificates
from hil.studies.p2_consensus.config import CaseData, P2Config, P2Robot, References, case_data
from hil.studies.p2_consensus.plots import consensus_plots
from hil.studies.p2_consensus.scoring import (
    aligned_tables,
    certificate_checks,
    consensus_checks,
    consensus_metrics,
    coupling_checks,
)
from sim_backends.base import World
from sim_backends.linear_agent import LinearAgent, MovingReference


def bus_delay_s(setup: Setup) -> float:
    """τ, the default link's delay; every link's delay must be a whole number of periods (the
    runner samples there)."""
    links = [(f"{src}->{dst}", link) for (src, dst), link in setup.links.items()]
    for key, link in links + [("default", setup.default_link)]:
        ratio = link.delay_s / setup.period_s
        if abs(ratio - round(ratio)) > 1e-6:
            # the bus section is the header's: no line reaches a study (see the package doc)
            raise ConfigError(f"the delay {link.delay_s:g} s is not a whole number of periods "
                              f"(period_s {setup.period_s:g} s)",
                              field=f"bus.links.{key}.delay_s")
    return setup.default_link.delay_s


#: A biased run's case label: ``<case>+bias`` (case names are identifiers: no clash).
BIAS_SUFFIX = "+bias"


class BiasedLinearAgent(LinearAgent):
    """A linear agent whose input along B carries a constant per-axis bias b (an actuator
    offset): ẋ = A x + B (u + b) + w. The recorded command stays the controller's u."""

    def __init__(self, *args: Any, bias: tuple[float, float], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.bias = np.asarray(bias, dtype=float).reshape(2)

    def step(self, dt_s: float) -> None:
        Phi, Gam = self._zoh(dt_s)
        for a in range(2):
            drive = self.B * (self.u[a] + self.bias[a]) + self.w[a]
            self.state[a] = Phi @ self.state[a] + Gam @ drive
        self.t_s += dt_s


def moving_reference(refs: References, robot: str, initial_x_m: float) -> MovingReference:
    """``robot``'s reference point: on its line at the start x, moving along +x of the line."""
    line = refs.lines[robot]
    xs = refs.start_x_m(initial_x_m)
    norm = math.hypot(1.0, line.slope)
    return MovingReference(xs, line.y_at(xs), refs.speed_m_s / norm,
                           refs.speed_m_s * line.slope / norm)


class P2Consensus(Study[P2Config]):
    """Paper P2: n linear agents, reference lines, delayed neighbour states from the bus."""

    name = "p2_consensus"
    Config = P2Config
    Robot = P2Robot

    def configure(self, config: P2Config, setup: Setup) -> None:
        super().configure(config, setup)
        self.tau_s = bus_delay_s(setup)
        self.references = {name: moving_reference(config.references, name, spec.initial["x_m"])
                           for name, spec in setup.robots.items()}
        self.cases: dict[str, CaseData] = {
            name: case_data(name, case, config.model, setup.robots)
            for name, case in config.cases.items()}
        self.controllers = {name: ControllerSpec.from_section(name, ctrl)
                            for name, ctrl in config.controllers.items()}

    # runs and world ----------------------------------------------------------------------
    def runs(self) -> list[RunSpec]:
        cases = list(self.cases)
        if self.config.disturbance is not None:
            cases += [c + BIAS_SUFFIX for c in self.cases]
        return [RunSpec(case, ctrl) for case in cases for ctrl in self.controllers]

    def case_of(self, run: RunSpec) -> tuple[CaseData, bool]:
        """The run's case and whether it is the biased one."""
        biased = run.case.endswith(BIAS_SUFFIX)
        return self.cases[run.case.removesuffix(BIAS_SUFFIX)], biased

    def bias(self, robot: str) -> tuple[float, float]:
        d = self.config.disturbance
        b = d.bias.get(robot, [0.0, 0.0]) if d is not None else [0.0, 0.0]
        return float(b[0]), float(b[1])

    def build_world(self, run: RunSpec, rng: np.random.Generator) -> World:
        case, biased = self.case_of(run)
        world = World()
        for name, spec in self.setup.robots.items():
            x2 = (spec.initial.get("ex2_m_s", 0.0), spec.initial.get("ey2_m_s", 0.0))
            args = (case.A_ii[name], case.B[name], self.references[name],
                    spec.initial["x_m"], spec.initial["y_m"], x2)
            world.add(name, BiasedLinearAgent(*args, bias=self.bias(name)) if biased
                      else LinearAgent(*args))
        return world

    def gains(self, run: RunSpec) -> dict[str, AgentGains]:
        """Every robot's gains as the run's controller applies them."""
        case, _ = self.case_of(run)
        ctrl = self.controllers[run.controller]
        return {r: ctrl.gains(case.gains(r)) for r in self.setup.robots}

    def agents(self, run: RunSpec) -> list[AgentLogic]:
        ctrl = self.controllers[run.controller]
        return [ConsensusAgent(r, g, ctrl) for r, g in self.gains(run).items()]

    def state_from_reading(self, robot: str, reading: Mapping[str, float],
                           previous: Mapping[str, float] | None, dt_s: float) -> dict[str, float]:
        state = super().state_from_reading(robot, reading, previous, dt_s)
        missing = [k for pair in ERR_KEYS for k in pair if k not in state]
        if missing:
            raise HilError(f"robot {robot}: the pose source gives no {', '.join(missing)}; P2 "
                           "needs the error state (pose_source truth or device)")
        return state

    # scores and figures ------------------------------------------------------------------
    def metrics(self, data: RunData) -> dict[str, float]:
        names, m = list(self.setup.robots), self.config.metrics
        out = consensus_metrics(data, names, m)
        t, tabs = aligned_tables(data, names)
        E = np.stack([np.stack([tabs[n]["ex_m"], tabs[n]["ey_m"]], axis=-1) for n in names],
                     axis=1)
        out["disagreement_final_m"] = disagreement_m(E, t, m.window_s)
        case, biased = self.case_of(data.spec)
        if biased:
            iso = isolated_offsets_m(case.A_ii, {r: case.gains(r) for r in names},
                                     {r: self.bias(r) for r in names})
            out["disagreement_isolated_m"] = isolated_disagreement_m(iso)
            out["agreement_ratio"] = out["disagreement_final_m"] / out["disagreement_isolated_m"]
        ctrl = self.controllers[data.spec.controller]
        out.update(delay_replay(data, case, ctrl.coupling, ctrl.coupled))
        return out

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        return {}   # the paper gives figures only

    def certificates(self) -> dict[str, dict[str, ModelCertificate]]:
        """Per case: the printed and the reconstructed model's certificate at the paper's τ."""
        ctrl = self.controllers.get("delayed_consensus")
        form = ctrl.coupling if ctrl is not None else "relative"
        return {name: case_certificates(case, self.config.certificate, form,
                                        self.setup.period_s, self.config.metrics.tau_s)
                for name, case in self.cases.items()}

    def checks(self, results: list[RunResult]) -> list[Check]:
        ctrl = "delayed_consensus" if "delayed_consensus" in self.controllers \
            else next(iter(self.controllers))
        m = self.config.metrics
        checks = consensus_checks(results, list(self.cases), ctrl, m,
                                  self.controllers[ctrl].safety_distance_m, m.tau_s,
                                  self.setup.period_s)
        checks += coupling_checks(results, list(self.cases), ctrl, m, BIAS_SUFFIX)
        checks += certificate_checks(self.certificates(), m.tau_s,
                                     self.config.certificate.max_delay_s)
        return checks

    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        ds = {name: c.safety_distance_m for name, c in self.controllers.items()}
        return consensus_plots(data, folder, list(self.setup.robots), self.config.references.lines,
                               ds, self.config.plots.snapshots_s)
