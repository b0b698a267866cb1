"""P5's sections: every key of experiments/p5_containment.yaml with its type, unit, range and
default; the rules between keys (robot names, roles, the graph's solvability) as validators.

A validator that must point below its own field (an edge of ``graph.edges``, a key of a
robot's ``initial``) raises ``error_at``: pydantic keeps the location of a ``ValidationError``
raised inside a validator, so the message still lands on the offending value's line.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Annotated, Any, Literal

from pydantic import ValidationInfo, field_validator, model_validator

from hil.control.containment_p5 import ContainmentWeights, edge_key, solve_containment_weights
from hil.control.expr import compile_expression
from hil.schema import Field, Section, error_at
from hil.studies.base import RobotSection, Setup, setup_of

INITIAL_KEYS = ("x_m", "y_m", "theta_rad", "q1_rad", "q2_rad", "q3_rad")
MODELS = ("virtual", "pioneer3dx_arm")


def leaders_of(setup: Setup) -> tuple[str, ...]:
    """The robots with ``role: leader``, in file order."""
    return tuple(n for n, r in setup.robots.items() if r.role == "leader")


def followers_of(setup: Setup) -> tuple[str, ...]:
    """The robots with ``role: follower``, in file order."""
    return tuple(n for n, r in setup.robots.items() if r.role == "follower")


class P5Robot(RobotSection):
    """``robots.<name>``: a virtual leader or a mobile manipulator (Pioneer 3-DX + 3-DOF arm)."""

    role: Literal["leader", "follower"] = Field(
        description="leader: a virtual corner of the hull riding on the reference; follower: "
                    "a mobile manipulator running the containment law")
    model: Literal["virtual", "pioneer3dx_arm"] = Field(
        description="'virtual' for a leader, 'pioneer3dx_arm' for a follower")
    initial: dict[str, float] = Field(
        description="followers: any of x_m, y_m [m], theta_rad, q1_rad, q2_rad, q3_rad [rad] "
                    "overrides the random start; leaders: none (they ride on the reference)")

    @field_validator("model")
    @classmethod
    def _model_of_role(cls, value: str, info: ValidationInfo) -> str:
        role = info.data.get("role")
        want = "virtual" if role == "leader" else "pioneer3dx_arm"
        if role is not None and value != want:
            raise ValueError(f"a {role} has model '{want}' (models: {', '.join(MODELS)})")
        return value

    @field_validator("initial")
    @classmethod
    def _initial_keys(cls, value: dict[str, float], info: ValidationInfo) -> dict[str, float]:
        leader = info.data.get("role") == "leader"
        for key in value:
            if key not in INITIAL_KEYS or leader:
                allowed = "none: a virtual leader rides on the reference" if leader \
                    else ", ".join(INITIAL_KEYS)
                raise error_at((key,), f"unknown key '{key}' ({allowed})", value[key])
        return value


class Hull(Section):
    """``hull``: the leaders' polygon, corners on a circle around the reference point."""

    radius_m: float = Field(gt=0, description="radius of the circle through the corners [m]")
    first_corner_deg: float = Field(135.0, description="angle of the first corner from the x "
                                    "axis, the others follow counter-clockwise [deg]")
    corners: list[str] = Field(description="every leader once, counter-clockwise from the "
                               "first corner, equally spaced")

    @field_validator("corners")
    @classmethod
    def _every_leader(cls, value: list[str], info: ValidationInfo) -> list[str]:
        leaders = leaders_of(setup_of(info))
        if len(leaders) < 3:
            raise ValueError("a containment hull needs >= 3 leaders (robots with role: leader; "
                             f"the file has {len(leaders)})")
        if sorted(value) != sorted(leaders):
            raise ValueError(f"list every leader once ({', '.join(leaders)})")
        return value


class Offset(Section):
    """``formation.<follower>``: a follower's desired place relative to the reference point."""

    x_m: float = Field(description="desired x offset from the reference point [m]")
    y_m: float = Field(description="desired y offset from the reference point [m]")


Switch = Literal["sigm", "sgn", "none"]


class Controller(Section):
    """``controllers.<name>``: one containment law (eq. 6); each gives one run."""

    alpha_s: float = Field(gt=0, description="α, weight of the velocity differences [s]")
    beta_m_s2: float = Field(ge=0, description="β, gain of the switching term [m/s²]")
    gamma_1_s: float = Field(gt=0, description="γ, weight of the position differences inside "
                             "the switching term [1/s]")
    eps: float = Field(gt=0, description="ε of sigm(x) = x/(|x| + ε) (unused by sgn) [m/s]")
    switch: Switch = Field(description="the switching function: 'sigm' (the paper's smooth "
                           "law), 'sgn' (Cao et al.'s, the chattering baseline) or 'none' (the "
                           "switching term removed: the negative control, which must leave "
                           "the small ball)")


class Graph(Section):
    """``graph``: the edge set; weights are computed from the desired positions."""

    edges: list[str] = Field(description="'LEADER -> FOLLOWER' (directed: leaders only "
                             "transmit) or 'FOLLOWER - FOLLOWER' (undirected, one weight)")
    pins: dict[str, Annotated[float, Field(gt=0)]] = Field(
        description="weights fixed beforehand, by edge ('L2 -> F3': 1.0); at least one (the "
                    "system fixes only ratios)")
    tolerance_m: float = Field(1e-6, gt=0, description="largest residual of L·[x_des, y_des] = "
                               "0 accepted for the solved weights [m]")

    @field_validator("edges")
    @classmethod
    def _edges(cls, value: list[str], info: ValidationInfo) -> list[str]:
        setup = setup_of(info)
        leaders = leaders_of(setup)
        for k, text in enumerate(value):
            message = edge_problem(text, leaders, tuple(setup.robots))
            if message:
                raise error_at((k,), message, text)
        return value

    @field_validator("pins")
    @classmethod
    def _pins(cls, value: dict[str, float], info: ValidationInfo) -> dict[str, float]:
        if not value:
            raise ValueError("pin at least one weight, e.g. {\"L2 -> F3\": 1.0}")
        edges = info.data.get("edges")
        if edges is None:
            return value
        leaders = leaders_of(setup_of(info))
        keys = {edge_key(parse_edge(e) or ("", ""), leaders) for e in edges}
        for a, b in pin_edges(value):
            if edge_key((a, b), leaders) not in keys:
                raise ValueError(f"pinned weight {a} -> {b} is not an edge of the graph")
        return value

    def edge_pairs(self) -> list[tuple[str, str]]:
        """(sender, receiver) of every edge (validated: each parses)."""
        return [parse_edge(e) or ("", "") for e in self.edges]


def parse_edge(text: str) -> tuple[str, str] | None:
    """'A -> B' or 'A - B' as (A, B); None if neither."""
    for sep in ("->", "-"):
        a, found, b = text.partition(sep)
        if found:
            return a.strip(), b.strip()
    return None


def edge_problem(text: str, leaders: Sequence[str], robots: Sequence[str]) -> str | None:
    """Why ``text`` is not an edge of a containment graph (None if it is one)."""
    pair = parse_edge(text)
    if pair is None:
        return "an edge is 'LEADER -> FOLLOWER' or 'FOLLOWER - FOLLOWER'"
    a, b = pair
    for n in pair:
        if n not in robots:
            return f"'{n}' is not a robot of the file ({', '.join(robots)})"
    if b in leaders:
        return f"leaders only transmit: no edge into {b}"
    if "->" in text and a not in leaders:
        return f"'{a}' is not a leader: follower links are undirected, write '{a} - {b}'"
    if "->" not in text and (a in leaders or b in leaders):
        return "a leader edge is directed: 'LEADER -> FOLLOWER'"
    return None


def pin_edges(pins: Mapping[str, float]) -> dict[tuple[str, str], float]:
    """The pins by (sender, receiver): 'A -> B' and 'A - B' alike."""
    out: dict[tuple[str, str], float] = {}
    for key, value in pins.items():
        a, _, b = key.replace("->", "-").partition("-")
        out[(a.strip(), b.strip())] = value
    return out


class Reference(Section):
    """``reference``: the point the leaders' square rides on, expressions of t [s]."""

    x_m: str | float = Field(description="x of the reference point, an expression of t such "
                             "as '4*cos(0.08*t)' or a number [m]")
    y_m: str | float = Field(description="y of the reference point, an expression of t [m]")
    z_m: str | float = Field(description="height of the reference point (the effectors'), an "
                             "expression of t [m]")

    @field_validator("x_m", "y_m", "z_m", mode="before")
    @classmethod
    def _expression(cls, value: Any) -> Any:
        compile_expression(value)(t=0.0)  # ValueError: the message names what is wrong
        return value


class Arm(Section):
    """``arm``: the 3-DOF arm's geometry (§5); all four keys, or none for the paper's arm."""

    a_m: float = Field(ge=0, description="platform centre to the arm's base [m] (paper: 0.2)")
    l1_m: float = Field(gt=0, description="height of the arm's base (link 1) [m] (paper: 0.383)")
    l2_m: float = Field(gt=0, description="length of link 2 [m] (paper: 0.233)")
    l3_m: float = Field(gt=0, description="length of link 3 [m] (paper: 0.203)")


def _paper_arm() -> Arm:
    return Arm(a_m=0.2, l1_m=0.383, l2_m=0.233, l3_m=0.203)


Positive = Annotated[float, Field(gt=0)]


class Kinematics(Section):
    """``kinematics``: the pseudo-inverse kinematic controller (our choices)."""

    weights: list[Positive] = Field(
        default_factory=lambda: [1.0] * 5, min_length=5, max_length=5,
        description="W of J# = W⁻¹Jᵀ(JW⁻¹Jᵀ + λI)⁻¹ over (u, ω, q̇1, q̇2, q̇3); a larger weight "
                    "moves that coordinate less (each > 0)")
    posture_rad: list[float] = Field(
        default_factory=lambda: [0.0, 0.3, -1.2], min_length=3, max_length=3,
        description="arm posture q* the null-space term pulls towards [rad]")
    posture_gain_1_s: float = Field(1.0, ge=0, description="gain of the null-space posture "
                                    "term ν = k (q* − q) [1/s]")
    damping: float = Field(1e-4, ge=0, description="λ added to JW⁻¹Jᵀ (damped least squares)")
    velocity_reference: Literal["integrate", "measured"] = Field(
        "integrate", description="integrate: v_ref += u_i dt (the double integrator); "
                                 "measured: v_ref = v_i + u_i dt")


class Dynamics(Section):
    """``dynamics``: the platform's model and eq. 15's dynamic compensation."""

    theta: list[float] = Field(
        default_factory=lambda: [0.2604, 0.2509, -0.000499, 0.9965, 0.00263, 1.0768],
        min_length=6, max_length=6,
        description="θ1..θ6 of the De la Cruz-Carelli model, in the plant and the controller "
                    "(θ1, θ2 > 0: inertia terms)")
    k_u: float = Field(2.0, gt=0, description="gain of the forward-speed error [1/s]")
    k_w: float = Field(2.0, gt=0, description="gain of the turn-rate error [1/s]")
    eps: float = Field(0.1, gt=0, description="ε of sigm on the velocity error [m/s, rad/s]")
    max_u_m_s: float = Field(1.2, gt=0, description="the Pioneer's forward-speed limit [m/s]")
    max_w_rad_s: float = Field(5.24, gt=0, description="the Pioneer's turn-rate limit [rad/s]")
    max_joint_rate_rad_s: float = Field(2.0, gt=0, description="clamp of the arm's joint "
                                        "rates [rad/s]")

    @field_validator("theta")
    @classmethod
    def _inertia(cls, value: list[float]) -> list[float]:
        if value[0] <= 0 or value[1] <= 0:
            raise ValueError("θ1 and θ2 (inertia terms) must be > 0")
        return value


class Start(Section):
    """``start``: random follower starts drawn from the seed (heading uniform in [−π, π))."""

    centre_m: list[float] = Field(default_factory=lambda: [4.0, 0.0], min_length=2,
                                  max_length=2, description="centre of the start square [m]")
    half_width_m: float = Field(3.0, gt=0, description="half-width of the start square [m]")
    min_separation_m: float = Field(0.8, ge=0, description="least distance between two "
                                    "followers' starts [m]")
    posture_rad: list[float] = Field(default_factory=lambda: [0.0, 0.3, -1.2], min_length=3,
                                     max_length=3, description="the arm's start joints [rad]")

    @model_validator(mode="after")
    def _room(self, info: ValidationInfo) -> Start:
        area = (2 * self.half_width_m) ** 2
        if len(followers_of(setup_of(info))) * self.min_separation_m ** 2 > 0.5 * area:
            message = "the start square is too small for this separation"
            if "min_separation_m" in self.model_fields_set:
                raise error_at(("min_separation_m",), message, self.min_separation_m)
            raise ValueError(message)
        return self


class Metrics(Section):
    """``metrics``: the 'last part' of a run and the checks' tolerances."""

    last_fraction: float = Field(0.5, gt=0, le=1, description="the last part: this fraction "
                                 "of the run, at its end")
    error_tol_m: float = Field(0.05, gt=0, description="largest effector error over the last "
                               "part [m]")
    centroid_tol_m: float = Field(0.018, gt=0, description="largest centroid error over the "
                                  "last part [m] (the sigm law leaves a ball even on ideal "
                                  "double integrators: 0.0169 m for the file's gains)")
    reach_tol_m: float = Field(0.1, gt=0, description="after the reach time every follower "
                               "stays within this of its place [m]")
    reach_time_s: float = Field(40.0, gt=0, description="latest reach time of the sigm law [s]")
    smooth_ratio: float = Field(0.5, gt=0, description="TV(sigm) must be below this times "
                                "TV(sgn) (total variation of u, ω per follower per second)")


class Plots(Section):
    """``plots``: the figures' options."""

    snapshots_s: list[float] = Field(default_factory=list, description="times of the hull "
                                     "snapshots in the x-y figure (none: start, middle, end) [s]")


def corner_positions(hull: Hull) -> dict[str, tuple[float, float]]:
    """Each leader's corner relative to the reference point [m]: counter-clockwise from
    ``first_corner_deg``, equally spaced on the circle of ``radius_m``."""
    out: dict[str, tuple[float, float]] = {}
    n = len(hull.corners)
    for k, name in enumerate(hull.corners):
        ang = math.radians(hull.first_corner_deg) + 2 * math.pi * k / n
        out[name] = (hull.radius_m * math.cos(ang), hull.radius_m * math.sin(ang))
    return out


def desired_positions(hull: Hull, formation: Mapping[str, Offset]
                      ) -> dict[str, tuple[float, float]]:
    """Every robot's place relative to the reference point [m]: corners, then Table 1."""
    positions = corner_positions(hull)
    positions.update({name: (o.x_m, o.y_m) for name, o in formation.items()})
    return positions


def solve_weights(graph: Graph, positions: Mapping[str, tuple[float, float]],
                  setup: Setup) -> ContainmentWeights:
    """The Laplacian's weights of ``graph`` for ``positions`` (ValueError if none fit)."""
    leaders = leaders_of(setup)
    return solve_containment_weights(leaders + followers_of(setup), leaders, positions,
                                     graph.edge_pairs(), pin_edges(graph.pins),
                                     tol_m=graph.tolerance_m)


class P5Config(Section):
    """P5's top-level sections (field order matters: ``graph`` is solved with ``hull`` and
    ``formation`` already validated)."""

    hull: Hull = Field(description="the leaders' square around the reference point")
    formation: dict[str, Offset] = Field(
        description="every follower's desired place relative to the reference point (Table 1)")
    graph: Graph = Field(description="the communication graph; its weights are solved from "
                         "the desired places")
    reference: Reference = Field(description="the trajectory the formation tracks")
    controllers: dict[str, Controller] = Field(
        description="the containment laws compared, by name (one run each, in file order)")
    arm: Arm = Field(default_factory=_paper_arm, description="the arm's geometry")
    kinematics: Kinematics = Field(default_factory=Kinematics.model_construct,
                                   description="the kinematic controller")
    dynamics: Dynamics = Field(default_factory=Dynamics.model_construct,
                               description="the platform's dynamics and compensation")
    start: Start = Field(default_factory=Start.model_construct,
                         description="the followers' random starts")
    metrics: Metrics = Field(default_factory=Metrics.model_construct,
                             description="the last part of a run and the checks' tolerances")
    plots: Plots = Field(default_factory=Plots.model_construct, description="figure options")

    @field_validator("formation")
    @classmethod
    def _every_follower(cls, value: dict[str, Offset], info: ValidationInfo
                        ) -> dict[str, Offset]:
        followers = followers_of(setup_of(info))
        if not followers:
            raise ValueError("a containment formation needs >= 1 follower (robots with role: "
                             "follower)")
        for name in value:
            if name not in followers:
                raise error_at((name,), f"'{name}' is not a follower ({', '.join(followers)})",
                               name)
        for name in followers:
            if name not in value:
                raise error_at((name,), f"no desired position for follower '{name}'", name)
        return value

    @field_validator("graph")
    @classmethod
    def _solvable(cls, value: Graph, info: ValidationInfo) -> Graph:
        hull, formation = info.data.get("hull"), info.data.get("formation")
        if hull is None or formation is None:
            return value  # reported on its own field
        try:
            solve_weights(value, desired_positions(hull, formation), setup_of(info))
        except ValueError as exc:
            raise error_at(("edges",), str(exc), value.edges) from None
        return value

    @field_validator("controllers")
    @classmethod
    def _some(cls, value: dict[str, Controller]) -> dict[str, Controller]:
        if not value:
            raise ValueError("expected a mapping of controllers (e.g. sigm, sgn)")
        return value
