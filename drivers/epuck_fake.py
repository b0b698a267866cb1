"""A protocol-exact fake e-puck: the sercom firmware's byte-level behaviour on a pty or TCP socket.

The firmware loop is a transcription of GCtronic's ``run_asercom``/``run_asercom2`` main loop
(ASCII lines, binary packets ended by 0x00, replies concatenated and sent after the 0x00, the
e-puck2 0xF7/0xF8 packet, the e-puck2 WiFi 21-byte command) backed by a
``sim_backends.diffdrive.DiffDrive`` plant: speeds are whole steps/s, counters are the integer
steps accumulated from the plant's wheel angles (1000 per revolution).

Time modes: ``lockstep`` (someone else steps the plant; the fake only sets speeds and reads the
wheel angles) and ``wall`` (the fake steps its plant by the monotonic clock, as ``hil fake epuck``
does). Options: baud-rate emulation (each byte takes its 115200 8N1 wire time, both directions)
and injected faults, given as a string ``"drop@3,garbage@5,stall@7,close@9"`` (fault@request
number, 1-based; ``drop`` without ``@`` means the next request) or through :meth:`inject`:

- ``drop``    the byte after the request's first byte is lost (the firmware then waits for it
              and eats the next request's bytes: a desynchronised link)
- ``garbage`` 4 garbage bytes are sent before the reply
- ``stall``   the reply is held back ``stall_s`` seconds
- ``close``   the link is closed at that request and comes back after ``outage_s``; the robot
              keeps running its last speeds meanwhile (as a real e-puck does when Bluetooth drops)

Choices where the public sources are silent (documented, not guessed silently): sensor values
are constant and configurable (no obstacles in the plant); ``K`` calibration replies without its
0.5 s pause; e-puck2 ``M`` is 4 int16 values (8 bytes), e-puck1 5 (10 bytes); the WiFi sensor
layout is described in ``drivers.epuck_protocol.Sensors.encode_wifi``; a WiFi command answers
the image (if requested) and then the sensors, once per command.
"""

from __future__ import annotations

import collections
import contextlib
import fcntl
import os
import re
import select
import socket
import struct
import tempfile
import termios
import threading
import time
import tty
from collections.abc import Iterable

from drivers import epuck_protocol as proto
from sim_backends.diffdrive import DiffDrive, geometry_for_model

FAULT_KINDS = ("drop", "garbage", "stall", "close")
GARBAGE = b"\xa5\x5a\x13\xee"

_HELP_LINES = (
    '"A"       Accelerometer', '"B,#"       Body led 0=off 1=on 2=inverse',
    '"b"       Battery value', '"C"       Selector position',
    '"D,#,#"   Set motor speed left,right', '"E"       Get motor speed left,right',
    '"F,#"       Front led 0=off 1=on 2=inverse', '"G"       IR receiver', '"H"       Help',
    '"I"         Get camera parameter',
    '"J,#,#,#,#,#,#" Set camera parameter mode,width,heigth,zoom(1,4 or 8),x1,y1',
    '"K"       Calibrate proximity sensors', '"L,#,#"   Led number,0=off 1=on 2=inverse',
    '"M"       Floor sensors', '"N"       Proximity', '"O"       Light sensors',
    '"P,#,#"   Set motor position left,right', '"Q"       Get motor position left,right',
    '"R"       Reset e-puck', '"S"       Stop e-puck and turn off leds',
    '"T,#"       Play sound 1-5 else stop sound', '"U"       Get microphone amplitude',
    '"V"       Version of SerCom', '"W"         Write I2C (mod,reg,val)',
    '"Y"         Read I2C val=(mod,reg)',
)
HELP_TEXT = b"\n" + b"".join(line.encode() + b"\r\n" for line in _HELP_LINES)


class _StoppedError(Exception):
    """Raised inside the firmware thread when the fake is stopped."""


def parse_faults(spec: str | Iterable[str]) -> list[tuple[str, int | None]]:
    """``"drop@3,close@9"`` → [("drop", 3), ("close", 9)]; ValueError naming a bad entry."""
    items = spec.replace(";", ",").split(",") if isinstance(spec, str) else list(spec)
    out: list[tuple[str, int | None]] = []
    for item in (i.strip() for i in items):
        if not item:
            continue
        kind, _, at = item.partition("@")
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault {kind!r} in {item!r}; known: {', '.join(FAULT_KINDS)}")
        if at and not at.isdigit():
            raise ValueError(f"fault {item!r}: the request number after '@' must be an integer")
        out.append((kind, int(at) if at else None))
    return out


def _scan_ints(text: str, letter: str, count: int) -> list[int]:
    """C ``sscanf(buffer, "X,%d,%d…")``: the integers matched before the first mismatch."""
    if not text.startswith(letter):
        return []
    pos, out = len(letter), []
    for _ in range(count):
        m = re.compile(r",\s*([+-]?\d+)").match(text, pos)
        if m is None:
            break
        out.append(int(m.group(1)))
        pos = m.end()
    return out


class FakeEPuck:
    """One fake e-puck served in a thread; use as a context manager or ``start()``/``stop()``.

    ``device_path`` is a stable path for the serial link (a symlink to the current pty, re-pointed
    after a ``close`` fault, like a re-bound ``/dev/rfcommN``); ``pty_path`` the pty itself;
    ``url`` a device string for the driver.
    """

    def __init__(self, plant: DiffDrive | None = None, *, model: str = "epuck1",
                 transport: str = "pty", tcp_port: int = 0, wifi: bool = False,
                 time_mode: str = "lockstep", baud_emulation: bool = False,
                 faults: str | Iterable[str] = (), stall_s: float = 1.0, outage_s: float = 0.2,
                 selector: int | None = None, hw_version: int | None = None,
                 battery_raw: int = 3600, name: str = "") -> None:
        if model not in proto.MODELS:
            raise ValueError(f"fake e-puck model {model!r}: use one of {', '.join(proto.MODELS)}")
        if transport not in ("pty", "tcp"):
            raise ValueError(f"fake e-puck transport {transport!r}: use pty or tcp")
        if time_mode not in ("lockstep", "wall"):
            raise ValueError(f"fake e-puck time mode {time_mode!r}: use lockstep or wall")
        if wifi and (model != "epuck2" or transport != "tcp"):
            raise ValueError("the WiFi protocol is e-puck2 over TCP")
        self.model, self.transport, self.wifi = model, transport, wifi
        self.name = name or f"fake-{model}"
        self.plant = plant if plant is not None else DiffDrive(geometry_for_model(model))
        self.time_mode = time_mode
        self.baud_emulation = baud_emulation
        self.stall_s, self.outage_s = stall_s, outage_s
        self._faults = parse_faults(faults)
        self._tcp_port = tcp_port
        # robot state (the firmware's statics)
        self.selector = selector if selector is not None else (3 if model == "epuck2" else 0)
        self.hw_version = hw_version if hw_version is not None else (
            0xFFFF if model == "epuck2" else 0x1300)
        self.battery_raw = battery_raw
        self.proximity = [12, 9, 7, 5, 6, 8, 10, 11]
        self.ambient = [3900] * 8
        self.acc_raw = (2048, 2048, 2860) if model == "epuck1" else (0, 0, 2048)
        self.floor = [820, 830, 815, 0, 0][: 5 if model == "epuck1" else 4]
        self.mics = [5, 6, 4, 7]
        self.tof_mm = 2000
        self.leds = [0] * 8
        self.body_led = self.front_led = 0
        self.rgb = bytes(12)
        self.sound = 0
        self.cam_mode, self.cam_width, self.cam_height, self.cam_zoom = 1, 40, 40, 8
        self.speed_command = (0, 0)          # last commanded, as received (E answers this)
        self.speed_log: collections.deque[tuple[int, int]] = collections.deque(maxlen=10000)
        self.transcript: collections.deque[tuple[str, bytes]] = collections.deque(maxlen=4000)
        self.requests = 0
        self.reboots = 0
        self._offset = [0, 0]
        # transport state
        self._lock = threading.RLock()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self._listen: socket.socket | None = None
        self._client: socket.socket | None = None
        self._tmpdir: str | None = None
        self.device_path = ""
        self.pty_path = ""
        self.port = 0
        self._rx: collections.deque[tuple[int, float]] = collections.deque()
        self._rx_ready = 0.0
        self._tx_ready = 0.0
        self._rx_log = bytearray()
        self._reply = bytearray()
        self._drop_next = False
        self._stall_next = False
        self._reopen_at: float | None = None
        self._banner_pending = False
        self._reboot_pending = False
        self._t_last = time.monotonic()

    # ---- lifecycle ------------------------------------------------------------------------
    def start(self) -> FakeEPuck:
        if self._thread is not None:
            return self
        if self.transport == "pty":
            self._tmpdir = tempfile.mkdtemp(prefix="hil-epuck-")
            self.device_path = os.path.join(self._tmpdir, self.name.replace("/", "_"))
            self._open_pty()
        else:
            self._open_listen()
        self._t_last = time.monotonic()
        self._banner_pending = not self.wifi
        if self.transport == "pty":
            self._boot_banner()
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """Ask the serving thread to end (``stop`` waits for it); lets many fakes stop at once."""
        self._stopping.set()

    def stop(self) -> None:
        self._stopping.set()
        if self._thread is not None:
            # the thread checks the flag every 20 ms; it is a daemon, so exit is never held
            self._thread.join(timeout=2.0)
        self._close_link()
        if self._listen is not None:
            self._listen.close()
            self._listen = None
        if self._tmpdir:
            with contextlib.suppress(OSError):
                os.unlink(self.device_path)
            with contextlib.suppress(OSError):
                os.rmdir(self._tmpdir)
            self._tmpdir = None

    def __enter__(self) -> FakeEPuck:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def url(self) -> str:
        """A device string for ``drivers.epuck`` reaching this fake."""
        if self.transport == "pty":
            return f"epuck://{self.device_path}"
        query = "?protocol=wifi" if self.wifi else ""
        return f"epuck+tcp://127.0.0.1:{self.port}{query}"

    def inject(self, kind: str, at: int | None = None) -> None:
        """Schedule a fault at request number ``at`` (None: the next request)."""
        self._faults.extend(parse_faults([f"{kind}@{at}" if at else kind]))

    # ---- plant ----------------------------------------------------------------------------
    def _advance(self) -> None:
        if self.time_mode != "wall":
            return
        with self._lock:
            now = time.monotonic()
            dt = now - self._t_last
            if dt > 0:
                self.plant.step(dt)
                self._t_last = now

    @staticmethod
    def _steps_from_angle(angle_rad: float) -> int:
        x = angle_rad / proto.RAD_PER_STEP
        # whole steps taken, robust to float round-off in the accumulated angle
        return int(x + 1e-6) if x >= 0 else -int(-x + 1e-6)

    def counters(self) -> tuple[int, int]:
        """Step counters as the firmware holds them (int16 e-puck1, int32 e-puck2)."""
        self._advance()
        bits = 16 if self.model == "epuck1" else 32
        left = self._steps_from_angle(self.plant.left_angle_rad) - self._offset[0]
        right = self._steps_from_angle(self.plant.right_angle_rad) - self._offset[1]
        return proto.wrap_int(left, bits), proto.wrap_int(right, bits)

    def _set_counters(self, left: int, right: int) -> None:
        self._advance()
        self._offset = [self._steps_from_angle(self.plant.left_angle_rad) - int(left),
                        self._steps_from_angle(self.plant.right_angle_rad) - int(right)]

    def _set_speed(self, left: int, right: int) -> None:
        self.speed_command = (left, right)
        cl, cr = proto.firmware_clamp(left, self.model), proto.firmware_clamp(right, self.model)
        self._advance()
        with self._lock:
            self.plant.set_wheel_speeds(cl * proto.RAD_PER_STEP, cr * proto.RAD_PER_STEP)
        self.speed_log.append((cl, cr))

    @property
    def applied_steps_s(self) -> tuple[int, int]:
        left, right = self.speed_command
        return proto.firmware_clamp(left, self.model), proto.firmware_clamp(right, self.model)

    def _reboot(self) -> None:
        self.reboots += 1
        self._set_speed(0, 0)
        self.speed_command = (0, 0)
        self._set_counters(0, 0)
        self.leds = [0] * 8
        self.body_led = self.front_led = 0
        self._boot_banner()

    def _boot_banner(self) -> None:
        if self.transport == "pty":
            self._write(proto.BOOT_BANNER)
            self._banner_pending = False

    # ---- transport ------------------------------------------------------------------------
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        attrs = termios.tcgetattr(slave)
        attrs[3] &= ~termios.ECHO
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        fl = fcntl.fcntl(master, fcntl.F_GETFL)
        fcntl.fcntl(master, fcntl.F_SETFL, fl | os.O_NONBLOCK)
        self._master, self._slave = master, slave
        self.pty_path = os.ttyname(slave)
        tmp = self.device_path + ".new"
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        os.symlink(self.pty_path, tmp)
        os.replace(tmp, self.device_path)

    def _open_listen(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", self._tcp_port if not self.port else self.port))
        s.listen(4)
        s.settimeout(0.05)
        self._listen = s
        self.port = s.getsockname()[1]

    def _close_link(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        if self._client is not None:
            with contextlib.suppress(OSError):
                self._client.close()
            self._client = None
        self._rx.clear()

    def _fault_close(self) -> None:
        """Drop the link now; it comes back after ``outage_s``."""
        self._close_link()
        if self.transport == "pty":
            with contextlib.suppress(OSError):
                os.unlink(self.device_path)
        elif self._listen is not None:
            self._listen.close()
            self._listen = None
        self._reopen_at = time.monotonic() + self.outage_s

    def _ensure_link(self) -> bool:
        """Make a link available; False while there is none yet (caller polls again)."""
        if self._reopen_at is not None:
            if time.monotonic() < self._reopen_at:
                time.sleep(0.01)
                return False
            self._reopen_at = None
            if self.transport == "pty":
                self._open_pty()
            else:
                self._open_listen()
        if self.transport == "pty":
            return self._master is not None
        if self._client is None:
            assert self._listen is not None
            try:
                conn, _ = self._listen.accept()
            except (TimeoutError, OSError):
                return False
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.setblocking(False)
            self._client = conn
            self._rx_ready = self._tx_ready = 0.0
            if self._banner_pending:
                self._banner_pending = False
                self._write(proto.BOOT_BANNER)
        return True

    def _fileno(self) -> int:
        if self._master is not None:
            return self._master
        assert self._client is not None
        return self._client.fileno()

    def _fill(self) -> None:
        if self._stopping.is_set():
            raise _StoppedError
        self._advance()
        if not self._ensure_link():
            return
        fd = self._fileno()
        readable, _, _ = select.select([fd], [], [], 0.02)
        if not readable:
            return
        try:
            data = os.read(fd, 4096) if self._master is not None else self._client.recv(4096)  # type: ignore[union-attr]
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            if self.transport == "tcp":  # the client went away; wait for the next one
                self._close_link()
            return
        now = time.perf_counter()
        for b in data:
            if self.baud_emulation:
                self._rx_ready = max(now, self._rx_ready) + proto.BYTE_TIME_S
                self._rx.append((b, self._rx_ready))
            else:
                self._rx.append((b, 0.0))

    def _getc(self) -> int:
        while True:
            while not self._rx:
                self._fill()
            b, ready = self._rx.popleft()
            if ready:
                wait = ready - time.perf_counter()
                if wait > 2e-4:
                    time.sleep(wait)
            if self._drop_next:
                self._drop_next = False
                continue
            self._rx_log.append(b)
            return b

    def _write(self, data: bytes) -> None:
        """Send bytes on the link (at wire speed with baud emulation); lost if the link is down."""
        view = memoryview(bytes(data))
        t_next = max(time.perf_counter(), self._tx_ready)
        while view:
            if self._stopping.is_set():
                return
            chunk = view[:32] if self.baud_emulation else view
            if self.baud_emulation:
                t_next += len(chunk) * proto.BYTE_TIME_S
                wait = t_next - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            try:
                if self._master is not None:
                    _, w, _ = select.select([], [self._master], [], 0.05)
                    n = os.write(self._master, chunk) if w else 0
                elif self._client is not None:
                    _, w, _ = select.select([], [self._client.fileno()], [], 0.05)
                    n = self._client.send(chunk) if w else 0
                else:
                    return
            except BlockingIOError:
                n = 0
            except OSError:
                return
            view = view[n:]
        self._tx_ready = t_next

    # ---- request bookkeeping --------------------------------------------------------------
    def _request_started(self, first: int) -> None:
        self.requests += 1
        self._rx_log = bytearray([first])
        self._reply = bytearray()
        due = [f for f in self._faults if f[1] is None or f[1] == self.requests]
        for f in due:
            self._faults.remove(f)
        for kind, _ in due:
            if kind == "drop":
                self._drop_next = True
            elif kind == "garbage":
                self._write(GARBAGE)
            elif kind == "stall":
                self._stall_next = True
            elif kind == "close":
                self.transcript.append(("RX", bytes(self._rx_log)))
                self.transcript.append(("LINK", b"closed"))
                self._fault_close()

    def _reply_add(self, data: bytes) -> None:
        self._reply += data

    def _request_done(self) -> None:
        self.transcript.append(("RX", bytes(self._rx_log)))
        if self._reply:
            if self._stall_next:
                self._stall_next = False
                self._stopping.wait(self.stall_s)
            self.transcript.append(("TX", bytes(self._reply)))
            self._write(bytes(self._reply))
        self._reply = bytearray()

    # ---- firmware -------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            if self.wifi:
                self._wifi_loop()
            else:
                self._sercom_loop()
        except _StoppedError:
            pass

    def _sercom_loop(self) -> None:
        while True:
            c = self._getc()
            if c == 0:
                continue  # 0x00 between commands is ignored
            self._request_started(c)
            if c & 0x80:
                self._binary(c)
            else:
                self._ascii(c)
            self._request_done()
            if self._reboot_pending:
                self._reboot_pending = False
                self._reboot()

    def _int(self, value: int) -> int:
        """An ``int`` of the robot's C compiler (16-bit dsPIC, 32-bit ARM)."""
        return proto.wrap_int(value, 16 if self.model == "epuck1" else 32)

    def _args(self, n: int) -> bytes:
        return bytes(self._getc() for _ in range(n))

    def _binary(self, c: int) -> None:
        while True:
            self._binary_one(c)
            c = self._getc()
            if c == 0:
                return

    def _sensors(self) -> proto.Sensors:
        left, right = self.counters()
        return proto.Sensors(
            acc_raw=self.acc_raw, acceleration=0.0, orientation=0.0, inclination=0.0,
            temperature_c=25, proximity=list(self.proximity), ambient=list(self.ambient),
            tof_mm=self.tof_mm, mics=list(self.mics), steps_left=left, steps_right=right,
            battery_raw=self.battery_raw, sd_state=0, selector=self.selector,
            ground_proximity=self.floor[:3], ground_ambient=[0, 0, 0])

    def _binary_one(self, cmd: int) -> None:
        e2 = self.model == "epuck2"
        add = self._reply_add
        if cmd == proto.CMD_SET_SPEED:
            left, right = struct.unpack("<hh", self._args(4))
            self._set_speed(left, right)
        elif cmd == proto.CMD_SET_STEPS:
            left, right = struct.unpack("<hh", self._args(4))
            self._set_counters(left, right)
        elif cmd == proto.CMD_GET_STEPS:
            left, right = self.counters()
            add(proto.int16_le(left) + proto.int16_le(right))
        elif cmd == proto.CMD_GET_SPEED:
            add(proto.int16_le(self.speed_command[0]) + proto.int16_le(self.speed_command[1]))
        elif cmd == proto.CMD_PROXIMITY:
            add(struct.pack("<8H", *self.proximity))
        elif cmd == proto.CMD_AMBIENT:
            add(struct.pack("<8H", *self.ambient))
        elif cmd == proto.CMD_ACC_RAW:
            add(struct.pack("<3h", *self.acc_raw))
        elif cmd == proto.CMD_ACC_FLOAT:
            add(struct.pack("<3f", 0.0, 0.0, 0.0))
        elif cmd == proto.CMD_BATTERY:
            add(struct.pack("<H", self.battery_raw))
        elif cmd == proto.CMD_LED:
            led, state = self._args(2)
            self._led(led, state)
        elif cmd == proto.CMD_IMAGE:
            add(bytes([self.cam_mode, self.cam_width, self.cam_height]) + self._image())
        elif cmd == proto.CMD_FLOOR:
            add(struct.pack(f"<{len(self.floor)}H", *self.floor))
        elif cmd == proto.CMD_MICS:
            add(struct.pack("<3H", *self.mics[:3]))
        elif e2 and cmd == proto.CMD_ACTUATORS:
            act = proto.Actuators.decode(self._args(proto.ACTUATOR_BYTES))
            if act.flags & 0x04:
                self._set_counters(act.left, act.right)
            else:
                self._set_speed(act.left, act.right)
            self.rgb, self.sound = act.rgb, act.sound
            self.leds = [(act.leds >> i) & 1 for i in range(4)] + self.leds[4:]
            self.body_led, self.front_led = (act.leds >> 4) & 1, (act.leds >> 5) & 1
        elif e2 and cmd == proto.CMD_SENSORS:
            add(self._sensors().encode_packet())
        elif e2 and cmd == 0xF6:           # RGB LEDs: 12 bytes
            self.rgb = self._args(12)
        elif e2 and cmd == 0xF5:           # button state
            add(b"\0")
        elif e2 and cmd == 0xF4:           # 4 microphones
            add(struct.pack("<4H", *self.mics))
        elif e2 and cmd == 0xF3:           # ToF distance [mm]
            add(struct.pack("<H", self.tof_mm))
        elif e2 and cmd == 0xF2:           # SD card state
            add(b"\0")
        elif e2 and cmd == proto.binary_cmd("g"):
            add(bytes(6))
        elif e2 and cmd == proto.binary_cmd("t"):
            add(b"\0")
        # anything else: silently ignored, as the firmware does

    def _image(self) -> bytes:
        n = self.cam_width * self.cam_height * (2 if self.cam_mode else 1)
        return bytes([0x84, 0x10]) * (n // 2) if self.cam_mode else bytes([0x80]) * n

    def _led(self, led: int, state: int) -> None:
        if led == 8:
            self.body_led = state
        elif led == 9:
            self.front_led = state
        elif 0 <= led < 8:
            self.leds[led] = state
        else:
            self.leds = [state] * 8

    def _ascii(self, c: int) -> None:
        while c in (0x0A, 0x0D):  # leading CR/LF skipped (and the next byte opens the line)
            c = self._getc()
        buf = bytearray([c])
        while True:
            c = self._getc()
            buf.append(c)
            if c in (0x0A, 0x0D):
                break
        first = chr(buf[0])
        if first not in "bg" and "a" <= first <= "z":
            buf[0] = ord(first.upper())
        text = buf.decode("latin-1")
        self._ascii_command(text)

    def _ascii_command(self, text: str) -> None:
        add = self._reply_add
        e2 = self.model == "epuck2"
        letter = text[0]
        scan = _scan_ints
        if letter == "A":
            add(b"a,%d,%d,%d\r\n" % self.acc_raw)
        elif letter == "b":
            add(b"b,%d (%d%%)\r\n" % (self.battery_raw, self._battery_pct()))
        elif letter == "B":
            v = scan(text, "B", 1)
            if v:
                self.body_led = self._int(v[0])
            add(b"b\r\n")
        elif letter == "C":
            add(b"c,%d\r\n" % self.selector)
        elif letter == "D":
            v = scan(text, "D", 2)
            left, right = self.speed_command
            if len(v) > 0:
                left = self._int(v[0])
            if len(v) > 1:
                right = self._int(v[1])
            self._set_speed(left, right)
            add(b"d\r\n")
        elif letter == "E":
            add(b"e,%d,%d\r\n" % self.speed_command)
        elif letter == "F":
            v = scan(text, "F", 1)
            if v:
                self.front_led = self._int(v[0])
            add(b"f\r\n")
        elif letter == "G":
            add(b"g IR check : 0x0, address : 0x0, data : 0x0\r\n")
        elif letter == "g":
            add(b"g,0,0,0\r\n")
        elif letter == "H":
            add(HELP_TEXT)
        elif letter == "I":
            size = self.cam_width * self.cam_height * (2 if self.cam_mode else 1)
            add(b"i,%d,%d,%d,%d,%d\r\n" % (self.cam_mode, self.cam_width, self.cam_height,
                                           self.cam_zoom, size))
        elif letter == "J":
            v = scan(text, "J", 6)
            if len(v) >= 4:
                self.cam_mode, self.cam_width, self.cam_height, self.cam_zoom = v[:4]
            size = self.cam_width * self.cam_height * (2 if self.cam_mode else 1)
            if size > 4000 or self.cam_width <= 0 or self.cam_height <= 0:
                self.cam_mode, self.cam_width, self.cam_height = 1, 40, 40
            add(b"j\r\n")
        elif letter == "K":
            add(b"k, Starting calibration - Remove any object in sensors range\r\n"
                b"k, Calibration finished\r\n")
        elif letter == "L":
            v = scan(text, "L", 2)
            if len(v) == 2:
                self._led(v[0], v[1])
            add(b"l\r\n")
        elif letter == "M":
            add(b"m," + b",".join(b"%d" % f for f in self.floor) + b"\r\n")
        elif letter == "N":
            add(b"n,%d,%d,%d,%d,%d,%d,%d,%d\r\n" % tuple(self.proximity))
        elif letter == "O":
            add(b"o,%d,%d,%d,%d,%d,%d,%d,%d\r\n" % tuple(self.ambient))
        elif letter == "P":
            v = scan(text, "P", 2)
            left, right = self.counters()
            if len(v) > 0:
                left = self._int(v[0])
            if len(v) > 1:
                right = self._int(v[1])
            self._set_counters(left, right)
            add(b"p\r\n")
        elif letter == "Q":
            add(b"q,%d,%d\r\n" % self.counters())
        elif letter == "R":
            if not e2:  # e-puck1 answers and reboots (banner again); e-puck2 ignores R
                add(b"r\r\n")
                self._reboot_pending = True
        elif letter == "S":
            self._set_speed(0, 0)
            self.body_led = 0
            add(b"s\r\n")
        elif letter == "T":
            v = scan(text, "T", 1)
            self.sound = v[0] if v else 0
            add(b"t\r\n")
        elif letter == "U":
            add(b"u,%d,%d,%d\r\n" % tuple(self.mics[:3]))
        elif letter == "V":
            add(proto.VERSION_LINE[self.model] + b"HW version: %X\r\n" % self.hw_version)
        elif letter == "W":
            add(b"w\r\n")
        elif letter == "Y":
            v = scan(text, "Y", 2) + [0, 0]
            add(b"y,%d,%d\r\ny,0\r\n" % (v[0], v[1]))
        elif letter == "Z":
            pass  # I2C scan: no device answers on the fake's bus
        else:
            add(proto.NOT_FOUND)

    def _battery_pct(self) -> int:
        # linear between 3.3 V and 4.2 V equivalents of the raw ADC value (a fake's choice)
        return int(max(0, min(100, (self.battery_raw - 3000) * 100 / 1100)))

    def _wifi_loop(self) -> None:
        while True:
            c = self._getc()
            if c != proto.WIFI_HEADER:
                continue  # the ESP32 waits for a command header
            self._request_started(c)
            cmd = proto.WifiCommand.decode(bytes([c]) + self._args(proto.WIFI_COMMAND_BYTES - 1))
            self._set_speed(cmd.left, cmd.right)
            self.rgb, self.sound = cmd.rgb, cmd.sound
            if cmd.request & proto.WIFI_REQ_IMAGE:
                self._reply_add(bytes([proto.WIFI_REPLY_IMAGE])
                                + bytes([0x84, 0x10]) * (proto.WIFI_IMAGE_BYTES // 2))
            if cmd.request & proto.WIFI_REQ_SENSORS:
                s = self._sensors()
                self._reply_add(bytes([proto.WIFI_REPLY_SENSORS]) + s.encode_wifi())
            self._request_done()

