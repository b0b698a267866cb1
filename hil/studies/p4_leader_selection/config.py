"""The P4 leader-selection study's sections (experiments/p4_leader_selection.yaml shows them).

A FIS's rules name the sets of its inputs (in the order the file gives ``inputs``) and of its
output; the paper's picks name FIS, cases and vehicles: validators of the models that hold
both, placed at the entry they are about (``error_at``).
"""

from __future__ import annotations

import math
from typing import Any, Literal, get_args

from pydantic import PrivateAttr, ValidationInfo, field_validator, model_validator

from hil.config import kind_of
from hil.control.leader_selection import INPUTS, FISSpec, SetSpec, VariableSpec, build_fis
from hil.control.mamdani import DEFUZZ, MF, MF_KINDS, Rule
from hil.schema import Field
from hil.studies.base import setup_of
from hil.studies.p4_formation.config import (
    P4Robot,
    Section,
    VehicleSection,
    error_at,
    missing_at,
    unknown_at,
)

DONT_CARE = "-"
HEURISTIC = "heuristic"
Defuzz = Literal["centroid", "mom", "som", "lom", "bisector"]
assert set(get_args(Defuzz)) == set(DEFUZZ)

__all__ = ["LeaderSelectionConfig", "P4Robot", "VehicleSection"]


class Selection(Section):
    """``selection``: how the metrics and the pick are formed."""

    line_of_travel_deg: float = Field(45.0, description="the known direction of the "
                                      "formation's travel [deg]")
    ddof: int = Field(0, ge=0, le=1, description="σ of eqs. 7, 9 over the vehicles: 0 "
                      "population, 1 sample [1]")
    tie_tol: float = Field(0.01, ge=0, description="LCs within this of the largest count as "
                           "tied (pick: the lowest index) [LC, 0-1]")
    decide_at: Literal["initial", "final"] = Field("initial", description="the vote compared "
                                                   "with the thesis: the first or last tick's")
    motion: Literal["turn_to_line", "hold"] = Field("turn_to_line", description=(
        "turn_to_line: keep the speed, command the line's heading (the testing algorithm); "
        "hold: keep the initial velocity"))


class VehicleState(Section):
    """``cases.<case>.vehicles.<name>``: a vehicle's start."""

    x_m: float = Field(description="position x [m]")
    y_m: float = Field(description="position y [m]")
    vx_m_s: float = Field(description="velocity x (not both 0: the heading defines α) [m/s]")
    vy_m_s: float = Field(description="velocity y [m/s]")

    @model_validator(mode="after")
    def _moving(self) -> VehicleState:
        if math.hypot(self.vx_m_s, self.vy_m_s) == 0:
            raise error_at(("vx_m_s",), "a vehicle at rest has no heading (α undefined)",
                           self.vx_m_s)
        return self


class SelectionCase(Section):
    """``cases.<case>``: every vehicle's position and velocity (Tables 4, 6, 9)."""

    description: str = Field("", description="free text, printed with the results")
    vehicles: dict[str, VehicleState] = Field(description="every robot of the file by name")

    @field_validator("vehicles")
    @classmethod
    def _every_robot(cls, value: dict[str, VehicleState],
                     info: ValidationInfo) -> dict[str, VehicleState]:
        robots = setup_of(info).robots
        for name in value:
            if name not in robots:
                raise unknown_at((name,))
        for name in robots:
            if name not in value:
                raise missing_at((name,))
        return value


def _set_spec(name: str, value: Any) -> SetSpec:
    """``[kind, numbers...]`` checked where it is written (a break-point error at the set)."""
    if not isinstance(value, list) or not value:
        raise error_at((name,), "expected [kind, numbers...]", value)
    kind = value[0]
    if not isinstance(kind, str):
        raise error_at((name, 0), f"expected a string, got {kind_of(kind)}", kind)
    if kind not in MF_KINDS:
        raise error_at((name, 0), f"'{kind}' is not one of {', '.join(sorted(MF_KINDS))}", kind)
    for i, x in enumerate(value[1:], start=1):
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise error_at((name, i), f"expected a number, got {kind_of(x)}", x)
    spec = SetSpec(kind, tuple(float(x) for x in value[1:]))
    try:
        MF(spec.kind, spec.params)
    except ValueError as exc:
        raise error_at((name,), str(exc), value) from None
    return spec


class Variable(Section):
    """A linguistic variable: its universe and sets."""

    range: list[float] = Field(description="[lo, hi] of the universe (the input's unit: deg "
                               "for α, none for d_pern/d_parn and LC)")
    sets: dict[str, list[str | float]] = Field(description="set name → [tri, a, b, c] | "
                                               "[trap, a, b, c, d] | [gauss, mean, sigma]")

    @field_validator("range")
    @classmethod
    def _range(cls, value: list[float]) -> list[float]:
        if len(value) != 2:
            raise ValueError(f"expected 2 numbers, got {len(value)}")
        if not value[1] > value[0]:
            raise ValueError(f"empty range [{value[0]:g}, {value[1]:g}]")
        return value

    @field_validator("sets", mode="before")
    @classmethod
    def _sets(cls, value: Any) -> Any:
        if isinstance(value, dict):
            if not value:
                raise ValueError("at least one set is needed")
            for name, item in value.items():
                _set_spec(str(name), item)
        return value

    def spec(self, name: str) -> VariableSpec:
        return VariableSpec(name, self.range[0], self.range[1],
                            {k: _set_spec(k, v) for k, v in self.sets.items()})


class Inputs(Section):
    """``fis.<name>.inputs``: the FIS's inputs, in the order its rules name them."""

    alpha_deg: Variable | None = Field(None, description="signed α, the heading against the "
                                       "line of travel [deg]")
    abs_alpha_deg: Variable | None = Field(None, description="|α| [deg]")
    d_pern: Variable | None = Field(None, description="|eq. 7|: the normalised perpendicular "
                                    "distance to the centroid line [σ units]")
    d_parn: Variable | None = Field(None, description="eq. 9: the normalised parallel "
                                    "distance along the line [σ units]")
    _order: list[str] = PrivateAttr(default_factory=list)

    @model_validator(mode="wrap")
    @classmethod
    def _keep_order(cls, data: Any, handler: Any) -> Inputs:
        inputs: Inputs = handler(data)
        inputs._order = [str(k) for k in data] if isinstance(data, dict) else []
        if not inputs._order:
            raise ValueError("at least one input is needed")
        return inputs

    def specs(self) -> list[VariableSpec]:
        """Every input given, in the file's order."""
        out = []
        for name in self._order:
            var = getattr(self, name)
            assert isinstance(var, Variable) and name in INPUTS
            out.append(var.spec(name))
        return out


def _rule(i: int, words: list[str], inputs: list[VariableSpec], output: VariableSpec) -> Rule:
    if len(words) != len(inputs) + 1:
        raise error_at((i,), f"expected {len(inputs) + 1} names (a set or '-' per input "
                       f"{', '.join(v.name for v in inputs)}, then the output set)", words)
    when = []
    for var, word in zip(inputs, words[:-1], strict=True):
        if word == DONT_CARE:
            continue
        if word not in var.sets:
            raise error_at((i,), f"input '{var.name}' has no set '{word}' "
                           f"(sets: {', '.join(var.sets)})", words)
        when.append((var.name, word))
    if not when:
        raise error_at((i,), "a rule needs at least one input set", words)
    if words[-1] not in output.sets:
        raise error_at((i,), f"output has no set '{words[-1]}' (sets: "
                       f"{', '.join(output.sets)})", words)
    return Rule(tuple(when), words[-1])


class FISSection(Section):
    """``fis.<name>``: one leader-capability FIS (AND product, implication min, aggregation
    probor)."""

    label: str = Field("", description="the FIS's name in the figures")
    weighted: bool = Field(True, description="LC scaled by the parallel-rank weight w_par "
                           "(eq. 5)")
    defuzz: Defuzz = Field("mom", description="defuzzification of the LC output")
    resolution: int = Field(1001, ge=11, description="samples of the output universe "
                            "[points]")
    inputs: Inputs = Field(description="the inputs by name, in the order the rules use")
    output: Variable = Field(description="the leader capability LC [0-1]")
    rules: list[list[str]] = Field(description="a set name or '-' (don't care) per input, "
                                   "then the output set")

    @field_validator("rules")
    @classmethod
    def _rules(cls, value: list[list[str]], info: ValidationInfo) -> list[list[str]]:
        inputs, output = info.data.get("inputs"), info.data.get("output")
        if inputs is not None and output is not None:
            specs, out = inputs.specs(), output.spec("LC")
            for i, words in enumerate(value):
                _rule(i, words, specs, out)
        if not value:
            raise ValueError("at least one rule is needed")
        return value

    def spec(self) -> FISSpec:
        inputs, output = self.inputs.specs(), self.output.spec("LC")
        rules = [_rule(i, w, inputs, output) for i, w in enumerate(self.rules)]
        return FISSpec(tuple(inputs), output, tuple(rules), weighted=self.weighted,
                       defuzz=self.defuzz, resolution=self.resolution, label=self.label)


Picks = str | list[str]


class SelectionChecks(Section):
    """``checks``: the count of published picks and the negative control."""

    min_picks: int = Field(10, ge=0, description="the FIS together must reproduce at least "
                           "this many published picks; the heuristic must not [picks]")
    heuristic: bool = Field(True, description="also run the negative control 'heuristic' "
                            "(smallest |α|, then furthest along the line) on every case with "
                            "a published pick, scored against every FIS's pick of the case")


class LeaderSelectionConfig(Section):
    """The P4 leader-selection study's top-level sections."""

    vehicle: VehicleSection = Field(default_factory=VehicleSection,
                                    description="the vehicle model of every robot")
    selection: Selection = Field(default_factory=Selection,
                                 description="how the metrics and the pick are formed")
    cases: dict[str, SelectionCase] = Field(description="the test cases by name")
    fis: dict[str, FISSection] = Field(description="the leader-capability FIS by name "
                                       "('heuristic' is the negative control's)")
    paper: dict[str, dict[str, Picks]] = Field(
        default_factory=dict, description="published picks per FIS and case: a vehicle, or "
        "a list of vehicles for a tie; only these (case, FIS) are run (every case for a FIS "
        "not listed)")
    checks: SelectionChecks = Field(default_factory=SelectionChecks,
                                    description="the pick count and the negative control")

    @field_validator("cases")
    @classmethod
    def _cases(cls, value: dict[str, SelectionCase]) -> dict[str, SelectionCase]:
        if not value:
            raise ValueError("at least one case is needed")
        return value

    @field_validator("fis")
    @classmethod
    def _fis(cls, value: dict[str, FISSection]) -> dict[str, FISSection]:
        if not value:
            raise ValueError("at least one FIS is needed")
        if HEURISTIC in value:
            raise error_at((HEURISTIC,), f"'{HEURISTIC}' is the negative control's name")
        for name, section in value.items():
            try:
                build_fis(section.spec())
            except ValueError as exc:
                raise error_at((name,), str(exc)) from None
        return value

    @field_validator("paper")
    @classmethod
    def _paper(cls, value: dict[str, dict[str, Picks]],
               info: ValidationInfo) -> dict[str, dict[str, Picks]]:
        fis, cases = info.data.get("fis"), info.data.get("cases")
        robots = setup_of(info).robots
        for fname, picks in value.items():
            if fis is not None and fname not in fis:
                raise error_at((fname,), f"unknown FIS '{fname}' (the fis section has "
                               f"{', '.join(fis)})")
            for cname, pick in picks.items():
                if cases is not None and cname not in cases:
                    raise error_at((fname, cname), f"unknown case '{cname}' (cases: "
                                   f"{', '.join(cases)})", pick)
                for v in [pick] if isinstance(pick, str) else pick:
                    if v not in robots:
                        raise error_at((fname, cname), f"'{v}' is not a vehicle "
                                       f"({', '.join(robots)})", pick)
        return value
