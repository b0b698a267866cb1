"""The generic motion-card interface (per axis: enable, torque, encoder, switches, homing, faults,
kill) and the SCARA arm device built on any card; the CAN / CiA 402 card is ``scara_canopen``.

Paper P3 used an NI 7350-class PCI card reachable only through a 32-bit Windows DLL; this
interface names what such a card offers so the arm's safety logic is written once, here.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

from drivers.base import Device
from drivers.errors import DeviceError, DeviceTimeoutError, SafetyStop


@dataclass(frozen=True)
class AxisStatus:
    """One axis's latched feedback (as of the last ``exchange``)."""

    position_counts: int
    velocity_counts_s: float
    enabled: bool
    fault: str            #: "" when healthy, else what the drive reported
    limit_negative: bool
    limit_positive: bool
    home_switch: bool
    statusword: int = 0   #: drive status word (CiA 402), 0 where the card has none
    state: str = ""       #: drive state name, e.g. "OPERATION ENABLED"


class MotionCard(ABC):
    """A multi-axis motion card commanded in torque. Axes are numbered 0 … n−1.

    Commands written with ``set_torque_nm`` take effect at the next ``exchange()``, which also
    latches the feedback returned by ``status``: one exchange per control period (on a CAN card,
    one SYNC cycle; on a PCI card, a DAC write and an encoder read).
    """

    #: Encoder counts per joint revolution (after quadrature), per axis.
    counts_per_rev: tuple[float, ...] = ()

    @property
    @abstractmethod
    def n_axes(self) -> int: ...

    @abstractmethod
    def open(self) -> None:
        """Connect and bring every axis to 'enabled, zero torque'."""

    @abstractmethod
    def close(self) -> None:
        """Torque off and disconnect; safe to call twice."""

    @abstractmethod
    def enable(self, axis: int) -> None: ...

    @abstractmethod
    def disable(self, axis: int) -> None: ...

    @abstractmethod
    def set_torque_nm(self, axis: int, tau_nm: float) -> float:
        """Queue a torque [N·m]; return the value the card will apply (saturated, quantised)."""

    def set_position_demand_rad(self, axis: int, q_rad: float) -> None:  # noqa: B027
        """The position the axis should be at, for the card's following-error monitor (optional)."""

    @abstractmethod
    def exchange(self) -> None:
        """Apply queued commands and latch feedback (one control cycle)."""

    @abstractmethod
    def status(self, axis: int) -> AxisStatus: ...

    @abstractmethod
    def home(self, axis: int) -> bool:
        """Run the card's homing procedure on ``axis``; True when homed."""

    @abstractmethod
    def reset_fault(self, axis: int) -> None: ...

    @abstractmethod
    def kill(self, axis: int | None = None) -> bool:
        """Torque off now (quick stop) on ``axis`` or every axis; True when the card confirms
        it (the drives report they stopped). Must not raise."""

    def fallback_stop(self) -> str:
        """What stops the axes when ``kill`` cannot be confirmed (e.g. the drives' own
        protection on losing the host)."""
        return "nothing else stops the axes"

    def alarms(self) -> list[str]:
        """Card-level problems noticed since the last call (lost link, heartbeat, EMCY …)."""
        return []

    def idle(self) -> None:  # noqa: B027 - optional hook
        """The control loop pauses on purpose (e.g. after ``move_to``, before a run)."""

    def warnings(self) -> list[str]:
        """Drive warnings noticed since the last call (e.g. a temperature EMCY): events, no stop."""
        return []

    # unit conversion ---------------------------------------------------------------------
    def counts_to_rad(self, axis: int, counts: float) -> float:
        return counts * 2 * math.pi / self.counts_per_rev[axis]

    def position_rad(self, axis: int) -> float:
        return self.counts_to_rad(axis, self.status(axis).position_counts)

    def velocity_rad_s(self, axis: int) -> float:
        return self.counts_to_rad(axis, self.status(axis).velocity_counts_s)


class ScaraArm(Device):
    """A two-joint SCARA (waist = axis 0, elbow = axis 1) on a motion card, commanded in torque.

    ``apply({"tau1_nm", "tau2_nm"[, "q1_ref_rad", "q2_ref_rad"]})`` queues the torques (and the
    reference for the card's following-error monitor), runs one card exchange and returns the
    torques the card applies. ``read()`` gives ``q1_rad, q2_rad, dq1_rad_s, dq2_rad_s`` plus counts,
    switch states and status words. A limit switch, a drive fault, a card alarm or an interrupt
    kills torque on every axis, emits a ``safety_stop`` event and raises ``SafetyStop``.
    """

    kind: ClassVar[str] = "arm"
    joints: ClassVar[tuple[str, ...]] = ("1", "2")

    def __init__(self, name: str, card: MotionCard) -> None:
        super().__init__(name)
        self.card = card
        self._tripped = ""
        self.applied_nm = [0.0] * len(self.joints)

    # lifecycle ---------------------------------------------------------------------------
    def _open(self) -> None:
        self._tripped = ""
        self.card.open()

    def _close(self) -> None:
        self.card.close()

    def stop(self) -> None:
        self.card.kill()
        self.applied_nm = [0.0] * len(self.joints)

    # control ------------------------------------------------------------------------------
    def required_command_keys(self) -> tuple[str, ...]:
        return tuple(f"tau{j}_nm" for j in self.joints)

    def apply(self, command: Mapping[str, float]) -> dict[str, float]:
        if self._tripped:
            raise SafetyStop(self.name, self._tripped)
        try:
            for axis, j in enumerate(self.joints):
                self.applied_nm[axis] = self.card.set_torque_nm(axis, float(command[f"tau{j}_nm"]))
                ref = command.get(f"q{j}_ref_rad")
                if ref is not None:
                    self.card.set_position_demand_rad(axis, float(ref))
            self.card.exchange()
        except KeyboardInterrupt:
            self._trip("interrupt", raise_stop=False)
            raise
        except SafetyStop:
            raise
        except Exception as exc:  # a dead link or a drive that stopped answering
            alarms = self.card.alarms()          # the cause, when the card knows it (bus-off)
            why = exc.message if isinstance(exc, DeviceError) else str(exc)
            self._trip("; ".join(alarms) if alarms else f"motion card exchange failed: {why}")
        self._check()
        return {f"tau{j}_nm": self.applied_nm[a] for a, j in enumerate(self.joints)}

    def read(self) -> dict[str, float]:
        if self._tripped:
            raise SafetyStop(self.name, self._tripped)
        self._check()
        out: dict[str, float] = {}
        status = [self.card.status(axis) for axis in range(len(self.joints))]
        for axis, j in enumerate(self.joints):
            st = status[axis]
            out[f"q{j}_rad"] = self.card.counts_to_rad(axis, st.position_counts)
            out[f"dq{j}_rad_s"] = self.card.counts_to_rad(axis, st.velocity_counts_s)
        for axis, j in enumerate(self.joints):
            st = status[axis]
            out[f"q{j}_counts"] = float(st.position_counts)
            out[f"limit{j}_neg"] = float(st.limit_negative)
            out[f"limit{j}_pos"] = float(st.limit_positive)
            out[f"home{j}"] = float(st.home_switch)
            out[f"statusword{j}"] = float(st.statusword)
        return out

    def home(self) -> bool:
        """Home every axis with the card's procedure (stops at the first that fails)."""
        try:
            return all(self.card.home(axis) for axis in range(len(self.joints)))
        finally:
            self.card.idle()

    #: move_to's PID gains per joint [N·m/rad, N·m·s/rad, N·m/(rad·s)] and torque bound [N·m]
    MOVE_KP: ClassVar[tuple[float, ...]] = (60.0, 30.0)
    MOVE_KD: ClassVar[tuple[float, ...]] = (6.0, 3.0)
    MOVE_KI: ClassVar[tuple[float, ...]] = (120.0, 60.0)
    MOVE_TAU_MAX_NM: ClassVar[tuple[float, ...]] = (6.0, 3.0)
    MOVE_SETTLE_RAD_S = 0.02          #: |q̇| below this counts as at rest

    def move_to(self, q_rad: Sequence[float], tol_rad: float = 0.01, timeout_s: float = 10.0, *,
                period_s: float = 0.005, step: Callable[[float], None] | None = None,
                clock: Callable[[], float] | None = None) -> list[float]:
        """Bring the joints to ``q_rad`` [rad] within ``tol_rad`` and at rest, by a host-side PID
        in torque mode (one card exchange per ``period_s``), then hold zero torque.

        ``step(period_s)`` is called after each exchange when the physics is simulated by the
        caller (lockstep); ``clock`` gives the time the timeout runs on (default: wall time when
        there is no ``step``, else ``period_s`` per cycle). The loop is paced at ``period_s`` of
        wall time only without ``step``. Safety checks (limits, faults, alarms) stay active.

        :returns: the joint positions reached [rad].
        :raises SafetyStop: a safety check tripped on the way.
        :raises DeviceTimeoutError: not within ``tol_rad`` and at rest after ``timeout_s``.
        """
        import time

        target = [float(v) for v in q_rad]
        n = len(self.joints)
        if len(target) != n:
            raise ValueError(f"{self.name}: move_to needs {n} joint positions, got {len(target)}")
        st = self.read()
        if all(abs(target[a] - st[f"q{j}_rad"]) <= tol_rad
               and abs(st[f"dq{j}_rad_s"]) <= self.MOVE_SETTLE_RAD_S
               for a, j in enumerate(self.joints)):
            return [st[f"q{j}_rad"] for j in self.joints]   # already there: command nothing
        integral = [0.0] * n
        t = 0.0
        wall0 = time.monotonic()
        next_wall = wall0
        settled = 0
        while True:
            st = self.read()
            q = [st[f"q{j}_rad"] for j in self.joints]
            dq = [st[f"dq{j}_rad_s"] for j in self.joints]
            err = [target[a] - q[a] for a in range(n)]
            if all(abs(e) <= tol_rad for e in err) and all(abs(w) <= self.MOVE_SETTLE_RAD_S
                                                           for w in dq):
                settled += 1
                if settled >= 3:
                    self.apply({f"tau{j}_nm": 0.0 for j in self.joints})
                    self.card.idle()
                    return q
            else:
                settled = 0
            now = clock() if clock is not None else (t if step is not None
                                                     else time.monotonic() - wall0)
            if now > timeout_s:
                self.apply({f"tau{j}_nm": 0.0 for j in self.joints})
                raise DeviceTimeoutError(self.name, "move_to: joints at "
                                         + ", ".join(f"{v:+.4f}" for v in q) + " rad, not within "
                                         f"{tol_rad:g} rad of the target after {timeout_s:g} s")
            cmd = {}
            for a, j in enumerate(self.joints):
                lim = self.MOVE_TAU_MAX_NM[a]
                integral[a] = max(-lim, min(lim, integral[a] + self.MOVE_KI[a] * err[a]
                                            * period_s))
                tau = self.MOVE_KP[a] * err[a] - self.MOVE_KD[a] * dq[a] + integral[a]
                cmd[f"tau{j}_nm"] = max(-lim, min(lim, tau))
            self.apply(cmd)
            t += period_s
            if step is not None:
                step(period_s)
            else:
                next_wall += period_s
                pause = next_wall - time.monotonic()
                if pause > 0:
                    time.sleep(pause)

    # safety -------------------------------------------------------------------------------
    def _check(self) -> None:
        for warning in self.card.warnings():
            self.emit("drive_warning", warning)
        alarms = self.card.alarms()
        if alarms:
            self._trip("; ".join(alarms))
        for axis, j in enumerate(self.joints):
            st = self.card.status(axis)
            if st.fault:
                self._trip(f"joint {j} drive fault: {st.fault}")
            if st.state and not st.enabled:
                self._trip(f"joint {j} drive is not enabled ({st.state}, statusword "
                           f"0x{st.statusword:04X}): it stopped by itself")
            if st.limit_negative or st.limit_positive:
                side = "negative" if st.limit_negative else "positive"
                self._trip(f"joint {j} reached its {side} limit switch "
                           f"({self.card.counts_to_rad(axis, st.position_counts):+.3f} rad)")

    def _trip(self, reason: str, *, raise_stop: bool = True) -> None:
        confirmed = self.card.kill()
        self.applied_nm = [0.0] * len(self.joints)
        if not self._tripped:
            self._tripped = reason
            what = "torque off on every axis" if confirmed else \
                f"quick stop not confirmed by the card; {self.card.fallback_stop()}"
            self.emit("safety_stop", f"{what}: {reason}", reason=reason, confirmed=confirmed)
        if raise_stop:
            raise SafetyStop(self.name, reason)
