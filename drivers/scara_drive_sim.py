"""Simulated CiA 402 servo drives (one canopen LocalNode per SCARA axis) on a python-can bus,
backed by the SCARA plant: what ``scara+fake://`` talks to, frame for frame.

Written from CiA 301 / CiA 402 (and canopen's p402 names, ``drivers.cia402``), not from our
driver; ``DriveBehaviour`` switches on behaviours the standard allows and real drives show:

* NMT slave with boot-up and heartbeat producer (0x1017); heartbeat *consumer* (0x1016): a
  monitored node silent for its consumer time → EMCY 0x8130 and the abort-connection reaction of
  0x6007 (CiA 402: 1 fault, 2 disable voltage, 3 quick stop), as for NMT stop / reset while
  OPERATION ENABLED. There is no other watchdog (a standard drive has none).
* SDO server on its object dictionary; RPDOs of transmission type 0-240 latched at the next SYNC,
  254/255 applied on receipt (CiA 301 7.2.2.2); TPDOs of type 1-240 sent every n-th SYNC
  (event-driven TPDOs, 254/255, are not produced).
* The CiA 402 state machine (CiA 402 fig. "state machine", transitions 0-16) from the
  controlword, with the quick stop option code 0x605A: codes 0-4 end in SWITCH ON DISABLED
  (transition 12 by itself), 5-8 stay in QUICK STOP ACTIVE (transition 16 allowed).
* Cyclic synchronous torque (mode 10): target torque 0x6071 in ‰ of 0x6076, limited by 0x6072; a
  16-bit DAC-like quantisation (the INTEGER16 spans ±peak torque). Following-error monitoring
  (0x6065/0x6066) belongs to the position modes and is not done in CST (CiA 402 6.x).
* Homing (mode 6) with 0x6098 methods 1, 2 (limit switch + index), 3-14 (home switch + index),
  17, 18 (limit switch), 19-30 (home switch), 33, 34 (index pulse), 35, 37 (current position),
  listed in 0x60E3; the drive moves the axis itself at the 0x6099 speeds. Home switch at |q| ≤ 1°,
  limit switches at the ±135° range ends, index pulse at q = 0 (direct drive: one per turn).
* Units: 0x608F encoder resolution, 0x6091 gear ratio, 0x6092 feed constant (position units per
  shaft turn, when present), 0x60A9 velocity unit (increments/s or rpm).

Every drive of the rack shares one Network (one receive thread), so a SYNC is handled by the
drives in node order and all their TPDOs are on the bus before the master's ``exchange`` returns.
The drive's clock for physics is the plant's; delays a real drive takes (switch-on, mode change)
and heartbeat consumer times are wall time.
"""

from __future__ import annotations

import collections
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import canopen
from can.interfaces.virtual import VirtualBus, channels_lock
from canopen.objectdictionary import ODVariable

from drivers import cia402 as c
from sim_backends.scara import ScaraPlant

log = logging.getLogger(__name__)

HOME_SWITCH_HALF_WIDTH_RAD = math.radians(1.0)
DAC_FULL_SCALE = 32767
ALL_HOMING_METHODS = (1, 2, *range(3, 15), 17, 18, *range(19, 31), 33, 34, 35, 37)


class SimVirtualBus(VirtualBus):
    """python-can's virtual bus (the same channels: plain virtual buses on one join it) with
    ``send`` as python-can 4.6 has it, except that each receiver's copy of the frame is made by
    ``can.Message`` itself instead of ``copy.deepcopy`` (the same fields, a fresh data buffer,
    at a fifth of the cost: seven frames per lockstep cycle); and, with an unbounded receive
    queue (the default), a ``queue.SimpleQueue``: put and a blocking get with timeout in C on
    one lock, where ``queue.Queue`` runs a Python Condition (a lock made, waited on and
    released per blocking get) for every frame a receive thread waits for."""

    def __init__(self, channel: Any = "channel-0", *, rx_queue_size: int = 0,
                 **kwargs: Any) -> None:
        super().__init__(channel, rx_queue_size=rx_queue_size, **kwargs)
        if rx_queue_size:
            return
        fast: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        with channels_lock:
            self.channel[self.channel.index(self.queue)] = fast  # type: ignore[call-overload]
            self.queue = fast  # type: ignore[assignment]

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            copy = can.Message(timestamp=timestamp, arbitration_id=msg.arbitration_id,
                               is_extended_id=msg.is_extended_id,
                               is_remote_frame=msg.is_remote_frame,
                               is_error_frame=msg.is_error_frame, channel=self.channel_id,
                               dlc=msg.dlc, data=bytearray(msg.data), is_fd=msg.is_fd,
                               is_rx=bus_queue is not self.queue,
                               bitrate_switch=msg.bitrate_switch,
                               error_state_indicator=msg.error_state_indicator)
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")


def torque_scaling(peak_nm: float) -> tuple[int, int]:
    """(rated torque 0x6076 [mN·m], max torque 0x6072 [‰]) so that ±32767 units ≈ ±peak."""
    rated_mnm = max(1, math.ceil(peak_nm * 1e6 / DAC_FULL_SCALE))
    max_permille = min(DAC_FULL_SCALE, math.floor(peak_nm * 1e6 / rated_mnm))
    return rated_mnm, max_permille


@dataclass
class DriveBehaviour:
    """Switches for behaviours CiA 402 allows (defaults: a prompt drive in increments)."""

    #: the statusword (TPDO and SDO) shows the state of this many SYNCs ago
    statusword_lag_syncs: int = 0
    #: transition 3 (READY TO SWITCH ON → SWITCHED ON: power stage on) takes this long [s, wall]
    switch_on_delay_s: float = 0.0
    #: 0x6061 follows a write of 0x6060 after this long [s, wall]
    mode_display_delay_s: float = 0.0
    #: 0x608F (increments, motor revolutions); None: the drive has no such object
    encoder_resolution: tuple[int, int] | None = (4000, 1)
    #: 0x6091 (motor revolutions, shaft revolutions); None: no such object (1:1)
    gear_ratio: tuple[int, int] | None = (1, 1)
    #: 0x6092 (feed, shaft revolutions): position units per shaft turn; None: no such object
    #: (position in encoder increments)
    feed_constant: tuple[int, int] | None = None
    #: 0x606C unit, declared in 0x60A9: "inc/s" (position units per second) or "rpm" (motor)
    velocity_unit: str = "inc/s"
    #: 0x60A9 present (declared velocity unit)
    declares_velocity_unit: bool = True
    #: 0x6096 velocity factor (numerator, divisor) of the factor group: 0x606C is given in
    #: velocity units, internal increments/s = value × numerator / divisor; None: no such object
    velocity_factor: tuple[int, int] | None = None
    #: homing methods in 0x60E3 (others are refused with the homing-error bit)
    homing_methods: tuple[int, ...] = ALL_HOMING_METHODS
    #: 0x605A default
    quick_stop_option_code: int = 6
    #: the drive has a heartbeat consumer (0x1016) and abort-connection option (0x6007)
    heartbeat_consumer: bool = True
    #: 0x6502: modes the drive supports (default CST and homing)
    supported_modes: tuple[int, ...] = (c.CST, c.HOMING)
    #: identity 0x1018 (vendor, product, revision, serial=node id)
    identity: tuple[int, int, int] = (0x000000AB, 0x00000402, 0x00010000)
    #: per-node overrides: node id → {field: value}
    per_node: dict[int, dict[str, Any]] = field(default_factory=dict)

    def for_node(self, node_id: int) -> DriveBehaviour:
        over = self.per_node.get(node_id)
        if not over:
            return self
        import dataclasses
        return dataclasses.replace(self, per_node={}, **over)


class SimulatedDrive:
    """One CiA 402 axis: a LocalNode plus the drive's state machine and control loop."""

    def __init__(self, node_id: int, axis: int, plant: ScaraPlant,
                 behaviour: DriveBehaviour | None = None) -> None:
        self.axis, self.plant = axis, plant
        self.b = b = (behaviour or DriveBehaviour()).for_node(node_id)
        inc, motor_revs = b.encoder_resolution or (4000, 1)
        gear = b.gear_ratio or (1, 1)
        #: encoder increments per shaft (joint) revolution
        self.increments_per_rev = inc * gear[0] / (motor_revs * gear[1])
        #: position units per joint revolution (feed constant when the factor group is used)
        self.units_per_rev = (b.feed_constant[0] / b.feed_constant[1] if b.feed_constant
                              else self.increments_per_rev)
        self.gear = gear[0] / gear[1]
        peak = float(plant.params.tau_max_nm[axis])
        if self.gear == 1.0:
            rated, max_pm = torque_scaling(peak)
            self.unit_nm = rated / 1e6           # joint torque per 0x6071 unit
        else:                                    # 0x6076 is the motor's: joint = motor × gear
            rated, max_pm = torque_scaling(peak / self.gear)
            self.unit_nm = rated / 1e6 * self.gear
        cpr = round(self.units_per_rev)
        d = c.cia402_object_dictionary(
            node_id, counts_per_rev=inc, rated_torque_mnm=rated, max_torque_permille=max_pm,
            quick_stop_option_code=b.quick_stop_option_code,
            supported_modes=sum(c.SUPPORTED_BIT[m] for m in b.supported_modes),
            homing_methods=b.homing_methods)
        od_: Any = d
        od_[c.POSITION_ENCODER_RESOLUTION][2].default = motor_revs
        od_[c.HOMING_SPEEDS][1].default = self._from_rad_s(1.5)
        od_[c.HOMING_SPEEDS][2].default = self._from_rad_s(0.6)
        od_[c.HOMING_ACCELERATION].default = cpr * 10
        vendor, product, revision = b.identity
        od_[c.IDENTITY][1].default, od_[c.IDENTITY][2].default = vendor, product
        od_[c.IDENTITY][3].default = revision
        od_[c.GEAR_RATIO][1].default, od_[c.GEAR_RATIO][2].default = gear
        if b.velocity_factor is not None:
            d.add_object(c._pair("Velocity factor", c.VELOCITY_FACTOR, "Numerator", "Divisor",
                                 b.velocity_factor))
        if b.feed_constant is not None:
            d.add_object(c._pair("Feed constant", c.FEED_CONSTANT, "Feed", "Shaft revolutions",
                                 b.feed_constant))
        od_[c.SI_UNIT_VELOCITY].default = c.SI_RPM if b.velocity_unit == "rpm" \
            else c.SI_INCREMENTS_PER_S
        for present, index in ((b.encoder_resolution, c.POSITION_ENCODER_RESOLUTION),
                               (b.gear_ratio, c.GEAR_RATIO),
                               (b.declares_velocity_unit, c.SI_UNIT_VELOCITY),
                               (b.heartbeat_consumer, c.CONSUMER_HEARTBEAT_TIME),
                               (b.heartbeat_consumer, c.ABORT_CONNECTION_OPTION_CODE)):
            if not present:
                del d[index]
        self.node = canopen.LocalNode(node_id, d)
        #: objects whose value is the drive's live state, not a stored parameter
        self._live: dict[int, Callable[[], int]] = {
            c.STATUSWORD: self.statusword, c.MODES_OF_OPERATION_DISPLAY: self._mode_shown,
            c.POSITION_ACTUAL_VALUE: self._counts, c.VELOCITY_ACTUAL_VALUE: self._velocity,
            c.DIGITAL_INPUTS: self._inputs, c.ERROR_CODE: lambda: self.fault_code,
            c.TORQUE_ACTUAL_VALUE: lambda: round(self.applied_nm / self.unit_nm)}
        #: (index, sub) → (the stored bytes it was decoded from, None: never written; value)
        self._decoded: dict[tuple[int, int], tuple[bytes | None, int]] = {}
        #: the PDO mapping taken at NMT start: RPDO layouts by COB-ID, TPDOs with theirs
        self._rpdo_layouts: dict[int, c.PdoLayout | None] = {}
        self._tpdo_plan: list[tuple[Any, c.PdoLayout | None]] = []
        self.node.add_read_callback(self._on_sdo_read)
        self.node.add_write_callback(self._on_sdo_write)
        self.state = "NOT READY TO SWITCH ON"
        self.mode = 0
        self.mode_display = 0
        self.mode_due = 0.0
        self.controlword = 0
        self.target_raw = 0
        self.pending: dict[int, int] = {}
        self.offset_counts = 0
        self.status_extra = 0
        self.fault_code = 0
        self.applied_nm = 0.0
        self.switch_on_due: float | None = None
        self.sw_history: collections.deque[int] = collections.deque()
        self.sync_count = 0
        self.heartbeat_seen: dict[int, float] = {}
        self.heartbeat_lost: set[int] = set()
        self.homing: _Homing | None = None
        self.events: list[tuple[float, str]] = []  # (monotonic time, what): for tests
        self.on_consumer: Any = None               # set by the rack: subscribe to a producer

    # measurements ----------------------------------------------------------------------------
    def _counts(self) -> int:
        q = float(self.plant.x[self.axis])
        return round(q * self.units_per_rev / (2 * math.pi)) + self.offset_counts

    def _from_rad_s(self, w: float) -> int:
        if self.b.velocity_unit == "rpm":
            return round(w * self.gear * 60 / (2 * math.pi))
        num, den = self.b.velocity_factor or (1, 1)  # CiA 402 §6.2 factor group
        return round(w * self.units_per_rev / (2 * math.pi) * den / num)

    def _to_rad_s(self, v: float) -> float:
        if self.b.velocity_unit == "rpm":
            return v * 2 * math.pi / 60 / self.gear
        num, den = self.b.velocity_factor or (1, 1)
        return v * num / den * 2 * math.pi / self.units_per_rev

    def _velocity(self) -> int:
        return self._from_rad_s(float(self.plant.x[2 + self.axis]))

    def _inputs(self) -> int:
        q = float(self.plant.x[self.axis])
        lim = self.plant.params.q_limit_rad
        return ((c.DI_NEGATIVE_LIMIT_SWITCH if q <= -lim else 0)
                | (c.DI_POSITIVE_LIMIT_SWITCH if q >= lim else 0)
                | (c.DI_HOME_SWITCH if abs(q) <= HOME_SWITCH_HALF_WIDTH_RAD else 0))

    def true_statusword(self) -> int:
        sw = c.SW_OF_STATE[self.state] | c.SW_REMOTE | self.status_extra
        if self._inputs() & (c.DI_NEGATIVE_LIMIT_SWITCH | c.DI_POSITIVE_LIMIT_SWITCH):
            sw |= c.SW_INTERNAL_LIMIT
        return sw

    def statusword(self) -> int:
        """What the drive reports: ``statusword_lag_syncs`` SYNCs behind its true state."""
        if self.b.statusword_lag_syncs and self.sw_history:
            return self.sw_history[0]
        return self.true_statusword()

    def _mode_shown(self) -> int:
        if self.mode_display != self.mode and time.monotonic() >= self.mode_due:
            self.mode_display = self.mode
        return self.mode_display

    # SDO hooks ---------------------------------------------------------------------------------
    def _on_sdo_read(self, index: int, subindex: int, od: Any) -> int | None:
        fn = self._live.get(index)
        return None if fn is None else int(fn())

    def _on_sdo_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == c.MODES_OF_OPERATION:
            self._set_mode(int(od.decode_raw(data)))
        elif index == c.CONTROLWORD:
            self.controlword = int(od.decode_raw(data))
            self._state_machine()
        elif index == c.CONSUMER_HEARTBEAT_TIME and self.on_consumer is not None:
            nid = (int.from_bytes(bytes(data[:4]), "little") >> 16) & 0x7F
            if nid:
                self.on_consumer(nid)      # monitoring starts with the producer's next heartbeat

    def _set_mode(self, mode: int) -> None:
        if mode in self.b.supported_modes or mode == 0:
            if mode != self.mode:
                self.mode = mode
                self.mode_due = time.monotonic() + self.b.mode_display_delay_s
                if self.b.mode_display_delay_s <= 0:
                    self.mode_display = mode
        # other modes are refused silently (the SDO is acknowledged): 0x6061 tells

    def param(self, index: int, sub: int = 0) -> int:
        """The drive's own value of an object: what an SDO upload of it returns, read from the
        node's store (written value, else the dictionary's) without an SDO transfer."""
        live = self._live.get(index)
        if live is not None:
            return int(live())
        stored = self.node.data_store.get(index, {}).get(sub)
        hit = self._decoded.get((index, sub))
        if hit is not None and hit[0] is stored:  # every write stores a new bytes object
            return hit[1]
        entry: Any = self.node.object_dictionary[index]
        obj = entry if isinstance(entry, ODVariable) else entry[sub]
        # never written: the dictionary's value or default
        raw = stored if stored is not None else self.node.get_data(index, sub)
        value = int(obj.decode_raw(raw))
        self._decoded[(index, sub)] = (stored, value)
        return value

    # CiA 402 state machine (drive side) -------------------------------------------------------
    def boot(self) -> None:
        self.state = "SWITCH ON DISABLED"  # transitions 0 and 1 happen by themselves
        self.mode = self.mode_display = 0
        self.controlword, self.target_raw, self.status_extra = 0, 0, 0
        self.pending.clear()
        self.sw_history.clear()
        self.heartbeat_seen.clear()
        self.heartbeat_lost.clear()
        self.switch_on_due, self.homing, self.hold_cw = None, None, None

    def reset_communication(self) -> None:
        """NMT reset communication: PDO and heartbeat settings go (0x1000-0x1FFF), the drive's
        CiA 402 state stays (a FAULT survives it)."""
        self.pending.clear()
        self.heartbeat_seen.clear()
        self.heartbeat_lost.clear()

    def fault(self, code: int, detail: bytes = b"") -> None:
        """Enter FAULT (fault reaction: torque off at once) and send the EMCY."""
        if self.state == "FAULT":
            return
        self.state = "FAULT"
        self.fault_code = code
        self._torque(0.0)
        self.events.append((time.monotonic(), f"fault 0x{code:04X}"))
        register = c.ER_GENERIC | (c.ER_COMMUNICATION if code & 0xFF00 == 0x8100 else 0) \
            | (c.ER_PROFILE if code & 0xF000 == 0x8000 and code & 0xFF00 != 0x8100 else 0)
        self.node.emcy.send(code, register, detail[:5])

    def warn(self, code: int, register: int = c.ER_TEMPERATURE) -> None:
        """Send a warning EMCY (generic bit clear) and set the statusword's warning bit 7."""
        self.status_extra |= c.SW_WARNING
        self.node.emcy.send(code, register)

    def quick_stop_reaction(self) -> None:
        """Quick stop (transition 11): torque to zero; 0x605A decides where the drive ends."""
        code = self.param(c.QUICK_STOP_OPTION_CODE)
        self._torque(0.0)
        self.state = "QUICK STOP ACTIVE" if c.quick_stop_stays_active(code) \
            else "SWITCH ON DISABLED"   # codes 0-4: stopped at once, transition 12 follows
        self.events.append((time.monotonic(), f"quick stop (0x605A = {code})"))

    def abort_connection(self, why: str) -> None:
        """0x6007 reaction to a lost connection (heartbeat, NMT stop/reset while enabled).

        The controlword latched before the loss does not undo the reaction: only a new command
        (a controlword that differs) moves the state machine again.
        """
        if self.state not in ("OPERATION ENABLED", "QUICK STOP ACTIVE", "SWITCHED ON"):
            return
        self.hold_cw = self.controlword
        code = self.param(c.ABORT_CONNECTION_OPTION_CODE) \
            if c.ABORT_CONNECTION_OPTION_CODE in self.node.object_dictionary else c.ABORT_FAULT
        self.events.append((time.monotonic(), f"abort connection ({why}, 0x6007 = {code})"))
        if code == c.ABORT_FAULT:
            self.fault(c.EMCY_HEARTBEAT, why.encode()[:5])
        elif code == c.ABORT_DISABLE_VOLTAGE:
            self.state = "SWITCH ON DISABLED"
            self._torque(0.0)
        elif code == c.ABORT_QUICK_STOP and self.state == "OPERATION ENABLED":
            self.quick_stop_reaction()

    def _state_machine(self) -> None:
        cw, s = self.controlword, self.state
        if self.hold_cw is not None:
            if cw == self.hold_cw:
                return
            self.hold_cw = None
        if s == "FAULT":
            if cw & c.CW_FAULT_RESET and not self._last_reset:     # rising edge: transition 15
                self.state, self.fault_code = "SWITCH ON DISABLED", 0
                self.node.emcy.reset()
            self._last_reset = bool(cw & c.CW_FAULT_RESET)
            return
        self._last_reset = bool(cw & c.CW_FAULT_RESET)
        low = cw & 0x8F
        if not cw & 0x02:                                   # disable voltage: 7, 9, 10, 12
            self.state = "SWITCH ON DISABLED"
        elif not cw & 0x04:                                 # quick stop: 7, 10, 11
            if s == "OPERATION ENABLED":
                self.quick_stop_reaction()
            elif s != "QUICK STOP ACTIVE":
                self.state = "SWITCH ON DISABLED"
        elif low & 0x87 == 0x06:                            # shutdown: 2, 6, 8
            if s in ("SWITCH ON DISABLED", "SWITCHED ON", "OPERATION ENABLED"):
                self.state = "READY TO SWITCH ON"
            self.switch_on_due = None
        elif low == 0x07:                                   # switch on: 3; disable operation: 5
            if s == "READY TO SWITCH ON":
                self._switch_on()
            elif s == "OPERATION ENABLED":
                self.state = "SWITCHED ON"
        elif low == 0x0F:                                   # enable operation: 4 (3+4), 16
            if s == "READY TO SWITCH ON":
                self._switch_on()
            elif s == "SWITCHED ON":
                self.state = "OPERATION ENABLED"
            elif s == "QUICK STOP ACTIVE" and c.quick_stop_stays_active(
                    self.param(c.QUICK_STOP_OPTION_CODE)):
                self.state = "OPERATION ENABLED"            # 16: only for codes 5-8
        if self.state != "OPERATION ENABLED":
            self._torque(0.0)

    _last_reset = False
    hold_cw: int | None = None
    _start_prev = False

    def _switch_on(self) -> None:
        now = time.monotonic()
        if self.b.switch_on_delay_s <= 0:
            self.state = "SWITCHED ON"
            return
        if self.switch_on_due is None:
            self.switch_on_due = now + self.b.switch_on_delay_s
        if now >= self.switch_on_due:
            self.state, self.switch_on_due = "SWITCHED ON", None

    def _torque(self, tau_nm: float) -> None:
        self.applied_nm = self.plant.set_torque(self.axis, tau_nm)

    # PDOs and SYNC ----------------------------------------------------------------------------
    def take_pdo_mapping(self) -> None:
        """NMT start: the PDO communication and mapping parameters (0x1400-0x1BFF) as written
        now are the ones the drive runs with until the next start."""
        self.node.rpdo.read()
        self.node.tpdo.read()
        self._rpdo_layouts = {}
        for rpdo in self.node.rpdo.values():
            if rpdo.enabled:
                self._rpdo_layouts[rpdo.cob_id] = c.PdoLayout.of(rpdo)
                if self.on_rpdo not in rpdo.callbacks:
                    rpdo.add_callback(self.on_rpdo)
        self._tpdo_plan = [(t, c.PdoLayout.of(t)) for t in self.node.tpdo.values()
                           if t.enabled and t.trans_type is not None]

    def on_rpdo(self, pdo_map: Any) -> None:
        layout = self._rpdo_layouts.get(pdo_map.cob_id)
        values = layout.unpack(pdo_map.data) if layout is not None \
            else {int(var.index): int(var.raw) for var in pdo_map}
        if pdo_map.trans_type is not None and pdo_map.trans_type <= 240:
            self.pending.update(values)          # synchronous: takes effect at the next SYNC
            return
        self._latch(values)                      # asynchronous (254/255): at once
        self._state_machine()

    def _latch(self, values: dict[int, int]) -> None:
        for index, v in values.items():
            if index == c.CONTROLWORD:
                self.controlword = v
            elif index == c.TARGET_TORQUE:
                self.target_raw = v
            elif index == c.MODES_OF_OPERATION:
                self._set_mode(v)

    def on_sync(self) -> None:
        prev_cw = self.controlword
        if self.pending:
            self._latch(self.pending)
            self.pending = {}
        self._state_machine()
        enabled = self.state == "OPERATION ENABLED"
        if enabled and self.mode == c.CST:
            max_raw = self.param(c.MAX_TORQUE)
            raw = max(-max_raw, min(max_raw, self.target_raw))
            self._torque(raw * self.unit_nm)  # the 16-bit "DAC" code times its LSB
        elif enabled and self.mode == c.HOMING:
            self._homing(prev_cw)
        else:
            self._torque(0.0)
        self.sync_count += 1
        if self.b.statusword_lag_syncs:
            self.sw_history.append(self.true_statusword())
            while len(self.sw_history) > self.b.statusword_lag_syncs:
                self.sw_history.popleft()
        self._send_tpdos()

    # homing (mode 6) ---------------------------------------------------------------------------
    def _homing(self, prev_cw: int) -> None:  # noqa: ARG002
        cw = self.controlword
        start = bool(cw & c.CW_HOMING_START)
        if not start:
            self._start_prev = False
            self.homing = None
            self.status_extra &= ~(c.SW_HOMING_ATTAINED | c.SW_HOMING_ERROR | c.SW_TARGET_REACHED)
            self._torque(0.0)
            return
        rising = not self._start_prev
        self._start_prev = True
        if rising:
            method = self.param(c.HOMING_METHOD)
            self.status_extra &= ~(c.SW_HOMING_ATTAINED | c.SW_HOMING_ERROR | c.SW_TARGET_REACHED)
            if method not in self.b.homing_methods:
                self.status_extra |= c.SW_HOMING_ERROR
                return
            self.homing = _Homing(self, method)
        if self.homing is not None:
            done = self.homing.step()
            if done is not None:
                self._torque(0.0)
                self.homing = None
                self.status_extra |= (c.SW_HOMING_ATTAINED | c.SW_TARGET_REACHED) if done \
                    else c.SW_HOMING_ERROR

    def set_home_here(self) -> None:
        raw = self._counts() - self.offset_counts
        self.offset_counts = self.param(c.HOME_OFFSET) - raw

    def _send_tpdos(self) -> None:
        """Synchronous TPDOs (type 1-240) due at this SYNC, every value sampled before the first
        is sent (CiA 301 7.2.2.2: sampled at the SYNC)."""
        frames: list[tuple[int, bytes]] = []
        for tpdo, layout in self._tpdo_plan:
            t = tpdo.trans_type
            if not (1 <= t <= 240 and self.sync_count % t == 0):
                continue
            if layout is not None:
                values = [self.param(index, sub) for index, sub in layout.entries]
                frames.append((tpdo.cob_id, layout.pack(values)))
                continue
            for var in tpdo:
                var.raw = self.param(int(var.index), int(var.subindex))
            frames.append((tpdo.cob_id, bytes(tpdo.data)))
        for cob_id, data in frames:
            self.node.network.send_message(cob_id, data)

    # heartbeat consumer (0x1016) ---------------------------------------------------------------
    def consumer_entries(self) -> list[tuple[int, float]]:
        """(producer node id, consumer time [s]) of every active 0x1016 entry."""
        out: list[tuple[int, float]] = []
        if c.CONSUMER_HEARTBEAT_TIME not in self.node.object_dictionary:
            return out
        for sub in (1, 2):
            v = self.param(c.CONSUMER_HEARTBEAT_TIME, sub)
            nid, ms = (v >> 16) & 0x7F, v & 0xFFFF
            if nid and ms:
                out.append((nid, ms / 1000.0))
        return out


class _Homing:
    """One homing run (CiA 402 homing mode) driven by the drive's own velocity loop."""

    def __init__(self, drive: SimulatedDrive, method: int) -> None:
        self.d, self.method = drive, method
        self.t0 = drive.plant.t_s
        m = method
        if m in c.HOMING_ON_CURRENT_POSITION:
            self.phases: list[tuple[str, int, int]] = []
        elif m in c.HOMING_ON_LIMIT_SWITCH:          # 17 negative, 18 positive
            s = -1 if m == 17 else 1
            self.phases = [("limit_on", s, 1), ("limit_off", -s, 2)]
        elif m in c.HOMING_ON_LIMIT_SWITCH_AND_INDEX:  # 1 negative, 2 positive
            s = -1 if m == 1 else 1
            self.phases = [("limit_on", s, 1), ("limit_off", -s, 2), ("index", -s, 2)]
        elif m in c.HOMING_ON_HOME_SWITCH or m in c.HOMING_ON_HOME_SWITCH_AND_INDEX:
            base = m - 16 if m >= 19 else m            # 3-14 ↔ 19-30
            s = 1 if base in (3, 4, 7, 8, 9, 10) else -1
            self.phases = [("home_on", s, 1), ("home_off", s, 2)]
            if m < 19:                                 # back to the index pulse
                self.phases.append(("index", -s, 2))
        elif m in c.HOMING_ON_INDEX_PULSE:             # 33 negative, 34 positive
            self.phases = [("index", -1 if m == 33 else 1, 2)]
        else:
            self.phases = [("error", 0, 0)]
        self.q_prev = float(drive.plant.x[drive.axis])

    def step(self) -> bool | None:
        """One SYNC; True when homed, False on homing error, None while searching."""
        d = self.d
        if not self.phases:
            d.set_home_here()
            return True
        what, sign, speed_sub = self.phases[0]
        if what == "error" or d.plant.t_s - self.t0 > 60.0:
            return False
        q = float(d.plant.x[d.axis])
        di = d._inputs()
        limit = di & (c.DI_NEGATIVE_LIMIT_SWITCH | c.DI_POSITIVE_LIMIT_SWITCH)
        home = di & c.DI_HOME_SWITCH
        crossed_index = (self.q_prev < 0 <= q) or (self.q_prev > 0 >= q) or q == 0
        self.q_prev = q
        hit = {"limit_on": bool(limit), "limit_off": not limit, "home_on": bool(home),
               "home_off": not home, "index": crossed_index}[what]
        if limit and what not in ("limit_on", "limit_off"):
            return False                               # ran into a limit switch: error
        if hit:
            self.phases.pop(0)
            if not self.phases:
                d.set_home_here()
                return True
            what, sign, speed_sub = self.phases[0]
        w_ref = sign * abs(d._to_rad_s(d.param(c.HOMING_SPEEDS, speed_sub)))
        w = float(d.plant.x[2 + d.axis])
        peak = d.param(c.MAX_TORQUE) * d.unit_nm
        tau = max(-peak, min(peak, 20.0 * (w_ref - w) + 2.0 * math.copysign(1.0, w_ref)))
        d._torque(tau)
        return None


class DriveRack:
    """Every simulated drive of one arm on one python-can (virtual) channel.

    ``plant_step_s`` > 0: the rack steps the plant by that much at each SYNC (a standalone drive
    with nothing else owning physics, e.g. ``hil arm`` on ``scara+fake://``); 0: whoever runs the
    simulation steps it.
    """

    def __init__(self, channel: str, plant: ScaraPlant, node_ids: list[int], *,
                 interface: str = "virtual", behaviour: DriveBehaviour | None = None,
                 plant_step_s: float = 0.0, bus_options: dict[str, Any] | None = None) -> None:
        self.channel, self.interface = channel, interface
        self.bus_options = dict(bus_options or {})
        self.plant = plant
        self.drives = [SimulatedDrive(nid, axis, plant, behaviour)
                       for axis, nid in enumerate(node_ids)]
        self.plant_step_s = plant_step_s
        self.network: canopen.Network | None = None
        self._lock = threading.RLock()
        self._wake = threading.Condition(self._lock)   # the heartbeat consumer's timers
        self._stop = threading.Event()
        self._monitor: threading.Thread | None = None
        self._hb_subscribed: set[int] = set()
        self.sync_count = 0

    def drive(self, node_id: int) -> SimulatedDrive:
        return next(d for d in self.drives if d.node.id == node_id)

    def start(self) -> None:
        if self.network is not None:
            return
        bus = SimVirtualBus(self.channel, **self.bus_options) if self.interface == "virtual" \
            else can.Bus(channel=self.channel, interface=self.interface, **self.bus_options)
        net = canopen.Network(bus)
        net.NOTIFIER_CYCLE = 0.05
        net.connect()
        self.network = net
        for d in self.drives:
            net.add_node(d.node)
            d.on_consumer = self._subscribe_heartbeat
        net.subscribe(0x000, self._on_nmt)
        net.subscribe(0x080, self._on_sync)
        for d in self.drives:   # power on: boot-up message, then PRE-OPERATIONAL + heartbeat
            self._boot(d)
        self._stop.clear()
        self._monitor = threading.Thread(target=self._watch, name=f"{self.channel}-hbc",
                                         daemon=True)
        self._monitor.start()

    def stop(self) -> None:
        self._stop.set()
        with self._wake:
            self._wake.notify()
        if self._monitor is not None:
            self._monitor.join(1.0)
            self._monitor = None
        net, self.network = self.network, None
        self._hb_subscribed.clear()
        if net is None:
            return
        for d in self.drives:
            d.node.nmt.stop_heartbeat()
            d._torque(0.0)
        try:
            net.disconnect()
        except Exception as exc:
            log.warning("drive rack %s: disconnect: %s", self.channel, exc)

    def silence_heartbeat(self, node_id: int) -> None:
        """Test hook: the node stops producing heartbeats (as a crashed drive would)."""
        self.drive(node_id).node.nmt.stop_heartbeat()

    def _boot(self, d: SimulatedDrive, *, comm_only: bool = False) -> None:
        # reset communication restores 0x1000-0x1FFF to defaults, reset node everything
        for index in list(d.node.data_store):
            if not comm_only or 0x1000 <= index <= 0x1FFF:
                del d.node.data_store[index]
        if comm_only:   # the application (CiA 402 state, mode, a FAULT) is not reset
            d.reset_communication()
        else:
            d.boot()
        d.node.nmt.send_command(0x81)   # INITIALISING: sends the boot-up frame
        d.node.nmt.send_command(0x80)   # → PRE-OPERATIONAL, starts the 0x1017 heartbeat

    # network callbacks (the rack's receive thread) -----------------------------------------------
    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        cmd, node_id = data[0], data[1]
        with self._lock:
            for d in self.drives:
                if node_id not in (0, d.node.id):
                    continue
                if cmd in (0x81, 0x82):
                    d.abort_connection("NMT reset")
                    self._boot(d, comm_only=cmd == 0x82)
                elif cmd == 0x01:       # OPERATIONAL: take the PDO mapping the master wrote
                    d.take_pdo_mapping()
                elif cmd in (0x02, 0x80):  # stopped / pre-operational while enabled
                    d.abort_connection("NMT stop" if cmd == 0x02 else "NMT pre-operational")

    def _subscribe_heartbeat(self, nid: int) -> None:
        if self.network is not None and nid not in self._hb_subscribed:
            self._hb_subscribed.add(nid)
            self.network.subscribe(0x700 + nid, self._on_heartbeat)

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        nid, now = can_id - 0x700, time.monotonic()
        with self._lock:
            for d in self.drives:
                d.heartbeat_seen[nid] = now
                d.heartbeat_lost.discard(nid)
            self._wake.notify()     # the consumer timers restart (and 0x1016 is read anew)

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self.sync_count += 1
            for d in self.drives:
                if d.node.nmt.state == "OPERATIONAL":
                    d.on_sync()
            if self.plant_step_s > 0:
                self.plant.step(self.plant_step_s)

    def _watch(self) -> None:
        """Heartbeat consumer (CiA 301 7.2.8.3.2.2): monitoring of a producer starts with its
        first heartbeat, each heartbeat restarts its consumer timer, silence beyond the consumer
        time is a heartbeat event (EMCY 0x8130). The timers as one thread that sleeps until the
        earliest expiry and is woken by every heartbeat received (and by ``stop``)."""
        with self._wake:
            while not self._stop.is_set() and self.network is not None:
                due = self._expire_consumers(time.monotonic())
                self._wake.wait(None if due is None else max(0.0, due - time.monotonic()))

    def _expire_consumers(self, now: float) -> float | None:
        """Act on every consumer time run out by ``now``; the next expiry (None: none runs)."""
        due: float | None = None
        for d in self.drives:
            if d.node.nmt.state not in ("OPERATIONAL", "PRE-OPERATIONAL"):
                continue
            for nid, limit_s in d.consumer_entries():
                seen = d.heartbeat_seen.get(nid)
                if seen is None or nid in d.heartbeat_lost:
                    continue
                if now - seen <= limit_s:
                    due = seen + limit_s if due is None else min(due, seen + limit_s)
                    continue
                d.heartbeat_lost.add(nid)
                d.events.append((now, f"heartbeat of node {nid} lost"))
                if d.state != "FAULT":
                    if d.param(c.ABORT_CONNECTION_OPTION_CODE) != c.ABORT_FAULT:
                        d.node.emcy.send(c.EMCY_HEARTBEAT, c.ER_COMMUNICATION)
                    d.abort_connection(f"heartbeat of node {nid}")
        return due
