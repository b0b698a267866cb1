"""The SCARA arm on a CAN motion card: CiA 402 servo drives driven with ``canopen`` over python-can
in cyclic synchronous torque mode.

Device strings:
  scara+canopen://INTERFACE/CHANNEL?nodes=1,2   any python-can interface and channel, the channel
                                                verbatim: socketcan/can0, pcan/PCAN_USBBUS1,
                                                slcan//dev/ttyACM0@115200, kvaser/0, virtual/arm0
  scara+fake://?nodes=1,2                       the same driver against simulated CiA 402 drives
                                                (``drivers.scara_drive_sim``) on a private virtual
                                                bus, backed by the plant passed as ``plant=``
Query keys (per-joint values as ``a,b`` or one value for both; unknown keys are an error):
  nodes              node id per joint, waist first (default 1,2)
  eds                EDS/DCF file (one for both nodes, or one per node), read by canopen.import_od
  can.KEY            passed to python-can's Bus (e.g. can.bitrate=500000, can.fd=true); bitrate=
                     is kept as a shorthand
  sync               ``exchange`` (one SYNC per exchange: lockstep, deterministic) or ``timer``
                     (SYNC every sync_period_s from the interface's own timer through canopen's
                     network.sync.start where it has one, e.g. socketcan BCM, else from a thread
                     that skips missed slots instead of bursting; jitter recorded);
                     default: exchange when the run's clock is lockstep (or, without a clock, for
                     the fake), else timer
  sync_period_s      timer SYNC period (default 0.005)
  heartbeat_ms       producer time written to each drive's 0x1017 (default 100)
  heartbeat_timeout_s  a drive silent this long stops the arm (default 0.5; 1.0 for the fake)
  host_id            the host's node id for its heartbeat (default 127)
  host_heartbeat_ms  host heartbeat period (default 100)
  host_timeout_ms    consumer time written to each drive's 0x1016 for the host (default 500;
                     2000 for the fake): a drive that hears no host heartbeat this long reacts
                     by 0x6007
  abort_option       0x6007 abort-connection option code written (default 3 = quick stop)
  tpdo_timeout_s     wait for the TPDOs answering a SYNC (default 0.5)
  counts_per_rev     position units per joint turn (overrides 0x608F/0x6091/0x6092)
  velocity_unit      unit of 0x606C: inc/s (position units/s), rpm (motor), rad/s (overrides
                     0x60A9, and 0x6096's velocity factor, which is read when no unit is declared)
  rated_torque_mnm   overrides 0x6076
  q_min_rad, q_max_rad  software position limits: written to 0x607D, checked on the host
  max_speed_rad_s    written to 0x6080 (motor rpm) and 0x607F, checked on the host
  max_torque_nm      written to 0x6072 (‰ of rated torque)
  fe_window_rad, fe_timeout_ms  following-error check (default 0.5 rad / 100 ms): written to
                     0x6065/0x6066 only in modes that honour them (not CST); in CST on the host
  emcy_warn          EMCY codes taken as warnings even with the generic error bit (e.g. 0x4210)
  homing_method      0x6098 method per joint (default 35; 37, 1-14, 17-30, 33, 34)
  homing_timeout_s   (default 30)
  reset_faults       1: open() resets drives found in FAULT (default 0: open fails)
  can_log            write a python-can log (.asc/.blf/.log/.csv by suffix) of every frame
  plant_step_s       fake only: the simulated drives step the plant at each SYNC (standalone use)

Cycle (``exchange``): RPDO1 per node (controlword 0x6040, target torque 0x6071, position demand
0x607A) → SYNC → each drive latches its RPDO, applies the torque and answers TPDO1 (statusword
0x6041, mode display 0x6061, position 0x6064) and TPDO2 (velocity 0x606C, digital inputs 0x60FD).
In ``exchange`` mode it returns once every TPDO of that SYNC has arrived (a lockstep run is
deterministic; one period of transport delay, as on a real CST drive), reading the TPDOs in the
calling thread: once the loop runs, canopen's receive thread parks and the exchanges read the bus
(frames between two exchanges, heartbeats, EMCY, are handled at the next one); it reads again for
SDO, when the loop idles and at close. In ``timer`` mode it queues the RPDOs for the next timer
SYNC and returns the latest feedback (stale beyond tpdo_timeout_s is an error).

Protection on the drive side: the host produces a heartbeat; every drive consumes it (0x1016) and
quick-stops when it stops (0x6007); in timer mode the heartbeat stops when the control loop has not
exchanged for host_timeout_ms. Bus-off and error-passive (error frames, ``bus.state``) end the run
with SafetyStop naming them.
"""

from __future__ import annotations

import collections
import itertools
import logging
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar
from urllib.parse import unquote

import can
import canopen

from drivers import cia402 as c
from drivers.base import DeviceURL
from drivers.cia402 import State402, state_of
from drivers.errors import DeviceOpenError, DeviceOperationError, DeviceTimeoutError
from drivers.motion_card import AxisStatus, MotionCard, ScaraArm

log = logging.getLogger(__name__)

RPDO1_MAP = (c.CONTROLWORD, c.TARGET_TORQUE, c.TARGET_POSITION)
TPDO1_MAP = (c.STATUSWORD, c.MODES_OF_OPERATION_DISPLAY, c.POSITION_ACTUAL_VALUE)
TPDO2_MAP = (c.VELOCITY_ACTUAL_VALUE, c.DIGITAL_INPUTS)
# socketcan error-frame classes (linux/can/error.h), as python-can hands them over
CAN_ERR_CRTL, CAN_ERR_BUSOFF = 0x00000004, 0x00000040
CAN_ERR_CRTL_RX_PASSIVE, CAN_ERR_CRTL_TX_PASSIVE = 0x10, 0x20


class DeviceStringError(DeviceOpenError, ValueError):
    """A bad device string (also a ValueError, as the factory's callers expect)."""


class _SdoAbortError(DeviceOperationError):
    """The drive answered an SDO with an abort (e.g. 0x06020000: the object does not exist)."""


# options ------------------------------------------------------------------------------------------
def _pair_of(raw: str, conv: Callable[[str], Any]) -> tuple[Any, Any]:
    parts = [p.strip() for p in raw.split(",") if p.strip()]
    if len(parts) == 1:
        parts *= 2
    if len(parts) != 2:
        raise ValueError("expects one value or two (waist,elbow)")
    return conv(parts[0]), conv(parts[1])


def _int_any(s: str) -> int:
    return int(s, 0)


@dataclass
class Cia402Options:
    """Everything the device string can set (see the module docstring); defaults once, here."""

    nodes: tuple[int, int] = (1, 2)
    eds: tuple[str, str] | None = None
    sync: str = ""
    sync_period_s: float = 0.005
    heartbeat_ms: int = 100
    heartbeat_timeout_s: float = 0.5
    host_id: int = 127
    host_heartbeat_ms: int = 100
    host_timeout_ms: int = 500
    abort_option: int = c.ABORT_QUICK_STOP
    tpdo_timeout_s: float = 0.5
    counts_per_rev: tuple[float, float] | None = None
    velocity_unit: str = ""
    rated_torque_mnm: tuple[int, int] | None = None
    q_min_rad: tuple[float, float] | None = None
    q_max_rad: tuple[float, float] | None = None
    max_speed_rad_s: tuple[float, float] | None = None
    max_torque_nm: tuple[float, float] | None = None
    fe_window_rad: float = 0.5
    fe_timeout_ms: int = 100
    emcy_warn: frozenset[int] = frozenset()
    homing_method: tuple[int, int] = (35, 35)
    homing_timeout_s: float = 30.0
    reset_faults: bool = False
    can_log: str = ""
    plant_step_s: float = 0.0
    bus_kwargs: dict[str, Any] = field(default_factory=dict)

    PAIRS: ClassVar[dict[str, Callable[[str], Any]]] = {
        "nodes": _int_any, "eds": str, "counts_per_rev": float, "rated_torque_mnm": int,
        "q_min_rad": float, "q_max_rad": float, "max_speed_rad_s": float,
        "max_torque_nm": float, "homing_method": int}

    @classmethod
    def from_url(cls, url: DeviceURL, *, fake: bool) -> Cia402Options:
        # the fake's wider defaults: its threads share a loaded CI machine with a lockstep loop
        o = cls(heartbeat_timeout_s=1.0 if fake else 0.5, host_timeout_ms=2000 if fake else 500)
        known = {f.name for f in fields(cls)} - {"bus_kwargs"}
        for key, raw in url.query.items():
            try:
                if key.startswith("can."):
                    o.bus_kwargs[key[4:]] = _can_value(raw)
                elif key == "bitrate":
                    o.bus_kwargs["bitrate"] = int(float(raw))
                elif key not in known or (key == "plant_step_s" and not fake):
                    raise ValueError(f"unknown key (known: {', '.join(sorted(known))}, can.*)")
                elif key in cls.PAIRS:
                    setattr(o, key, _pair_of(raw, cls.PAIRS[key]))
                elif key == "emcy_warn":
                    o.emcy_warn = frozenset(int(v, 16 if not v.startswith("0x") else 0)
                                            for v in raw.split(",") if v.strip())
                elif key == "reset_faults":
                    o.reset_faults = raw.lower() in ("1", "true", "yes", "on")
                elif key in ("sync", "velocity_unit", "can_log"):
                    setattr(o, key, raw)
                elif isinstance(getattr(o, key), int):
                    setattr(o, key, int(float(raw)))
                else:
                    setattr(o, key, float(raw))
            except ValueError as exc:
                why = "must be node ids such as 1,2" if key == "nodes" else str(exc)
                raise DeviceStringError(url.raw, f"{key}={raw!r}: {why}") from None
        if len(set(o.nodes)) != 2 or not all(1 <= n <= 127 for n in o.nodes):
            raise DeviceStringError(url.raw, "nodes must be two distinct CANopen node ids 1..127 "
                                             "(waist, elbow)")
        if o.host_id in o.nodes or not 1 <= o.host_id <= 127:
            raise DeviceStringError(url.raw, f"host_id={o.host_id} must be 1..127 and not a drive")
        if o.sync not in ("", "exchange", "timer"):
            raise DeviceStringError(url.raw, f"sync={o.sync!r} must be exchange or timer")
        if o.velocity_unit not in ("", "inc/s", "rpm", "rad/s"):
            raise DeviceStringError(url.raw, f"velocity_unit={o.velocity_unit!r} must be inc/s, "
                                             "rpm or rad/s")
        return o


def _can_value(raw: str) -> Any:
    low = raw.lower()
    if low in ("true", "false"):
        return low == "true"
    for conv in (int, float):
        try:
            return conv(raw)
        except ValueError:
            pass
    return raw


def parse_interface_channel(raw: str) -> tuple[str, str]:
    """(interface, channel) of ``scheme://INTERFACE/CHANNEL?…``, the channel verbatim."""
    rest = raw.split("://", 1)[1].split("?", 1)[0].split("#", 1)[0]
    interface, _, channel = rest.partition("/")
    return interface.lower(), unquote(channel)


# the bus tap: one place every frame passes (CAN log, error frames) -----------------------------
class TapBus(can.BusABC):
    """A python-can bus wrapping another: every frame sent or received passes ``listeners``
    (a CAN log of the run, the bus-state watcher). Periodic sends (SYNC, heartbeat) run as
    python-can's thread-based tasks over ``send``, so they are logged too.

    ``hold`` hands reception to the control loop: the receive thread (canopen's Notifier)
    parks at its next read and ``parked`` turns true (``on_park`` is called); from then on only
    ``take`` reads the bus, until ``release``. An ``exchange``-mode cycle so reads its TPDOs in
    its own thread: each thread hand-off (wake-up and GIL transfer) costs up to tens of µs.
    """

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.listeners: list[can.Listener] = []
        self.tx_listeners: list[can.Listener] = []
        self._lock = threading.Lock()   # senders and the receive thread share the listeners
        self._gate = threading.Condition()
        self._held = False
        self.parked = False             # the receive thread saw the hold: it reads no more
        self.on_park: Callable[[], None] | None = None
        super().__init__(channel=getattr(inner, "channel_info", "tap"))
        self.channel_info = f"tap({inner.channel_info})"

    def hold(self) -> None:
        self._held = True

    def release(self) -> None:
        with self._gate:
            self._held = self.parked = False
            self._gate.notify_all()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        if self.tx_listeners:
            out = can.Message(timestamp=time.time(), arbitration_id=msg.arbitration_id,
                              is_extended_id=msg.is_extended_id, data=msg.data,
                              is_remote_frame=msg.is_remote_frame, is_rx=False,
                              channel=msg.channel, dlc=msg.dlc)
            with self._lock:
                for lst in list(self.tx_listeners):
                    lst.on_message_received(out)

    def take(self, timeout: float | None) -> can.Message | None:
        """The next frame received (None: none within ``timeout``), passed to ``listeners``."""
        msg = self.inner.recv(timeout)
        if msg is not None and self.listeners:
            with self._lock:
                for lst in list(self.listeners):
                    lst.on_message_received(msg)
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._held:
            return self.take(timeout), True
        with self._gate:                 # held: park (the receive loop comes back each timeout)
            first = self._held and not self.parked
            self.parked = self.parked or self._held
        if first and self.on_park is not None:
            self.on_park()
        with self._gate:
            if self._held:
                self._gate.wait(timeout)
        return None, True

    @property
    def native_periodic(self) -> bool:
        """True when the wrapped interface times periodic frames itself (socketcan's kernel
        BCM, adapters with their own scheduler)."""
        return type(self.inner)._send_periodic_internal is not can.BusABC._send_periodic_internal

    def _send_periodic_internal(self, msgs: Any, period: float, duration: float | None = None,
                                autostart: bool = True, modifier_callback: Any = None) \
            -> can.broadcastmanager.CyclicSendTaskABC:
        if self.native_periodic:   # the interface's own timer (frames reach the log as loopback)
            return self.inner.send_periodic(msgs, period, duration, store_task=False,
                                            autostart=autostart,
                                            modifier_callback=modifier_callback)
        return super()._send_periodic_internal(msgs, period, duration, autostart,
                                               modifier_callback)

    @property
    def state(self) -> can.BusState:
        return self.inner.state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self.inner.state = new_state

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


class _SyncTimer:
    """SYNC every ``period_s`` from a thread on absolute deadlines (CiA 301 SYNC producer) for
    interfaces without their own periodic timer. One late slot is sent at once (a thread that
    waits for the interpreter is often about a period late); slots missed beyond that are
    skipped, not caught up: no burst of SYNC after a stall (python-can's thread-based periodic
    send sends all the missed frames back to back)."""

    def __init__(self, network: canopen.Network, period_s: float) -> None:
        self.network, self.period_s = network, period_s
        self.skipped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="canopen-sync")
        self._thread.start()

    def _run(self) -> None:
        due = time.perf_counter() + self.period_s
        while not self._stop.wait(max(0.0, due - time.perf_counter())):
            try:
                self.network.send_message(0x080, b"")
            except Exception as exc:
                log.warning("SYNC: %s", exc)
            due += self.period_s
            late = time.perf_counter() - due
            if late > self.period_s:     # more than one slot behind: drop the missed ones
                missed = int(late // self.period_s)
                self.skipped += missed
                due += missed * self.period_s

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(1.0)


class _BusWatch(can.Listener):
    """Error frames: bus-off and error-passive (socketcan classes; other interfaces map to them)."""

    def __init__(self, on_problem: Callable[[str], None]) -> None:
        self.on_problem = on_problem

    def on_message_received(self, msg: can.Message) -> None:
        if not msg.is_error_frame:
            return
        cls = msg.arbitration_id
        if cls & CAN_ERR_BUSOFF:
            self.on_problem(f"CAN bus-off (error frame 0x{cls:08X})")
        elif cls & CAN_ERR_CRTL and len(msg.data) > 1 \
                and msg.data[1] & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            side = "tx" if msg.data[1] & CAN_ERR_CRTL_TX_PASSIVE else "rx"
            self.on_problem(f"CAN controller error-passive ({side}, error frame 0x{cls:08X})")


# the card ----------------------------------------------------------------------------------------
class _Axis:
    """Master-side bookkeeping of one drive."""

    def __init__(self, node: canopen.RemoteNode) -> None:
        self.node = node
        self.nid = int(node.id or 0)
        self.controlword = 0
        self.torque_raw = 0
        self.demand_counts: int | None = None
        self.demand_rad: float | None = None
        self.fe_since_s: float | None = None
        self.unit_nm = 1e-3          # N·m at the joint per target-torque unit
        self.max_raw = 1000
        self.units_per_rev = 4000.0  # position units per joint turn
        self.vel_to_units = 1.0      # position units/s per 0x606C unit (1.0: inc/s, exact)
        self.quick_stop_code = 6
        self.gear = 1.0              # motor turns per joint turn (0x6091)
        self.fb: dict[int, int] = {c.STATUSWORD: 0, c.MODES_OF_OPERATION_DISPLAY: 0,
                                   c.POSITION_ACTUAL_VALUE: 0, c.VELOCITY_ACTUAL_VALUE: 0,
                                   c.DIGITAL_INPUTS: 0}
        self.rx = [0, 0]             # TPDO1 / TPDO2 receptions
        self.rx_wall = 0.0           # monotonic time of the last TPDO
        #: the cyclic PDOs' payloads as structs (None: a map canopen must pack bit by bit)
        self.rpdo_layout: c.PdoLayout | None = None
        self.tpdo_layouts: list[c.PdoLayout | None] = [None, None]
        #: ``status()`` as of these (TPDO counts, EMCY): rebuilt only when feedback changes
        self.status_cache: tuple[tuple[int, int, Any], AxisStatus] | None = None
        self.bootup = threading.Event()
        self.heard = threading.Event()   # a first heartbeat
        self.last_heartbeat: float | None = None   # host monotonic time (bus timestamps vary)
        self.last_emcy: canopen.emcy.EmcyError | None = None


class Cia402Card(MotionCard):
    """A motion card made of CiA 402 drives on one CAN network (one node per axis).

    State changes wait by time and statusword as canopen's ``BaseNode402`` does; the timeouts are
    class attributes (tests shrink them).
    """

    TIMEOUT_RESET_FAULT = 0.4           # [s] canopen BaseNode402's values
    TIMEOUT_SWITCH_OP_MODE = 0.5
    TIMEOUT_SWITCH_STATE_FINAL = 0.8
    TIMEOUT_SWITCH_STATE_SINGLE = 0.4
    TIMEOUT_BOOT = 2.0
    TIMEOUT_QUICK_STOP = 0.2            # wait for a quick stop to show in the statusword
    SDO_TIMEOUT = 1.0                   # per SDO response (canopen's default 0.3 s)
    POLL_S = 0.001                      # pause after a poll that saw no change

    def __init__(self, name: str, opts: Cia402Options, *, bus_kwargs: dict[str, Any],
                 clock: Any = None, lockstep: bool = True,
                 on_close: Callable[[], None] | None = None,
                 bus_factory: Callable[..., can.BusABC] = can.Bus) -> None:
        self.name = name
        self.opts = opts
        self.node_ids = list(opts.nodes)
        self.bus_kwargs = bus_kwargs
        self.bus_factory = bus_factory   # can.Bus, or the fake's own virtual bus
        self.clock = clock
        self.timer_sync = opts.sync == "timer" or (opts.sync == "" and not lockstep)
        self.on_close = on_close
        # kept as attributes for callers that read them
        self.heartbeat_timeout_s = opts.heartbeat_timeout_s
        self.tpdo_timeout_s = opts.tpdo_timeout_s
        self.network: canopen.Network | None = None
        self.tap: TapBus | None = None
        self.axes: list[_Axis] = []
        self._cond = threading.Condition()
        self._awaited: list[list[int]] | None = None   # TPDO counts an exchange waits past
        self._alarms: list[str] = []
        self._warnings: list[str] = []
        self._bus_problem = ""
        self._bus_off = False
        self._monitoring = False
        self._hb_stop = threading.Event()
        self._hb_thread: threading.Thread | None = None
        self._last_exchange = 0.0
        self._loop_armed = False     # the host heartbeat follows the control loop once it runs
        self._sync_stamps: collections.deque[float] = collections.deque(maxlen=200_000)
        self._sync_timer: _SyncTimer | None = None
        self._log_writer: Any = None
        self.cycles = 0
        self.tpdo_timeouts = 0

    @property
    def n_axes(self) -> int:
        return len(self.node_ids)

    def _now(self) -> float:
        return float(self.clock.now()) if self.clock is not None else time.monotonic()

    # connection -----------------------------------------------------------------------------
    def connect(self) -> canopen.Network:
        """Open the bus (through the tap) and add the nodes, without touching them.

        :raises DeviceOpenError: the bus or an EDS/DCF cannot be opened.
        """
        try:
            inner = self.bus_factory(**self.bus_kwargs)
        except Exception as exc:
            raise DeviceOpenError(self.name, f"cannot open CAN bus {self.bus_kwargs}: {exc}") \
                from None
        self.tap = TapBus(inner)
        self.tap.listeners.append(_BusWatch(self._on_bus_problem))
        self.tap.on_park = self._wake_waiter
        net = canopen.Network(self.tap)
        net.NOTIFIER_CYCLE = 0.05  # lets close() join the receive thread quickly
        net.connect()
        self.network = net
        if self.opts.can_log:
            self.start_can_log(self.opts.can_log)
        self.axes = []
        for k, nid in enumerate(self.node_ids):
            if self.opts.eds:
                path = self.opts.eds[k]
                try:
                    odict = canopen.import_od(path, nid)
                except Exception as exc:
                    raise DeviceOpenError(self.name, f"node {nid}: cannot read EDS/DCF {path}: "
                                                     f"{exc}") from None
            else:
                odict = c.cia402_object_dictionary(nid)
            node = canopen.RemoteNode(nid, odict)
            node.sdo.RESPONSE_TIMEOUT = self.SDO_TIMEOUT
            net.add_node(node)
            ax = _Axis(node)
            node.nmt.add_heartbeat_callback(self._heartbeat_callback(ax))
            node.emcy.add_callback(self._emcy_callback(ax))
            self.axes.append(ax)
        return net

    def open(self) -> None:
        """Boot, configure and enable every drive.

        :raises DeviceOpenError: no bus, no boot-up, wrong device, implausible units, a mode or
            state that cannot be reached.
        """
        self.connect()
        try:
            for ax in self.axes:          # NMT reset communication → boot-up → PRE-OPERATIONAL
                ax.bootup.clear()
                ax.node.nmt.state = "RESET COMMUNICATION"
                if not ax.bootup.wait(self.TIMEOUT_BOOT):
                    raise DeviceOpenError(self.name, f"node {ax.nid}: no boot-up message within "
                                                     f"{self.TIMEOUT_BOOT:g} s")
            self._start_host_heartbeat()
            for k, ax in enumerate(self.axes):
                self._configure(k, ax)
            self.counts_per_rev = tuple(ax.units_per_rev for ax in self.axes)
            for ax in self.axes:
                ax.node.nmt.state = "OPERATIONAL"
            if self.timer_sync:
                self._start_sync()
            self._monitoring = True
            self._cycle()
            for axis in range(self.n_axes):
                if self.opts.reset_faults and state_of(self.axes[axis].fb[c.STATUSWORD]) in (
                        "FAULT", "FAULT REACTION ACTIVE"):
                    self.reset_fault(axis)
                self.enable(axis)
        except DeviceOperationError as exc:
            self._disconnect()
            raise DeviceOpenError(self.name, exc.message) from None
        except Exception:
            self._disconnect()
            raise

    # SDO helpers (raw: work whether or not the object is in the node's dictionary) ----------------
    def _sdo_error(self, ax: _Axis, what: str, exc: Exception) -> DeviceOperationError:
        if isinstance(exc, canopen.SdoAbortedError):
            return _SdoAbortError(self.name, f"node {ax.nid}: {what} failed: {exc}")
        if isinstance(exc, canopen.SdoCommunicationError):
            return DeviceTimeoutError(self.name, f"node {ax.nid}: {what} failed: {exc}")
        return DeviceOperationError(self.name, f"node {ax.nid}: {what} failed: {exc}")

    def _release_rx(self) -> None:
        """The receive thread reads the bus again (an SDO answer or a boot-up is for it)."""
        if self.tap is not None:
            self.tap.release()

    def _sdo_read(self, ax: _Axis, index: int, sub: int = 0, fmt: str = "<I") -> int:
        """:raises DeviceOperationError: the drive aborts (the object is missing …).
        :raises DeviceTimeoutError: the drive does not answer within SDO_TIMEOUT."""
        self._release_rx()
        try:
            data = ax.node.sdo.upload(index, sub)
            size = struct.calcsize(fmt)
            return int(struct.unpack(fmt, bytes(data[:size]).ljust(size, b"\0"))[0])
        except Exception as exc:
            raise self._sdo_error(ax, f"SDO read 0x{index:04X}:{sub}", exc) from None

    def _sdo_try(self, ax: _Axis, index: int, sub: int = 0, fmt: str = "<I", *,
                 any_failure: bool = False) -> int | None:
        """The value, or None when the drive refuses (SDO abort: the object does not exist);
        a drive that does not answer still raises, unless ``any_failure``."""
        try:
            return self._sdo_read(ax, index, sub, fmt)
        except _SdoAbortError:
            return None
        except DeviceOperationError:
            if any_failure:
                return None
            raise

    def _sdo_write(self, ax: _Axis, index: int, value: int, sub: int = 0, fmt: str = "<I") -> None:
        """:raises DeviceOperationError: the drive aborts.
        :raises DeviceTimeoutError: the drive does not answer within SDO_TIMEOUT."""
        self._release_rx()
        try:
            ax.node.sdo.download(index, sub, struct.pack(fmt, value))
        except Exception as exc:
            raise self._sdo_error(ax, f"SDO write 0x{index:04X}:{sub} = {value}", exc) from None

    def _refuse(self, ax: _Axis, what: str) -> DeviceOpenError:
        return DeviceOpenError(self.name, f"node {ax.nid}: {what}")

    # units -------------------------------------------------------------------------------------
    def _read_units(self, k: int, ax: _Axis) -> None:
        o = self.opts
        gear_m = self._sdo_try(ax, c.GEAR_RATIO, 1)
        gear_s = self._sdo_try(ax, c.GEAR_RATIO, 2)
        gear = (gear_m / gear_s) if gear_m and gear_s else 1.0
        if gear_m is not None and (not gear_m or not gear_s or not 1e-3 <= gear <= 1e4):
            raise self._refuse(ax, f"0x6091 gear ratio {gear_m}/{gear_s} is implausible "
                                   "(expected 0.001..10000 motor turns per joint turn)")
        if o.counts_per_rev is not None:
            ax.units_per_rev = float(o.counts_per_rev[k])
        else:
            feed = self._sdo_try(ax, c.FEED_CONSTANT, 1)
            feed_rev = self._sdo_try(ax, c.FEED_CONSTANT, 2)
            inc = self._sdo_try(ax, c.POSITION_ENCODER_RESOLUTION, 1)
            revs = self._sdo_try(ax, c.POSITION_ENCODER_RESOLUTION, 2)
            if feed is not None and feed_rev:
                ax.units_per_rev = feed / feed_rev
                what = f"0x6092 feed constant {feed}/{feed_rev}"
            elif inc is None or revs is None:
                raise self._refuse(ax, "0x608F position encoder resolution cannot be read; give "
                                       "counts_per_rev= (position units per joint turn) in the "
                                       "device string")
            else:
                if not revs or not 16 <= inc / revs <= 2**30:
                    raise self._refuse(ax, f"0x608F position encoder resolution {inc}/{revs} is "
                                           f"implausible (expected 16..2^30 increments per "
                                           "revolution); give counts_per_rev= to override")
                ax.units_per_rev = inc / revs * gear
                what = f"0x608F {inc}/{revs} × 0x6091 gear {gear:g}"
            if not 16 <= ax.units_per_rev <= 2**30:
                raise self._refuse(ax, f"{what} gives {ax.units_per_rev:g} position units per "
                                       "joint turn, implausible; give counts_per_rev= to override")
        unit = o.velocity_unit
        if not unit:
            code = self._sdo_try(ax, c.SI_UNIT_VELOCITY)
            if code is None or code == c.SI_INCREMENTS_PER_S:
                unit = "inc/s"   # no declared unit: position units per second
            else:
                scale = c.si_velocity_scale(code, ax.units_per_rev)
                if scale is None:
                    raise self._refuse(ax, f"0x60A9 velocity unit 0x{code:08X} is not one we "
                                           "know; give velocity_unit= (inc/s, rpm, rad/s)")
                motor_side = (code >> 16) & 0xFF == c.SI_REVOLUTION
                rad_s = scale / (gear if motor_side else 1.0)
                ax.vel_to_units = rad_s * ax.units_per_rev / (2 * math.pi)
        if unit == "inc/s":
            ax.vel_to_units = self._velocity_factor(ax) if not o.velocity_unit else 1.0
        elif unit == "rpm":
            ax.vel_to_units = ax.units_per_rev / 60.0 / gear
        elif unit == "rad/s":
            ax.vel_to_units = ax.units_per_rev / (2 * math.pi)
        ax.gear = gear
        rated = o.rated_torque_mnm[k] if o.rated_torque_mnm else \
            self._sdo_read(ax, c.MOTOR_RATED_TORQUE)
        if not 1 <= rated <= 10_000_000:
            raise self._refuse(ax, f"0x6076 motor rated torque {rated} mN·m is implausible "
                                   "(expected 1..10^7); give rated_torque_mnm= to override")
        ax.unit_nm = rated / 1e6 * gear if gear != 1.0 else rated / 1e6
        if o.max_torque_nm is not None:
            ax.max_raw = max(1, min(32767, round(o.max_torque_nm[k] / ax.unit_nm)))
            self._sdo_write(ax, c.MAX_TORQUE, ax.max_raw, fmt="<H")
        else:
            ax.max_raw = min(32767, self._sdo_read(ax, c.MAX_TORQUE, fmt="<H"))
        if ax.max_raw <= 0:
            raise self._refuse(ax, "0x6072 max torque is 0: the drive would give no torque")

    def _velocity_factor(self, ax: _Axis) -> float:
        """Position units per second per unit of 0x606C when the drive uses the factor group's
        0x6096 (velocity units → increments/s = value × numerator / divisor); 1 without it."""
        num = self._sdo_try(ax, c.VELOCITY_FACTOR, 1)
        den = self._sdo_try(ax, c.VELOCITY_FACTOR, 2)
        if num is None or den is None:
            return 1.0
        if not num or not den or not 1e-6 <= num / den <= 1e6:
            raise self._refuse(ax, f"0x6096 velocity factor {num}/{den} is implausible "
                                   "(expected 1e-6..1e6); give velocity_unit= to override")
        return float(num / den)

    def _configure(self, k: int, ax: _Axis) -> None:
        o = self.opts
        try:
            dtype = self._sdo_read(ax, c.DEVICE_TYPE)
            if dtype & 0xFFFF != 402:
                raise self._refuse(ax, f"device type 0x{dtype:08X} is not a CiA 402 drive")
            if not self._sdo_read(ax, c.SUPPORTED_DRIVE_MODES) & c.SUPPORTED_BIT[c.CST]:
                raise self._refuse(ax, "drive does not support cyclic synchronous torque mode "
                                       "(0x6502 bit 9)")
            self._read_units(k, ax)
            ax.quick_stop_code = self._sdo_try(ax, c.QUICK_STOP_OPTION_CODE, fmt="<h") or 0
            self._sdo_write(ax, c.PRODUCER_HEARTBEAT_TIME, o.heartbeat_ms, fmt="<H")
            if o.host_timeout_ms > 0:
                try:
                    self._sdo_write(ax, c.CONSUMER_HEARTBEAT_TIME,
                                    (o.host_id << 16) | min(0xFFFF, o.host_timeout_ms), sub=1)
                    self._sdo_write(ax, c.ABORT_CONNECTION_OPTION_CODE, o.abort_option,
                                    fmt="<h")
                except DeviceOperationError as exc:
                    raise self._refuse(ax, f"cannot set up drive-side protection (0x1016 host "
                                           f"heartbeat consumer, 0x6007 abort connection): "
                                           f"{exc.message.split(': ', 1)[-1]}; "
                                           "host_timeout_ms=0 runs without it") from None
            self._write_limits(k, ax)
        except DeviceOperationError as exc:
            raise DeviceOpenError(self.name, exc.message) from None
        try:
            for pdo, entries, cob in ((ax.node.rpdo[1], RPDO1_MAP, 0x200 + ax.nid),
                                      (ax.node.tpdo[1], TPDO1_MAP, 0x180 + ax.nid),
                                      (ax.node.tpdo[2], TPDO2_MAP, 0x280 + ax.nid)):
                pdo.clear()
                for index in entries:
                    pdo.add_variable(index)
                pdo.cob_id, pdo.trans_type, pdo.enabled = cob, 1, True  # 1 = every SYNC
                pdo.save()
        except Exception as exc:
            raise DeviceOpenError(self.name, f"node {ax.nid}: PDO mapping failed: {exc}") from None
        ax.rpdo_layout = c.PdoLayout.of(ax.node.rpdo[1])
        ax.tpdo_layouts = [c.PdoLayout.of(ax.node.tpdo[1]), c.PdoLayout.of(ax.node.tpdo[2])]
        for n, pdo in enumerate((ax.node.tpdo[1], ax.node.tpdo[2])):
            pdo.add_callback(lambda m, ax=ax, n=n: self._on_tpdo(ax, n, m))
        self._set_mode(ax, c.CST, error=DeviceOpenError)

    def _write_limits(self, k: int, ax: _Axis) -> None:
        """0x607D, 0x6080/0x607F from the device string (0x6072 in _read_units). 0x6065/0x6066
        are for the position modes: a CST drive ignores them, so the host checks instead."""
        o = self.opts
        per_rad = ax.units_per_rev / (2 * math.pi)
        if o.q_min_rad is not None or o.q_max_rad is not None:
            lo = round((o.q_min_rad[k] if o.q_min_rad else -math.inf) * per_rad) \
                if o.q_min_rad else -2**31
            hi = round(o.q_max_rad[k] * per_rad) if o.q_max_rad else 2**31 - 1
            self._sdo_write(ax, c.SOFTWARE_POSITION_LIMIT, max(-2**31, lo), sub=1, fmt="<i")
            self._sdo_write(ax, c.SOFTWARE_POSITION_LIMIT, min(2**31 - 1, hi), sub=2, fmt="<i")
        if o.max_speed_rad_s is not None:
            w = o.max_speed_rad_s[k]
            rpm = math.ceil(w * ax.gear * 60 / (2 * math.pi))   # 0x6080 is motor rpm
            self._sdo_write(ax, c.MAX_MOTOR_SPEED, rpm)
            self._sdo_write(ax, c.MAX_PROFILE_VELOCITY,
                            math.ceil(w * per_rad / ax.vel_to_units))

    def _set_mode(self, ax: _Axis, mode: int, *, error: type[Exception] = DeviceOperationError) \
            -> None:
        """Write 0x6060 and poll 0x6061 for TIMEOUT_SWITCH_OP_MODE (canopen's op_mode setter
        only logs a failure: we raise)."""
        self._sdo_write(ax, c.MODES_OF_OPERATION, mode, fmt="<b")
        deadline = time.monotonic() + self.TIMEOUT_SWITCH_OP_MODE
        while True:
            shown = self._sdo_read(ax, c.MODES_OF_OPERATION_DISPLAY, fmt="<b")
            if shown == mode:
                return
            if time.monotonic() > deadline:
                name = c.OperationMode.CODE2NAME.get(mode, str(mode)).lower()
                raise error(self.name, f"node {ax.nid}: mode of operation reads back {shown}, "
                                       f"not {mode} ({name}) after "
                                       f"{self.TIMEOUT_SWITCH_OP_MODE:g} s")
            time.sleep(self.POLL_S)

    # SYNC timer --------------------------------------------------------------------------------
    def _start_sync(self) -> None:
        """The interface's own periodic timer where it has one (canopen's network.sync.start:
        python-can send_periodic, e.g. socketcan BCM), else ``_SyncTimer``."""
        net, tap = self.network, self.tap
        assert net is not None and tap is not None
        if tap.native_periodic:
            net.sync.start(self.opts.sync_period_s)
        else:
            self._sync_timer = _SyncTimer(net, self.opts.sync_period_s)

    def _stop_sync(self) -> None:
        timer, self._sync_timer = self._sync_timer, None
        if timer is not None:
            timer.stop()
            self._sync_skipped = timer.skipped
        if self.network is not None:
            try:
                self.network.sync.stop()
            except Exception:
                pass

    _sync_skipped = 0

    # host heartbeat ------------------------------------------------------------------------------
    def _start_host_heartbeat(self) -> None:
        if self.opts.host_heartbeat_ms <= 0 or self._hb_thread is not None:
            return
        self._hb_stop.clear()
        self._last_exchange = time.monotonic()
        self._hb_thread = threading.Thread(target=self._heartbeat_loop, daemon=True,
                                           name=f"{self.name}-host-heartbeat")
        self._hb_thread.start()

    def _heartbeat_loop(self) -> None:
        period = self.opts.host_heartbeat_ms / 1000.0
        stall = self.opts.host_timeout_ms / 1000.0
        cob = 0x700 + self.opts.host_id
        while not self._hb_stop.wait(period):
            net = self.network
            if net is None or self._bus_off:
                return
            if self.timer_sync and self._loop_armed and \
                    time.monotonic() - self._last_exchange > stall:
                continue  # the control loop stalled: let the drives' consumers run out
            try:
                net.send_message(cob, b"\x05")   # NMT state OPERATIONAL
            except Exception as exc:
                log.warning("%s: host heartbeat: %s", self.name, exc)

    def silence_host(self) -> None:
        """Stop everything the host sends (heartbeat, SYNC): as if the host died. For tests."""
        self._hb_stop.set()
        self._stop_sync()
        self._monitoring = False

    # callbacks (canopen's receive thread: never block here) -------------------------------------
    @staticmethod
    def _heartbeat_callback(ax: _Axis) -> Callable[[int], None]:
        def on_heartbeat(state: int) -> None:
            ax.last_heartbeat = time.monotonic()
            ax.heard.set()
            if state == 0:  # the boot-up message
                ax.bootup.set()
        return on_heartbeat

    def _wake_waiter(self) -> None:
        """The receive thread parked: an exchange waiting for it reads the bus itself now."""
        with self._cond:
            self._cond.notify_all()

    def _emcy_callback(self, ax: _Axis) -> Callable[[canopen.emcy.EmcyError], None]:
        def on_emcy(err: canopen.emcy.EmcyError) -> None:
            self._on_emcy(ax, err)
        return on_emcy

    def _on_tpdo(self, ax: _Axis, n: int, pdo_map: Any) -> None:
        layout = ax.tpdo_layouts[n]
        values = layout.unpack(pdo_map.data) if layout is not None \
            else {int(v.index): int(v.raw) for v in pdo_map}
        with self._cond:
            ax.fb.update(values)
            ax.rx[n] += 1
            ax.rx_wall = time.monotonic()
            if n == 0 and ax is self.axes[0] and self.timer_sync:
                self._sync_stamps.append(float(pdo_map.timestamp or time.time()))
            if self._awaited is not None and self._tpdos_in(self._awaited):
                self._cond.notify_all()   # the cycle's last TPDO: wake the waiter once

    def _tpdos_in(self, before: list[list[int]]) -> bool:
        """Every axis has answered with both TPDOs since the counts ``before`` (under _cond)."""
        return all(ax.rx[0] > b[0] and ax.rx[1] > b[1]
                   for ax, b in zip(self.axes, before, strict=True))

    def _on_emcy(self, ax: _Axis, err: canopen.emcy.EmcyError) -> None:
        kind = c.classify_emcy(err.code, err.register, warn_codes=self.opts.emcy_warn)
        text = f"node {ax.nid}: EMCY 0x{err.code:04X} ({kind.text}, error register " \
               f"0x{err.register:02X})"
        with self._cond:
            if kind.kind == "error":
                ax.last_emcy = err
                self._alarms.append(text)
            elif kind.kind == "warning":
                self._warnings.append(text)

    def _on_bus_problem(self, what: str) -> None:
        """Bus-off: the host's controller is off the bus (sends nothing more; the drives stop on
        losing its heartbeat). Error-passive: it still sends, but the bus is failing; both end
        the run (alarms), only bus-off gives up commanding."""
        if self._bus_problem:
            return
        if "error-passive" in what:
            self._bus_problem = (f"{what}: the bus is failing (too many errors); the run ends "
                                 "while the host can still command a quick stop")
            return
        hb = self.opts.host_timeout_ms
        action = {c.ABORT_QUICK_STOP: "quick stop", c.ABORT_DISABLE_VOLTAGE: "disable voltage",
                  c.ABORT_FAULT: "fault"}.get(self.opts.abort_option, "no action")
        self._bus_problem = (f"{what}: the host cannot command the drives; they stop by "
                             f"themselves on losing the host heartbeat (0x1016 consumer "
                             f"{hb} ms, 0x6007 = {self.opts.abort_option} {action})")
        self._bus_off = True
        self._hb_stop.set()              # a controller off the bus sends nothing
        self._stop_sync()
        with self._cond:
            self._cond.notify_all()

    # CAN log ------------------------------------------------------------------------------------
    def start_can_log(self, path: str | Path) -> None:
        """Log every frame sent and received from now on to ``path`` (python-can ``Logger``:
        .asc, .blf, .log, .csv by suffix). Closed with the card.

        :raises DeviceOperationError: the bus is not open or the file cannot be written.
        """
        if self.tap is None:
            raise DeviceOperationError(self.name, "CAN bus is not open: no CAN log")
        self.stop_can_log()
        try:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            writer = can.Logger(str(path))
        except Exception as exc:
            raise DeviceOperationError(self.name, f"cannot write CAN log {path}: {exc}") \
                from None
        self._log_writer = writer
        self.tap.listeners.append(writer)
        self.tap.tx_listeners.append(writer)

    def stop_can_log(self) -> None:
        writer, self._log_writer = self._log_writer, None
        if writer is None:
            return
        if self.tap is not None:
            for lst in (self.tap.listeners, self.tap.tx_listeners):
                if writer in lst:
                    lst.remove(writer)
        try:
            writer.stop()
        except Exception as exc:
            log.warning("%s: CAN log: %s", self.name, exc)

    # the cycle ----------------------------------------------------------------------------------
    def _send_rpdos(self, net: canopen.Network) -> None:
        frames = []
        for ax in self.axes:
            rpdo = ax.node.rpdo[1]
            demand = ax.fb[c.POSITION_ACTUAL_VALUE] if ax.demand_counts is None \
                else ax.demand_counts
            values = {c.CONTROLWORD: ax.controlword, c.TARGET_TORQUE: ax.torque_raw,
                      c.TARGET_POSITION: max(-2**31, min(2**31 - 1, demand))}
            ax.demand_counts = None
            if ax.rpdo_layout is not None:
                frames.append((rpdo.cob_id, ax.rpdo_layout.pack([values[i] for i in
                                                                 ax.rpdo_layout.indexes])))
                continue
            for index, v in values.items():
                rpdo[f"0x{index:04X}"].raw = v
            frames.append((rpdo.cob_id, bytes(rpdo.data)))
        for cob_id, data in frames:
            net.send_message(cob_id, data)

    def exchange(self) -> None:
        """One control cycle (see the module docstring).

        :raises DeviceOperationError: the network is closed or the bus is off.
        :raises DeviceTimeoutError: a drive's TPDOs did not come.
        """
        self._last_exchange = time.monotonic()
        self._loop_armed = True
        if not self.timer_sync and self.tap is not None:
            self.tap.hold()   # lockstep: the loop's thread reads its TPDOs (see TapBus)
        self._cycle(wait=not self.timer_sync)

    def idle(self) -> None:
        """The control loop pauses on purpose (between move_to and a run): the host heartbeat no
        longer waits for exchanges until the next ``exchange``, the receive thread reads the bus
        again."""
        self._loop_armed = False
        self._release_rx()

    def _cycle(self, wait: bool = True) -> None:
        net = self.network
        if net is None:
            raise DeviceOperationError(self.name, "CAN network is not open")
        if self._bus_off:
            raise DeviceOperationError(self.name, self._bus_problem)
        self._last_exchange = time.monotonic()
        with self._cond:
            before = [list(ax.rx) for ax in self.axes]
        try:
            self._send_rpdos(net)
            if not self.timer_sync:
                net.sync.transmit()
        except can.CanError as exc:
            raise DeviceOperationError(self.name, f"CAN send failed: {exc}") from None
        self.cycles += 1
        if not wait:
            stale = [ax.nid for ax in self.axes
                     if time.monotonic() - ax.rx_wall > self.opts.tpdo_timeout_s]
            if stale:
                self.tpdo_timeouts += 1
                raise DeviceTimeoutError(self.name, f"node {', '.join(map(str, stale))}: no TPDO "
                                                    f"for {self.opts.tpdo_timeout_s:g} s")
            return
        deadline = time.monotonic() + self.opts.tpdo_timeout_s
        tap = self.tap
        while True:
            with self._cond:
                if self._tpdos_in(before):
                    return
                if self._bus_off:
                    raise DeviceOperationError(self.name, self._bus_problem)
                left = deadline - time.monotonic()
                if left <= 0:
                    self.tpdo_timeouts += 1
                    late = [str(ax.nid) for ax, b in zip(self.axes, before, strict=True)
                            if not (ax.rx[0] > b[0] and ax.rx[1] > b[1])]
                    raise DeviceTimeoutError(self.name, f"node {', '.join(late)}: no TPDO "
                                                        f"within {self.opts.tpdo_timeout_s:g}"
                                                        " s after SYNC")
                if tap is None or not tap.parked:   # the receive thread delivers them
                    self._awaited = before
                    try:
                        self._cond.wait(left)
                    finally:
                        self._awaited = None
                    continue
            msg = tap.take(left)                    # held: read here, as the Notifier would
            if msg is not None:
                for lst in net.listeners:
                    lst.on_message_received(msg)

    def _poll(self) -> None:
        """One SYNC cycle while waiting on a drive, then, when no statusword moved, POLL_S before
        the next: the SYNC period while waiting (a drive that takes wall time, e.g. to switch its
        power stage on, is not flooded with SYNCs); a drive that answers at once costs no pause."""
        before = [ax.fb[c.STATUSWORD] for ax in self.axes]
        self._cycle(wait=True)
        if self.POLL_S and before == [ax.fb[c.STATUSWORD] for ax in self.axes]:
            time.sleep(self.POLL_S)

    # CiA 402 state machine, by time and statusword (canopen BaseNode402's algorithm) -------------
    def state(self, axis: int) -> str:
        return state_of(self.axes[axis].fb[c.STATUSWORD])

    def _next_state(self, ax: _Axis, from_state: str, target: str) -> str:
        if from_state == "QUICK STOP ACTIVE" and target == "OPERATION ENABLED" \
                and not c.quick_stop_stays_active(ax.quick_stop_code):
            return "SWITCH ON DISABLED"     # transition 16 only for 0x605A codes 5-8
        if (from_state, target) in State402.TRANSITIONTABLE:
            return target
        return State402.next_state_indirect(from_state) or "SWITCH ON DISABLED"

    def set_state(self, axis: int, target: str) -> None:
        """Drive ``axis`` to ``target`` (a BaseNode402 state name), each transition given
        TIMEOUT_SWITCH_STATE_SINGLE, retried until TIMEOUT_SWITCH_STATE_FINAL.

        :raises DeviceOperationError: the drive is in FAULT.
        :raises DeviceTimeoutError: the state was not reached in time.
        """
        ax = self.axes[axis]
        final = time.monotonic() + self.TIMEOUT_SWITCH_STATE_FINAL
        stuck: set[str] = set()
        while (state := self.state(axis)) != target:
            if state in ("FAULT", "FAULT REACTION ACTIVE") and target != "SWITCH ON DISABLED":
                raise DeviceOperationError(self.name, f"node {ax.nid}: drive in {state} "
                                                      f"(statusword 0x{ax.fb[c.STATUSWORD]:04X}"
                                                      f"{self._emcy_text(ax)}); reset it first "
                                                      "(hil arm reset, or reset_faults=1)")
            nxt = self._next_state(ax, state, target)
            if state in stuck and nxt != "SWITCH ON DISABLED":
                # the direct transition did not happen (e.g. a drive that takes only a new
                # controlword after its own quick stop): the long way, via SWITCH ON DISABLED
                nxt = State402.next_state_indirect(state) or "SWITCH ON DISABLED"
                nxt = nxt if (state, nxt) in State402.TRANSITIONTABLE else "SWITCH ON DISABLED"
            ax.controlword = State402.TRANSITIONTABLE.get((state, nxt), ax.controlword)
            single = time.monotonic() + self.TIMEOUT_SWITCH_STATE_SINGLE
            while self.state(axis) == state and time.monotonic() < single:
                self._poll()
            if self.state(axis) == state:
                stuck.add(state)
            if self.state(axis) == state and time.monotonic() > final:
                raise DeviceTimeoutError(
                    self.name, f"node {ax.nid}: did not reach {target} within "
                               f"{self.TIMEOUT_SWITCH_STATE_FINAL:g} s (statusword "
                               f"0x{ax.fb[c.STATUSWORD]:04X}, {state})")

    def enable(self, axis: int) -> None:
        """:raises DeviceOperationError: FAULT. :raises DeviceTimeoutError: too slow."""
        self.axes[axis].torque_raw = 0
        self.set_state(axis, "OPERATION ENABLED")

    def disable(self, axis: int) -> None:
        """:raises DeviceOperationError: FAULT. :raises DeviceTimeoutError: too slow."""
        self.axes[axis].torque_raw = 0
        self.set_state(axis, "SWITCHED ON")

    def reset_fault(self, axis: int) -> None:
        """Fault reset (rising edge of controlword bit 7, transition 15), then enable.

        :raises DeviceTimeoutError: the fault did not clear within TIMEOUT_RESET_FAULT.
        """
        ax = self.axes[axis]
        ax.torque_raw = 0
        ax.controlword = State402.CW_DISABLE_VOLTAGE
        self._poll()
        ax.controlword = State402.CW_SWITCH_ON_DISABLED          # 0x80: the rising edge
        deadline = time.monotonic() + self.TIMEOUT_RESET_FAULT
        while self.state(axis) in ("FAULT", "FAULT REACTION ACTIVE"):
            if time.monotonic() > deadline:
                raise DeviceTimeoutError(self.name, f"node {ax.nid}: fault did not clear within "
                                                    f"{self.TIMEOUT_RESET_FAULT:g} s "
                                                    f"(statusword 0x{ax.fb[c.STATUSWORD]:04X}"
                                                    f"{self._emcy_text(ax)})")
            self._poll()
        ax.last_emcy = None
        with self._cond:
            self._alarms = [a for a in self._alarms if not a.startswith(f"node {ax.nid}:")]
        self.set_state(axis, "OPERATION ENABLED")

    # commands ------------------------------------------------------------------------------------
    def set_torque_nm(self, axis: int, tau_nm: float) -> float:
        ax = self.axes[axis]
        raw = round(tau_nm / ax.unit_nm) if math.isfinite(tau_nm) else 0
        ax.torque_raw = max(-ax.max_raw, min(ax.max_raw, raw))
        return ax.torque_raw * ax.unit_nm

    def set_position_demand_rad(self, axis: int, q_rad: float) -> None:
        ax = self.axes[axis]
        ax.demand_rad = q_rad
        ax.demand_counts = round(q_rad * ax.units_per_rev / (2 * math.pi))

    def _emcy_text(self, ax: _Axis) -> str:
        emcy = ax.last_emcy
        if emcy is None:
            return ""
        kind = c.classify_emcy(emcy.code, emcy.register, warn_codes=self.opts.emcy_warn)
        return f", EMCY 0x{emcy.code:04X} {kind.text}"

    def status(self, axis: int) -> AxisStatus:
        ax = self.axes[axis]
        with self._cond:
            key = (ax.rx[0], ax.rx[1], ax.last_emcy)
            if ax.status_cache is not None and ax.status_cache[0] == key:
                return ax.status_cache[1]
            fb = dict(ax.fb)
        st = self._status_of(ax, fb)
        with self._cond:
            if key == (ax.rx[0], ax.rx[1], ax.last_emcy):
                ax.status_cache = (key, st)
        return st

    def _status_of(self, ax: _Axis, fb: dict[int, int]) -> AxisStatus:
        sw, di = fb[c.STATUSWORD], fb[c.DIGITAL_INPUTS]
        state = state_of(sw)
        fault = ""
        if state in ("FAULT", "FAULT REACTION ACTIVE"):
            fault = f"node {ax.nid} statusword 0x{sw:04X} ({state}{self._emcy_text(ax)})"
        v = fb[c.VELOCITY_ACTUAL_VALUE]
        return AxisStatus(position_counts=fb[c.POSITION_ACTUAL_VALUE],
                          velocity_counts_s=float(v) if ax.vel_to_units == 1.0
                          else v * ax.vel_to_units,
                          enabled=state == "OPERATION ENABLED", fault=fault,
                          limit_negative=bool(di & c.DI_NEGATIVE_LIMIT_SWITCH),
                          limit_positive=bool(di & c.DI_POSITIVE_LIMIT_SWITCH),
                          home_switch=bool(di & c.DI_HOME_SWITCH), statusword=sw, state=state)

    def home(self, axis: int, method: int | None = None) -> bool:
        """Homing mode (6) with 0x6098 ``method`` (default: the device string's
        ``homing_method``), then back to CST.

        :raises DeviceOperationError: method not in 0x60E3, homing mode refused, FAULT.
        :raises DeviceTimeoutError: homing did not finish within ``homing_timeout_s``.
        """
        ax = self.axes[axis]
        method = self.opts.homing_method[axis] if method is None else int(method)
        n_sup = self._sdo_try(ax, c.SUPPORTED_HOMING_METHODS, 0, "<B")
        if n_sup:
            supported = [self._sdo_read(ax, c.SUPPORTED_HOMING_METHODS, i, "<b")
                         for i in range(1, n_sup + 1)]
            if method not in supported:
                raise DeviceOperationError(self.name, f"node {ax.nid}: homing method {method} is "
                                                      f"not in 0x60E3 ({supported})")
        ax.torque_raw = 0
        self._sdo_write(ax, c.HOMING_METHOD, method, fmt="<b")
        self._set_mode(ax, c.HOMING)
        ok = False
        try:
            self.set_state(axis, "OPERATION ENABLED")
            ax.controlword = State402.CW_OPERATION_ENABLED | c.CW_HOMING_START
            self._poll()
            deadline = time.monotonic() + self.opts.homing_timeout_s
            while True:
                self._poll()
                sw = ax.fb[c.STATUSWORD]
                if sw & c.SW_HOMING_ERROR:
                    break
                if sw & c.SW_HOMING_ATTAINED and sw & c.SW_TARGET_REACHED:
                    ok = True
                    break
                if state_of(sw) != "OPERATION ENABLED" and time.monotonic() > deadline - \
                        self.opts.homing_timeout_s + self.TIMEOUT_SWITCH_STATE_SINGLE:
                    raise DeviceOperationError(self.name, f"node {ax.nid}: left OPERATION "
                                                          f"ENABLED while homing "
                                                          f"(statusword 0x{sw:04X})")
                if time.monotonic() > deadline:
                    raise DeviceTimeoutError(self.name, f"node {ax.nid}: homing method {method} "
                                                        f"not done within "
                                                        f"{self.opts.homing_timeout_s:g} s")
        finally:
            ax.controlword = State402.CW_OPERATION_ENABLED
            self._poll()
            self._set_mode(ax, c.CST)
            self._poll()
        return ok

    def kill(self, axis: int | None = None) -> bool:
        """Quick stop (controlword 0x0002) and zero torque; True when every drive shows it has
        stopped (not OPERATION ENABLED) within TIMEOUT_QUICK_STOP. Never raises."""
        targets = range(self.n_axes) if axis is None else [axis]
        for a in targets:
            if a < len(self.axes):
                self.axes[a].torque_raw = 0
                self.axes[a].controlword = State402.CW_QUICK_STOP
        if self.network is None or self._bus_off:
            return False
        deadline = time.monotonic() + self.TIMEOUT_QUICK_STOP
        try:
            while True:
                self._cycle(wait=True)
                if all(self.state(a) not in ("OPERATION ENABLED", "UNKNOWN")
                       for a in targets if a < len(self.axes)):
                    return True
                if time.monotonic() > deadline:
                    return False
        except Exception as exc:  # a dead link: nothing more we can do from here
            log.warning("%s: quick stop not confirmed: %s", self.name, exc)
            return False

    def fallback_stop(self) -> str:
        hb = self.opts.host_timeout_ms
        return (f"the drives stop by themselves when the host heartbeat stops (0x1016 consumer "
                f"{hb} ms, 0x6007 = {self.opts.abort_option})" if hb > 0
                else "no drive-side protection is configured (host_timeout_ms=0)")

    # monitoring ----------------------------------------------------------------------------------
    def alarms(self) -> list[str]:
        if self._bus_problem:
            return [self._bus_problem]
        if not self._monitoring:
            return []
        tap = self.tap
        if tap is not None:
            try:
                st = tap.state
            except Exception:
                st = can.BusState.ACTIVE
            if st == can.BusState.ERROR:
                self._on_bus_problem("CAN bus-off (bus state ERROR)")
                return [self._bus_problem]
            if st == can.BusState.PASSIVE:
                self._on_bus_problem("CAN controller error-passive (bus state PASSIVE)")
                return [self._bus_problem]
        now = time.monotonic()
        with self._cond:
            out, self._alarms = self._alarms, []
        for ax in self.axes:
            age = math.inf if ax.last_heartbeat is None else now - ax.last_heartbeat
            if age > self.opts.heartbeat_timeout_s:
                out.append(f"node {ax.nid}: no heartbeat for {age:.2f} s (consumer timeout "
                           f"{self.opts.heartbeat_timeout_s:g} s)")
            elif ax.node.nmt.state != "OPERATIONAL":
                out.append(f"node {ax.nid}: NMT state {ax.node.nmt.state}")
        out.extend(self._limit_alarms())
        return out

    def _limit_alarms(self) -> list[str]:
        """Host-side limits in torque mode (a CST drive checks none of these)."""
        o, out = self.opts, []
        t = self._now()
        for k, ax in enumerate(self.axes):
            q = self.counts_to_rad(k, ax.fb[c.POSITION_ACTUAL_VALUE])
            if o.q_min_rad is not None and q < o.q_min_rad[k]:
                out.append(f"node {ax.nid}: position {q:+.3f} rad below the software limit "
                           f"{o.q_min_rad[k]:+.3f} rad (0x607D:1)")
            if o.q_max_rad is not None and q > o.q_max_rad[k]:
                out.append(f"node {ax.nid}: position {q:+.3f} rad above the software limit "
                           f"{o.q_max_rad[k]:+.3f} rad (0x607D:2)")
            if o.max_speed_rad_s is not None:
                w = self.counts_to_rad(k, self.status(k).velocity_counts_s)
                if abs(w) > o.max_speed_rad_s[k]:
                    out.append(f"node {ax.nid}: speed {w:+.2f} rad/s beyond the maximum "
                               f"{o.max_speed_rad_s[k]:g} rad/s (0x6080)")
            if ax.demand_rad is not None and o.fe_window_rad > 0:
                err = abs(q - ax.demand_rad)
                if err <= o.fe_window_rad:
                    ax.fe_since_s = None
                else:
                    if ax.fe_since_s is None:
                        ax.fe_since_s = t
                    if (t - ax.fe_since_s) * 1000.0 >= o.fe_timeout_ms - 1e-9:
                        out.append(f"node {ax.nid}: following error {err:.3f} rad beyond the "
                                   f"window {o.fe_window_rad:g} rad for {o.fe_timeout_ms} ms "
                                   "(host check: CST drives do not monitor 0x6065)")
        return out

    def warnings(self) -> list[str]:
        with self._cond:
            out, self._warnings = self._warnings, []
        return out

    # probe ---------------------------------------------------------------------------------------
    def probe(self, wait_s: float = 1.0) -> list[dict[str, Any]]:
        """Identity (0x1018), device type, NMT state, statusword, errors of every node, read by SDO
        without changing anything (the card must be ``connect``-ed, not opened)."""
        deadline = time.monotonic() + wait_s
        for ax in self.axes:
            ax.heard.wait(max(0.0, deadline - time.monotonic()))
        out = []
        for ax in self.axes:
            info: dict[str, Any] = {"node": ax.nid}
            dtype = self._sdo_try(ax, c.DEVICE_TYPE, any_failure=True)
            info["answers"] = dtype is not None
            info["device_type"] = None if dtype is None else f"0x{dtype:08X}"
            if dtype is None:      # no SDO answer: do not wait out every other object
                info["nmt"] = ax.node.nmt.state if ax.last_heartbeat is not None \
                    else "no heartbeat heard"
                out.append(info)
                continue
            hb_ms = self._sdo_try(ax, c.PRODUCER_HEARTBEAT_TIME, fmt="<H", any_failure=True)
            info["nmt"] = ax.node.nmt.state if ax.last_heartbeat is not None else \
                f"unknown (no heartbeat heard; 0x1017 = {hb_ms})"
            for key, sub in (("vendor_id", 1), ("product_code", 2), ("revision", 3),
                             ("serial", 4)):
                v = self._sdo_try(ax, c.IDENTITY, sub, any_failure=True)
                info[key] = None if v is None else f"0x{v:08X}"
            sw = self._sdo_try(ax, c.STATUSWORD, fmt="<H", any_failure=True)
            info["statusword"] = None if sw is None else f"0x{sw:04X}"
            info["state"] = None if sw is None else state_of(sw)
            er = self._sdo_try(ax, c.ERROR_REGISTER, fmt="<B", any_failure=True)
            info["error_register"] = None if er is None else f"0x{er:02X}"
            ec = self._sdo_try(ax, c.ERROR_CODE, fmt="<H", any_failure=True)
            info["error_code"] = None if ec is None else f"0x{ec:04X}"
            mode = self._sdo_try(ax, c.MODES_OF_OPERATION_DISPLAY, fmt="<b", any_failure=True)
            info["mode"] = None if mode is None else c.OperationMode.CODE2NAME.get(mode, mode)
            out.append(info)
        return out

    # shutdown ------------------------------------------------------------------------------------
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
        self._hb_stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(1.0)
            self._hb_thread = None
        self._stop_sync()
        self._release_rx()
        net, self.network = self.network, None
        self._monitoring = False
        if net is not None:
            self.stop_can_log()
            try:
                net.disconnect()
            except Exception as exc:
                log.warning("%s: CAN disconnect: %s", self.name, exc)
        self.tap = None
        if self.on_close is not None:
            cb, self.on_close = self.on_close, None
            cb()

    def sync_periods_ms(self) -> list[float]:
        """Intervals between the first node's TPDO1 receptions (each answers one SYNC) [ms]."""
        s = list(self._sync_stamps)
        return [(b - a) * 1000.0 for a, b in itertools.pairwise(s)]

    def link_stats(self) -> dict[str, float]:
        out = {"sync_cycles": float(self.cycles), "tpdo_timeouts": float(self.tpdo_timeouts)}
        if self.timer_sync:
            timer = self._sync_timer
            out["sync_skipped"] = float(timer.skipped if timer is not None
                                        else self._sync_skipped)
        periods = sorted(self.sync_periods_ms())
        if periods:
            out["sync_period_p50_ms"] = periods[len(periods) // 2]
            out["sync_period_p99_ms"] = periods[min(len(periods) - 1, int(0.99 * len(periods)))]
            out["sync_period_max_ms"] = periods[-1]
        return out


_channel_ids = itertools.count()


def _virtual_bus(cls: type[can.BusABC]) -> Callable[..., can.BusABC]:
    """A bus factory for ``cls`` on the virtual interface, can.Bus for any other."""
    def make(**kwargs: Any) -> can.BusABC:
        if kwargs.get("interface") != "virtual":
            return can.Bus(**kwargs)
        return cls(**{k: v for k, v in kwargs.items() if k != "interface"})
    return make


class CanopenScara(ScaraArm):
    """The SCARA arm on CiA 402 drives (``scara+canopen``) or their simulation (``scara+fake``)."""

    def __init__(self, name: str, card: Cia402Card, rack: Any = None) -> None:
        super().__init__(name, card)
        self.card: Cia402Card = card
        self.rack = rack  # the simulated drives (scara+fake), for tests: silence a node …

    @classmethod
    def from_url(cls, url: DeviceURL, *, name: str, **context: Any) -> CanopenScara:
        """:raises DeviceStringError: a bad device string (a ValueError too)."""
        fake = url.scheme == "scara+fake"
        opts = Cia402Options.from_url(url, fake=fake)
        if context.get("can_log"):
            opts.can_log = str(context["can_log"])
        clock = context.get("clock")
        lockstep = bool(getattr(clock, "lockstep", fake)) if clock is not None else fake
        if fake:
            from drivers.scara_drive_sim import DriveBehaviour, DriveRack, SimVirtualBus
            from sim_backends.scara import ScaraPlant

            plant = context.get("plant")
            if not isinstance(plant, ScaraPlant):
                raise DeviceStringError(url.raw, "a simulated SCARA needs a ScaraPlant as plant=")
            behaviour = context.get("drive_behaviour")
            if behaviour is not None and not isinstance(behaviour, DriveBehaviour):
                raise DeviceStringError(url.raw, "drive_behaviour= must be a DriveBehaviour")
            # no trailing digits: log writers read a channel number from them (python-can's
            # channel2int; BLF packs it in 16 bits, and id() hex can end in 954710)
            channel = f"hil-scara-{next(_channel_ids)}-{id(plant):x}-sim"
            rack = DriveRack(channel, plant, list(opts.nodes), behaviour=behaviour,
                             plant_step_s=opts.plant_step_s)
            card = Cia402Card(name, opts, bus_kwargs={"channel": channel, "interface": "virtual",
                                                      **opts.bus_kwargs},
                              clock=clock, lockstep=lockstep, on_close=rack.stop,
                              bus_factory=_virtual_bus(SimVirtualBus))
            return cls(name, card, rack)
        interface, channel = parse_interface_channel(url.raw)
        if not interface or not channel:
            raise DeviceStringError(url.raw, "names no CAN interface or no CAN channel (e.g. "
                                             "scara+canopen://socketcan/can0?nodes=1,2)")
        bus_kwargs: dict[str, Any] = {"interface": interface, "channel": channel,
                                      **opts.bus_kwargs}
        return cls(name, Cia402Card(name, opts, bus_kwargs=bus_kwargs, clock=clock,
                                    lockstep=lockstep))

    def _open(self) -> None:
        if self.rack is not None:
            self.rack.start()
        try:
            super()._open()
        except Exception:
            if self.rack is not None:
                self.rack.stop()
            raise

    def start_can_log(self, path: str | Path) -> None:
        """Log every CAN frame of this arm to ``path`` (.asc/.blf) until it is closed."""
        self.card.start_can_log(path)

    #: injected faults (hil/faults.py) the simulated drives can make happen, on the waist's drive
    FAKE_FAULTS: ClassVar[tuple[str, ...]] = ("emcy", "emcy_warning", "heartbeat_loss")

    def fault_kinds(self) -> tuple[str, ...]:
        return self.FAKE_FAULTS if self.rack is not None else ()

    def inject_fault(self, kind: str) -> None:
        """``emcy``: the waist drive faults with EMCY 0x2310 (overcurrent); ``emcy_warning``: it
        warns with EMCY 0x4210 (temperature) and runs on; ``heartbeat_loss``: it stops its
        heartbeat. :raises DeviceOperationError: not the fake, or another kind."""
        if self.rack is None or kind not in self.FAKE_FAULTS:
            super().inject_fault(kind)
            return
        drive = self.rack.drive(self.card.node_ids[0])
        if kind == "emcy":
            drive.fault(0x2310)
        elif kind == "emcy_warning":
            drive.warn(0x4210)
        else:
            self.rack.silence_heartbeat(self.card.node_ids[0])

    def probe(self, wait_s: float = 1.0) -> list[dict[str, Any]]:
        """Read identity, state and errors of each node without opening (enabling) the arm."""
        if self.rack is not None:
            self.rack.start()
        try:
            self.card.connect()
            return self.card.probe(wait_s)
        finally:
            self.card._disconnect()

    def link_stats(self) -> dict[str, float]:
        return self.card.link_stats()
