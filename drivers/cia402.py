"""CiA 402 (drive profile) and the CiA 301 objects it relies on: object indexes, controlword and
statusword bits, states, modes, homing methods, quick-stop / abort-connection codes, EMCY classes,
SI-unit codes and the object dictionary of a torque drive. Shared by the master
(``scara_canopen``) and the simulated drive (``scara_drive_sim``); neither owns them.

States, controlword commands, modes and homing methods are canopen's own (``State402``,
``OperationMode``, ``Homing`` of ``canopen.profiles.p402``), re-exported here under their names.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from canopen import objectdictionary as od
from canopen.profiles.p402 import Homing, OperationMode, State402

__all__ = ["Homing", "OperationMode", "State402"]

# CiA 301 communication objects ----------------------------------------------------------------
DEVICE_TYPE, ERROR_REGISTER, COMM_CYCLE_PERIOD = 0x1000, 0x1001, 0x1006
CONSUMER_HEARTBEAT_TIME, PRODUCER_HEARTBEAT_TIME, IDENTITY = 0x1016, 0x1017, 0x1018
ERROR_BEHAVIOUR = 0x1029

# CiA 402 objects ------------------------------------------------------------------------------
ABORT_CONNECTION_OPTION_CODE = 0x6007
ERROR_CODE = 0x603F
CONTROLWORD, STATUSWORD = 0x6040, 0x6041
QUICK_STOP_OPTION_CODE = 0x605A
MODES_OF_OPERATION, MODES_OF_OPERATION_DISPLAY = 0x6060, 0x6061
POSITION_ACTUAL_VALUE = 0x6064
FOLLOWING_ERROR_WINDOW, FOLLOWING_ERROR_TIME_OUT = 0x6065, 0x6066
VELOCITY_ACTUAL_VALUE = 0x606C
TARGET_TORQUE, MAX_TORQUE, MOTOR_RATED_TORQUE, TORQUE_ACTUAL_VALUE = 0x6071, 0x6072, 0x6076, 0x6077
TARGET_POSITION, HOME_OFFSET, SOFTWARE_POSITION_LIMIT = 0x607A, 0x607C, 0x607D
MAX_PROFILE_VELOCITY, MAX_MOTOR_SPEED, PROFILE_VELOCITY = 0x607F, 0x6080, 0x6081
POSITION_ENCODER_RESOLUTION, GEAR_RATIO, FEED_CONSTANT = 0x608F, 0x6091, 0x6092
VELOCITY_FACTOR = 0x6096
HOMING_METHOD, HOMING_SPEEDS, HOMING_ACCELERATION = 0x6098, 0x6099, 0x609A
SI_UNIT_POSITION, SI_UNIT_VELOCITY = 0x60A8, 0x60A9
SUPPORTED_HOMING_METHODS = 0x60E3
DIGITAL_INPUTS = 0x60FD
SUPPORTED_DRIVE_MODES = 0x6502

# controlword bits (CiA 402 6.x, object 0x6040) ------------------------------------------------
CW_FAULT_RESET = 0x0080
CW_HALT = Homing.CW_HALT              # bit 8
CW_HOMING_START = Homing.CW_START     # bit 4, "operation start" in homing mode
CW_NEW_SET_POINT = 0x0010             # bit 4 in profile position mode
CW_CHANGE_SET_IMMEDIATELY = 0x0020    # bit 5 in profile position mode

# statusword bits (object 0x6041) --------------------------------------------------------------
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5                # 0 = a quick stop is active
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10
SW_INTERNAL_LIMIT = 1 << 11
SW_HOMING_ATTAINED = 1 << 12          # operation-mode specific bit 12 in homing mode
SW_HOMING_ERROR = 1 << 13             # operation-mode specific bit 13 in homing mode
SW_SET_POINT_ACK = 1 << 12            # bit 12 in profile position mode
SW_FOLLOWING_ERROR = 1 << 13          # bit 13 in profile / cyclic position modes

#: statusword of each state with the bits CiA 402 fixes (bits 0-3, 5, 6; voltage bit 4 set where
#: power is applied); ``State402.SW_MASK`` tells them apart.
SW_OF_STATE = {
    "NOT READY TO SWITCH ON": 0x0000, "SWITCH ON DISABLED": 0x0040,
    "READY TO SWITCH ON": 0x0021, "SWITCHED ON": 0x0033, "OPERATION ENABLED": 0x0037,
    "QUICK STOP ACTIVE": 0x0017, "FAULT REACTION ACTIVE": 0x001F, "FAULT": 0x0008,
}

# digital inputs (object 0x60FD) ---------------------------------------------------------------
DI_NEGATIVE_LIMIT_SWITCH, DI_POSITIVE_LIMIT_SWITCH, DI_HOME_SWITCH = 1 << 0, 1 << 1, 1 << 2

# quick stop option code (0x605A) --------------------------------------------------------------
#: 0 disable drive function; 1-4 stop (slow-down ramp, quick-stop ramp, current limit, voltage
#: limit) and go to SWITCH ON DISABLED (transition 12 by itself); 5-8 the same stops but stay in
#: QUICK STOP ACTIVE, from where transition 16 (enable operation) is allowed.
QUICK_STOP_STAYS_ACTIVE = range(5, 9)


def quick_stop_stays_active(code: int) -> bool:
    """True when a drive with this 0x605A code stays in QUICK STOP ACTIVE (16 allowed)."""
    return code in QUICK_STOP_STAYS_ACTIVE


# abort connection option code (0x6007): the drive's reaction to bus-off, heartbeat / life-guard
# loss, NMT stopped or a reset while OPERATION ENABLED
ABORT_NO_ACTION, ABORT_FAULT, ABORT_DISABLE_VOLTAGE, ABORT_QUICK_STOP = 0, 1, 2, 3

# modes (values of 0x6060 / 0x6061) and their 0x6502 support bits, canopen's names ---------------
CST = OperationMode.CYCLIC_SYNCHRONOUS_TORQUE
HOMING = OperationMode.HOMING
PROFILED_POSITION = OperationMode.PROFILED_POSITION
SUPPORTED_BIT = {code: OperationMode.SUPPORTED[name]
                 for code, name in OperationMode.CODE2NAME.items()}

#: homing methods (0x6098) by what they search for (CiA 402 homing mode)
HOMING_ON_LIMIT_SWITCH_AND_INDEX = (1, 2)
HOMING_ON_HOME_SWITCH_AND_INDEX = tuple(range(3, 15))
HOMING_ON_LIMIT_SWITCH = (17, 18)
HOMING_ON_HOME_SWITCH = tuple(range(19, 31))
HOMING_ON_INDEX_PULSE = (33, 34)
HOMING_ON_CURRENT_POSITION = (35, 37)  # 37: the same, named so in CiA 402 v4 (35 is deprecated)

# EMCY (CiA 301 7.2.7) -------------------------------------------------------------------------
ER_GENERIC, ER_CURRENT, ER_VOLTAGE, ER_TEMPERATURE = 1 << 0, 1 << 1, 1 << 2, 1 << 3
ER_COMMUNICATION, ER_PROFILE, ER_MANUFACTURER = 1 << 4, 1 << 5, 1 << 7
EMCY_FOLLOWING_ERROR, EMCY_SYNC_LOST, EMCY_HEARTBEAT = 0x8611, 0x8100, 0x8130
EMCY_ERROR_PASSIVE, EMCY_BUS_OFF_RECOVERED = 0x8120, 0x8140
EMCY_TEXT = {0x8611: "following error", 0x8100: "SYNC lost", 0x8130: "heartbeat",
             0x8120: "CAN error passive", 0x8140: "recovered from bus-off",
             0x4210: "excess temperature device", 0x4310: "excess temperature drive",
             0x2310: "continuous over current", 0x3210: "DC link over-voltage",
             0x3220: "DC link under-voltage"}
#: error-code classes by the top nibble (CiA 301 table "emergency error codes")
EMCY_CLASS = {0x1: "generic error", 0x2: "current", 0x3: "voltage", 0x4: "temperature",
              0x5: "device hardware", 0x6: "device software", 0x7: "additional modules",
              0x8: "monitoring", 0x9: "external error", 0xF: "additional functions"}


@dataclass(frozen=True)
class EmcyClass:
    """How the master takes an EMCY: ``"reset"``, ``"warning"`` (an event) or ``"error"`` (stop)."""

    kind: str
    text: str


def classify_emcy(code: int, register: int, *, warn_codes: frozenset[int] = frozenset()) \
        -> EmcyClass:
    """Error or warning, by error register and code (CiA 301 7.2.7.1, 0x1001).

    Code 0x0000 is "error reset / no error". The generic-error bit 0 of the error register is set
    "at any error situation" (CiA 301 7.5.2.2): an EMCY with it clear is a warning (a drive that
    only warns of, say, temperature 0x4210 sets bit 3 alone). Codes in ``warn_codes`` are taken as
    warnings even with bit 0 set (the drive's state still decides: a drive in FAULT stops the
    arm through its statusword).
    """
    text = EMCY_TEXT.get(code) or f"{EMCY_CLASS.get(code >> 12, 'unknown')} error code class"
    if code & 0xFF00 == 0:
        return EmcyClass("reset", "error reset")
    if code in warn_codes or not register & ER_GENERIC:
        return EmcyClass("warning", text)
    return EmcyClass("error", text)


# SI units (0x60A8 / 0x60A9: byte 3 power of ten, byte 2 numerator unit, byte 1 denominator) -----
SI_REVOLUTION, SI_RADIAN, SI_DEGREE, SI_INCREMENT = 0xB4, 0x10, 0x41, 0xB5
SI_SECOND, SI_MINUTE = 0x03, 0x47
SI_RPM = 0x00B44700           # rev/min, the CiA 402 default of 0x60A9
SI_INCREMENTS_PER_S = 0x00B50300


def si_velocity_scale(code: int, units_per_rev: float) -> float | None:
    """Joint rad/s per unit of 0x606C for a 0x60A9 code, or None for a unit we do not know.

    ``units_per_rev`` is the position units per revolution (for increment-based codes); the code's
    revolution is the one the drive measures (motor side: divide by the gear ratio outside).
    """
    import math

    exp = (code >> 24) & 0xFF
    exp = exp - 256 if exp >= 128 else exp
    num, den = (code >> 16) & 0xFF, (code >> 8) & 0xFF
    per_s = {SI_SECOND: 1.0, SI_MINUTE: 1 / 60}.get(den)
    rad = {SI_REVOLUTION: 2 * math.pi, SI_RADIAN: 1.0, SI_DEGREE: math.pi / 180,
           SI_INCREMENT: 2 * math.pi / units_per_rev if units_per_rev else None}.get(num)
    if per_s is None or rad is None:
        return None
    return rad * per_s * 10.0 ** exp


def state_of(statusword: int) -> str:
    """CiA 402 state name of a statusword (canopen's ``State402.SW_MASK``)."""
    for name, (mask, bits) in State402.SW_MASK.items():
        if statusword & mask == bits:
            return name
    return "UNKNOWN"


# PDO payloads ---------------------------------------------------------------------------------
class PdoLayout:
    """The data bytes of one PDO map as one ``struct`` (CiA 301 7.2.2: the mapped objects in
    mapping order, each little-endian, from bit 0 up). What canopen's ``PdoMap`` computes
    variable by variable, in one pack / unpack: the per-SYNC path of master and drive.
    """

    def __init__(self, entries: tuple[tuple[int, int], ...], fmt: str) -> None:
        self.entries = entries            #: (index, subindex) of each mapped object, in order
        self.indexes = tuple(index for index, _ in entries)
        self._struct = struct.Struct(fmt)

    @classmethod
    def of(cls, pdo_map: Any) -> PdoLayout | None:
        """The layout of a canopen ``PdoMap``, or None when an entry is not a whole-byte number
        at a byte boundary (a bit-mapped entry: leave it to canopen's ``PdoVariable``)."""
        fmt, bit = "<", 0
        entries = []
        for var in pdo_map:
            st = var.od.STRUCT_TYPES.get(var.od.data_type)
            if st is None or var.offset != bit or var.length != 8 * st.size:
                return None
            fmt += st.format.lstrip("<>=!@")
            entries.append((int(var.index), int(var.subindex)))
            bit += var.length
        return cls(tuple(entries), fmt)

    def pack(self, values: Sequence[int]) -> bytes:
        return self._struct.pack(*values)

    def unpack(self, data: bytes | bytearray) -> dict[int, int]:
        """{object index: value}; :raises struct.error: a frame shorter than the map."""
        return dict(zip(self.indexes, self._struct.unpack_from(data), strict=True))


# object dictionary --------------------------------------------------------------------------------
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


def _pair(name: str, index: int, first: str, second: str, values: tuple[int, int],
          data_type: int = od.UNSIGNED32) -> od.ODRecord:
    return _record(name, index, [_var("Highest sub-index", index, 0, od.UNSIGNED8, "ro", 2),
                                 _var(first, index, 1, data_type, "rw", values[0]),
                                 _var(second, index, 2, data_type, "rw", values[1])])


def cia402_object_dictionary(node_id: int, *, counts_per_rev: int = 4000,
                             rated_torque_mnm: int = 1000, max_torque_permille: int = 1000,
                             quick_stop_option_code: int = 6, supported_modes: int | None = None,
                             homing_methods: tuple[int, ...] = (35, 37)) -> od.ObjectDictionary:
    """The objects of a CiA 402 torque drive this project uses, with the defaults a drive reports
    before configuration. The master uses it when no EDS/DCF is given; the simulated drive starts
    from it (and drops or changes objects to behave like other drives).
    """
    d = od.ObjectDictionary()
    d.node_id = node_id
    u8, u16, u32, i8, i16, i32 = (od.UNSIGNED8, od.UNSIGNED16, od.UNSIGNED32, od.INTEGER8,
                                  od.INTEGER16, od.INTEGER32)
    if supported_modes is None:
        supported_modes = SUPPORTED_BIT[CST] | SUPPORTED_BIT[HOMING]
    d.add_object(_var("Device type", DEVICE_TYPE, 0, u32, "ro", 0x00020192))  # 402, servo
    d.add_object(_var("Error register", ERROR_REGISTER, 0, u8, "ro", 0))
    d.add_object(_var("Communication cycle period", COMM_CYCLE_PERIOD, 0, u32, "rw", 0))
    d.add_object(_record("Consumer heartbeat time", CONSUMER_HEARTBEAT_TIME,
                         [_var("Highest sub-index", CONSUMER_HEARTBEAT_TIME, 0, u8, "ro", 2)]
                         + [_var(f"Consumer {i}", CONSUMER_HEARTBEAT_TIME, i, u32, "rw", 0)
                            for i in (1, 2)]))
    d.add_object(_var("Producer heartbeat time", PRODUCER_HEARTBEAT_TIME, 0, u16, "rw", 0))
    d.add_object(_record("Identity", IDENTITY, [
        _var("Highest sub-index", IDENTITY, 0, u8, "ro", 4),
        _var("Vendor-ID", IDENTITY, 1, u32, "ro", 0x00000000),
        _var("Product code", IDENTITY, 2, u32, "ro", 0x00000402),
        _var("Revision number", IDENTITY, 3, u32, "ro", 0x00010000),
        _var("Serial number", IDENTITY, 4, u32, "ro", node_id)]))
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
    d.add_object(_var("Abort connection option code", ABORT_CONNECTION_OPTION_CODE, 0, i16, "rw",
                      ABORT_FAULT))
    d.add_object(_var("Error code", ERROR_CODE, 0, u16, "ro", 0, pdo=True))
    d.add_object(_var("Controlword", CONTROLWORD, 0, u16, "rw", 0, pdo=True))
    d.add_object(_var("Statusword", STATUSWORD, 0, u16, "ro", 0, pdo=True))
    d.add_object(_var("Quick stop option code", QUICK_STOP_OPTION_CODE, 0, i16, "rw",
                      quick_stop_option_code))
    d.add_object(_var("Modes of operation", MODES_OF_OPERATION, 0, i8, "rw", 0, pdo=True))
    d.add_object(_var("Modes of operation display", MODES_OF_OPERATION_DISPLAY, 0, i8, "ro", 0,
                      pdo=True))
    d.add_object(_var("Position actual value", POSITION_ACTUAL_VALUE, 0, i32, "ro", 0, pdo=True))
    d.add_object(_var("Following error window", FOLLOWING_ERROR_WINDOW, 0, u32, "rw",
                      0xFFFFFFFF))
    d.add_object(_var("Following error time out", FOLLOWING_ERROR_TIME_OUT, 0, u16, "rw", 100))
    d.add_object(_var("Velocity actual value", VELOCITY_ACTUAL_VALUE, 0, i32, "ro", 0, pdo=True))
    d.add_object(_var("Target torque", TARGET_TORQUE, 0, i16, "rw", 0, pdo=True))
    d.add_object(_var("Max torque", MAX_TORQUE, 0, u16, "rw", max_torque_permille))
    d.add_object(_var("Motor rated torque", MOTOR_RATED_TORQUE, 0, u32, "ro", rated_torque_mnm))
    d.add_object(_var("Torque actual value", TORQUE_ACTUAL_VALUE, 0, i16, "ro", 0, pdo=True))
    d.add_object(_var("Target position", TARGET_POSITION, 0, i32, "rw", 0, pdo=True))
    d.add_object(_var("Home offset", HOME_OFFSET, 0, i32, "rw", 0))
    d.add_object(_pair("Software position limit", SOFTWARE_POSITION_LIMIT, "Min position limit",
                       "Max position limit", (-2**31, 2**31 - 1), i32))
    d.add_object(_var("Max profile velocity", MAX_PROFILE_VELOCITY, 0, u32, "rw", 0xFFFFFFFF))
    d.add_object(_var("Max motor speed", MAX_MOTOR_SPEED, 0, u32, "rw", 0xFFFFFFFF))
    d.add_object(_var("Profile velocity", PROFILE_VELOCITY, 0, u32, "rw", 0, pdo=True))
    d.add_object(_pair("Position encoder resolution", POSITION_ENCODER_RESOLUTION,
                       "Encoder increments", "Motor revolutions", (counts_per_rev, 1)))
    d.add_object(_pair("Gear ratio", GEAR_RATIO, "Motor revolutions", "Shaft revolutions", (1, 1)))
    d.add_object(_var("Homing method", HOMING_METHOD, 0, i8, "rw", 35))
    d.add_object(_pair("Homing speeds", HOMING_SPEEDS, "Speed during search for switch",
                       "Speed during search for zero", (counts_per_rev // 4, counts_per_rev // 20)))
    d.add_object(_var("Homing acceleration", HOMING_ACCELERATION, 0, u32, "rw",
                      10 * counts_per_rev))
    d.add_object(_var("SI unit velocity", SI_UNIT_VELOCITY, 0, u32, "rw", SI_INCREMENTS_PER_S))
    d.add_object(_record("Supported homing methods", SUPPORTED_HOMING_METHODS,
                         [_var("Highest sub-index", SUPPORTED_HOMING_METHODS, 0, u8, "ro",
                               len(homing_methods))]
                         + [_var(f"Method {i + 1}", SUPPORTED_HOMING_METHODS, i + 1, i8, "ro", m)
                            for i, m in enumerate(homing_methods)]))
    d.add_object(_var("Digital inputs", DIGITAL_INPUTS, 0, u32, "ro", 0, pdo=True))
    d.add_object(_var("Supported drive modes", SUPPORTED_DRIVE_MODES, 0, u32, "ro",
                      supported_modes))
    return d
