"""P5 as the runner sees it: the sections, agents, scoring and plots wired behind ``Study``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from hil.control.containment_p5 import (
    ArmGeometry,
    ContainmentParams,
    ContainmentWeights,
    DynamicParams,
    KinematicParams,
)
from hil.control.expr import TimeExpression, compile_expression
from hil.studies.base import AgentLogic, Check, RunData, RunResult, RunSpec, Setup, Study
from hil.studies.p5_containment.agents import FollowerAgent, VirtualLeaderAgent
from hil.studies.p5_containment.config import (
    P5Config,
    P5Robot,
    desired_positions,
    followers_of,
    leaders_of,
    solve_weights,
)
from hil.studies.p5_containment.plots import containment_plots
from hil.studies.p5_containment.scoring import (
    Tracks,
    containment_checks,
    containment_metrics,
    desired_matrix,
    tracks,
)
from sim_backends.base import World
from sim_backends.mobile_manipulator import (
    ManipulatorGeometry,
    MobileManipulator,
    PlatformLimits,
    VirtualLeader,
)

_DIFF_H_S = 1e-4


class P5Containment(Study[P5Config]):
    """Paper P5: 4 virtual leaders + 8 mobile manipulators, containment with sigm vs sgn."""

    name = "p5_containment"
    Config = P5Config
    Robot = P5Robot

    def configure(self, config: P5Config, setup: Setup) -> None:
        super().configure(config, setup)
        self.leaders, self.followers = leaders_of(setup), followers_of(setup)
        self.positions = desired_positions(config.hull, config.formation)
        self.weights: ContainmentWeights = solve_weights(config.graph, self.positions, setup)
        ref = config.reference
        self.reference: tuple[TimeExpression, ...] = tuple(
            compile_expression(e) for e in (ref.x_m, ref.y_m, ref.z_m))
        self.controllers = {
            name: ContainmentParams(alpha_s=c.alpha_s, beta_m_s2=c.beta_m_s2,
                                    gamma_1_s=c.gamma_1_s, eps=c.eps, kind=c.switch)
            for name, c in config.controllers.items()}
        a = config.arm
        self.arm = ArmGeometry(a.a_m, a.l1_m, a.l2_m, a.l3_m)
        k = config.kinematics
        w, p = k.weights, k.posture_rad
        self.kin = KinematicParams(weights=(w[0], w[1], w[2], w[3], w[4]),
                                   posture_rad=(p[0], p[1], p[2]),
                                   posture_gain_1_s=k.posture_gain_1_s, damping=k.damping)
        d = config.dynamics
        th = d.theta
        self.dyn = DynamicParams(theta=(th[0], th[1], th[2], th[3], th[4], th[5]), k_u=d.k_u,
                                 k_w=d.k_w, eps=d.eps, max_u_m_s=d.max_u_m_s,
                                 max_w_rad_s=d.max_w_rad_s)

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
        st = self.config.start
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
                                self.config.dynamics.max_joint_rate_rad_s)
        for name in self.leaders:
            px, py = self.positions[name]
            world.add(name, VirtualLeader(self.reference_at, (px, py, 0.0)))
        q = self.config.start.posture_rad
        for name in self.followers:
            init = self.setup.robots[name].initial
            x, y, psi = starts[name]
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
        out: list[AgentLogic] = [VirtualLeaderAgent(n) for n in self.leaders]
        params = self.controllers[run.controller]
        for f in self.followers:
            nbrs = w.neighbours(f)
            i = w.names.index(f)
            a_row = tuple(float(w.A[i, w.names.index(n)]) for n in nbrs)
            out.append(FollowerAgent(f, nbrs, a_row, params, self.arm, self.kin, self.dyn,
                                     self.config.kinematics.velocity_reference,
                                     self.setup.period_s))
        return out

    # metrics -----------------------------------------------------------------------------
    def desired_matrix(self) -> np.ndarray:
        """D (followers × leaders) with r_f* = D r_l = −L_ff⁻¹ L_fl r_l (the containment goal)."""
        return desired_matrix(self.weights, self.leaders, self.followers)

    def _tracks(self, data: RunData) -> Tracks:
        return tracks(data, self.leaders, self.followers, self.desired_matrix())

    def metrics(self, data: RunData) -> dict[str, float]:
        return containment_metrics(data, self.leaders, self.followers, self.desired_matrix(),
                                   self.config.metrics,
                                   (self.dyn.max_u_m_s, self.dyn.max_w_rad_s))

    def paper_values(self, run: RunSpec) -> dict[str, float]:
        # Figures only (Figs. 6-13); the Pioneer limits are the paper's numbers.
        return {"max_abs_u_m_s": 1.2, "max_abs_w_rad_s": 5.24}

    def checks(self, results: list[RunResult]) -> list[Check]:
        kinds = {name: p.kind for name, p in self.controllers.items()}
        return containment_checks(results, kinds, self.config.metrics, self.dyn.max_u_m_s,
                                  self.dyn.max_w_rad_s)

    def plots(self, data: list[RunData], folder: Path) -> list[Path]:
        return containment_plots(data, folder, self.leaders, self.followers, self._tracks,
                                 self.config.plots.snapshots_s)
