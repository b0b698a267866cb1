"""The safety layer between agents and devices: limits, geofence, distance and stale poses.

Set in the experiment (``safety:``) and tightened, never loosened, by the lab file's
``safety:``. Every command an agent hands the runner passes ``SafetyLayer.filter`` before it
reaches the device; the runner records what the controller asked (the command's own keys) and
what the device applied (``applied_*``), and every intervention is an event and a count in the
summary. Nothing set: nothing filtered (the papers' runs are unchanged).

Per device kind:
  diffdrive  wheel speed, forward speed, turn rate and forward acceleration limits (the wheel
             speeds are rescaled together so the path's curvature is kept)
  arm        joint torque limits, and joint position limits (a torque pushing a joint further
             past its limit is zeroed)
  any        per-key magnitude limits (``max_abs``), for linear agents, vehicles, manipulators
Planar robots (``x_m``, ``y_m`` in the state): a geofence (outside it, only commands that head
back in pass) and a minimum distance to every other robot (closer, the robot stops unless it is
moving away). A pose older than ``stale_pose_s`` (``age_s``, or ``stale`` = 1) stops the robot.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from pydantic import field_validator

from hil.errors import ConfigError, HilError
from hil.schema import Field, Section


class SafetySection(Section):
    """``safety``: limits the runner enforces between every agent and its device."""

    max_wheel_speed_rad_s: float | None = Field(None, gt=0, description=(
        "largest wheel speed a diff-drive robot is sent [rad/s]"))
    max_speed_m_s: float | None = Field(None, gt=0, description=(
        "largest forward speed of a diff-drive robot [m/s]"))
    max_turn_rate_rad_s: float | None = Field(None, gt=0, description=(
        "largest turn rate of a diff-drive robot [rad/s]"))
    max_accel_m_s2: float | None = Field(None, gt=0, description=(
        "largest change of forward speed per second of a diff-drive robot [m/s²]"))
    geofence_m: list[float] | None = Field(None, min_length=4, max_length=4, description=(
        "[x_min, y_min, x_max, y_max] of the table frame a planar robot must stay in [m]"))
    min_distance_m: float | None = Field(None, gt=0, description=(
        "closer than this to another robot, a planar robot stops unless moving away [m]"))
    max_torque_nm: float | None = Field(None, gt=0, description=(
        "largest joint torque an arm is sent [N·m]"))
    joint_limits_rad: dict[str, list[float]] = Field(default_factory=dict, description=(
        "per joint (q1, q2, …): [min, max] position; a torque pushing further out is zeroed "
        "[rad]"))
    max_abs: dict[str, float] = Field(default_factory=dict, description=(
        "any command key → its largest magnitude (units of the key)"))
    stale_pose_s: float | None = Field(None, gt=0, description=(
        "a robot whose pose is older than this (or marked stale) is stopped [s]"))
    on_stale: Literal["stop_robot", "abort"] = Field("stop_robot", description=(
        "what a stale pose does: stop that robot for the period, or end the run failed"))
    on_agent_lost: Literal["stop_robot", "abort"] = Field("stop_robot", description=(
        "what an agent whose liveliness token goes (its process died) does: its robot is "
        "stopped for the rest of the run, or the run ends failed"))
    agent_deadline_s: float | None = Field(None, gt=0, description=(
        "wall clock: an agent's command must be ready this long after its tick began (an "
        "agent process's answer must have arrived; an inline controller must have computed "
        "it), or its robot is stopped for the tick; default half the period [s]"))
    on_agent_late: Literal["stop_robot", "abort"] = Field("stop_robot", description=(
        "what an agent that misses its tick does: its robot is stopped for that tick, or the "
        "run ends failed"))

    @field_validator("geofence_m")
    @classmethod
    def _box(cls, value: list[float] | None) -> list[float] | None:
        if value is not None and not (value[0] < value[2] and value[1] < value[3]):
            raise ValueError("expected [x_min, y_min, x_max, y_max] with min < max")
        return value

    @field_validator("joint_limits_rad")
    @classmethod
    def _ranges(cls, value: dict[str, list[float]]) -> dict[str, list[float]]:
        for joint, lim in value.items():
            if len(lim) != 2 or not lim[0] < lim[1]:
                raise ValueError(f"joint {joint}: expected [min, max] with min < max")
        return value


_SCALARS = ("max_wheel_speed_rad_s", "max_speed_m_s", "max_turn_rate_rad_s", "max_accel_m_s2",
            "min_distance_m", "max_torque_nm", "stale_pose_s", "agent_deadline_s")


def tightened(base: SafetySection, lab: SafetySection, where: str) -> SafetySection:
    """``base`` with the lab's limits applied; a lab limit looser than the experiment's is an
    error (a lab may only tighten). ``where`` names the lab file for the message."""
    merged: dict[str, Any] = base.model_dump()
    for key in _SCALARS:
        mine, theirs = getattr(base, key), getattr(lab, key)
        if theirs is None:
            continue
        if key == "min_distance_m":
            if mine is not None and theirs < mine:
                raise ConfigError(f"{theirs:g} is looser than the experiment's {mine:g}: a lab "
                                  "may only tighten", file=where, field=f"safety.{key}")
        elif mine is not None and theirs > mine:
            raise ConfigError(f"{theirs:g} is looser than the experiment's {mine:g}: a lab may "
                              "only tighten", file=where, field=f"safety.{key}")
        merged[key] = theirs
    if lab.geofence_m is not None:
        fence = lab.geofence_m
        if base.geofence_m is not None:
            b = base.geofence_m
            fence = [max(b[0], fence[0]), max(b[1], fence[1]), min(b[2], fence[2]),
                     min(b[3], fence[3])]
        merged["geofence_m"] = fence
    for key, limit in lab.max_abs.items():
        merged["max_abs"][key] = min(limit, base.max_abs.get(key, math.inf))
    for joint, (lo, hi) in lab.joint_limits_rad.items():
        blo, bhi = base.joint_limits_rad.get(joint, [-math.inf, math.inf])
        merged["joint_limits_rad"][joint] = [max(lo, blo), min(hi, bhi)]
    for policy in ("on_stale", "on_agent_lost", "on_agent_late"):
        if getattr(lab, policy) == "abort":
            merged[policy] = "abort"
    return SafetySection.model_validate(merged)


class StalePose(HilError):  # noqa: N818 - a safety decision, not a bug
    """A robot's pose is stale and the policy is to end the run."""


@dataclass
class Intervention:
    robot: str
    kind: str       # clamp_wheel, clamp_speed, clamp_turn, clamp_accel, geofence, distance, …
    detail: str


@dataclass
class SafetyLayer:
    """Filters commands per the limits; counts every intervention per robot and kind."""

    limits: SafetySection
    counts: dict[str, dict[str, int]] = field(default_factory=dict)
    _last_v: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._active = self.limits != SafetySection()  # once: the limits do not change

    @property
    def active(self) -> bool:
        return self._active

    def filter(self, robot: str, command: Mapping[str, float], device: Any,
               states: Mapping[str, Mapping[str, float]], dt_s: float) -> tuple[
            dict[str, float], list[Intervention]]:
        """The command to send and what was changed in it."""
        cmd = dict(command)
        notes: list[Intervention] = []
        own = states.get(robot, {})
        if self._stale(own):
            notes.append(Intervention(robot, "stale_pose", f"pose age {own.get('age_s', -1):.3g}"
                                      " s: robot stopped"))
            if self.limits.on_stale == "abort":
                self._count(notes)
                raise StalePose(f"{robot}: pose stale (age {own.get('age_s', -1):.3g} s)")
            cmd = _zeroed(cmd, device)
        else:
            self._max_abs(robot, cmd, notes)
            if getattr(device, "kind", "") == "diffdrive":
                self._diffdrive(robot, cmd, device, dt_s, notes)
                self._planar(robot, cmd, device, own, states, notes)
            if getattr(device, "kind", "") == "arm":
                self._arm(robot, cmd, own, notes)
        self._count(notes)
        return cmd, notes

    # --- the checks --------------------------------------------------------------------------
    def _stale(self, own: Mapping[str, float]) -> bool:
        limit = self.limits.stale_pose_s
        if limit is None or not own:
            return False
        return bool(own.get("stale", 0.0) >= 1.0 or own.get("age_s", 0.0) > limit)

    def _max_abs(self, robot: str, cmd: dict[str, float], notes: list[Intervention]) -> None:
        for key, limit in self.limits.max_abs.items():
            if key in cmd and abs(cmd[key]) > limit:
                notes.append(Intervention(robot, "clamp", f"|{key}| {abs(cmd[key]):.4g} > "
                                          f"{limit:g}"))
                cmd[key] = math.copysign(limit, cmd[key])

    def _diffdrive(self, robot: str, cmd: dict[str, float], device: Any, dt_s: float,
                   notes: list[Intervention]) -> None:
        lim = self.limits
        r, b = device.wheel_radius_m, device.half_axle_m
        wl, wr = cmd["wheel_left_rad_s"], cmd["wheel_right_rad_s"]
        v, w = 0.5 * r * (wl + wr), 0.5 * r * (wr - wl) / b
        scale = 1.0
        peak = max(abs(wl), abs(wr))
        if lim.max_wheel_speed_rad_s is not None and peak > lim.max_wheel_speed_rad_s:
            scale = min(scale, lim.max_wheel_speed_rad_s / peak)
            notes.append(Intervention(robot, "clamp_wheel", f"wheel {peak:.4g} rad/s"))
        if lim.max_speed_m_s is not None and abs(v) > lim.max_speed_m_s:
            scale = min(scale, lim.max_speed_m_s / abs(v))
            notes.append(Intervention(robot, "clamp_speed", f"speed {abs(v):.4g} m/s"))
        if lim.max_turn_rate_rad_s is not None and abs(w) > lim.max_turn_rate_rad_s:
            scale = min(scale, lim.max_turn_rate_rad_s / abs(w))
            notes.append(Intervention(robot, "clamp_turn", f"turn rate {abs(w):.4g} rad/s"))
        last = self._last_v.get(robot, 0.0)
        if lim.max_accel_m_s2 is not None and abs(scale * v - last) > lim.max_accel_m_s2 * dt_s:
            target = last + math.copysign(lim.max_accel_m_s2 * dt_s, scale * v - last)
            scale = target / v if v != 0 else 0.0
            notes.append(Intervention(robot, "clamp_accel", f"Δv {abs(v - last):.4g} m/s"))
        cmd["wheel_left_rad_s"], cmd["wheel_right_rad_s"] = scale * wl, scale * wr
        self._last_v[robot] = scale * v

    def _planar(self, robot: str, cmd: dict[str, float], device: Any, own: Mapping[str, float],
                states: Mapping[str, Mapping[str, float]], notes: list[Intervention]) -> None:
        if "x_m" not in own or "theta_rad" not in own:
            return
        x, y, th = own["x_m"], own["y_m"], own["theta_rad"]
        v = 0.5 * device.wheel_radius_m * (cmd["wheel_left_rad_s"] + cmd["wheel_right_rad_s"])
        heading = (math.cos(th) * math.copysign(1.0, v), math.sin(th) * math.copysign(1.0, v))
        fence = self.limits.geofence_m
        if fence is not None and v != 0 and not (fence[0] <= x <= fence[2] and
                                                fence[1] <= y <= fence[3]):
            cx, cy = 0.5 * (fence[0] + fence[2]), 0.5 * (fence[1] + fence[3])
            if heading[0] * (cx - x) + heading[1] * (cy - y) <= 0:  # not heading back in
                notes.append(Intervention(robot, "geofence", f"at ({x:.3f}, {y:.3f}) m"))
                _stop_wheels(cmd)
                return
        dmin = self.limits.min_distance_m
        if dmin is None or v == 0:
            return
        for other, st in states.items():
            if other == robot or "x_m" not in st:
                continue
            dx, dy = st["x_m"] - x, st["y_m"] - y
            dist = math.hypot(dx, dy)
            if dist < dmin and heading[0] * dx + heading[1] * dy > 0:  # closing in
                notes.append(Intervention(robot, "distance", f"{dist:.3f} m from {other}"))
                _stop_wheels(cmd)
                return

    def _arm(self, robot: str, cmd: dict[str, float], own: Mapping[str, float],
             notes: list[Intervention]) -> None:
        lim = self.limits
        for key in [k for k in cmd if k.startswith("tau") and k.endswith("_nm")]:
            joint = key[3:-3]
            tau = cmd[key]
            if lim.max_torque_nm is not None and abs(tau) > lim.max_torque_nm:
                notes.append(Intervention(robot, "clamp_torque", f"|{key}| {abs(tau):.4g}"))
                tau = math.copysign(lim.max_torque_nm, tau)
            q = own.get(f"q{joint}_rad")
            bounds = lim.joint_limits_rad.get(f"q{joint}")
            if q is not None and bounds is not None and (
                    (q <= bounds[0] and tau < 0) or (q >= bounds[1] and tau > 0)):
                notes.append(Intervention(robot, "joint_limit", f"q{joint} {q:.4g} rad"))
                tau = 0.0
            cmd[key] = tau

    def _count(self, notes: list[Intervention]) -> None:
        for n in notes:
            per = self.counts.setdefault(n.robot, {})
            per[n.kind] = per.get(n.kind, 0) + 1


def _stop_wheels(cmd: dict[str, float]) -> None:
    cmd["wheel_left_rad_s"] = cmd["wheel_right_rad_s"] = 0.0


def _zeroed(cmd: dict[str, float], device: Any) -> dict[str, float]:
    keys = device.required_command_keys() if device is not None else ()
    return {**cmd, **dict.fromkeys(keys, 0.0)}
