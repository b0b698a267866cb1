"""P3's sections: the reference, the controllers, the feed-forward network, the cases and how
the paper scores; every key with its type, unit, range, default and doc line.

Per-joint values (gains, bounds) are one number for both joints or a list [joint 1, joint 2].
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import (
    BeforeValidator,
    ValidationError,
    ValidationInfo,
    create_model,
    field_validator,
    model_validator,
)
from pydantic_core import InitErrorDetails, PydanticCustomError

from hil.control.feedforward import FeedForwardNet
from hil.control.scara import AdaptiveGain, FlcGains, PdGains, SineReference
from hil.schema import Field, Section
from hil.studies.base import RobotSection, setup_of
from sim_backends.scara import ScaraParams

INITIAL_KEYS = ("q1_rad", "q2_rad", "dq1_rad_s", "dq2_rad_s")


def _error_at(model: str, field: str, value: Any, message: str,
              prefix: tuple[str, ...] = ()) -> ValidationError:
    """A validation error at ``field`` of ``model`` (a model validator's error keeps its line)."""
    return ValidationError.from_exception_data(model, [InitErrorDetails(
        type=PydanticCustomError("value_error", "{message}", {"message": message}),
        loc=(*prefix, field), input=value)])


def _both_joints(value: Any) -> Any:
    return [value, value] if isinstance(value, int | float) and not isinstance(value, bool) \
        else value


#: A per-joint value: one number for both joints, or a list of two [joint 1, joint 2].
Pair = Annotated[list[Annotated[float, Field(ge=0)]], BeforeValidator(_both_joints),
                 Field(min_length=2, max_length=2)]


def _joints(what: str, unit: str) -> str:
    return f"{what}, >= 0: one number for both joints or [joint 1, joint 2] {unit}"


def pair(value: list[float]) -> tuple[float, float]:
    return float(value[0]), float(value[1])


class P3Robot(RobotSection):
    """``robots.<name>``: the SCARA arm, its joint state at t = 0."""

    model: Literal["scara"] = Field(description="the plant: the 2-axis SCARA "
                                    "(sim_backends/scara.py)")
    initial: dict[str, float] = Field(
        default_factory=dict, description="joint state at t = 0: q1_rad, q2_rad [rad], "
        "dq1_rad_s, dq2_rad_s [rad/s] (missing ones are 0)")

    @field_validator("initial")
    @classmethod
    def _joint_quantities(cls, value: dict[str, float]) -> dict[str, float]:
        bad = sorted(set(value) - set(INITIAL_KEYS))
        if bad:
            raise ValueError(f"unknown initial quantity '{bad[0]}' ({', '.join(INITIAL_KEYS)})")
        return value


class Reference(Section):
    """``reference``: θ_d(t) = offset + amplitude · sin(2π f t) on both joints (eq. 1)."""

    amplitude_deg: float = Field(50.0, ge=0, le=135, description="amplitude of the sine [deg]")
    frequency_hz: float = Field(0.056, gt=0, description="frequency of the sine [Hz]")
    offset_deg: float = Field(0.0, ge=-135, le=135, description="offset of the sine [deg]")

    def sine(self) -> SineReference:
        return SineReference(amplitude_rad=math.radians(self.amplitude_deg),
                             frequency_hz=self.frequency_hz,
                             offset_rad=math.radians(self.offset_deg))


class PdController(Section):
    """``controllers.<name>`` of kind pd: U = −(K_p e + K_d ė) (eq. 5)."""

    kind: Literal["pd"] = Field(description="the control law: pd")
    enabled: bool = Field(True, description="false leaves the controller out of the runs")
    kp: Pair = Field(description=_joints("proportional gain K_p", "[N·m/rad]"))
    kd: Pair = Field(description=_joints("derivative gain K_d", "[N·m·s/rad]"))

    def gains(self) -> PdGains:
        return PdGains(pair(self.kp), pair(self.kd))


class FlcController(Section):
    """``controllers.<name>`` of kind flc: u = −k [tanh(2 a1 e) + tanh(2 a2 ė)] (eq. 10)."""

    kind: Literal["flc"] = Field(description="the control law: flc")
    enabled: bool = Field(True, description="false leaves the controller out of the runs")
    k: Pair = Field(description=_joints("fuzzy output gain k", "[N·m]"))
    a1: Pair = Field(description=_joints("error scale a1", "[1/rad]"))
    a2: Pair = Field(description=_joints("error-rate scale a2", "[s/rad]"))

    def gains(self) -> FlcGains:
        return FlcGains(pair(self.k), pair(self.a1), pair(self.a2))


class _Anfc(FlcController):
    """``controllers.<name>`` of kind anfc: the FLC with an adapted k plus the ANN feed-forward;
    dk/dt = γ(|e| + λ|ė|), k ∈ [k_min, k_max], k(0) = ``k`` (eq. 15, reconstructed)."""

    kind: Literal["anfc"] = Field(description="the control law: anfc")  # type: ignore[assignment]
    k_min: Pair = Field(description=_joints("lower bound of the adapted gain", "[N·m]"))
    k_max: Pair = Field(description=_joints("upper bound of the adapted gain", "[N·m]"))
    gamma: Pair = Field(description=_joints("adaptation rate γ", "[N·m/(rad·s)]"))

    @model_validator(mode="after")
    def _k_within_bounds(self) -> _Anfc:
        if any(lo > k or k > hi for lo, k, hi in zip(self.k_min, self.k, self.k_max,
                                                      strict=True)):
            raise _error_at("AnfcController", "k", self.k, "k must lie within [k_min, k_max]")
        return self

    def adaptation(self) -> AdaptiveGain:
        return AdaptiveGain(pair(self.gamma), pair(getattr(self, "lambda")), pair(self.k_min),
                            pair(self.k_max))


if TYPE_CHECKING:
    AnfcController = _Anfc
else:  # ``lambda`` is a Python keyword: a field of that name (not an alias, so that hints
    # and the generated reference say 'lambda') can only be added this way
    AnfcController = create_model("AnfcController", __base__=_Anfc, __doc__=_Anfc.__doc__, **{
        "lambda": (Pair, Field(description=_joints("weight λ of the error rate", "[s]")))})


Controller = Annotated[PdController | FlcController | AnfcController, Field(discriminator="kind")]
_KINDS: dict[str, type[Section]] = {"pd": PdController, "flc": FlcController,
                                    "anfc": AnfcController}


def _by_kind(name: str, entry: Any) -> Any:
    """``entry`` validated as its kind's model, errors located at ``<name>.<key>``.

    A discriminated union would do this, but its errors carry the kind in their location,
    which ``hil.schema`` turns into ``controllers.PD.pd.kd`` when the key is missing: the kind
    stays only where the schema skips it (and finds the model for an unknown key's hint);
    unknown keys are reported before missing ones."""
    if not isinstance(entry, dict):
        return entry  # the union's own error: expected a mapping
    kind = entry.get("kind")
    if kind not in _KINDS:
        message = "missing required field" if kind is None else \
            f"'{kind}' is not one of {', '.join(sorted(_KINDS))}"
        raise _error_at("controllers", "kind", kind, message, prefix=(name,))
    try:
        return _KINDS[kind].model_validate(entry)
    except ValidationError as exc:
        raise ValidationError.from_exception_data("controllers", [InitErrorDetails(
            type=PydanticCustomError(err["type"], err["msg"], err.get("ctx")),
            loc=(name, kind, *err["loc"]) if err["loc"] and err["loc"][0] in entry
            else (name, *err["loc"]), input=err["input"])
            for err in sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
        ]) from None


class Feedforward(Section):
    """``feedforward``: the ANFC's trained 4-10-2 network (``hil train-feedforward``)."""

    path: str = Field(description="the network's .npz file, relative to the experiment file's "
                      "folder")

    def resolved(self, base_dir: Path) -> Path:
        path = Path(self.path)
        return path if path.is_absolute() else base_dir / path


_UNITS = (("_nm_s_rad", "N·m·s/rad"), ("_kg_m2", "kg·m²"), ("_rad_s", "rad/s"), ("_nm", "N·m"),
          ("_kg", "kg"), ("_rad", "rad"), ("_m", "m"), ("_s", "s"))


def _unit(name: str) -> str:
    return next((u for suffix, u in _UNITS if name.endswith(suffix)), "")


if TYPE_CHECKING:
    PlantOverrides = Section
else:  # ``cases.<name>.plant``: one optional override per ``ScaraParams`` field (same names)
    PlantOverrides = create_model(
        "PlantOverrides", __base__=Section, __doc__="plant parameter overrides of a case",
        **{f.name: (float | None, Field(None, description=f"the arm's {f.name} (default "
                                        f"{f.default:g}, sim_backends/scara.py) "
                                        f"[{_unit(f.name)}]"))
           for f in dataclasses.fields(ScaraParams)})


class Case(Section):
    """``cases.<name>``: a run condition of every controller."""

    plant: PlantOverrides = Field(default_factory=PlantOverrides,
                                  description="plant parameters overriding ScaraParams")

    def overrides(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.plant.model_dump(exclude_none=True).items()}


class Paper(Section):
    """``paper``: how the paper scores (it publishes bar charts only, no numbers)."""

    emax_after_s: float = Field(2.0, ge=0, description="e_max is taken after this time [s]")
    figures: str = Field("", description="the paper's figures this file reproduces (free text)")
    claim: str = Field("", description="the paper's claim, as checked (free text)")


class P3Config(Section):
    """P3's top-level sections."""

    reference: Reference = Field(default_factory=Reference, description="the desired "
                                 "joint trajectory")
    controllers: dict[str, Controller] = Field(description="the controllers, by name (run in "
                                               "this order)")
    feedforward: Feedforward | None = Field(None, validate_default=True, description="the "
                                            "ANFC's feed-forward network (needed by anfc only)")
    cases: dict[str, Case] = Field(default_factory=lambda: {"paper": {}}, validate_default=True,
                                   description="run conditions, by name: plant overrides")
    paper: Paper = Field(default_factory=Paper, description="how the paper scores")

    @field_validator("cases", mode="before")
    @classmethod
    def _empty_case(cls, value: Any) -> Any:
        return {k: {} if v is None else v for k, v in value.items()} \
            if isinstance(value, dict) else value

    @field_validator("controllers", mode="before")
    @classmethod
    def _each_by_kind(cls, value: Any) -> Any:
        return {k: _by_kind(k, v) for k, v in value.items()} if isinstance(value, dict) \
            else value

    @field_validator("controllers")
    @classmethod
    def _some_enabled(cls, value: dict[str, Controller]) -> dict[str, Controller]:
        if not any(c.enabled for c in value.values()):
            raise ValueError("no controllers")
        return value

    @field_validator("feedforward")
    @classmethod
    def _loadable(cls, value: Feedforward | None, info: ValidationInfo) -> Feedforward | None:
        anfc = [n for n, c in (info.data.get("controllers") or {}).items()
                if c.kind == "anfc" and c.enabled]
        if not anfc:
            return value
        if value is None:
            raise ValueError(f"missing required field (the anfc controller {anfc[0]} needs it)")
        path = value.resolved(setup_of(info).base_dir)
        if not path.is_file():
            raise _error_at("Feedforward", "path", value.path, f"no feed-forward file '{path}' (a "
                            "relative path starts at the experiment file's folder): make one "
                            "with `hil train-feedforward PD_RUN_DIR -o FILE`")
        try:
            FeedForwardNet.load(path)
        except (OSError, ValueError) as exc:
            raise _error_at("Feedforward", "path", value.path,
                            f"cannot load '{path}': {exc}") from None
        return value
