"""e-puck wire protocol: encoders/decoders for ASCII and binary sercom, the e-puck2 packet and WiFi.

Pure functions and small value types only (no I/O), shared by the driver (``drivers.epuck``) and
the fake firmware (``drivers.epuck_fake``). See ``shared/docs/epuck-protocol.md``.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass, field

#: Steps of the stepper motors per wheel revolution (both models).
STEPS_PER_REV = 1000
RAD_PER_STEP = 2.0 * math.pi / STEPS_PER_REV
#: Firmware speed clamps [steps/s].
SPEED_LIMIT_STEPS_S = {"epuck1": 1000, "epuck2": 1100}
MODELS = ("epuck1", "epuck2")
BAUD = 115200
#: One byte at 115200 8N1 takes 10 bit times [s] (86.8 µs).
BYTE_TIME_S = 10.0 / BAUD

BOOT_BANNER = (b"\f\aWELCOME to the SerCom protocol on e-Puck\r\n"
               b"the EPFL education robot type \"H\" for help\r\n")
VERSION_LINE = {
    "epuck1": b"v,Version 1.2.2 August 2008 GCtronic\r\n",
    "epuck2": b"v,Version 2.0 January 2018 GCtronic\r\n",
}
NOT_FOUND = b"z,Command not found\r\n"


def binary_cmd(letter: str | int) -> int:
    """The binary command byte of an ASCII command letter (its negation, as a byte)."""
    code = ord(letter) if isinstance(letter, str) else int(letter)
    return (-code) & 0xFF


#: Binary commands: name → (command byte, argument bytes). Reply sizes: ``binary_reply_size``.
CMD_SET_SPEED = binary_cmd("D")      # 0xBC, int16 L, int16 R
CMD_SET_STEPS = binary_cmd("P")      # 0xB0, int16 L, int16 R
CMD_GET_STEPS = binary_cmd("Q")      # 0xAF → 4
CMD_GET_SPEED = binary_cmd("E")      # 0xBB → 4
CMD_PROXIMITY = binary_cmd("N")      # 0xB2 → 16
CMD_AMBIENT = binary_cmd("O")        # 0xB1 → 16
CMD_ACC_RAW = binary_cmd("a")        # 0x9F → 6
CMD_ACC_FLOAT = binary_cmd("A")      # 0xBF → 12
CMD_BATTERY = binary_cmd("b")        # 0x9E → 2
CMD_LED = binary_cmd("L")            # 0xB4, led, state
CMD_IMAGE = binary_cmd("I")          # 0xB7 → 3 + image
CMD_FLOOR = binary_cmd("M")          # 0xB3 → 10 (e-puck1) / 8 (e-puck2)
CMD_MICS = binary_cmd("u")           # 0x8B → 6
CMD_GYRO = binary_cmd("g")           # 0x99 → 6 (3 × int16)
CMD_TEMPERATURE = binary_cmd("t")    # 0x8C → 1
CMD_MIC_BUFFER = binary_cmd("U")     # 0xAB, e-puck1: 600 bytes at once, then 1
CMD_I2C_WRITE = binary_cmd("W")      # 0xA9, mod, reg, val
CMD_I2C_READ = binary_cmd("Y")       # 0xA7, mod, reg → 1 (e-puck2 only)
CMD_RGB_PANEL = binary_cmd("w")      # 0x89, 35 RGB-panel register bytes
CMD_ACTUATORS = 0xF7                 # e-puck2 packet: 19 actuator bytes
CMD_SENSORS = 0xF8                   # e-puck2 packet: → 103 sensor bytes
CMD_RGB = 0xF6                       # e-puck2: 12 RGB bytes
CMD_BUTTON = 0xF5                    # e-puck2: → 1
CMD_MICS4 = 0xF4                     # e-puck2: → 8 (4 × uint16)
CMD_TOF = 0xF3                       # e-puck2: → 2 [mm]
CMD_SD_STATE = 0xF2                  # e-puck2: → 1
CMD_MAGNETOMETER = 0xF1              # e-puck2: 1 byte (0 off, 1 on) → 1 (0 = success)
CMD_PROXIMITY_STATE = 0xF0           # e-puck2: 1 byte (0 off, 1 fast, 2 slow) → 1
CMD_TOF_STATE = 0xEF                 # e-puck2: 1 byte (0 off, 1 on) → 1
RGB_PANEL_BYTES = 24 + 3 + 8

#: ``J`` falls back to 40×40 RGB above this image size [bytes]: e-puck1 ``BUFFER_SIZE`` =
#: 48·36·2 (DemoGCtronic-complete/memory.h), e-puck2 ``IMAGE_MAX_SIZE`` = BUFFER_SIZE − 3 =
#: 52·39·2 + 80 (src/epuck1x/memory.h, Asercom2.c).
IMAGE_MAX_BYTES = {"epuck1": 48 * 36 * 2, "epuck2": 52 * 39 * 2 + 3 + 80 - 3}

ACTUATOR_BYTES = 19
SENSOR_BYTES = 103
PACKET_REQUEST_BYTES = 1 + ACTUATOR_BYTES + 1 + 1   # F7 <19> F8 00 = 22
WIFI_COMMAND_BYTES = 21
WIFI_SENSOR_BYTES = 104
WIFI_IMAGE_BYTES = 160 * 120 * 2

_FIXED_REPLY = {CMD_GET_STEPS: 4, CMD_GET_SPEED: 4, CMD_PROXIMITY: 16, CMD_AMBIENT: 16,
                CMD_ACC_RAW: 6, CMD_ACC_FLOAT: 12, CMD_BATTERY: 2, CMD_MICS: 6,
                CMD_SET_SPEED: 0, CMD_SET_STEPS: 0, CMD_LED: 0, CMD_GYRO: 6,
                CMD_TEMPERATURE: 1, CMD_I2C_WRITE: 0, CMD_RGB_PANEL: 0}
_EPUCK2_REPLY = {CMD_SENSORS: SENSOR_BYTES, CMD_ACTUATORS: 0, CMD_RGB: 0, CMD_BUTTON: 1,
                 CMD_MICS4: 8, CMD_TOF: 2, CMD_SD_STATE: 1, CMD_MAGNETOMETER: 1,
                 CMD_PROXIMITY_STATE: 1, CMD_TOF_STATE: 1, CMD_I2C_READ: 1, CMD_MIC_BUFFER: 0}
#: Argument bytes after each binary command byte (both models unless in ``_EPUCK2_ARGS``).
_ARGS = {CMD_SET_SPEED: 4, CMD_SET_STEPS: 4, CMD_LED: 2, CMD_I2C_WRITE: 3,
         CMD_RGB_PANEL: RGB_PANEL_BYTES}
_EPUCK2_ARGS = {CMD_ACTUATORS: ACTUATOR_BYTES, CMD_RGB: 12, CMD_MAGNETOMETER: 1,
                CMD_PROXIMITY_STATE: 1, CMD_TOF_STATE: 1, CMD_I2C_READ: 2}


def binary_reply_size(cmd: int, model: str, image_bytes: int = 3 + 40 * 40 * 2) -> int:
    """Reply bytes the firmware sends for one binary command of ``model``."""
    if cmd == CMD_FLOOR:
        return 10 if model == "epuck1" else 8
    if cmd == CMD_IMAGE:
        return image_bytes
    if cmd == CMD_MIC_BUFFER and model == "epuck1":
        return 600 + 1
    if model == "epuck2" and cmd in _EPUCK2_REPLY:
        return _EPUCK2_REPLY[cmd]
    return _FIXED_REPLY.get(cmd, 0)


def binary_arg_size(cmd: int, model: str) -> int:
    """Argument bytes the firmware reads after binary command ``cmd`` of ``model``."""
    if model == "epuck2" and cmd in _EPUCK2_ARGS:
        return _EPUCK2_ARGS[cmd]
    return _ARGS.get(cmd, 0)


# ---- units -----------------------------------------------------------------------------------

def rad_s_to_steps_s(rad_s: float) -> float:
    return rad_s / RAD_PER_STEP


def steps_s_to_rad_s(steps_s: float) -> float:
    return steps_s * RAD_PER_STEP


def m_s_to_steps_s(v_m_s: float, wheel_radius_m: float) -> float:
    return rad_s_to_steps_s(v_m_s / wheel_radius_m)


def steps_s_to_m_s(steps_s: float, wheel_radius_m: float) -> float:
    return steps_s_to_rad_s(steps_s) * wheel_radius_m


@dataclass(frozen=True)
class SpeedCommand:
    """Wheel speeds quantised to whole steps/s and clamped to the model's limit."""

    left_steps_s: int
    right_steps_s: int
    clamped: bool
    requested_left_steps_s: float
    requested_right_steps_s: float

    @property
    def left_rad_s(self) -> float:
        return steps_s_to_rad_s(self.left_steps_s)

    @property
    def right_rad_s(self) -> float:
        return steps_s_to_rad_s(self.right_steps_s)


def clamp_steps(value: float, model: str) -> tuple[int, bool]:
    """Round to whole steps/s and clamp to ±limit of ``model``; report whether it clamped."""
    lim = SPEED_LIMIT_STEPS_S[model]
    if math.isnan(value):
        return 0, True
    q = int(round(value)) if math.isfinite(value) else (lim if value > 0 else -lim)
    if q > lim:
        return lim, True
    if q < -lim:
        return -lim, True
    return q, False


def speed_command_rad_s(left_rad_s: float, right_rad_s: float, model: str) -> SpeedCommand:
    """Wheel speeds [rad/s] → the steps/s the firmware will run (quantised, clamped)."""
    lreq, rreq = rad_s_to_steps_s(left_rad_s), rad_s_to_steps_s(right_rad_s)
    left, cl = clamp_steps(lreq, model)
    right, cr = clamp_steps(rreq, model)
    return SpeedCommand(left, right, cl or cr, lreq, rreq)


def firmware_clamp(value: int, model: str) -> int:
    """The firmware's own clamp in ``e_set_speed_left/right``."""
    lim = SPEED_LIMIT_STEPS_S[model]
    return max(-lim, min(lim, int(value)))


# ---- integers on the wire --------------------------------------------------------------------

def wrap_int(value: int, bits: int) -> int:
    """Two's-complement wrap of ``value`` to a signed ``bits``-bit integer."""
    mod = 1 << bits
    value &= mod - 1
    return value - mod if value >= mod >> 1 else value


def int16_le(value: int) -> bytes:
    return struct.pack("<h", wrap_int(value, 16))


class StepUnwrapper:
    """Unwraps a counter that arrives modulo 2**bits (16 on binary replies) into an int.

    Valid while fewer than 2**(bits-1) steps pass between two readings (32 s at 1000 steps/s).
    """

    def __init__(self, bits: int = 16) -> None:
        self.bits = bits
        self._last: int | None = None
        self.total = 0

    def update(self, raw: int) -> int:
        raw = wrap_int(raw, self.bits)
        if self._last is None:
            self.total = raw
        else:
            self.total += wrap_int(raw - self._last, self.bits)
        self._last = raw
        return self.total

    def reset(self) -> None:
        self._last = None
        self.total = 0


# ---- ASCII -----------------------------------------------------------------------------------

def ascii_command(letter: str, *args: int) -> bytes:
    """``D,100,-100\\r`` style request (ended by ``\\r`` only: a ``\\n`` would open a new line)."""
    parts = [letter] + [str(int(a)) for a in args]
    return (",".join(parts) + "\r").encode("ascii")


def parse_ascii_reply(line: bytes, letter: str) -> list[int]:
    """Integers of a reply line such as ``q,12,-4\\r\\n``; ValueError if it is not ``letter``'s."""
    text = line.decode("ascii", errors="replace").strip("\r\n")
    if not text.startswith(letter):
        raise ValueError(f"expected a '{letter}' reply, got {line!r}")
    body = text[len(letter):]
    if letter == "b":  # "b,raw (pct%)"
        return [int(x) for x in re.findall(r"-?\d+", body)]
    if not body:
        return []
    if not body.startswith(","):
        raise ValueError(f"malformed '{letter}' reply {line!r}")
    try:
        return [int(x) for x in body[1:].split(",")]
    except ValueError:
        raise ValueError(f"malformed '{letter}' reply {line!r}") from None


@dataclass(frozen=True)
class VersionInfo:
    model: str
    version: str
    hw_version: str


def parse_version(data: bytes) -> VersionInfo:
    """The model and firmware version from a ``V`` answer (``v,Version …`` + ``HW version: X``)."""
    text = data.decode("ascii", errors="replace")
    m = re.search(r"v,(?:[^\r\n]*?)Version ([^\r\n]*?)\r\n", text)
    if m is None:
        raise ValueError(f"no version line in {data[:60]!r}")
    hw = re.search(r"HW version: ([0-9A-Fa-f]+)\r\n", text[m.end():])
    version = m.group(1)
    model = "epuck2" if version.startswith("2.") else "epuck1"
    return VersionInfo(model, version, hw.group(1) if hw else "")


# ---- binary sercom ---------------------------------------------------------------------------

def binary_request(*commands: tuple[int, bytes]) -> bytes:
    """Concatenate (command byte, argument bytes) and end with 0x00."""
    out = bytearray()
    for cmd, args in commands:
        out.append(cmd & 0xFF)
        out += args
    out.append(0)
    return bytes(out)


def set_speed_args(left_steps_s: int, right_steps_s: int) -> bytes:
    return int16_le(left_steps_s) + int16_le(right_steps_s)


def decode_int16s(data: bytes) -> list[int]:
    n = len(data) // 2
    return list(struct.unpack(f"<{n}h", data[:2 * n]))


# ---- e-puck2 packet (Bluetooth/USB) -----------------------------------------------------------

@dataclass
class Actuators:
    """The 19 actuator bytes of an e-puck2 0xF7 packet (also the WiFi command's core)."""

    left: int = 0
    right: int = 0
    #: bit0 calibrate IR, bit1 obstacle avoidance, bit2 ``left/right`` are step-counter values
    flags: int = 0
    leds: int = 0
    rgb: bytes = bytes(12)
    sound: int = 0

    def encode(self) -> bytes:
        return (bytes([self.flags & 0xFF]) + int16_le(self.left) + int16_le(self.right)
                + bytes([self.leds & 0xFF]) + bytes(self.rgb[:12]).ljust(12, b"\0")
                + bytes([self.sound & 0xFF]))

    @classmethod
    def decode(cls, data: bytes) -> Actuators:
        if len(data) != ACTUATOR_BYTES:
            raise ValueError(f"actuator payload is {len(data)} bytes, not {ACTUATOR_BYTES}")
        left, right = struct.unpack("<hh", data[1:5])
        return cls(left, right, data[0], data[5], bytes(data[6:18]), data[18])


def packet_request(act: Actuators) -> bytes:
    """The standard 22-byte exchange ``F7 <19> F8 00``."""
    return bytes([CMD_ACTUATORS]) + act.encode() + bytes([CMD_SENSORS, 0])


@dataclass
class Sensors:
    """e-puck2 sensor values (the 103-byte packet, and the WiFi 104-byte packet)."""

    acc_raw: tuple[int, int, int] = (0, 0, 0)
    acceleration: float = 0.0
    orientation: float = 0.0
    inclination: float = 0.0
    gyro_raw: tuple[int, int, int] = (0, 0, 0)
    magnetometer: tuple[float, float, float] = (0.0, 0.0, 0.0)
    temperature_c: int = 0
    proximity: list[int] = field(default_factory=lambda: [0] * 8)
    ambient: list[int] = field(default_factory=lambda: [0] * 8)
    tof_mm: int = 0
    mics: list[int] = field(default_factory=lambda: [0] * 4)
    steps_left: int = 0
    steps_right: int = 0
    battery_raw: int = 0
    sd_state: int = 0
    tv_remote: tuple[int, int, int] = (0, 0, 0)
    selector: int = 0
    ground_proximity: list[int] = field(default_factory=lambda: [0] * 3)
    ground_ambient: list[int] = field(default_factory=lambda: [0] * 3)
    button: int = 0

    def _core(self) -> bytes:
        b = bytearray()
        b += struct.pack("<3h", *(wrap_int(v, 16) for v in self.acc_raw))
        b += struct.pack("<3f", self.acceleration, self.orientation, self.inclination)
        b += struct.pack("<3h", *(wrap_int(v, 16) for v in self.gyro_raw))
        b += struct.pack("<3f", *self.magnetometer)
        b += struct.pack("<b", max(-128, min(127, self.temperature_c)))
        b += struct.pack("<8H", *(v & 0xFFFF for v in self.proximity))
        b += struct.pack("<8H", *(v & 0xFFFF for v in self.ambient))
        b += struct.pack("<H", self.tof_mm & 0xFFFF)
        b += struct.pack("<4H", *(v & 0xFFFF for v in self.mics))
        # only the low 16 bits of the int32 counters travel
        b += struct.pack("<hh", wrap_int(self.steps_left, 16), wrap_int(self.steps_right, 16))
        b += struct.pack("<H", self.battery_raw & 0xFFFF)
        b += bytes([self.sd_state & 0xFF, *(v & 0xFF for v in self.tv_remote),
                    self.selector & 0xFF])
        b += struct.pack("<3H", *(v & 0xFFFF for v in self.ground_proximity))
        b += struct.pack("<3H", *(v & 0xFFFF for v in self.ground_ambient))
        assert len(b) == 102
        return bytes(b)

    def encode_packet(self) -> bytes:
        """The 103-byte reply to 0xF8 ([102] spare, 0)."""
        return self._core() + b"\0"

    def encode_wifi(self) -> bytes:
        """The 104 sensor bytes after the WiFi 0x02 header.

        ``uart_e-puck2.c`` ``advsercom_task``: bytes 0–101 as the Bluetooth packet, [102] the
        button state (read by the ESP32 itself), [103] the main processor's spare byte (0).
        """
        return self._core() + bytes([self.button & 0xFF, 0])

    @classmethod
    def decode(cls, data: bytes) -> Sensors:
        if len(data) not in (SENSOR_BYTES, WIFI_SENSOR_BYTES):
            raise ValueError(f"sensor packet is {len(data)} bytes, not {SENSOR_BYTES}")
        u = struct.unpack_from
        s = cls()
        s.acc_raw = u("<3h", data, 0)  # type: ignore[assignment]
        s.acceleration, s.orientation, s.inclination = u("<3f", data, 6)
        s.gyro_raw = u("<3h", data, 18)  # type: ignore[assignment]
        s.magnetometer = u("<3f", data, 24)  # type: ignore[assignment]
        s.temperature_c = u("<b", data, 36)[0]
        s.proximity = list(u("<8H", data, 37))
        s.ambient = list(u("<8H", data, 53))
        s.tof_mm = u("<H", data, 69)[0]
        s.mics = list(u("<4H", data, 71))
        s.steps_left, s.steps_right = u("<hh", data, 79)
        s.battery_raw = u("<H", data, 83)[0]
        s.sd_state = data[85]
        s.tv_remote = (data[86], data[87], data[88])
        s.selector = data[89]
        s.ground_proximity = list(u("<3H", data, 90))
        s.ground_ambient = list(u("<3H", data, 96))
        if len(data) == WIFI_SENSOR_BYTES:
            s.button = data[102]
        return s


# ---- e-puck2 WiFi (TCP port 1000) -------------------------------------------------------------

WIFI_HEADER = 0x80
WIFI_REQ_IMAGE = 0x01
WIFI_REQ_SENSORS = 0x02
WIFI_REPLY_IMAGE = 0x01
WIFI_REPLY_SENSORS = 0x02
#: ``socket_task`` case 6: the answer to request 0 is this header alone
WIFI_REPLY_EMPTY = 0x03
#: payload bytes after each WiFi reply header
WIFI_REPLY_BYTES = {WIFI_REPLY_IMAGE: WIFI_IMAGE_BYTES, WIFI_REPLY_SENSORS: WIFI_SENSOR_BYTES,
                    WIFI_REPLY_EMPTY: 0}


@dataclass
class WifiCommand:
    request: int = WIFI_REQ_SENSORS
    settings: int = 0
    left: int = 0
    right: int = 0
    leds: int = 0
    rgb: bytes = bytes(12)
    sound: int = 0

    def encode(self) -> bytes:
        out = (bytes([WIFI_HEADER, self.request & 0xFF, self.settings & 0xFF])
               + int16_le(self.left) + int16_le(self.right) + bytes([self.leds & 0xFF])
               + bytes(self.rgb[:12]).ljust(12, b"\0") + bytes([self.sound & 0xFF]))
        assert len(out) == WIFI_COMMAND_BYTES
        return out

    @classmethod
    def decode(cls, data: bytes) -> WifiCommand:
        if len(data) != WIFI_COMMAND_BYTES or data[0] != WIFI_HEADER:
            raise ValueError(f"not a WiFi command: {data[:4]!r}…")
        left, right = struct.unpack("<hh", data[3:7])
        return cls(data[1], data[2], left, right, data[7], bytes(data[8:20]), data[20])
