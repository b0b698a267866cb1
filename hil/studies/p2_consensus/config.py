"""P2's sections as typed models: references, model, cases, controllers, metrics, plots.

experiments/p2_three_robots.yaml explains every key and the reconstruction. Checks that need
the experiment (robot names) read the ``Setup`` through ``setup_of(info)``.

An entry whose *key* is wrong (a robot not in the file, a link gain not named 'Ri<-Rj', a case
name that is not an identifier, a missing reference line) cannot be refused by a validator of
the mapping without losing the entry's line; the mapping's before-validator puts a
``_Rejected(message)`` in its place instead, and the entry's type refuses it, so the error names
``…<mapping>.<key>`` at the entry's line.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BeforeValidator,
    Discriminator,
    PrivateAttr,
    Tag,
    ValidationInfo,
    ValidatorFunctionWrapHandler,
    field_validator,
    model_validator,
)

from hil.config import kind_of
from hil.control.consensus_p2 import AgentGains, CouplingForm, NeighbourGains
from hil.schema import Field, Section
from hil.studies.base import RobotSection, RobotSpec, setup_of

#: The context key under which ``P2Config`` hands the validated ``model`` section to its cases.
MODEL_CONTEXT = "p2_model"
PAIR_KEYS = ("A_ij", "K_ij")


@dataclass(frozen=True)
class _Rejected:
    """Put in place of an entry whose key or shape is wrong, so that its error names the entry."""

    message: str


def _reject(value: Any) -> Any:
    if isinstance(value, _Rejected):
        raise ValueError(value.message)
    return value


Entry = BeforeValidator(_reject)


# robots -------------------------------------------------------------------------------------
class P2Initial(Section):
    """``robots.<name>.initial``: where the robot starts."""

    x_m: float = Field(description="start x, table frame [m]")
    y_m: float = Field(description="start y, table frame [m]")
    ex2_m_s: float = Field(0.0, description="the model's second state on the x axis at the "
                           "start [m/s]")
    ey2_m_s: float = Field(0.0, description="the model's second state on the y axis at the "
                           "start [m/s]")


class P2Robot(RobotSection):
    """``robots.<name>``: a linear agent (sim_backends/linear_agent.py)."""

    model: Literal["linear"] = Field(description="always 'linear': the matrices are in "
                                     "'model' and 'cases'")
    # a model where the base says dict[str, float]: the loader reads it with dict(initial)
    initial: P2Initial = Field(  # type: ignore[assignment]
        description="start position [m] and second states [m/s]")


# references ---------------------------------------------------------------------------------
class ReferenceLine(Section):
    """``references.lines.<robot>``: the line y = slope·x + intercept_m [table frame]."""

    slope: float = Field(description="slope of the line [m/m]")
    intercept_m: float = Field(description="y of the line at x = 0 [m]")

    def y_at(self, x_m: float) -> float:
        return self.slope * x_m + self.intercept_m


def _not_a_robot(name: Any, robots: Mapping[str, Any]) -> str | None:
    return None if name in robots else \
        f"'{name}' is not a robot of the file ({', '.join(robots)})"


class References(Section):
    """``references``: every robot's reference point, moving along its line."""

    speed_m_s: float = Field(0.05, ge=0, description="speed of every reference point along "
                             "+x of its line (the common velocity) [m/s]")
    start: Literal["own_x", "common_x"] = Field(
        "own_x", description="where the reference points start: own_x, on the line at the "
        "robot's start x; common_x, at x = x0_m")
    x0_m: float | None = Field(None, validate_default=True,
                               description="start x of every reference point with "
                               "start: common_x [m]")
    lines: dict[str, Annotated[ReferenceLine, Entry]] = Field(
        description="ROBOT: {slope, intercept_m}, one line per robot")

    @field_validator("x0_m")
    @classmethod
    def _needed(cls, value: float | None, info: ValidationInfo) -> float | None:
        if value is None and info.data.get("start") == "common_x":
            raise ValueError("missing required field (start: common_x needs it)")
        return value

    @field_validator("lines", mode="before")
    @classmethod
    def _one_per_robot(cls, value: Any, info: ValidationInfo) -> Any:
        if not isinstance(value, dict):
            return value
        robots = setup_of(info).robots
        out = {k: _Rejected(p) if (p := _not_a_robot(k, robots)) else v
               for k, v in value.items()}
        for name in robots:
            out.setdefault(name, _Rejected(f"no reference line for robot '{name}'"))
        return out

    def start_x_m(self, initial_x_m: float) -> float:
        return initial_x_m if self.start == "own_x" else (self.x0_m or 0.0)


# eq. 1/2 data ---------------------------------------------------------------------------------
Vec2 = Annotated[list[float], Entry]
Mat2 = Annotated[list[Vec2], Entry]
Vector = list[float]
Matrix = list[list[float]]


def _form(value: Any) -> str:
    return "per" if isinstance(value, dict) else "all"


#: One 2-vector for every robot (link), or ``{ROBOT | "Ri<-Rj": value, default: value}``.
VecGain = Annotated[Annotated[Vec2, Tag("all")] | Annotated[dict[str, Vec2], Tag("per")],
                    Discriminator(_form)]
MatGain = Annotated[Annotated[Mat2, Tag("all")] | Annotated[dict[str, Mat2], Tag("per")],
                    Discriminator(_form)]
Gain = Vector | Matrix | dict[str, Vector] | dict[str, Matrix]


def _vector_problem(value: Any) -> str | None:
    if not isinstance(value, list):
        return f"expected a list of 2 numbers, got {kind_of(value)}"
    if len(value) != 2:
        return f"expected 2 numbers, got {len(value)}"
    return None


def _shaped(value: Any, matrix: bool) -> Any:
    """``value`` if it has the shape of a 2-vector (of a 2×2 matrix, list of rows; a bad row is
    marked and refused at its own line); ValueError otherwise."""
    if not matrix:
        if problem := _vector_problem(value):
            raise ValueError(problem)
        return value
    if not isinstance(value, list):
        raise ValueError(f"expected 2 rows of 2 numbers, got {kind_of(value)}")
    if len(value) != 2:
        raise ValueError(f"expected 2 rows of 2 numbers, got {len(value)} rows")
    return [_Rejected(p) if (p := _vector_problem(row)) else row for row in value]


def pair_of(key: str) -> tuple[str, str]:
    """``"R2<-R1"`` → ("R2", "R1"): what R2 applies to R1's delayed state."""
    i, _, j = key.partition("<-")
    return i.strip(), j.strip()


def _not_a_pair(key: Any, robots: Mapping[str, Any]) -> str | None:
    i, j = pair_of(str(key))
    if "<-" not in str(key) or i not in robots or j not in robots or i == j:
        return (f"a link gain is named 'Ri<-Rj' with two robots of the file "
                f"({', '.join(robots)}), got '{key}'")
    return None


def _keyed(value: Any, info: ValidationInfo) -> Any:
    """A gain's shape and its mapping's keys (robots, or 'Ri<-Rj' for A_ij, K_ij)."""
    name = info.field_name or ""
    matrix = name.startswith("A_")
    if value is None:
        return None
    if not isinstance(value, dict | list):
        raise ValueError(f"expected {'2 rows of 2 numbers' if matrix else 'a list of 2 numbers'}"
                         f" or a mapping, got {kind_of(value)}")
    if isinstance(value, list):
        return _shaped(value, matrix)
    robots = setup_of(info).robots
    bad_key = _not_a_pair if name in PAIR_KEYS else _not_a_robot
    out: dict[Any, Any] = {}
    for key, item in value.items():
        problem = None if key == "default" else bad_key(key, robots)
        if problem is None:
            try:
                item = _shaped(item, matrix)
            except ValueError as exc:
                problem = str(exc)
        out[key] = _Rejected(problem) if problem else item
    return out


class _Gains(Section):
    """The eq. 1/2 keys' checks, shared by ``model`` and each case."""

    @field_validator("A_ii", "A_ij", "B", "K_ii", "K_ij", mode="before", check_fields=False)
    @classmethod
    def _shape_and_keys(cls, value: Any, info: ValidationInfo) -> Any:
        return _keyed(value, info)


_PER_ROBOT = "one value for every robot, or {ROBOT: value, default: value}"
_PER_LINK = ("one value for every link, or {\"Ri<-Rj\": value, default: value} (what Ri "
             "applies to Rj's delayed state)")


class ModelSection(_Gains):
    """``model``: the eq. 1/2 data shared by the cases (a case may override any key).

    Per axis, the same for x and y."""

    A_ii: MatGain | None = Field(None, description=f"own dynamics, 2×2 [1/s]; {_PER_ROBOT}")
    A_ij: MatGain | None = Field(None, description=f"interconnection, 2×2 [1/s]; {_PER_LINK}")
    B: VecGain | None = Field(None, description=f"input vector, 2 numbers [unitless]; {_PER_ROBOT}")
    K_ii: VecGain | None = Field(None, description=f"own-state gain, 2 numbers [u per state unit]; "
                                f"{_PER_ROBOT}")
    K_ij: VecGain | None = Field(None, description=f"neighbour gain, 2 numbers [u per state unit]; "
                                f"{_PER_LINK}")


def _link_of(text: str) -> tuple[str, str]:
    a, _, b = text.partition("-")
    return a.strip(), b.strip()


def neighbours_of(links: Sequence[str], robots: Sequence[str]) -> dict[str, tuple[str, ...]]:
    """Each robot's neighbours (both directions of every link), in the file's robot order."""
    nbrs: dict[str, list[str]] = {r: [] for r in robots}
    for text in links:
        a, b = _link_of(text)
        nbrs[a].append(b)
        nbrs[b].append(a)
    return {r: tuple(sorted(ns, key=list(robots).index)) for r, ns in nbrs.items()}


def link_pairs(links: Sequence[str]) -> list[tuple[str, str]]:
    """Every (i, j) a link gain applies to, sorted."""
    return sorted({p for text in links for a, b in [_link_of(text)] for p in ((a, b), (b, a))})


def resolve(key: str, own: Gain | None, base: Gain | None,
            names: Sequence[Any]) -> dict[Any, np.ndarray]:
    """A case's ``key`` for every robot (or link pair): the case's value over the model's.

    A case's mapping without a ``default`` takes the model's single value as its default.
    """
    entry = base if own is None else own
    if entry is None:
        raise ValueError(f"no '{key}' in the case or in 'model'")
    if not isinstance(entry, dict):
        value = np.array(entry, dtype=float)
        return {n: value for n in names}
    per = {(pair_of(k) if key in PAIR_KEYS else k): np.array(v, dtype=float)
           for k, v in entry.items() if k != "default"}
    default = np.array(entry["default"], dtype=float) if "default" in entry else None
    if default is None and own is not None and base is not None and not isinstance(base, dict):
        default = np.array(base, dtype=float)
    out: dict[Any, np.ndarray] = {}
    for n in names:
        label = f"{n[0]}<-{n[1]}" if isinstance(n, tuple) else n
        if n in per:
            out[n] = per[n]
        elif default is not None:
            out[n] = default
        else:
            raise ValueError(f"no value for {label} (give it or a 'default')")
    for n in per:
        if n not in names:
            raise ValueError(f"{n[0]}<-{n[1]} is not a link of the case" if isinstance(n, tuple)
                             else f"unknown robot {n}")
    return out


class Case(_Gains):
    """``cases.<name>``: who talks to whom, and the case's own eq. 1/2 data."""

    description: str = Field("", description="free text, e.g. the paper's figure")
    links: list[Annotated[str, Entry]] = Field(
        description="communication pairs 'Ri-Rj' (both directions; every other A_ij, K_ij "
                    "is 0)")
    A_ii: MatGain | None = Field(None, validate_default=True,
                                 description="overrides model.A_ii for this case [1/s]")
    A_ij: MatGain | None = Field(None, validate_default=True,
                                 description="overrides model.A_ij for this case [1/s]")
    B: VecGain | None = Field(None, validate_default=True,
                              description="overrides model.B for this case [unitless]")
    K_ii: VecGain | None = Field(None, validate_default=True,
                                 description="overrides model.K_ii for this case [u per state "
                                 "unit]")
    K_ij: VecGain | None = Field(None, validate_default=True,
                                 description="overrides model.K_ij for this case [u per state "
                                 "unit]")

    @field_validator("links", mode="before")
    @classmethod
    def _robot_pairs(cls, value: Any, info: ValidationInfo) -> Any:
        if not isinstance(value, list):
            return value
        robots = setup_of(info).robots
        seen: set[tuple[str, str]] = set()
        out: list[Any] = []
        for text in value:
            if not isinstance(text, str):
                out.append(text)
                continue
            a, b = _link_of(text)
            if "-" not in text or a not in robots or b not in robots or a == b:
                text = _Rejected(f"a link is 'Ri-Rj' with two different robots of the file "
                                 f"({', '.join(robots)}), got '{text}'")
            elif (a, b) in seen:
                text = _Rejected(f"link {a}-{b} given twice")
            seen |= {(a, b), (b, a)}
            out.append(text)
        return out

    @field_validator("links")
    @classmethod
    def _everyone_linked(cls, value: list[str], info: ValidationInfo) -> list[str]:
        for robot, nbrs in neighbours_of(value, list(setup_of(info).robots)).items():
            if not nbrs:
                raise ValueError(f"robot '{robot}' has no link: it cannot reach consensus")
        return value

    @field_validator("A_ii", "A_ij", "B", "K_ii", "K_ij")
    @classmethod
    def _resolves(cls, value: Gain | None, info: ValidationInfo) -> Gain | None:
        links = info.data.get("links")
        if links is None:        # the links' own error comes first
            return value
        key = info.field_name or ""
        model = (info.context or {}).get(MODEL_CONTEXT)
        names = link_pairs(links) if key in PAIR_KEYS else list(setup_of(info).robots)
        resolve(key, value, getattr(model, key, None), names)
        return value


@dataclass
class CaseData:
    """One case resolved: who talks to whom and every robot's eq. 1/2 matrices."""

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


def case_data(name: str, case: Case, model: ModelSection,
              robots: Mapping[str, RobotSpec]) -> CaseData:
    """``case`` over ``model``, resolved for every robot and link (validated already)."""
    names, pairs = list(robots), link_pairs(case.links)

    def get(key: str, over: Sequence[Any]) -> dict[Any, np.ndarray]:
        return resolve(key, getattr(case, key), getattr(model, key), over)

    return CaseData(name, case.description, neighbours_of(case.links, names),
                    A_ii=get("A_ii", names), B=get("B", names), K_ii=get("K_ii", names),
                    A_ij=get("A_ij", pairs), K_ij=get("K_ij", pairs))


# controllers ----------------------------------------------------------------------------------
class CollisionAvoidance(Section):
    """``controllers.<name>.collision_avoidance``: u_ca,i = L Σ_j (1/d_ij − 1/influence_m)
    (p_i − p_j)/d_ij for d_ij < influence_m, from the neighbours' delivered samples."""

    enabled: bool = Field(True, description="add the repulsion u_ca to eq. 2")
    L: float = Field(0.1, ge=0, description="repulsion coefficient (the paper's L) [m²/s]")
    influence_m: float = Field(0.15, gt=0, description="distance beyond which the repulsion is "
                               "zero; below the final spacing or the group cannot settle [m]")
    safety_distance_m: float = Field(0.1, gt=0, validate_default=True, description=(
        "d_s, the claim checked: the minimum pairwise distance stays above it [m]"))
    position_estimate: Literal["extrapolated", "delayed"] = Field(
        "extrapolated", description="a neighbour's position: extrapolated, delivered position + "
        "age × delivered velocity; delayed, the delivered position as is")
    fresh_samples_only: bool = Field(True, description="a neighbour enters the repulsion only "
                                     "in a period that brought a new sample of it")

    @field_validator("safety_distance_m")
    @classmethod
    def _below_influence(cls, value: float, info: ValidationInfo) -> float:
        influence = info.data.get("influence_m")
        if info.data.get("enabled") and influence is not None and value >= influence:
            raise ValueError(f"must be below influence_m ({influence:g} m): the repulsion must "
                             "act before the safety distance is reached")
        return value


class NoCollisionAvoidance(CollisionAvoidance):
    """The ablation's ``collision_avoidance``: its settings, never enabled."""

    enabled: bool = Field(False, description="always false: the ablation runs without u_ca")

    @field_validator("enabled")
    @classmethod
    def _off(cls, value: bool) -> bool:
        if value:
            raise ValueError("no_collision_avoidance runs without repulsion")
        return value


class Controller(Section):
    """``controllers.delayed_consensus``: the reconstructed eq. 2."""

    coupling: CouplingForm = Field("relative", description="relative: neighbour terms on "
                                   "x_i(t) − x_j(t − τ); absolute: on x_j(t − τ) (eq. 1 "
                                   "literally)")
    collision_avoidance: CollisionAvoidance = Field(
        default_factory=CollisionAvoidance, description="the repulsion from close neighbours")


class NoCAController(Controller):
    """``controllers.no_collision_avoidance``: the same law without u_ca (an ablation)."""

    collision_avoidance: NoCollisionAvoidance = Field(
        default_factory=NoCollisionAvoidance, description="its d_s is still the claim checked")


class UncoupledController(Controller):
    """``controllers.uncoupled``: the negative control, K_ij = A_ij = 0 on every link.

    Each robot runs K_ii x_i + u_ca on its own line (it still hears its neighbours, for the
    repulsion and the sample ages); every check that rests on the coupling must fail for it."""


ControllerName = Literal["delayed_consensus", "no_collision_avoidance", "uncoupled"]


class Controllers(Section):
    """``controllers``: the controllers run on every case, in the file's order."""

    delayed_consensus: Controller | None = Field(None, description="eq. 2 with u_ca")
    no_collision_avoidance: NoCAController | None = Field(
        None, description="eq. 2 without u_ca (an ablation)")
    uncoupled: UncoupledController | None = Field(
        None, description="K_ij = A_ij = 0: each robot on its own line (the negative control)")
    _order: tuple[ControllerName, ...] = PrivateAttr(default=())

    @model_validator(mode="wrap")
    @classmethod
    def _file_order(cls, data: Any, handler: ValidatorFunctionWrapHandler) -> Controllers:
        section: Controllers = handler(data)
        given = [n for n in data if getattr(section, str(n), None) is not None]
        if not given:
            raise ValueError("expected a mapping of controllers (delayed_consensus, "
                             "no_collision_avoidance, uncoupled)")
        section._order = tuple(given)
        return section

    def items(self) -> Iterator[tuple[str, Controller]]:
        for name in self._order:
            ctrl = getattr(self, name)
            assert ctrl is not None
            yield name, ctrl


# metrics, plots, the whole study -------------------------------------------------------------
class Metrics(Section):
    """``metrics``: what counts as consensus, common velocity and a collision."""

    threshold_m: float = Field(0.01, gt=0, description="consensus: max_i,axis |x_i1| (offsets "
                               "from the references) below it for good [m]")
    window_s: float = Field(2.0, gt=0, description="the velocity spread is averaged over the "
                            "run's last window_s [s]")
    collision_distance_m: float = Field(0.075, ge=0, description="closer than this is a "
                                        "collision (an e-puck's diameter) [m]")
    velocity_tolerance_m_s: float = Field(0.01, gt=0, description="common velocity: the "
                                          "final velocity spread below it [m/s]")
    tau_s: float = Field(1.0, ge=0, description="the paper's τ: the bus must deliver the "
                         "neighbours' states this late [s]")
    agreement_ratio: float = Field(0.9, gt=0, description="agreement under the bias: the final "
                                   "disagreement below this fraction of the isolated robots' "
                                   "[unitless]")
    delay_effect_min: float = Field(0.01, gt=0, description="τ changes the control: eq. 2 on "
                                    "τ-old samples differs from eq. 2 on current states by at "
                                    "least this at some tick [u units]")


class Disturbance(Section):
    """``disturbance``: the agreement test. Every case also runs with a constant bias added to
    each robot's input along B (a per-robot actuator offset; simulated plant only), under every
    controller: the run ``<case>+bias-<controller>``. Isolated robots settle at
    x̄_i = −(A_ii + B K_ii)⁻¹ B b_i, apart; only the coupling can bring them together."""

    bias: dict[str, Annotated[Vec2, Entry]] = Field(
        description="ROBOT: [b_x, b_y], the bias on the x and y axes [u units]; robots not "
        "named get none")

    @field_validator("bias", mode="before")
    @classmethod
    def _robots(cls, value: Any, info: ValidationInfo) -> Any:
        if not isinstance(value, dict):
            return value
        robots = setup_of(info).robots
        return {k: _Rejected(p) if (p := _not_a_robot(k, robots) or _vector_problem(v)) else v
                for k, v in value.items()}


class Certificate(Section):
    """``certificate``: per case, the sampled delay system's spectral radius at τ, the largest
    stable τ and the Jensen Lyapunov–Krasovskii LMI (hil/control/delay_certificate.py), for the
    model as printed and as reconstructed (this file's B and coupling)."""

    printed_B: Vec2 | None = Field(  # noqa: N815 (the paper's B)
        None, description="B as the paper prints it, when the file deviates (null: model.B) "
        "[unitless]")
    printed_coupling: CouplingForm = Field("absolute", description="the printed closed loop's "
                                           "coupling (eq. 1 literally: absolute)")
    max_delay_s: float = Field(3.0, gt=0, description="the largest τ scanned for the stable "
                               "range [s]")

    @field_validator("printed_B", mode="before")
    @classmethod
    def _two(cls, value: Any) -> Any:
        return value if value is None else _shaped(value, False)


class Plots(Section):
    """``plots``: the group-movement figure."""

    snapshots_s: list[float] = Field(default_factory=lambda: [0.0, 4.0, 8.0], description=(
        "times at which the group is marked on the trajectories [s]"))


class P2Config(Section):
    """Paper P2's top-level sections."""

    references: References = Field(description="the moving reference points")
    model: ModelSection = Field(description="eq. 1/2 data shared by the cases")
    cases: dict[str, Annotated[Case, Entry]] = Field(
        description="the cases, by name (identifiers, e.g. closed_chain)")
    controllers: Controllers = Field(description="the controllers run on every case")
    disturbance: Disturbance | None = Field(None, description="the per-robot bias of the "
                                            "agreement test (null: no biased runs)")
    certificate: Certificate = Field(default_factory=Certificate,
                                     description="the delay-stability certificate's settings")
    metrics: Metrics = Field(default_factory=Metrics, description="the metrics' thresholds")
    plots: Plots = Field(default_factory=Plots, description="the figures' settings")

    @field_validator("cases", mode="before")
    @classmethod
    def _names(cls, value: Any, info: ValidationInfo) -> Any:
        if info.context is not None:     # each case resolves its gains over the model section
            info.context[MODEL_CONTEXT] = info.data.get("model")
        if not isinstance(value, dict):
            return value
        return {k: v if isinstance(k, str) and k.isidentifier() else
                _Rejected("case names must be identifiers (e.g. closed_chain)")
                for k, v in value.items()}

    @field_validator("cases")
    @classmethod
    def _some(cls, value: dict[str, Case]) -> dict[str, Case]:
        if not value:
            raise ValueError("expected a mapping of cases (e.g. closed_chain, open_chain)")
        return value
