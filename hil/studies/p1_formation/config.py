"""Paper P1's sections: every key of ``experiments/p1_formation.yaml`` with its type and unit.

Cross-section rules (robot names and roles, the graph's spanning tree, a formation offset per
robot, the published tables' case names) are validators, so an error keeps its
``file:line: field``. ``fail_at`` reports an error at a key or item *below* the field being
validated (a missing formation offset, a follower listed twice).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal, cast

import numpy as np
from pydantic import (
    AfterValidator,
    ConfigDict,
    ValidationInfo,
    field_validator,
    model_validator,
)

from hil.control import graph as gr
from hil.control.expr import compile_expression
from hil.control.formation_p1 import ANFFCParams, CAParams, NFCParams
from hil.schema import Field, Section, error_at
from hil.studies.base import RobotSection, setup_of
from sim_backends.diffdrive import geometry_for_model

CONTROLLERS = ("CA", "NFC", "ANFFC")
#: The negative controls: eq. 21 with the NFC's fixed parameters, and the ANFFC with its
#: learning rates zero. Each must fail the check of the adaptation's benefit.
NEGATIVE_CONTROLS = ("NFC_eq21", "ANFFC_fixed")
FUZZY_SETS = 6
HEAD_KEYS = ("x_m", "y_m", "theta_rad")


def _a_robot(value: str, info: ValidationInfo) -> str:
    robots = setup_of(info).robots
    if value not in robots:
        raise ValueError(f"'{value}' is not a robot of the file ({', '.join(robots)})")
    return value


RobotName = Annotated[str, AfterValidator(_a_robot)]


# robots ----------------------------------------------------------------------------------------
class P1Robot(RobotSection):
    """``robots.<name>``: an e-puck whose ``initial`` is its HEAD point (the paper's z_i)."""

    model: str = Field(description="geometry: epuck1, epuck2 (wheel limit ±2π rad/s) or "
                       "p1_paper (the paper's simulation, no limit); sim_backends/diffdrive.py")
    initial: dict[str, float] = Field(description="head point x_m, y_m [m] (required) and "
                                      "heading theta_rad [rad] (default 0) at t = 0")

    @field_validator("model")
    @classmethod
    def _known_model(cls, value: str) -> str:
        geometry_for_model(value)  # ValueError: unknown robot model, with the known ones
        return value

    @field_validator("initial")
    @classmethod
    def _head_point(cls, value: dict[str, float]) -> dict[str, float]:
        for key in value:
            if key not in HEAD_KEYS:
                raise error_at((key,), f"unknown key '{key}' (the initial head point is x_m, y_m, "
                        "theta_rad)", value)
        for key in ("x_m", "y_m"):
            if key not in value:
                raise error_at((key,), "missing required field", value)
        return value


# graph -----------------------------------------------------------------------------------------
def _follower(value: str, info: ValidationInfo) -> str:
    if value == info.data.get("leader"):
        raise ValueError(f"'{value}' is listed twice (as leader or follower)")
    return value


def _adjacency_row(value: list[float], info: ValidationInfo) -> list[float]:
    followers = info.data.get("followers")
    if followers is not None and len(value) != len(followers) + 1:
        raise ValueError(f"expected {len(followers) + 1} numbers, got {len(value)}")
    return value


def _edge(value: str) -> str:
    if "->" not in value:
        raise ValueError("an edge is 'SENDER -> RECEIVER'")
    return value


def _edge_pairs(edges: list[str]) -> list[tuple[str, str] | tuple[str, str, float]]:
    pairs: list[tuple[str, str] | tuple[str, str, float]] = []
    for text in edges:
        src, _, dst = text.partition("->")
        pairs.append((src.strip(), dst.strip()))
    return pairs


_ONE_FORM = ("give exactly one of 'adjacency' (rows in the order followers, leader) or 'edges' "
             "('SENDER -> RECEIVER')")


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


class Graph(Section):
    """``graph``: who leads, who follows, and who hears whom (the paper's Fig. 4)."""

    leader: RobotName = Field(description="the leader (role leader): it only transmits")
    followers: list[Annotated[RobotName, AfterValidator(_follower)]] = Field(
        description="the followers (role follower), in the order of the adjacency rows")
    adjacency: list[Annotated[list[float], AfterValidator(_adjacency_row)]] | None = Field(
        None, description="a_ij ≥ 0: robot j sends its position to robot i; rows and columns "
        "in the order followers..., leader (give this or edges)")
    edges: list[Annotated[str, AfterValidator(_edge)]] | None = Field(
        None, description="the links as 'SENDER -> RECEIVER', weight 1 (give this or "
        "adjacency)")

    @field_validator("followers")
    @classmethod
    def _every_robot_once(cls, value: list[str], info: ValidationInfo) -> list[str]:
        for i, name in enumerate(value):
            if name in value[:i]:
                raise error_at((i,), f"'{name}' is listed twice (as leader or follower)", value)
        if not value:
            raise ValueError("at least one follower is needed")
        leader = info.data.get("leader")
        robots = setup_of(info).robots
        if leader is None:
            return value
        for name in robots:
            if name not in value and name != leader:
                raise ValueError(f"robot '{name}' is neither the leader nor a follower")
        for name in value:
            if robots[name].role != "follower":
                raise ValueError(f"robot '{name}' has role '{robots[name].role}', "
                                 "expected 'follower'")
        return value

    @field_validator("leader")
    @classmethod
    def _leader_role(cls, value: str, info: ValidationInfo) -> str:
        role = setup_of(info).robots[value].role
        if role != "leader":
            raise ValueError(f"robot '{value}' has role '{role}', expected 'leader'")
        return value

    @field_validator("adjacency", "edges")
    @classmethod
    def _spanning_tree(cls, value: list[Any] | None, info: ValidationInfo) -> list[Any] | None:
        if value is not None and info.field_name == "edges" and \
                info.data.get("adjacency") is not None:
            raise ValueError(_ONE_FORM)
        leader, followers = info.data.get("leader"), info.data.get("followers")
        if value is None or leader is None or followers is None:
            return value
        names = [*followers, leader]
        A = gr.adjacency_from_matrix(value, names) if info.field_name == "adjacency" else \
            gr.adjacency_from_edges(names, _edge_pairs(value))
        gr.check_leader_follower(A, list(range(len(followers))), [len(followers)], names)
        return value

    @model_validator(mode="after")
    def _one_form(self) -> Graph:
        if (self.adjacency is None) == (self.edges is None):
            raise ValueError(_ONE_FORM)
        return self

    def names(self) -> list[str]:
        return [*self.followers, self.leader]

    def topology(self) -> Topology:
        names = self.names()
        A = gr.adjacency_from_matrix(self.adjacency, names) if self.adjacency is not None \
            else gr.adjacency_from_edges(names, _edge_pairs(self.edges or []))
        idx_f, idx_l = list(range(len(self.followers))), len(self.followers)
        comps = gr.follower_components(A, idx_f)
        return Topology(leader=self.leader, followers=tuple(self.followers),
                        A_ff=A[np.ix_(idx_f, idx_f)].copy(),
                        b=gr.pinning(A, idx_f, [idx_l])[:, 0].copy(),
                        components=tuple(tuple(self.followers[i] for i in c) for c in comps))


class Offset(Section):
    """``formation.<robot>``: the desired head point p_i."""

    x_m: float = Field(description="x of the robot's place in the formation [m]")
    y_m: float = Field(description="y of the robot's place in the formation [m]")


# controllers -----------------------------------------------------------------------------------
def _six(value: Any) -> Any:
    """A number stands for the same value in each of the six fuzzy sets."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return [value] * FUZZY_SETS
    return value


def _six_sets(value: list[float], info: ValidationInfo) -> list[float]:
    if len(value) != FUZZY_SETS:
        raise ValueError(f"expected {FUZZY_SETS} numbers, got {len(value)}")
    name = str(info.field_name)
    if name.startswith("centres") and any(b <= a for a, b in zip(value, value[1:],
                                                                    strict=False)):
        raise ValueError("centres must increase (NB … PB)")
    if name.startswith("sigmas") and any(v <= 0 for v in value):
        raise ValueError("every value must be > 0")
    return value


_SETS_DOC = "a number (all six sets) or a list of six, NB … PB"


class CASection(Section):
    """``controllers.CA``: conventional consensus u_i = −k e_i (reconstructed)."""

    k_1_s: float = Field(gt=0, description="consensus gain k [1/s]")

    def params(self) -> CAParams:
        return CAParams(k_1_s=self.k_1_s)


class NFCSection(Section):
    """``controllers.NFC``: the fixed neuro-fuzzy controller on S = c1 e + c2 ∫e."""

    c1: float = Field(gt=0, description="weight of e in S [1]")
    c2: float = Field(ge=0, description="weight of ∫e in S [1/s]")
    centres: list[float] = Field(description=f"Gaussian set centres [S units]: {_SETS_DOC}, "
                                 "increasing")
    sigmas: list[float] = Field(description=f"Gaussian set widths > 0 [S units]: {_SETS_DOC}")
    theta: list[float] = Field(description=f"output singletons θ [1]: {_SETS_DOC}")
    output_scale_m_s: float = Field(1.0, gt=0, description="output gain of θᵀξ(S) [m/s]")
    law: Literal["direct", "eq21"] = Field("direct", description="direct: u_i = g_i θᵀξ(S_i) "
                                           "is the head-point velocity; eq21: eq. 21 with "
                                           "fixed parameters (an ablation)")
    normalise: bool = Field(True, description="g_i = output_scale_m_s / (c1 (b_i + Σ_j a_ij)) "
                            "(eq. 21's factor); false: g_i = output_scale_m_s")

    @field_validator("centres", "sigmas", "theta", mode="before")
    @classmethod
    def _expand(cls, value: Any) -> Any:
        return _six(value)

    @field_validator("centres", "sigmas", "theta")
    @classmethod
    def _check(cls, value: list[float], info: ValidationInfo) -> list[float]:
        return _six_sets(value, info)

    def params(self) -> NFCParams:
        return NFCParams(c1=self.c1, c2=self.c2, centres=tuple(self.centres),
                         sigmas=tuple(self.sigmas), theta=tuple(self.theta),
                         output_scale_m_s=self.output_scale_m_s, law=self.law,
                         normalise=self.normalise)


class Robust(Section):
    """``controllers.ANFFC.robust``: the robust term u_c = −Ê sgn(S)."""

    kind: Literal["sgn", "boundary"] = Field(description="sgn: the paper's; boundary: "
                                             "sat(S/boundary_width) against chattering")
    boundary_width: float | None = Field(None, gt=0, description="boundary layer width φ "
                                         "[S units]; required with kind boundary")

    @model_validator(mode="after")
    def _width(self) -> Robust:
        if self.kind == "boundary" and self.boundary_width is None:
            raise error_at(("boundary_width",), "missing required field", None)
        return self


class ANFFCSection(Section):
    """``controllers.ANFFC``: eq. 21, the coupled solve of eq. 35, the adaptive laws of eq. 25."""

    c1: float = Field(gt=0, description="weight of e in S [1]")
    c2: float = Field(ge=0, description="weight of ∫e in S [1/s]")
    r1: float = Field(ge=0, description="learning rate of Ê [1]")
    r2: float = Field(ge=0, description="learning rate of the centres Ĉ [1]")
    r3: float = Field(ge=0, description="learning rate of the widths σ̂ [1]")
    r4: float = Field(ge=0, description="learning rate of the singletons θ̂ [1]")
    E0: float = Field(ge=0, description="initial robust gain Ê(0) [m/s]")
    centres0: list[float] = Field(description=f"initial centres Ĉ(0): {_SETS_DOC}, increasing")
    sigmas0: list[float] = Field(description=f"initial widths σ̂(0) > 0: {_SETS_DOC}")
    theta0: list[float] = Field(description=f"initial singletons θ̂(0): {_SETS_DOC}")
    robust: Robust = Field(default_factory=lambda: Robust(kind="sgn"),
                           description="the robust term (default kind sgn)")
    sigma_min: float = Field(0.05, gt=0, description="floor of the adapted widths (not in "
                             "the paper) [S units]")
    coupling: Literal["solve", "previous"] = Field(
        "solve", description="solve: each follower component solves c1(L̄+B)U = R over the "
        "bus (eq. 35); previous: local eq. 21 with the neighbours' previous commands")

    @field_validator("centres0", "sigmas0", "theta0", mode="before")
    @classmethod
    def _expand(cls, value: Any) -> Any:
        return _six(value)

    @field_validator("centres0", "sigmas0", "theta0")
    @classmethod
    def _check(cls, value: list[float], info: ValidationInfo) -> list[float]:
        return _six_sets(value, info)

    def params(self) -> ANFFCParams:
        return ANFFCParams(
            c1=self.c1, c2=self.c2, r1=self.r1, r2=self.r2, r3=self.r3, r4=self.r4, E0=self.E0,
            centres0=tuple(self.centres0), sigmas0=tuple(self.sigmas0),
            theta0=tuple(self.theta0), robust=self.robust.kind,
            boundary_width=self.robust.boundary_width or 0.05, sigma_min=self.sigma_min)


class NFCEq21Section(NFCSection):
    """``controllers.NFC_eq21``: the negative control, eq. 21 with fixed parameters.

    The NFC's fuzzy term inside eq. 21 (leader and neighbour feed-forward, −c2 e, the coupled
    solve) with no adaptation and no robust term; ``law`` must be eq21."""

    law: Literal["direct", "eq21"] = Field("eq21", description="must be eq21")

    @field_validator("law")
    @classmethod
    def _eq21(cls, value: str) -> str:
        if value != "eq21":
            raise ValueError("the negative control NFC_eq21 uses law eq21")
        return value


class ANFFCFixedSection(ANFFCSection):
    """``controllers.ANFFC_fixed``: the negative control, the ANFFC with r1 = … = r4 = 0."""

    @field_validator("r1", "r2", "r3", "r4")
    @classmethod
    def _zero(cls, value: float) -> float:
        if value != 0:
            raise ValueError("the negative control ANFFC_fixed has learning rate 0")
        return value


class Controllers(Section):
    """``controllers``: the controllers compared, each run under every case."""

    CA: CASection | None = Field(None, description="conventional consensus (reconstructed)")
    NFC: NFCSection | None = Field(None, description="fixed neuro-fuzzy controller")
    ANFFC: ANFFCSection | None = Field(None, description="adaptive neuro-fuzzy formation "
                                       "controller")
    NFC_eq21: NFCEq21Section | None = Field(None, description="negative control: eq. 21 with "
                                            "the NFC's fixed parameters (no adaptation, no "
                                            "robust term)")
    ANFFC_fixed: ANFFCFixedSection | None = Field(None, description="negative control: the "
                                                  "ANFFC with learning rates r1..r4 = 0")

    @model_validator(mode="after")
    def _some(self) -> Controllers:
        if not self.params():
            raise ValueError(f"expected a mapping of controllers ({', '.join(CONTROLLERS)})")
        return self

    def sections(self) -> dict[str, CASection | NFCSection | ANFFCSection]:
        """Each given controller's section, the paper's three first, then the controls."""
        given = {name: getattr(self, name) for name in CONTROLLERS + NEGATIVE_CONTROLS}
        return {name: s for name, s in given.items() if s is not None}

    def params(self) -> dict[str, CAParams | NFCParams | ANFFCParams]:
        """Each given controller's parameters, in the paper's order CA, NFC, ANFFC, then the
        negative controls."""
        return {name: s.params() for name, s in self.sections().items()}

    def coupling_of(self, name: str) -> Literal["solve", "previous"]:
        """How a controller's eq. 21 couples the followers (solve unless its section says)."""
        section = getattr(self, name, None)
        return section.coupling if isinstance(section, ANFFCSection) else self.coupling

    @property
    def coupling(self) -> Literal["solve", "previous"]:
        return self.ANFFC.coupling if self.ANFFC is not None else "solve"


# agents, cases, uncertainty --------------------------------------------------------------------
class Agents(Section):
    """``agents``: how followers meet the wheel limit and learn the leader's velocity u_n."""

    saturation: Literal["scale", "clip", "none"] = Field(
        "scale", description="a wheel over the model's limit: scale both wheels by one factor "
        "(direction kept), clip each (as the firmware does), or none (left to the plant)")
    leader_velocity: Literal["broadcast", "measured"] = Field(
        "broadcast", description="u_n: the leader publishes its commanded velocity on the bus, "
        "or the backward difference of its head point (one period late, includes δ_n)")
    anti_windup: bool = Field(True, description="in a period whose command saturates a wheel, "
                              "neither ∫e nor the ANFFC estimates advance (not in the paper)")


def _expression(value: Any) -> Any:
    compile_expression(value)(t=0.0)  # ValueError: what is not allowed, and where
    return value


_EXPR_DOC = ("an expression of t [s] (numbers, t, + - * / **, sin cos tan exp sqrt abs pi) "
             "or a number")


class LeaderVelocity(Section):
    """``cases.<name>.leader_velocity``: the leader's head-point velocity u_n(t)."""

    x_m_s: str | float = Field(description=f"x component [m/s]: {_EXPR_DOC}")
    y_m_s: str | float = Field(description=f"y component [m/s]: {_EXPR_DOC}")

    @field_validator("x_m_s", "y_m_s", mode="before")
    @classmethod
    def _compiles(cls, value: Any) -> Any:
        return _expression(value)


class Case(Section):
    """``cases.<name>``: one leader motion; every controller runs under it."""

    description: str = Field("", description="free text")
    leader_velocity: LeaderVelocity = Field(description="the leader's head-point velocity")


class Uncertainty(Section):
    """``uncertainty``: δ = amplitude · rand(), rand ∈ [−1, 1] uniform per axis and period."""

    amplitude_m_s: float = Field(ge=0, description="amplitude of δ added to the head-point "
                                 "velocity [m/s]")
    distribution: Literal["uniform"] = Field("uniform", description="distribution of rand()")
    robots: list[RobotName] | None = Field(None, description="the robots disturbed (default: "
                                           "every robot, the leader included)")


# paper, metrics, plots -------------------------------------------------------------------------
class Indices(Section):
    """``paper.<table>.<case>.<controller>``: published performance indices."""

    ITSE: float | None = Field(None, ge=0, description="published ITSE [m²·s²]")
    ITAE: float | None = Field(None, ge=0, description="published ITAE [m·s²]")


class PaperCase(Section):
    """``paper.<table>.<case>``: the published indices per controller."""

    CA: Indices | None = Field(None, description="conventional consensus")
    NFC: Indices | None = Field(None, description="fixed neuro-fuzzy controller")
    ANFFC: Indices | None = Field(None, description="adaptive neuro-fuzzy controller")


PaperTable = dict[str, PaperCase]


class Paper(Section):
    """``paper``: published tables, each ``<table>: {<case>: {<controller>: {ITSE, ITAE}}}``
    (any table name besides ``compare``), and which one is printed beside ours."""

    model_config = ConfigDict(extra="allow")
    __pydantic_extra__: dict[str, PaperTable] = Field(init=False)

    compare: str | None = Field(None, description="the table compared with ours (default "
                                "table2, else the first table)")

    @model_validator(mode="after")
    def _known_table(self) -> Paper:
        tables = self.tables()
        if self.compare is not None and self.compare not in tables:
            raise error_at(("compare",), f"'{self.compare}' is not one of "
                           f"{', '.join(sorted(tables))}", self.compare)
        return self

    def tables(self) -> dict[str, PaperTable]:
        return cast(dict[str, PaperTable], self.model_extra or {})

    def compared(self) -> str:
        tables = self.tables()
        if self.compare is not None:
            return self.compare
        return "table2" if "table2" in tables or not tables else next(iter(tables))

    def values(self, case: str, controller: str) -> dict[str, float]:
        """The compared table's indices of one run (empty where not published)."""
        row = self.tables().get(self.compared(), {}).get(case)
        indices = getattr(row, controller, None) if row is not None else None
        return indices.model_dump(exclude_none=True) if indices is not None else {}


class Metrics(Section):
    """``metrics``: how ITSE/ITAE are integrated and when the formation has converged."""

    integration: Literal["trapezoid", "rectangle"] = Field(
        "trapezoid", description="rule over the recorded ticks (rectangle: left, at the period)")
    converge_window_s: float = Field(1.0, gt=0, description="the final window whose RMS error "
                                     "is compared with the initial one [s]")
    converge_ratio: float = Field(0.2, gt=0, description="converged: final RMS error below "
                                  "this × the initial RMS error [1]")
    saturated_max: float = Field(0.05, ge=0, le=1, description="the wheel-limit check: every "
                                 "controller's wheel commands saturated at most this fraction "
                                 "of the periods, counted before the scaling (our choice; the "
                                 "paper's simulation has no limit) [1]")


class Plots(Section):
    """``plots``: the figures in the style of the paper's Figs. 5-6."""

    snapshots_s: list[float] = Field(default_factory=lambda: [0.0, 5.0, 10.0],
                                     description="times of the formation polygons drawn on the "
                                     "trajectories [s]")


# the study's sections --------------------------------------------------------------------------
class P1Config(Section):
    """Paper P1's top-level sections (experiments/p1_formation.yaml has every key)."""

    graph: Graph = Field(description="the communication graph")
    formation: dict[str, Offset] = Field(description="desired head point of every robot of the "
                                         "graph, leader included [m]")
    controllers: Controllers = Field(description="the controllers compared")
    agents: Agents = Field(default_factory=Agents, description="how agents meet the wheel "
                           "limit and where the leader velocity u_n comes from")
    cases: dict[str, Case] = Field(description="the leader motions (e.g. C1, C2)")
    uncertainty: Uncertainty | None = Field(None, description="velocity disturbance δ "
                                            "(default none)")
    paper: Paper = Field(default_factory=Paper, description=(
        "published values: besides compare, any number of tables <table>: {<case>: "
        "{CA|NFC|ANFFC: {ITSE, ITAE}}} (e.g. table2 simulation, table3 e-puck experiment); "
        "ITSE [m²·s²], ITAE [m·s²], each ≥ 0"))
    metrics: Metrics = Field(default_factory=Metrics, description="how the indices are "
                             "integrated and when the formation counts as converged")
    plots: Plots = Field(default_factory=Plots, description="the figures' formation snapshots")

    @field_validator("formation")
    @classmethod
    def _offset_per_robot(cls, value: dict[str, Offset], info: ValidationInfo) \
            -> dict[str, Offset]:
        graph = info.data.get("graph")
        if graph is None:
            return value
        names = graph.names()
        for name in value:
            if name not in names:
                raise error_at((name,), f"'{name}' is not a robot of the graph "
                               f"({', '.join(names)})", value)
        for name in names:
            if name not in value:
                raise error_at((name,), f"no formation offset for robot '{name}'", value)
        return value

    @field_validator("cases")
    @classmethod
    def _case_names(cls, value: dict[str, Case]) -> dict[str, Case]:
        if not value:
            raise ValueError("expected a mapping of cases (e.g. C1, C2)")
        for name in value:
            if not name.isidentifier():
                raise error_at((name,), "case names must be identifiers (e.g. C1)", value)
        return value

    @field_validator("paper")
    @classmethod
    def _published_cases(cls, value: Paper, info: ValidationInfo) -> Paper:
        cases: Mapping[str, Case] = info.data.get("cases") or {}
        for tname, table in value.tables().items():
            for case in table:
                if cases and case not in cases:
                    raise error_at((tname, case), f"unknown case '{case}' ({', '.join(cases)})",
                                   value)
        return value
