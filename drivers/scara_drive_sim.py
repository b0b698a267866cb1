"""Simulated CiA 402 servo drives (one canopen LocalNode per SCARA axis) on a python-can bus,
backed by the SCARA plant: what ``scara+fake://`` talks to, frame for frame.

Each drive: NMT slave with boot-up and heartbeat producer (0x1017; ``silence_heartbeat`` for
tests), SDO server on its object dictionary, the CiA 402 state machine computed from the
controlword, cyclic synchronous torque (mode 10) and homing method 35 (mode 6), RPDOs latched and
TPDOs sent on every SYNC, 16-bit DAC-like torque quantisation (the target torque's INTEGER16 spans
±peak torque), 4000 counts/rev encoder, limit switches at the ±135° range ends and a home switch at
0 in 0x60FD, a following-error monitor (|0x6064 − 0x607A| > 0x6065 for 0x6066 ms of plant time →
FAULT + EMCY 0x8611), and a SYNC watchdog (no SYNC for ``sync_timeout_s`` of wall time while
enabled → FAULT + EMCY 0x8100).

Every drive of the rack shares one Network (one receive thread), so a SYNC is handled by the
drives in node order and all their TPDOs are on the bus before the master's ``exchange`` returns.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

import canopen

from drivers.scara_canopen import (
    CONTROLWORD,
    CST_MODE,
    DI_HOME,
    DI_NEG_LIMIT,
    DI_POS_LIMIT,
    FOLLOWING_ERROR_TIMEOUT,
    FOLLOWING_ERROR_WINDOW,
    HOME_OFFSET,
    HOMING_METHOD,
    HOMING_MODE,
    MODES_DISPLAY,
    MODES_OF_OPERATION,
    POSITION_ACTUAL,
    STATUSWORD,
    SW_HOMING_ATTAINED,
    SW_HOMING_ERROR,
    SW_INTERNAL_LIMIT,
    TARGET_POSITION,
    TARGET_TORQUE,
    VELOCITY_ACTUAL,
    cia402_object_dictionary,
)
from sim_backends.scara import ScaraPlant

log = logging.getLogger(__name__)

#: statusword bits of each state (bit 4 voltage enabled, bit 9 remote added where they hold)
SW_OF_STATE = {
    "NOT READY TO SWITCH ON": 0x0000, "SWITCH ON DISABLED": 0x0040,
    "READY TO SWITCH ON": 0x0021, "SWITCHED ON": 0x0033, "OPERATION ENABLED": 0x0037,
    "QUICK STOP ACTIVE": 0x0017, "FAULT REACTION ACTIVE": 0x001F, "FAULT": 0x0008,
}
EMCY_FOLLOWING_ERROR, EMCY_SYNC_LOST = 0x8611, 0x8100
HOME_SWITCH_HALF_WIDTH_RAD = math.radians(1.0)
DAC_FULL_SCALE = 32767


def torque_scaling(peak_nm: float) -> tuple[int, int]:
    """(rated torque 0x6076 [mN·m], max torque 0x6072 [‰]) so that ±32767 units ≈ ±peak."""
    rated_mnm = max(1, math.ceil(peak_nm * 1e6 / DAC_FULL_SCALE))
    max_permille = min(DAC_FULL_SCALE, math.floor(peak_nm * 1e6 / rated_mnm))
    return rated_mnm, max_permille


class SimulatedDrive:
    """One CiA 402 axis: a LocalNode plus the drive's state machine and control loop."""

    def __init__(self, node_id: int, axis: int, plant: ScaraPlant, counts_per_rev: int = 4000) \
            -> None:
        self.axis, self.plant, self.counts_per_rev = axis, plant, counts_per_rev
        peak = float(plant.params.tau_max_nm[axis])
        rated, max_pm = torque_scaling(peak)
        self.unit_nm = rated / 1e6
        self.node = canopen.LocalNode(node_id, cia402_object_dictionary(
            node_id, counts_per_rev=counts_per_rev, rated_torque_mnm=rated,
            max_torque_permille=max_pm))
        self.node.add_read_callback(self._on_sdo_read)
        self.node.add_write_callback(self._on_sdo_write)
        self.state = "NOT READY TO SWITCH ON"
        self.mode = 0
        self.controlword = 0
        self.target_raw = 0
        self.demand_counts = 0
        self.offset_counts = 0
        self.status_extra = 0
        self.fe_since_s: float | None = None
        self.fault_code = 0
        self.syncs_enabled = 0
        self.last_sync_wall = 0.0
        self.applied_nm = 0.0

    # measurements ----------------------------------------------------------------------------
    def _counts(self) -> int:
        q = float(self.plant.x[self.axis])
        return round(q * self.counts_per_rev / (2 * math.pi)) + self.offset_counts

    def _velocity_counts_s(self) -> int:
        return round(float(self.plant.x[2 + self.axis]) * self.counts_per_rev / (2 * math.pi))

    def _inputs(self) -> int:
        q = float(self.plant.x[self.axis])
        lim = self.plant.params.q_limit_rad
        return ((DI_NEG_LIMIT if q <= -lim else 0) | (DI_POS_LIMIT if q >= lim else 0)
                | (DI_HOME if abs(q) <= HOME_SWITCH_HALF_WIDTH_RAD else 0))

    def statusword(self) -> int:
        sw = SW_OF_STATE[self.state] | 0x0200 | self.status_extra
        if self._inputs() & (DI_NEG_LIMIT | DI_POS_LIMIT):
            sw |= SW_INTERNAL_LIMIT
        return sw

    # SDO hooks ---------------------------------------------------------------------------------
    def _on_sdo_read(self, index: int, subindex: int, od: Any) -> int | None:
        live = {STATUSWORD: self.statusword, MODES_DISPLAY: lambda: self.mode,
                POSITION_ACTUAL: self._counts, VELOCITY_ACTUAL: self._velocity_counts_s,
                0x60FD: self._inputs, 0x603F: lambda: self.fault_code}
        fn = live.get(index)
        return None if fn is None else int(fn())

    def _on_sdo_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == MODES_OF_OPERATION:
            mode = int(od.decode_raw(data))
            if mode in (CST_MODE, HOMING_MODE, 0):
                self.mode = mode  # other modes are refused silently: the display tells
        elif index == CONTROLWORD:
            self.controlword = int(od.decode_raw(data))
            self._state_machine()

    def _param(self, index: int) -> int:
        var = self.node.sdo[index]
        assert isinstance(var, canopen.sdo.SdoVariable)
        return int(var.raw)

    # CiA 402 state machine (drive side) -------------------------------------------------------
    def boot(self) -> None:
        self.state = "SWITCH ON DISABLED"  # transitions 0 and 1 happen by themselves
        self.mode, self.controlword, self.target_raw, self.status_extra = 0, 0, 0, 0

    def fault(self, code: int, detail: bytes = b"") -> None:
        if self.state == "FAULT":
            return
        self.state = "FAULT"  # fault reaction: torque off at once
        self.fault_code = code
        self._torque(0.0)
        self.node.emcy.send(code, 0x81 if code & 0xF000 == 0x8000 else 0x01, detail[:5])

    def _state_machine(self) -> None:
        cw, s = self.controlword, self.state
        if s == "FAULT":
            if cw & 0x80:
                self.state, self.fault_code = "SWITCH ON DISABLED", 0
                self.node.emcy.reset()
            return
        low = cw & 0x8F
        if not cw & 0x02:                                   # disable voltage
            self.state = "SWITCH ON DISABLED"
        elif not cw & 0x04:                                 # quick stop
            self.state = "QUICK STOP ACTIVE" if s in ("OPERATION ENABLED", "QUICK STOP ACTIVE") \
                else "SWITCH ON DISABLED"
        elif low & 0x07 == 0x06:                            # shutdown
            if s in ("SWITCH ON DISABLED", "SWITCHED ON", "OPERATION ENABLED"):
                self.state = "READY TO SWITCH ON"
        elif low == 0x07:                                   # switch on / disable operation
            if s in ("READY TO SWITCH ON", "OPERATION ENABLED"):
                self.state = "SWITCHED ON"
        elif low == 0x0F:                                   # enable operation
            if s in ("READY TO SWITCH ON", "SWITCHED ON", "QUICK STOP ACTIVE"):
                self.state = "OPERATION ENABLED"
        if self.state != "OPERATION ENABLED":
            self._torque(0.0)

    def _torque(self, tau_nm: float) -> None:
        self.applied_nm = self.plant.set_torque(self.axis, tau_nm)

    # one SYNC ---------------------------------------------------------------------------------
    def on_rpdo(self, pdo_map: Any) -> None:
        for var in pdo_map:
            if var.index == CONTROLWORD:
                self.controlword = int(var.raw)
            elif var.index == TARGET_TORQUE:
                self.target_raw = int(var.raw)
            elif var.index == TARGET_POSITION:
                self.demand_counts = int(var.raw)

    def on_sync(self) -> None:
        self.last_sync_wall = time.monotonic()
        prev_cw = self.controlword
        self._state_machine()
        enabled = self.state == "OPERATION ENABLED"
        self.syncs_enabled = self.syncs_enabled + 1 if enabled else 0
        if enabled and self.mode == CST_MODE:
            max_raw = self._param(0x6072)
            raw = max(-max_raw, min(max_raw, self.target_raw))
            self._torque(raw * self.unit_nm)  # the 16-bit "DAC" code times its LSB
            self._check_following_error()
        else:
            self._torque(0.0)
            self.fe_since_s = None
        if enabled and self.mode == HOMING_MODE:
            self._homing(prev_cw)
        self._send_tpdos()

    def _check_following_error(self) -> None:
        window = self._param(FOLLOWING_ERROR_WINDOW)
        if window == 0xFFFFFFFF:
            return
        err = abs(self._counts() - self.demand_counts)
        if err <= window:
            self.fe_since_s = None
            return
        t = self.plant.t_s  # the drive's clock is the simulated physics' clock
        if self.fe_since_s is None:
            self.fe_since_s = t
        if (t - self.fe_since_s) * 1000.0 >= self._param(FOLLOWING_ERROR_TIMEOUT):
            self.fault(EMCY_FOLLOWING_ERROR, err.to_bytes(4, "little", signed=False)[:4])

    def _homing(self, cw: int) -> None:
        if not cw & 0x10:
            self.status_extra &= ~(SW_HOMING_ATTAINED | SW_HOMING_ERROR | 0x0400)
            return
        if self._param(HOMING_METHOD) in (35, 37):  # home on the current position
            raw = self._counts() - self.offset_counts
            self.offset_counts = self._param(HOME_OFFSET) - raw
            self.status_extra |= SW_HOMING_ATTAINED | 0x0400
        else:
            self.status_extra |= SW_HOMING_ERROR

    def _send_tpdos(self) -> None:
        values = {STATUSWORD: self.statusword(), MODES_DISPLAY: self.mode,
                  POSITION_ACTUAL: self._counts(), VELOCITY_ACTUAL: self._velocity_counts_s(),
                  0x60FD: self._inputs()}
        for n in (1, 2):
            tpdo = self.node.tpdo[n]
            if not tpdo.enabled:
                continue
            for var in tpdo:
                if var.index in values:
                    var.raw = values[var.index]
            tpdo.transmit()


class DriveRack:
    """Every simulated drive of one arm on one python-can (virtual) channel."""

    def __init__(self, channel: str, plant: ScaraPlant, node_ids: list[int], *,
                 interface: str = "virtual", sync_timeout_s: float = 2.0,
                 sync_watchdog_after: int = 20) -> None:
        self.channel, self.interface = channel, interface
        self.drives = [SimulatedDrive(nid, axis, plant) for axis, nid in enumerate(node_ids)]
        self.sync_timeout_s = sync_timeout_s
        #: the watchdog arms only after this many enabled SYNCs (start-up may pause between them)
        self.sync_watchdog_after = sync_watchdog_after
        self.network: canopen.Network | None = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._watchdog: threading.Thread | None = None
        self.sync_count = 0

    def drive(self, node_id: int) -> SimulatedDrive:
        return next(d for d in self.drives if d.node.id == node_id)

    def start(self) -> None:
        if self.network is not None:
            return
        net = canopen.Network()
        net.NOTIFIER_CYCLE = 0.05
        net.connect(channel=self.channel, interface=self.interface)
        self.network = net
        for d in self.drives:
            net.add_node(d.node)
        net.subscribe(0x000, self._on_nmt)
        net.subscribe(0x080, self._on_sync)
        for d in self.drives:   # power on: boot-up message, then PRE-OPERATIONAL + heartbeat
            self._boot(d)
        self._stop.clear()
        if self.sync_timeout_s > 0:
            self._watchdog = threading.Thread(target=self._watch, name=f"{self.channel}-wdog",
                                              daemon=True)
            self._watchdog.start()

    def stop(self) -> None:
        self._stop.set()
        if self._watchdog is not None:
            self._watchdog.join(1.0)
            self._watchdog = None
        net, self.network = self.network, None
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
                    self._boot(d, comm_only=cmd == 0x82)
                elif cmd == 0x01:       # OPERATIONAL: take the PDO mapping the master wrote
                    d.node.rpdo.read()
                    d.node.tpdo.read()
                    rpdo = d.node.rpdo[1]
                    if d.on_rpdo not in rpdo.callbacks:
                        rpdo.add_callback(d.on_rpdo)
                elif d.state == "OPERATION ENABLED":  # leaving OPERATIONAL while enabled
                    d.fault(0x8130, b"NMT")

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self.sync_count += 1
            for d in self.drives:
                if d.node.nmt.state == "OPERATIONAL":
                    d.on_sync()

    def _watch(self) -> None:
        while not self._stop.wait(min(0.05, self.sync_timeout_s / 4)):
            now = time.monotonic()
            with self._lock:
                if self.network is None:
                    return
                for d in self.drives:
                    if (d.state == "OPERATION ENABLED"
                            and d.syncs_enabled >= self.sync_watchdog_after
                            and now - d.last_sync_wall > self.sync_timeout_s):
                        d.fault(EMCY_SYNC_LOST, b"SYNC")
