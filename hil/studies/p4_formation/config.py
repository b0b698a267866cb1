"""The P4 formation study's sections (experiments/p4_formation_linear.yaml shows every key).

Rules across sections (a case's tuning, its followers, the leader's speed against the tuning's
V_max, the FIS sets each tuning builds for each follower) are validators of ``P4FormationConfig``:
its fields are validated in order, so each sees the sections above it in ``info.data``. Their
errors name the entry they are about (``error_at``), not the whole section.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, Literal

import numpy as np
from pydantic import ValidationInfo, field_validator, model_validator

from hil.control.formation_p4 import FormationFIS, Tuning
from hil.schema import Field, Section, error_at, missing_at, unknown_at
from hil.studies.base import RobotSection, setup_of
from hil.studies.p4_formation.agents import LeaderMotion


class VehicleSection(Section):
    """``vehicle``: the turn-rate-limited vehicle of thesis §3.2 (sim_backends/vehicle.py)."""

    r_limit_m: float = Field(20.0, gt=0, description="minimum turn radius: turn rate "
                             "V/r_limit [m]")
    k_m_s_per_deg: float = Field(0.05, gt=0, description="speed lost per degree turned "
                                 "(γ' = k γ) [m/s/deg]")
    min_turn_speed_m_s: float = Field(1.0, gt=0, description="a vehicle slower than this "
                                      "turns as if it moved at this speed [m/s]")


class P4Robot(RobotSection):
    """``robots.<name>``: a paper-P4 vehicle (formation control and leader selection alike);
    its initial state is per case."""

    model: Literal["vehicle"] = Field(description="the paper-P4 vehicle (sim device "
                                      "vehicle+sim://)")
    initial: dict[str, float] = Field(default_factory=dict, description=(
        "leave empty: initial states are given per case (in cases)"))

    @field_validator("initial")
    @classmethod
    def _per_case(cls, value: dict[str, float]) -> dict[str, float]:
        if value:
            raise ValueError("leave empty: initial states are given per case (in cases)")
        return value


# formation -----------------------------------------------------------------------------------
class Desired(Section):
    """``formation.followers.<name>``: the follower's place in the leader's frame."""

    dr_des_m: float = Field(description="desired down-range position DR_des, along the "
                            "leader's velocity (non-zero) [m]")
    cr_des_m: float = Field(description="desired cross-range position CR_des, > 0 to the "
                            "leader's left (non-zero) [m]")

    @field_validator("dr_des_m", "cr_des_m")
    @classmethod
    def _non_zero(cls, value: float) -> float:
        if value == 0:
            raise ValueError("must be non-zero (percent errors divide by it)")
        return value


class Formation(Section):
    """``formation``: who leads, where each follower belongs, when a follower recomputes."""

    leader: str = Field(description="the leader robot (role 'leader')")
    followers: dict[str, Desired] = Field(description="every other robot: its desired DR/CR "
                                          "position [m]")
    recompute: Literal["on_update", "every_tick"] = Field("on_update", description=(
        "on_update: a follower recomputes its command when a new leader sample arrives (once "
        "per Δt, the thesis' loop) and holds it; every_tick: each period from the held sample"))
    guard: bool = Field(True, description="if the Velocity FIS still leaves |V_F| > V_max, "
                        "scale the CR part down (our safety net; guard_scale < 1 in commands)")

    @field_validator("leader")
    @classmethod
    def _leader(cls, value: str, info: ValidationInfo) -> str:
        robots = setup_of(info).robots
        if value not in robots:
            raise ValueError(f"'{value}' is not a robot of the file ({', '.join(robots)})")
        if robots[value].role != "leader":
            raise ValueError(f"robot '{value}' has role '{robots[value].role}', expected "
                             "'leader'")
        return value

    @field_validator("followers")
    @classmethod
    def _followers(cls, value: dict[str, Desired], info: ValidationInfo) -> dict[str, Desired]:
        if not value:
            raise ValueError("expected a mapping FOLLOWER: {dr_des_m, cr_des_m}")
        robots, leader = setup_of(info).robots, info.data.get("leader")
        for name in value:
            if name not in robots or name == leader:
                raise error_at((name,), f"'{name}' is not a follower robot of the file")
        for name in robots:
            if name != leader and name not in value and leader is not None:
                raise error_at((name,), f"robot '{name}' has no desired DR/CR position")
        return value


# tunings -------------------------------------------------------------------------------------
Range = list[float]


def _range(value: Range | None, error_range: bool = False) -> Range | None:
    if value is None:
        return value
    if len(value) != 2:
        raise ValueError(f"expected 2 numbers, got {len(value)}")
    lo, hi = value
    if not lo < hi:
        raise ValueError("expected [min, max] with min < max")
    if error_range and not lo < 0 < hi:
        raise ValueError("an error range must contain 0 strictly inside")
    return value


class TuningSection(Section):
    """``tunings.<name>``: Table 11's sets for one V_max (eqs. 17-29; velocity and leader-speed
    sets are our reconstruction of Figs. 40-42)."""

    v_max_m_s: float = Field(gt=0, description="the followers' speed limit V_max [m/s]")
    v_min_m_s: float | None = Field(None, lt=0, description="the lower end V_min of the "
                                    "velocity universe (default -V_max) [m/s]")
    dr_range_m: Range = Field(default_factory=lambda: [-1000.0, -10.0], description=(
        "[min, max] of the possible down-range positions (eq. 19) [m]"))
    cr_range_m: Range = Field(default_factory=lambda: [-1000.0, 1000.0], description=(
        "[min, max] of the possible cross-range positions (eq. 19) [m]"))
    e_dr_range_m: Range | None = Field(None, description="the DR error universe [min, max], "
                                       "0 inside (default: eq. 19 from dr_range_m) [m]")
    e_cr_range_m: Range | None = Field(None, description="the CR error universe [min, max], "
                                       "0 inside (default: eq. 19 from cr_range_m) [m]")
    nz_fraction: float = Field(0.1, gt=0, description="NZ half-width and NS/PS centre S as a "
                               "fraction of |desired| (eq. 17) [1]")
    c_m: float = Field(2.0 / 3.0, gt=0, description="NM/PM centres as a fraction of the error "
                       "range's ends [1]")
    c_h: float = Field(1.0, gt=0, description="NH/PH centres as a fraction of the error "
                       "range's ends [1]")
    v_s_fraction: float | None = Field(None, gt=0, le=1, description="NS/PS centre of the "
                                       "velocity and speed sets as a fraction of V_max "
                                       "(default 0.1) [1]")
    symmetric_velocity_ends: bool = Field(True, description="end velocity triangles centred "
                                          "on ±V_max (a fully fired PH gives V_max)")
    elastic_nz_fraction: float = Field(0.5, gt=0, description="with an elastic controller: "
                                       "NZ ends (and NS/PS start) at this fraction of S [1]")
    resolution: int = Field(501, ge=11, description="samples of each FIS's output "
                            "universe [points]")

    @field_validator("dr_range_m", "cr_range_m")
    @classmethod
    def _position_range(cls, value: Range) -> Range:
        _range(value)
        return value

    @field_validator("e_dr_range_m", "e_cr_range_m")
    @classmethod
    def _error_range(cls, value: Range | None) -> Range | None:
        return _range(value, error_range=True)

    def tuning(self) -> Tuning:
        """The controller's ``Tuning`` (desired DR/CR and elasticity are set per follower)."""
        def pair(r: Range | None) -> tuple[float, float] | None:
            return None if r is None else (r[0], r[1])

        vmax = self.v_max_m_s
        return Tuning(
            v_max_m_s=vmax, v_min_m_s=-vmax if self.v_min_m_s is None else self.v_min_m_s,
            dr_range_m=(self.dr_range_m[0], self.dr_range_m[1]),
            cr_range_m=(self.cr_range_m[0], self.cr_range_m[1]),
            e_dr_range_m=pair(self.e_dr_range_m), e_cr_range_m=pair(self.e_cr_range_m),
            nz_fraction=self.nz_fraction, c_m=self.c_m, c_h=self.c_h,
            v_s_center_m_s=None if self.v_s_fraction is None else self.v_s_fraction * vmax,
            symmetric_velocity_ends=self.symmetric_velocity_ends,
            elastic_nz_fraction=self.elastic_nz_fraction, resolution=self.resolution)


class ControllerSection(Section):
    """``controllers.<name>``: one variant of the fuzzy formation controller."""

    elastic: bool = Field(False, description="the elasticity feature (Table 23: DR rules "
                          "11/18/25 one set lower, NZ error sets without overlap)")
    velocity_fis: bool = Field(True, description="false: bypass the Velocity FIS (Table 14), "
                               "V_FCR goes out unlimited (a negative control)")
    guard: bool | None = Field(None, description="the |V_F| guard for this controller "
                               "(default: formation.guard)")
    negative_control: bool = Field(False, description="a broken controller the checks must "
                                   "reject: scored by its own checks, not the paper's")
    cases: list[str] | None = Field(None, description="run only on these cases (default: "
                                    "every case)")


# cases ---------------------------------------------------------------------------------------
def _angle(value: Any) -> Any:
    """A number, or a string such as 'pi/200', '2*pi' or 'pi' [rad/s]."""
    if not isinstance(value, str):
        return value
    text = value.replace(" ", "")
    try:
        if text.startswith("pi/"):
            return math.pi / float(text[3:])
        if text.endswith("*pi"):
            return float(text[:-3]) * math.pi
        if text == "pi":
            return math.pi
    except ValueError:
        pass
    raise ValueError(f"expected a number or 'pi/N', got '{value}'")


_MOTION_KEYS = {"linear": ("vx_m_s", "vy_m_s"), "sine": ("b_m_s", "a_m_s", "omega_rad_s")}


class LeaderPath(Section):
    """``cases.<case>.leader``: the leader's start and path (eqs. 33-37)."""

    motion: Literal["linear", "sine"] = Field(description="linear: constant velocity "
                                              "(eqs. 33-34); sine: L_x = b t, L_y = (a/ω) "
                                              "sin ωt from the start (eqs. 35-37)")
    x_m: float = Field(description="the leader's start x [m]")
    y_m: float = Field(description="the leader's start y [m]")
    vx_m_s: float | None = Field(None, description="linear: the velocity's x [m/s]")
    vy_m_s: float | None = Field(None, description="linear: the velocity's y [m/s]")
    b_m_s: float | None = Field(None, description="sine: the speed along x, b [m/s]")
    a_m_s: float | None = Field(None, description="sine: the amplitude of the y speed, a "
                                "[m/s]")
    omega_rad_s: float | None = Field(None, gt=0, description="sine: the angular frequency "
                                      "ω, a number or 'pi/N' [rad/s]")

    @field_validator("omega_rad_s", mode="before")
    @classmethod
    def _omega(cls, value: Any) -> Any:
        return _angle(value)

    @model_validator(mode="after")
    def _keys_of_the_motion(self) -> LeaderPath:
        mine = _MOTION_KEYS[self.motion]
        for kind, keys in _MOTION_KEYS.items():
            for key in keys:
                given = getattr(self, key) is not None
                if kind != self.motion and given:
                    raise error_at((key,), f"not a key of a {self.motion} motion (its keys: "
                                   f"{', '.join(mine)})", getattr(self, key))
                if kind == self.motion and not given:
                    raise missing_at((key,))
        return self

    def path(self) -> LeaderMotion:
        """The path as the agents and metrics use it (the other motion's keys stay 0)."""
        def num(value: float | None) -> float:
            return 0.0 if value is None else value

        if self.motion == "linear":
            return LeaderMotion("linear", self.x_m, self.y_m, vx_m_s=num(self.vx_m_s),
                                vy_m_s=num(self.vy_m_s))
        return LeaderMotion("sine", self.x_m, self.y_m, b_m_s=num(self.b_m_s),
                            a_m_s=num(self.a_m_s), omega_rad_s=num(self.omega_rad_s))


class Start(Section):
    """``cases.<case>.followers.<name>``: a follower's start."""

    x_m: float = Field(description="start x [m]")
    y_m: float = Field(description="start y [m]")


class Case(Section):
    """``cases.<case>``: one row of Tables 15/16/18: starts, leader path, tuning."""

    description: str = Field("", description="free text, printed with the results")
    tuning: str = Field(description="one of the tunings")
    leader: LeaderPath = Field(description="the leader's start and path")
    followers: dict[str, Start] = Field(description="every follower's start [m]")
    follower_velocity_m_s: list[float] = Field(description="[vx, vy]: every follower's "
                                               "initial velocity [m/s]")
    controllers: list[str] | None = Field(None, description="the controllers this case runs "
                                          "under (default: all)")

    @field_validator("follower_velocity_m_s")
    @classmethod
    def _pair(cls, value: list[float]) -> list[float]:
        if len(value) != 2:
            raise ValueError(f"expected 2 numbers, got {len(value)}")
        return value


# checks and the paper ------------------------------------------------------------------------
class Checks(Section):
    """``checks``: the claims checked over every run."""

    max_pct: float = Field(10.0, gt=0, description="every run's final %e_DR and %e_CR of "
                           "every follower stay below this (Tables 17/19/21/25) [%]")
    invariant_pairs: list[list[str]] = Field(default_factory=list, description=(
        "[CASE, ROTATED_CASE] pairs whose percent errors must be equal (rotation/translation "
        "invariance; pairs with a case not run are skipped)"))
    invariance_tol_pct: float = Field(0.01, gt=0, description="the largest difference of the "
                                      "percent errors within a pair [percent points]")
    max_guard_ticks: int = Field(0, ge=0, description="the |V_F| guard may act on at most "
                                 "this many ticks per follower and run (the Velocity FIS, not "
                                 "the guard, keeps |V_F| <= V_max) [ticks]")
    settle_order: list[list[str]] = Field(default_factory=list, description=(
        "groups of cases in the order the thesis says they converge (each group's slowest "
        "follower settles, below max_pct for good, before the next group's fastest); cases not "
        "run are skipped"))

    @field_validator("invariant_pairs")
    @classmethod
    def _pairs(cls, value: list[list[str]]) -> list[list[str]]:
        for i, pair in enumerate(value):
            if len(pair) != 2:
                raise error_at((i,), "a pair is [CASE, ROTATED_CASE]", pair)
        return value


class PaperErrors(Section):
    """``paper.<case>.<follower>``: the published final percent errors."""

    dr_pct: float = Field(ge=0, description="published %e_DR = |e_DR|/|DR_des|·100 [%]")
    cr_pct: float = Field(ge=0, description="published %e_CR = |e_CR|/|CR_des|·100 [%]")


def _check_tuning(name: str, tuning: Tuning, followers: dict[str, Desired]) -> None:
    for f, d in followers.items():
        try:   # build once to validate the sets (eqs. 17-29)
            FormationFIS(replace(tuning, dr_des_m=d.dr_des_m, cr_des_m=d.cr_des_m))
        except ValueError as exc:
            raise error_at((name,), f"follower {f}: {exc}") from None


def _check_case(name: str, case: Case, data: dict[str, Any]) -> None:
    """A case against the sections above it: its tuning, followers and controllers."""
    tunings: dict[str, TuningSection] | None = data.get("tunings")
    if tunings is not None:
        if case.tuning not in tunings:
            raise error_at((name, "tuning"), f"'{case.tuning}' is not one of "
                           f"{', '.join(sorted(tunings))}", case.tuning)
        vmax = tunings[case.tuning].v_max_m_s
        motion = case.leader.path()
        sp = max(math.hypot(*motion.velocity_m_s(t)) for t in np.linspace(0, 1000, 201))
        if sp > vmax:
            raise error_at((name, "leader"), f"leader speed {sp:.3g} m/s exceeds the tuning's "
                           f"V_max {vmax:g} m/s")
    formation: Formation | None = data.get("formation")
    if formation is not None:
        for f in case.followers:
            if f not in formation.followers:
                raise unknown_at((name, "followers", f))
        for f in formation.followers:
            if f not in case.followers:
                raise missing_at((name, "followers", f))
    controllers: dict[str, ControllerSection] | None = data.get("controllers")
    if controllers is not None:
        for i, c in enumerate(case.controllers or ()):
            if c not in controllers:
                raise error_at((name, "controllers", i), f"'{c}' is not one of "
                               f"{', '.join(sorted(controllers))}", c)


class P4FormationConfig(Section):
    """The P4 formation study's top-level sections."""

    vehicle: VehicleSection = Field(default_factory=VehicleSection,
                                    description="the vehicle model of every robot")
    formation: Formation = Field(description="the leader, the followers' places, the loop")
    tunings: dict[str, TuningSection] = Field(description="the FIS sets by name (Table 11)")
    controllers: dict[str, ControllerSection] = Field(description="the controller variants "
                                                      "by name (each case runs under each)")
    cases: dict[str, Case] = Field(description="the test cases by name (Tables 15/16/18)")
    only_cases: list[str] | None = Field(None, description="run only these cases, in this "
                                         "order (default: every case)")
    checks: Checks = Field(default_factory=Checks, description="the claims' tolerances")
    paper: dict[str, dict[str, PaperErrors]] = Field(
        default_factory=dict, description="published final percent errors per case and "
        "follower, printed beside ours (cases not run are ignored)")

    @field_validator("tunings")
    @classmethod
    def _tunings(cls, value: dict[str, TuningSection],
                 info: ValidationInfo) -> dict[str, TuningSection]:
        if not value:
            raise ValueError("expected a mapping of tunings (e.g. a: {v_max_m_s: 10, ...})")
        formation: Formation | None = info.data.get("formation")
        for name, section in value.items():
            _check_tuning(name, section.tuning(), formation.followers if formation else {})
        return value

    @field_validator("controllers")
    @classmethod
    def _controllers(cls, value: dict[str, ControllerSection]) -> dict[str, ControllerSection]:
        if not value:
            raise ValueError("expected a mapping of controllers (e.g. fuzzy: {elastic: false})")
        return value

    @field_validator("cases")
    @classmethod
    def _cases(cls, value: dict[str, Case], info: ValidationInfo) -> dict[str, Case]:
        if not value:
            raise ValueError("expected a mapping of cases (e.g. 1a: {...})")
        for name, case in value.items():
            _check_case(name, case, info.data)
        return value

    @field_validator("only_cases")
    @classmethod
    def _only(cls, value: list[str] | None, info: ValidationInfo) -> list[str] | None:
        cases = info.data.get("cases")
        for i, c in enumerate(value or ()):
            if cases is not None and c not in cases:
                raise error_at((i,), f"unknown case '{c}' ({', '.join(cases)})", c)
        return value

    @field_validator("checks")
    @classmethod
    def _pairs(cls, value: Checks, info: ValidationInfo) -> Checks:
        cases = info.data.get("cases")
        for i, pair in enumerate(value.invariant_pairs):
            for c in pair:
                if cases is not None and c not in cases:
                    raise error_at(("invariant_pairs", i), f"unknown case '{c}' "
                                   f"({', '.join(cases)})", pair)
        return value

    @field_validator("paper")
    @classmethod
    def _paper(cls, value: dict[str, dict[str, PaperErrors]],
               info: ValidationInfo) -> dict[str, dict[str, PaperErrors]]:
        cases, formation = info.data.get("cases"), info.data.get("formation")
        for case, per_follower in value.items():
            if cases is not None and case not in cases:
                raise error_at((case,), f"unknown case '{case}' ({', '.join(cases)})")
            for f in per_follower:
                if formation is not None and f not in formation.followers:
                    raise unknown_at((case, f))
        return value

    def run_cases(self) -> dict[str, Case]:
        """The cases run, in order (``only_cases`` or all)."""
        names = self.only_cases if self.only_cases is not None else list(self.cases)
        return {c: self.cases[c] for c in names}
