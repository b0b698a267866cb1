"""The SCARA arm on a CAN motion card: CiA 402 servo drives driven with ``canopen`` over python-can
in cyclic synchronous torque mode, one SYNC per control period.

Device strings:
  scara+canopen://INTERFACE/CHANNEL?nodes=1,2    e.g. socketcan/can0 (python-can interface/channel)
  scara+fake://?nodes=1,2                        the same driver against simulated CiA 402 drives
                                                 (``drivers.scara_drive_sim``) on a private virtual
                                                 bus, backed by the plant passed as ``plant=``
Query: ``nodes`` (node id per joint, waist first), ``bitrate``, ``heartbeat_ms`` (producer time
written to 0x1017, default 100), ``heartbeat_timeout_s`` (consumer: a node silent this long
stops the arm; default 0.5 s, 1.0 s for the fake), ``tpdo_timeout_s`` (wait for the TPDOs
answering a SYNC, default 0.5), ``fe_window_rad`` / ``fe_timeout_ms`` (drive following-error
monitor 0x6065 / 0x6066, default 0.5 rad / 100 ms), fake only: ``sync_timeout_s`` (drive-side
SYNC watchdog, default 2.0, 0 = off).

Cycle (``exchange``): RPDO1 per node (controlword 0x6040, target torque 0x6071, position demand
0x607A) → SYNC → each drive latches its RPDO, applies the torque and answers TPDO1 (statusword
0x6041, mode display 0x6061, position 0x6064) and TPDO2 (velocity 0x606C, digital inputs 0x60FD);
``exchange`` returns once every TPDO of that SYNC has arrived, so a lockstep run is deterministic.
Feedback is latched at SYNC, torque applied at SYNC: as on a real CST drive, the loop has one
period of transport delay (the state read at tick k was sampled at the SYNC of tick k−1).
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import canopen
from canopen import objectdictionary as od
from canopen.profiles.p402 import State402

from drivers.base import DeviceURL
from drivers.errors import DeviceError
from drivers.motion_card import AxisStatus, MotionCard, ScaraArm

log = logging.getLogger(__name__)

# CiA 402 objects used on the wire ---------------------------------------------------------
CONTROLWORD, STATUSWORD = 0x6040, 0x6041
MODES_OF_OPERATION, MODES_DISPLAY = 0x6060, 0x6061
POSITION_ACTUAL, VELOCITY_ACTUAL = 0x6064, 0x606C
FOLLOWING_ERROR_WINDOW, FOLLOWING_ERROR_TIMEOUT = 0x6065, 0x6066
TARGET_TORQUE, MAX_TORQUE, RATED_TORQUE = 0x6071, 0x6072, 0x6076
TARGET_POSITION, HOME_OFFSET, HOMING_METHOD = 0x607A, 0x607C, 0x6098
ENCODER_RESOLUTION, DIGITAL_INPUTS, SUPPORTED_MODES = 0x608F, 0x60FD, 0x6502
CST_MODE, HOMING_MODE = 10, 6
DI_NEG_LIMIT, DI_POS_LIMIT, DI_HOME = 1 << 0, 1 << 1, 1 << 2  # CiA 402 0x60FD bits
SW_INTERNAL_LIMIT, SW_HOMING_ATTAINED, SW_HOMING_ERROR = 1 << 11, 1 << 12, 1 << 13
CW_HOMING_START = 0x10
RPDO1_MAP = (CONTROLWORD, TARGET_TORQUE, TARGET_POSITION)
TPDO1_MAP = (STATUSWORD, MODES_DISPLAY, POSITION_ACTUAL)
TPDO2_MAP = (VELOCITY_ACTUAL, DIGITAL_INPUTS)

EMCY_TEXT = {0x8611: "following error", 0x8100: "SYNC lost", 0x8130: "heartbeat"}


def _var(name: str, index: int, subindex: int, data_type: int, access: str = "rw",
         default: int | None = None, pdo: bool = False) -> od.ODVariable:
    v = od.ODVariable(name, index, subindex)
    v.data_type, v.access_type, v.default, v.pdo_mappable = data_type, access, default, pdo
    return v


def _record(name: str, index: int, members: list[od.ODVariable]) -> od.ODRecord:
    rec = od.ODRecord(name, index)
    for m in members:
        rec.add_member(m)
    return rec


def cia402_object_dictionary(node_id: int, *, counts_per_rev: int = 4000,
                             rated_torque_mnm: int = 1000, max_torque_permille: int = 1000) \
        -> od.ObjectDictionary:
    """The objects of a CiA 402 torque drive this driver uses (for both the master's RemoteNode
    and the simulated drive's LocalNode). Defaults are what a drive reports before configuration.
    """
    d = od.ObjectDictionary()
    d.node_id = node_id
    u8, u16, u32, i8, i16, i32 = (od.UNSIGNED8, od.UNSIGNED16, od.UNSIGNED32, od.INTEGER8,
                                  od.INTEGER16, od.INTEGER32)
    d.add_object(_var("Device type", 0x1000, 0, u32, "ro", 0x00020192))  # profile 402, servo
    d.add_object(_var("Error register", 0x1001, 0, u8, "ro", 0))
    d.add_object(_var("Communication cycle period", 0x1006, 0, u32, "rw", 0))
    d.add_object(_var("Producer heartbeat time", 0x1017, 0, u16, "rw", 0))
    for n, (com, mapping, base) in enumerate([(0x1400, 0x1600, 0x200), (0x1800, 0x1A00, 0x180),
                                             (0x1801, 0x1A01, 0x280)]):
        kind = "RPDO" if com < 0x1800 else "TPDO"
        num = 1 if n < 2 else 2
        d.add_object(_record(f"{kind}{num} communication", com, [
            _var("Highest sub-index", com, 0, u8, "ro", 5),
            _var("COB-ID", com, 1, u32, "rw", (base + node_id) | 0x80000000),
            _var("Transmission type", com, 2, u8, "rw", 255),
            _var("Inhibit time", com, 3, u16, "rw", 0),
            _var("Event timer", com, 5, u16, "rw", 0)]))
        d.add_object(_record(f"{kind}{num} mapping", mapping,
                             [_var("Number of entries", mapping, 0, u8, "rw", 0)]
                             + [_var(f"Entry {i}", mapping, i, u32, "rw", 0) for i in range(1, 9)]))
    d.add_object(_var("Error code", 0x603F, 0, u16, "ro", 0, pdo=True))
    d.add_object(_var("Controlword", CONTROLWORD, 0, u16, "rw", 0, pdo=True))
    d.add_object(_var("Statusword", STATUSWORD, 0, u16, "ro", 0, pdo=True))
    d.add_object(_var("Quick stop option code", 0x605A, 0, i16, "rw", 6))
    d.add_object(_var("Modes of operation", MODES_OF_OPERATION, 0, i8, "rw", 0, pdo=True))
    d.add_object(_var("Modes of operation display", MODES_DISPLAY, 0, i8, "ro", 0, pdo=True))
    d.add_object(_var("Position actual value", POSITION_ACTUAL, 0, i32, "ro", 0, pdo=True))
    d.add_object(_var("Following error window", FOLLOWING_ERROR_WINDOW, 0, u32, "rw",
                      0xFFFFFFFF))
    d.add_object(_var("Following error time out", FOLLOWING_ERROR_TIMEOUT, 0, u16, "rw", 100))
    d.add_object(_var("Velocity actual value", VELOCITY_ACTUAL, 0, i32, "ro", 0, pdo=True))
    d.add_object(_var("Target torque", TARGET_TORQUE, 0, i16, "rw", 0, pdo=True))
    d.add_object(_var("Max torque", MAX_TORQUE, 0, u16, "rw", max_torque_permille))
    d.add_object(_var("Motor rated torque", RATED_TORQUE, 0, u32, "ro", rated_torque_mnm))
    d.add_object(_var("Torque actual value", 0x6077, 0, i16, "ro", 0, pdo=True))
    d.add_object(_var("Target position", TARGET_POSITION, 0, i32, "rw", 0, pdo=True))
    d.add_object(_var("Home offset", HOME_OFFSET, 0, i32, "rw", 0))
    d.add_object(_record("Position encoder resolution", ENCODER_RESOLUTION, [
        _var("Highest sub-index", ENCODER_RESOLUTION, 0, u8, "ro", 2),
        _var("Encoder increments", ENCODER_RESOLUTION, 1, u32, "rw", counts_per_rev),
        _var("Motor revolutions", ENCODER_RESOLUTION, 2, u32, "rw", 1)]))
    d.add_object(_var("Homing method", HOMING_METHOD, 0, i8, "rw", 35))
    d.add_object(_var("Digital inputs", DIGITAL_INPUTS, 0, u32, "ro", 0, pdo=True))
    d.add_object(_var("Supported drive modes", SUPPORTED_MODES, 0, u32, "ro",
                      (1 << 9) | (1 << 5)))  # CST and homing
    return d


def state_of(statusword: int) -> str:
    """CiA 402 state name of a statusword (canopen's table)."""
    for name, (mask, bits) in State402.SW_MASK.items():
        if statusword & mask == bits:
            return name
    return "UNKNOWN"


class _Axis:
    """Master-side bookkeeping of one drive."""

    def __init__(self, node: canopen.RemoteNode) -> None:
        self.node = node
        self.controlword = 0
        self.torque_raw = 0
        self.demand_counts: int | None = None
        self.unit_nm = 1e-3          # N·m per target-torque unit (0x6076 / 1000 mNm)
        self.max_raw = 1000
        self.counts_per_rev = 4000
        self.fb: dict[int, int] = {STATUSWORD: 0, MODES_DISPLAY: 0, POSITION_ACTUAL: 0,
                                   VELOCITY_ACTUAL: 0, DIGITAL_INPUTS: 0}
        self.got = [False, False]
        self.bootup = threading.Event()
        self.last_emcy: canopen.emcy.EmcyError | None = None


class Cia402Card(MotionCard):
    """A motion card made of CiA 402 drives on one CAN network (one node per axis)."""

    def __init__(self, name: str, node_ids: list[int], *, bus_kwargs: dict[str, Any],
                 heartbeat_ms: int = 100, heartbeat_timeout_s: float = 0.5,
                 tpdo_timeout_s: float = 0.5, boot_timeout_s: float = 2.0,
                 fe_window_rad: float = 0.5, fe_timeout_ms: int = 100,
                 on_close: Callable[[], None] | None = None) -> None:
        self.name = name
        self.node_ids = list(node_ids)
        self.bus_kwargs = bus_kwargs
        self.heartbeat_ms = int(heartbeat_ms)
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.tpdo_timeout_s = tpdo_timeout_s
        self.boot_timeout_s = boot_timeout_s
        self.fe_window_rad = fe_window_rad
        self.fe_timeout_ms = int(fe_timeout_ms)
        self.on_close = on_close
        self.network: canopen.Network | None = None
        self.axes: list[_Axis] = []
        self._cond = threading.Condition()
        self._alarms: list[str] = []
        self._monitoring = False
        self.cycles = 0
        self.tpdo_timeouts = 0

    @property
    def n_axes(self) -> int:
        return len(self.node_ids)

    # start-up -----------------------------------------------------------------------------
    def open(self) -> None:
        net = canopen.Network()
        net.NOTIFIER_CYCLE = 0.05  # lets close() join the receive thread quickly
        try:
            net.connect(**self.bus_kwargs)
        except Exception as exc:
            raise DeviceError(self.name, f"cannot open CAN bus {self.bus_kwargs}: {exc}") from None
        self.network = net
        self.axes = []
        try:
            for nid in self.node_ids:
                node = canopen.RemoteNode(nid, cia402_object_dictionary(nid))
                net.add_node(node)
                ax = _Axis(node)
                node.nmt.add_heartbeat_callback(self._bootup_callback(ax))
                node.emcy.add_callback(self._emcy_callback(ax))
                self.axes.append(ax)
            for ax in self.axes:          # NMT reset communication → boot-up → PRE-OPERATIONAL
                ax.bootup.clear()
                ax.node.nmt.state = "RESET COMMUNICATION"
                if not ax.bootup.wait(self.boot_timeout_s):
                    raise DeviceError(self.name, f"node {ax.node.id}: no boot-up message within "
                                                 f"{self.boot_timeout_s:g} s")
            for ax in self.axes:
                self._configure(ax)
            self.counts_per_rev = tuple(ax.counts_per_rev for ax in self.axes)
            for ax in self.axes:
                ax.node.nmt.state = "OPERATIONAL"
            self._monitoring = True
            self.exchange()
            for axis in range(self.n_axes):
                self.enable(axis)
        except Exception:
            self._disconnect()
            raise

    def _sdo_read(self, ax: _Axis, index: int, sub: int | None = None) -> int:
        try:
            var = ax.node.sdo[index] if sub is None else ax.node.sdo[index][sub]
            return int(var.raw)
        except Exception as exc:
            raise DeviceError(self.name, f"node {ax.node.id}: SDO read 0x{index:04X}"
                                         f"{'' if sub is None else f':{sub}'} failed: {exc}") \
                from None

    def _sdo_write(self, ax: _Axis, index: int, value: int) -> None:
        try:
            ax.node.sdo[index].raw = value
        except Exception as exc:
            raise DeviceError(self.name, f"node {ax.node.id}: SDO write 0x{index:04X} = {value} "
                                         f"failed: {exc}") from None

    def _configure(self, ax: _Axis) -> None:
        nid = ax.node.id or 0
        dtype = self._sdo_read(ax, 0x1000)
        if dtype & 0xFFFF != 402:
            raise DeviceError(self.name, f"node {nid}: device type 0x{dtype:08X} is not a CiA 402 "
                                         "drive")
        if not self._sdo_read(ax, SUPPORTED_MODES) & (1 << 9):
            raise DeviceError(self.name, f"node {nid}: drive does not support cyclic synchronous "
                                         "torque mode (0x6502 bit 9)")
        inc = self._sdo_read(ax, ENCODER_RESOLUTION, 1)
        revs = self._sdo_read(ax, ENCODER_RESOLUTION, 2) or 1
        ax.counts_per_rev = max(1, inc // revs)
        rated_mnm = self._sdo_read(ax, RATED_TORQUE)
        ax.unit_nm = rated_mnm / 1e6
        ax.max_raw = min(32767, self._sdo_read(ax, MAX_TORQUE))
        self._sdo_write(ax, 0x1017, self.heartbeat_ms)
        window = round(self.fe_window_rad * ax.counts_per_rev / (2 * math.pi))
        self._sdo_write(ax, FOLLOWING_ERROR_WINDOW, window)
        self._sdo_write(ax, FOLLOWING_ERROR_TIMEOUT, self.fe_timeout_ms)
        try:
            for pdo, entries, cob in ((ax.node.rpdo[1], RPDO1_MAP, 0x200 + nid),
                                      (ax.node.tpdo[1], TPDO1_MAP, 0x180 + nid),
                                      (ax.node.tpdo[2], TPDO2_MAP, 0x280 + nid)):
                pdo.clear()
                for index in entries:
                    pdo.add_variable(index)
                pdo.cob_id, pdo.trans_type, pdo.enabled = cob, 1, True  # 1 = every SYNC
                pdo.save()
        except Exception as exc:
            raise DeviceError(self.name, f"node {nid}: PDO mapping failed: {exc}") from None
        for k, pdo in enumerate((ax.node.tpdo[1], ax.node.tpdo[2])):
            pdo.add_callback(lambda m, ax=ax, k=k: self._on_tpdo(ax, k, m))
        # The op_mode setter of canopen only logs SDO failures: write, then read back.
        self._sdo_write(ax, MODES_OF_OPERATION, CST_MODE)
        shown = self._sdo_read(ax, MODES_DISPLAY)
        if shown != CST_MODE:
            raise DeviceError(self.name, f"node {nid}: mode of operation reads back {shown}, not "
                                         f"{CST_MODE} (cyclic synchronous torque)")

    # callbacks (canopen's receive thread: never block here) -------------------------------
    @staticmethod
    def _bootup_callback(ax: _Axis) -> Callable[[int], None]:
        def on_heartbeat(state: int) -> None:
            if state == 0:  # the boot-up message
                ax.bootup.set()
        return on_heartbeat

    def _emcy_callback(self, ax: _Axis) -> Callable[[canopen.emcy.EmcyError], None]:
        def on_emcy(err: canopen.emcy.EmcyError) -> None:
            self._on_emcy(ax, err)
        return on_emcy

    def _on_tpdo(self, ax: _Axis, k: int, pdo_map: Any) -> None:
        values = {int(v.index): int(v.raw) for v in pdo_map}
        with self._cond:
            ax.fb.update(values)
            ax.got[k] = True
            self._cond.notify_all()

    def _on_emcy(self, ax: _Axis, err: canopen.emcy.EmcyError) -> None:
        if err.code & 0xFF00 == 0:
            return  # error reset
        ax.last_emcy = err
        text = EMCY_TEXT.get(err.code, err.get_desc())
        with self._cond:
            self._alarms.append(f"node {ax.node.id}: EMCY 0x{err.code:04X} ({text})")

    # the cycle ----------------------------------------------------------------------------
    def exchange(self) -> None:
        net = self.network
        if net is None:
            raise DeviceError(self.name, "CAN network is not open")
        for ax in self.axes:
            rpdo = ax.node.rpdo[1]
            rpdo["0x6040"].raw = ax.controlword
            rpdo["0x6071"].raw = ax.torque_raw
            demand = ax.fb[POSITION_ACTUAL] if ax.demand_counts is None else ax.demand_counts
            rpdo["0x607A"].raw = max(-2**31, min(2**31 - 1, demand))
            ax.demand_counts = None
        with self._cond:
            for ax in self.axes:
                ax.got = [False, False]
        for ax in self.axes:
            ax.node.rpdo[1].transmit()
        net.sync.transmit()
        self.cycles += 1
        deadline = time.monotonic() + self.tpdo_timeout_s
        with self._cond:
            while not all(all(ax.got) for ax in self.axes):
                left = deadline - time.monotonic()
                if left <= 0:
                    self.tpdo_timeouts += 1
                    late = [str(ax.node.id) for ax in self.axes if not all(ax.got)]
                    raise DeviceError(self.name, f"node {', '.join(late)}: no TPDO within "
                                                 f"{self.tpdo_timeout_s:g} s after SYNC")
                self._cond.wait(left)

    # per-axis interface ---------------------------------------------------------------------
    def _step_state(self, axis: int, target: str) -> None:
        ax = self.axes[axis]
        for _ in range(8):
            state = state_of(ax.fb[STATUSWORD])
            if state == target:
                return
            if state == "FAULT":
                raise DeviceError(self.name, f"node {ax.node.id}: drive in FAULT "
                                             f"(statusword 0x{ax.fb[STATUSWORD]:04X}); reset first")
            if (state, target) in State402.TRANSITIONTABLE:
                ax.controlword = State402.TRANSITIONTABLE[(state, target)]
            else:
                nxt = State402.next_state_indirect(state)
                ax.controlword = State402.TRANSITIONTABLE.get((state, nxt), 0)
            self.exchange()
        raise DeviceError(self.name, f"node {ax.node.id}: did not reach {target} (statusword "
                                     f"0x{ax.fb[STATUSWORD]:04X}, {state_of(ax.fb[STATUSWORD])})")

    def enable(self, axis: int) -> None:
        self.axes[axis].torque_raw = 0
        self._step_state(axis, "OPERATION ENABLED")

    def disable(self, axis: int) -> None:
        self.axes[axis].torque_raw = 0
        self._step_state(axis, "SWITCHED ON")

    def set_torque_nm(self, axis: int, tau_nm: float) -> float:
        ax = self.axes[axis]
        raw = round(tau_nm / ax.unit_nm) if math.isfinite(tau_nm) else 0
        ax.torque_raw = max(-ax.max_raw, min(ax.max_raw, raw))
        return ax.torque_raw * ax.unit_nm

    def set_position_demand_rad(self, axis: int, q_rad: float) -> None:
        ax = self.axes[axis]
        ax.demand_counts = round(q_rad * ax.counts_per_rev / (2 * math.pi))

    def status(self, axis: int) -> AxisStatus:
        ax = self.axes[axis]
        with self._cond:
            fb = dict(ax.fb)
        sw, di = fb[STATUSWORD], fb[DIGITAL_INPUTS]
        state = state_of(sw)
        fault = ""
        if state in ("FAULT", "FAULT REACTION ACTIVE"):
            emcy = ax.last_emcy
            why = f", EMCY 0x{emcy.code:04X} {EMCY_TEXT.get(emcy.code, emcy.get_desc())}" \
                if emcy is not None else ""
            fault = f"node {ax.node.id} statusword 0x{sw:04X} ({state}{why})"
        return AxisStatus(position_counts=fb[POSITION_ACTUAL],
                          velocity_counts_s=float(fb[VELOCITY_ACTUAL]),
                          enabled=state == "OPERATION ENABLED", fault=fault,
                          limit_negative=bool(di & DI_NEG_LIMIT),
                          limit_positive=bool(di & DI_POS_LIMIT),
                          home_switch=bool(di & DI_HOME), statusword=sw, state=state)

    def home(self, axis: int) -> bool:
        """Homing method 35 (home on the current position, CiA 402), then back to CST mode."""
        ax = self.axes[axis]
        ax.torque_raw = 0
        self._sdo_write(ax, HOMING_METHOD, 35)
        self._sdo_write(ax, MODES_OF_OPERATION, HOMING_MODE)
        if self._sdo_read(ax, MODES_DISPLAY) != HOMING_MODE:
            raise DeviceError(self.name, f"node {ax.node.id}: drive refused homing mode")
        ok = False
        try:
            self._step_state(axis, "OPERATION ENABLED")
            for _ in range(20):
                ax.controlword = State402.CW_OPERATION_ENABLED | CW_HOMING_START
                self.exchange()
                sw = ax.fb[STATUSWORD]
                if sw & SW_HOMING_ERROR:
                    break
                if sw & SW_HOMING_ATTAINED:
                    ok = True
                    break
        finally:
            ax.controlword = State402.CW_OPERATION_ENABLED
            self._sdo_write(ax, MODES_OF_OPERATION, CST_MODE)
            if self._sdo_read(ax, MODES_DISPLAY) != CST_MODE:
                raise DeviceError(self.name, f"node {ax.node.id}: did not return to CST mode")
            self.exchange()
        return ok

    def reset_fault(self, axis: int) -> None:
        ax = self.axes[axis]
        ax.torque_raw = 0
        ax.controlword = State402.CW_DISABLE_VOLTAGE
        self.exchange()
        ax.controlword = State402.CW_SWITCH_ON_DISABLED  # rising edge of bit 7: fault reset
        self.exchange()
        ax.last_emcy = None
        with self._cond:
            self._alarms.clear()
        self._step_state(axis, "OPERATION ENABLED")

    def kill(self, axis: int | None = None) -> None:
        """Quick stop (controlword 0x0002) and zero torque, latched by one SYNC."""
        targets = range(self.n_axes) if axis is None else [axis]
        for a in targets:
            if a < len(self.axes):
                self.axes[a].torque_raw = 0
                self.axes[a].controlword = State402.CW_QUICK_STOP
        if self.network is None:
            return
        try:
            self.exchange()
        except Exception as exc:  # a dead link: nothing more we can do from here
            log.warning("%s: quick stop not confirmed: %s", self.name, exc)

    def alarms(self) -> list[str]:
        if not self._monitoring:
            return []
        now = time.time()
        out: list[str] = []
        with self._cond:
            out, self._alarms = self._alarms, []
        for ax in self.axes:
            ts = ax.node.nmt.timestamp
            age = math.inf if ts is None else now - ts
            if age > self.heartbeat_timeout_s:
                out.append(f"node {ax.node.id}: no heartbeat for {age:.2f} s (consumer timeout "
                           f"{self.heartbeat_timeout_s:g} s)")
            elif ax.node.nmt.state != "OPERATIONAL":
                out.append(f"node {ax.node.id}: NMT state {ax.node.nmt.state}")
        return out

    def close(self) -> None:
        if self.network is not None:
            self.kill()
            self._monitoring = False
            for ax in self.axes:
                try:
                    ax.node.nmt.state = "PRE-OPERATIONAL"
                except Exception:
                    pass
        self._disconnect()

    def _disconnect(self) -> None:
        net, self.network = self.network, None
        self._monitoring = False
        if net is not None:
            try:
                net.disconnect()
            except Exception as exc:
                log.warning("%s: CAN disconnect: %s", self.name, exc)
        if self.on_close is not None:
            cb, self.on_close = self.on_close, None
            cb()

    def link_stats(self) -> dict[str, float]:
        return {"sync_cycles": float(self.cycles), "tpdo_timeouts": float(self.tpdo_timeouts)}


_channel_ids = itertools.count()


class CanopenScara(ScaraArm):
    """The SCARA arm on CiA 402 drives (``scara+canopen``) or their simulation (``scara+fake``)."""

    def __init__(self, name: str, card: Cia402Card, rack: Any = None) -> None:
        super().__init__(name, card)
        self.rack = rack  # the simulated drives (scara+fake), for tests: silence a node …

    @classmethod
    def from_url(cls, url: DeviceURL, *, name: str, **context: Any) -> CanopenScara:
        try:
            nodes = [int(n) for n in url.query.get("nodes", "1,2").split(",") if n.strip()]
        except ValueError:
            raise ValueError(f"device string {url.raw!r}: nodes={url.query['nodes']!r} must be "
                             "node ids such as 1,2") from None
        if len(nodes) != 2 or len(set(nodes)) != 2 or not all(1 <= n <= 127 for n in nodes):
            raise ValueError(f"device string {url.raw!r}: nodes must be two distinct CANopen "
                             "node ids 1..127 (waist, elbow)")
        fake = url.scheme == "scara+fake"
        kw: dict[str, Any] = dict(
            heartbeat_ms=int(url.q_float("heartbeat_ms", 100)),
            # the fake's heartbeat runs on a wall-clock thread beside a lockstep loop on a shared
            # CI machine: a wider default keeps a busy host from looking like a dead drive
            heartbeat_timeout_s=url.q_float("heartbeat_timeout_s", 1.0 if fake else 0.5),
            tpdo_timeout_s=url.q_float("tpdo_timeout_s", 0.5),
            fe_window_rad=url.q_float("fe_window_rad", 0.5),
            fe_timeout_ms=int(url.q_float("fe_timeout_ms", 100)))
        if fake:
            from drivers.scara_drive_sim import DriveRack
            from sim_backends.scara import ScaraPlant

            plant = context.get("plant")
            if not isinstance(plant, ScaraPlant):
                raise ValueError(f"{url.raw}: a simulated SCARA needs a ScaraPlant as plant=")
            channel = f"hil-scara-{next(_channel_ids)}-{id(plant):x}"
            rack = DriveRack(channel, plant, nodes,
                             sync_timeout_s=url.q_float("sync_timeout_s", 2.0))
            card = Cia402Card(name, nodes, bus_kwargs={"channel": channel, "interface": "virtual"},
                              on_close=rack.stop, **kw)
            return cls(name, card, rack)
        interface = url.host or "socketcan"
        channel = url.path.lstrip("/")
        if not channel:
            raise ValueError(f"device string {url.raw!r} names no CAN channel "
                             "(e.g. scara+canopen://socketcan/can0?nodes=1,2)")
        bus_kwargs: dict[str, Any] = {"channel": channel, "interface": interface}
        if "bitrate" in url.query:
            bus_kwargs["bitrate"] = int(url.q_float("bitrate", 1_000_000))
        return cls(name, Cia402Card(name, nodes, bus_kwargs=bus_kwargs, **kw))

    def _open(self) -> None:
        if self.rack is not None:
            self.rack.start()
        try:
            super()._open()
        except Exception:
            if self.rack is not None:
                self.rack.stop()
            raise

    def link_stats(self) -> dict[str, float]:
        assert isinstance(self.card, Cia402Card)
        return self.card.link_stats()
