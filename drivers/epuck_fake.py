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

Firmware sources the behaviour is taken from (facts, not code), cited where used:
e-puck1 ``program/DemoGCtronic-complete/Asercom.c`` ``run_asercom`` (gctronic/e-puck-library, run
at selector 3 by ``main_c.c``), its ``library/motor_led/advance_one_timer/e_motors.c`` and
``e_led.c``; e-puck2 ``src/epuck1x/Asercom2.c`` ``run_asercom2``, ``src/epuck1x/motor_led/
advance_one_timer/e_motors.c`` and ``src/motors.c`` (e-puck2/e-puck2_main-processor); the e-puck2
radio's ``Projects/ESP32_E-Puck_2/main/socket_e-puck2.c`` ``socket_task`` and ``uart_e-puck2.c``
``advsercom_task``/``uart_get_data_ptr`` (GCtronic's ESP32 firmware, 2019-02-15, as kept in the
history of eshjordan/esp-idf).

WiFi (``socket_task``): nothing is sent until the first valid 21-byte command (0x80 header); from
then on the radio runs its loop every ``wifi_loop_s`` (``vTaskDelay(10)`` at
``CONFIG_FREERTOS_HZ=1000``: 10 ms) and, one loop state per tick, sends what the *last* command's
request byte asks for — 0x01 + image, 0x02 + 104 sensor bytes, or a lone 0x03 for request 0 —
again and again until the next command. ``wifi_stream=False`` (a fake's switch) sends one answer
per command instead. Sensor bytes come from the radio's UART exchange with the main processor
(``F8`` then ``F7`` + the command's bytes 2–20, ``uart_e-puck2.c``): a packet carries the sample
taken at the *previous* exchange, and a command reaches the wheels only at the next exchange — so
the first sensor packet after a command predates it.

Choices where the sources leave it open (documented, not guessed silently): sensor values are
constant and configurable (no obstacles in the plant); ``K`` replies without its 0.5 s pause; the
I2C bus has no devices (``Y`` reads 0, ``Z`` lists nothing); the image is a flat colour; speed
quantisation by the motor timers (``10000/speed`` agenda cycles on the e-puck1) is not modelled.
"""

from __future__ import annotations

import collections
import contextlib
import fcntl
import os
import re
import selectors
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


def _ready(fd: int, events: int, timeout_s: float, wake: int | None = None) -> bool:
    """Wait until ``fd`` is ready for ``events``: poll(2) through ``selectors`` (never select(),
    which fails for descriptors ≥ 1024: "filedescriptor out of range in select()"). A readable
    ``wake`` descriptor (the fake's stop) ends the wait early: False."""
    with selectors.PollSelector() as sel:
        sel.register(fd, events)
        if wake is not None:
            sel.register(wake, selectors.EVENT_READ)
        return any(key.fd == fd for key, _ in sel.select(timeout_s))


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
                 battery_raw: int = 3600, wifi_stream: bool = True, wifi_loop_s: float = 0.010,
                 name: str = "") -> None:
        if model not in proto.MODELS:
            raise ValueError(f"fake e-puck model {model!r}: use one of {', '.join(proto.MODELS)}")
        if transport not in ("pty", "tcp"):
            raise ValueError(f"fake e-puck transport {transport!r}: use pty or tcp")
        if time_mode not in ("lockstep", "wall"):
            raise ValueError(f"fake e-puck time mode {time_mode!r}: use lockstep or wall")
        if wifi and (model != "epuck2" or transport != "tcp"):
            raise ValueError("the WiFi protocol is e-puck2 over TCP")
        if not wifi_loop_s > 0:
            raise ValueError(f"fake e-puck wifi_loop_s={wifi_loop_s!r}: must be > 0 s")
        self.model, self.transport, self.wifi = model, transport, wifi
        self.name = name or f"fake-{model}"
        self.plant = plant if plant is not None else DiffDrive(geometry_for_model(model))
        self.time_mode = time_mode
        self.baud_emulation = baud_emulation
        self.stall_s, self.outage_s = stall_s, outage_s
        self._faults = parse_faults(faults)
        self._tcp_port = tcp_port
        #: WiFi: stream the last command's answer every radio loop (as the ESP32 does), or not
        self.wifi_stream = wifi_stream
        #: WiFi: one pass of the radio's ``socket_task`` loop [s] (``vTaskDelay(10)``, 1 kHz tick)
        self.wifi_loop_s = wifi_loop_s
        # robot state (the firmware's statics)
        # selector 3: Asercom on e-puck1 (main_c.c runs run_asercom there), Bluetooth on e-puck2
        self.selector = selector if selector is not None else 3
        self.hw_version = hw_version if hw_version is not None else (
            0xFFFF if model == "epuck2" else 0x1300)
        self.battery_raw = battery_raw
        self.proximity = [12, 9, 7, 5, 6, 8, 10, 11]
        self.ambient = [3900] * 8
        self.acc_raw = (2048, 2048, 2860) if model == "epuck1" else (0, 0, 2048)
        # ground sensors 0-2 and cliff sensors 3-4: ASCII M prints 5 on both models (CLIFF_SENSORS
        # defined in Asercom.c and Asercom2.c); binary M sends 5 (e-puck1) or 4 (e-puck2)
        self.floor = [820, 830, 815, 0, 0]
        self.temperature_c = 25
        self.gyro_raw = (0, 0, 0)
        self.mics = [5, 6, 4, 7]
        self.tof_mm = 2000
        self.leds = [0] * 8
        self.body_led = self.front_led = 0
        self.rgb = bytes(12)
        self.sound = 0
        self.cam_mode, self.cam_width, self.cam_height, self.cam_zoom = 1, 40, 40, 8
        # the firmware's statics: speedl/speedr are what E answers (S leaves them alone);
        # positionl/r, LED_nbr/LED_action, sound, mod/reg keep their value when sscanf stops early
        self.speed_command = (0, 0)
        self.motor_steps_s = (0, 0)          # what the motors run (after the cast and clamp)
        self._position = (0, 0)
        self._led_nbr = self._led_action = 0
        self._i2c_mod = self._i2c_reg = 0
        self.speed_log: collections.deque[tuple[int, int]] = collections.deque(maxlen=10000)
        self.transcript: collections.deque[tuple[str, bytes]] = collections.deque(maxlen=4000)
        self.requests = 0
        self.reboots = 0
        self._offset = [0, 0]
        # transport state
        self._lock = threading.RLock()
        self._stopping = threading.Event()
        self._wake: int | None = None  # eventfd written by stop(): ends the thread's poll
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
        # WiFi radio state (socket_task / advsercom_task)
        self._wifi_state = 2
        self._wifi_valid = False
        self._wifi_last = bytes(proto.WIFI_COMMAND_BYTES)
        self._uart_tx = bytes(proto.ACTUATOR_BYTES)   # uart_tx_buff[2..20]: actuators sent on
        self._uart_filled: bytes | None = None        # the sample the next get returns
        self.wifi_packets = 0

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
        self._wake = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """Ask the serving thread to end (``stop`` waits for it); lets many fakes stop at once."""
        self._stopping.set()
        if self._wake is not None:
            with contextlib.suppress(OSError):
                os.eventfd_write(self._wake, 1)  # wakes the thread's poll at once

    def stop(self) -> None:
        self.request_stop()
        if self._thread is not None:
            # the wake descriptor ends the thread's wait; it is a daemon, so exit is never held
            self._thread.join(timeout=2.0)
        if self._wake is not None:
            with contextlib.suppress(OSError):
                os.close(self._wake)
            self._wake = None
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

    def _motor(self, left: int, right: int, *, log: bool = True) -> None:
        """``e_set_speed_left/right``: the wheels run the value cast and clamped.

        e-puck2: ``(int16_t)motor_speed`` (``src/epuck1x/.../e_motors.c`` ``e_set_speed_left``),
        then ±1100 (``src/motors.c`` ``motor_set_speed``); e-puck1: its ``int`` is 16-bit
        already, ±1000 (``e_motors.c`` ``e_set_speed_left``).
        """
        cl = proto.firmware_clamp(proto.wrap_int(left, 16), self.model)
        cr = proto.firmware_clamp(proto.wrap_int(right, 16), self.model)
        self._advance()
        with self._lock:
            self.plant.set_wheel_speeds(cl * proto.RAD_PER_STEP, cr * proto.RAD_PER_STEP)
        if log or (cl, cr) != self.motor_steps_s:
            self.speed_log.append((cl, cr))
        self.motor_steps_s = (cl, cr)

    def _set_speed(self, left: int, right: int) -> None:
        """``speedl = …; speedr = …; e_set_speed_left(speedl); …`` (D, binary D, F7)."""
        self.speed_command = (left, right)
        self._motor(left, right)

    @property
    def applied_steps_s(self) -> tuple[int, int]:
        """Wheel speeds the motors run [steps/s] (not what ``E`` reports: see ``S``)."""
        return self.motor_steps_s

    def _reboot(self) -> None:
        """``RESET()``: every static back to zero, camera to its 40×40 RGB default."""
        self.reboots += 1
        self._set_speed(0, 0)
        self._set_counters(0, 0)
        self._position = (0, 0)
        self._led_nbr = self._led_action = 0
        self._i2c_mod = self._i2c_reg = 0
        self.leds = [0] * 8
        self.body_led = self.front_led = 0
        self.sound = 0
        self.cam_mode, self.cam_width, self.cam_height, self.cam_zoom = 1, 40, 40, 8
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

    def _fill(self, timeout_s: float = 0.02) -> None:
        if self._stopping.is_set():
            raise _StoppedError
        self._advance()
        if not self._ensure_link():
            return
        fd = self._fileno()
        if not _ready(fd, selectors.EVENT_READ, timeout_s, self._wake):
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
                    w = _ready(self._master, selectors.EVENT_WRITE, 0.05)
                    n = os.write(self._master, chunk) if w else 0
                elif self._client is not None:
                    w = _ready(self._client.fileno(), selectors.EVENT_WRITE, 0.05)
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

    def _send_now(self, data: bytes) -> None:
        """Bytes the firmware sends at once, before the request's concatenated answer."""
        self.transcript.append(("TX", bytes(data)))
        self._write(data)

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

    def _word(self) -> int:
        """``(unsigned char) c1 + ((unsigned int) c2 << 8)`` stored in an ``int``: a signed 16-bit
        value on the e-puck1, the unsigned 0..65535 one on the e-puck2 (32-bit int)."""
        lo, hi = self._args(2)
        return self._int(lo | hi << 8)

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
            gyro_raw=self.gyro_raw, temperature_c=self.temperature_c,
            proximity=list(self.proximity), ambient=list(self.ambient),
            tof_mm=self.tof_mm, mics=list(self.mics), steps_left=left, steps_right=right,
            battery_raw=self.battery_raw, sd_state=0, selector=self.selector,
            ground_proximity=self.floor[:3], ground_ambient=[0, 0, 0])

    def _actuators(self, data: bytes) -> None:
        """Asercom2.c case 0x9 (0xF7): the 19 actuator bytes."""
        # speedl = (unsigned char) rx_buff[1] + ((unsigned int) rx_buff[2] << 8): unsigned
        left, right = struct.unpack("<HH", data[1:5])
        if data[0] & 0x04:
            self._set_counters(left, right)                # e_set_steps_left(speedl)
        else:
            self._set_speed(left, right)
        self._actuators_leds(data)

    def _binary_one(self, cmd: int) -> None:
        """One binary command: Asercom.c / Asercom2.c, the ``if (c < 0)`` switch on ``-c``."""
        e2 = self.model == "epuck2"
        add = self._reply_add
        if cmd == proto.CMD_SET_SPEED:
            left = self._word()
            right = self._word()
            self._set_speed(left, right)
        elif cmd == proto.CMD_SET_STEPS:
            left = self._word()
            right = self._word()
            self._position = (left, right)
            self._set_counters(left, right)
        elif cmd == proto.CMD_GET_STEPS:
            left, right = self.counters()
            add(proto.int16_le(left) + proto.int16_le(right))
        elif cmd == proto.CMD_GET_SPEED:                   # speedl & 0xff, speedl >> 8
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
            if led == 8:
                self.body_led = self._toggle_or(self.body_led, state)
            elif led == 9:
                self.front_led = self._toggle_or(self.front_led, state)
            else:
                self._set_led(led, state)
        elif cmd == proto.CMD_IMAGE:
            add(bytes([self.cam_mode & 0xFF, self.cam_width & 0xFF, self.cam_height & 0xFF])
                + self._image())
        elif cmd == proto.CMD_FLOOR:                       # e-puck1 3 ground + 2 cliff; e-puck2 4
            add(struct.pack(f"<{4 if e2 else 5}H", *self.floor[:4 if e2 else 5]))
        elif cmd == proto.CMD_MICS:
            add(struct.pack("<3H", *self.mics[:3]))
        elif cmd == proto.CMD_GYRO:                        # 'g': 3 × int16 (zeros off a 1.3)
            add(struct.pack("<3h", *self.gyro_raw))
        elif cmd == proto.CMD_TEMPERATURE:
            # Asercom.c: getTemperature() on a 1.3; Asercom2.c sends 0 unless a gumstix is on
            add(b"\0" if e2 else bytes([self.temperature_c & 0xFF]))
        elif cmd == proto.CMD_I2C_WRITE:                   # 'W' mod, reg, val: no reply
            self._args(3)
        elif cmd == proto.CMD_RGB_PANEL:                   # 'w': 24 + 3 + 8 register bytes
            self._args(proto.RGB_PANEL_BYTES)
        elif cmd == proto.CMD_MIC_BUFFER:
            if not e2:   # Asercom.c 'U': 600 sound bytes at once, then e_last_mic_scan_id
                self._send_now(bytes(600))
                add(b"\0")
            # Asercom2.c: the case is commented out (nothing read, nothing sent)
        elif e2 and cmd == proto.CMD_I2C_READ:             # 'Y' mod, reg → 1 byte
            self._args(2)
            add(b"\0")
        elif e2 and cmd == proto.CMD_ACTUATORS:
            self._actuators(self._args(proto.ACTUATOR_BYTES))
        elif e2 and cmd == proto.CMD_SENSORS:
            add(self._sensors().encode_packet())
        elif e2 and cmd == proto.CMD_RGB:                  # 0xF6: 12 RGB bytes
            self.rgb = self._args(12)
        elif e2 and cmd == proto.CMD_BUTTON:               # 0xF5 → 1
            add(b"\0")
        elif e2 and cmd == proto.CMD_MICS4:                # 0xF4 → 4 × uint16
            add(struct.pack("<4H", *self.mics))
        elif e2 and cmd == proto.CMD_TOF:                  # 0xF3 → mm
            add(struct.pack("<H", self.tof_mm))
        elif e2 and cmd == proto.CMD_SD_STATE:             # 0xF2 → 1
            add(b"\0")
        elif e2 and cmd in (proto.CMD_MAGNETOMETER, proto.CMD_PROXIMITY_STATE, proto.CMD_TOF_STATE):
            self._args(1)                                  # 0xF1/0xF0/0xEF: 1 byte → 0 success
            add(b"\0")
        # anything else: silently ignored, as the firmware does ("default: silently ignored")

    def _image(self) -> bytes:
        n = max(0, self.cam_width * self.cam_height * (2 if self.cam_mode else 1))
        return bytes([0x84, 0x10]) * (n // 2) if self.cam_mode else bytes([0x80]) * n

    @staticmethod
    def _toggle_or(current: int, value: int) -> int:
        """``e_set_body_led``/``set_led``: a value > 1 toggles, else sets."""
        return current ^ 1 if value > 1 else (1 if value else 0)

    def _set_led(self, led: int, value: int) -> None:
        """``e_set_led(unsigned led_number, unsigned value)``: 0–7 one LED; anything else all.

        e-puck1 (``e_led.c``): ``LED0 = … = LED7 = value`` into 1-bit port fields (no toggle);
        e-puck2 (``src/epuck1x/.../e_led.c``): ``e_set_led(i, value)`` for each of the eight.
        """
        led &= 0xFFFF if self.model == "epuck1" else 0xFFFFFFFF
        value &= 0xFFFF if self.model == "epuck1" else 0xFFFFFFFF
        if led < 8:
            self.leds[led] = self._toggle_or(self.leds[led], value)
        elif self.model == "epuck1":
            self.leds = [value & 1] * 8
        else:
            self.leds = [self._toggle_or(v, value) for v in self.leds]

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

    def _scan(self, text: str, letter: str, old: tuple[int, ...]) -> tuple[int, ...]:
        """``sscanf(buffer, "X,%d,%d", &a, &b)`` into statics: unmatched ones keep their value."""
        got = [self._int(v) for v in _scan_ints(text, letter, len(old))]
        return tuple(got) + tuple(old[len(got):])

    def _ascii_command(self, text: str) -> None:
        """One ASCII line: Asercom.c / Asercom2.c, the ``else if (c > 0)`` switch on buffer[0]."""
        add = self._reply_add
        e2 = self.model == "epuck2"
        letter = text[0]
        if letter == "A":
            add(b"a,%d,%d,%d\r\n" % self.acc_raw)
        elif letter == "b":
            add(b"b,%d (%d%%)\r\n" % (self.battery_raw, self._battery_pct()))
        elif letter == "B":                                # sscanf(buffer, "B,%d\r", &LED_action)
            (self._led_action,) = self._scan(text, "B", (self._led_action,))
            self.body_led = self._toggle_or(self.body_led, self._led_action)
            add(b"b\r\n")
        elif letter == "C":
            add(b"c,%d\r\n" % self.selector)
        elif letter == "D":
            left, right = self._scan(text, "D", self.speed_command)
            self._set_speed(left, right)
            add(b"d\r\n")
        elif letter == "E":                                # sprintf("e,%d,%d", speedl, speedr)
            add(b"e,%d,%d\r\n" % self.speed_command)
        elif letter == "F":
            (self._led_action,) = self._scan(text, "F", (self._led_action,))
            self.front_led = self._toggle_or(self.front_led, self._led_action)
            add(b"f\r\n")
        elif letter == "G":
            add(b"g IR check : 0x0, address : 0x0, data : 0x0\r\n")
        elif letter == "g":
            add(b"g,%d,%d,%d\r\n" % self.gyro_raw)
        elif letter == "H":
            add(HELP_TEXT)
        elif letter == "I":
            add(b"i,%d,%d,%d,%d,%d\r\n" % (self.cam_mode, self.cam_width, self.cam_height,
                                           self.cam_zoom, self._cam_size()))
        elif letter == "J":
            cam = self._scan(text, "J", (self.cam_mode, self.cam_width, self.cam_height,
                                         self.cam_zoom))
            self.cam_mode, self.cam_width, self.cam_height, self.cam_zoom = cam
            # "if desired settings too demanding set to a reasonable default"
            if self._cam_size() > proto.IMAGE_MAX_BYTES[self.model]:
                self.cam_mode, self.cam_width, self.cam_height = 1, 40, 40
            add(b"j\r\n")
        elif letter == "K":
            add(b"k, Starting calibration - Remove any object in sensors range\r\n"
                b"k, Calibration finished\r\n")
        elif letter == "L":                                # e_set_led(LED_nbr, LED_action)
            self._led_nbr, self._led_action = self._scan(text, "L",
                                                         (self._led_nbr, self._led_action))
            self._set_led(self._led_nbr, self._led_action)
            add(b"l\r\n")
        elif letter == "M":                                # CLIFF_SENSORS: 5 values on both
            add(b"m," + b",".join(b"%d" % f for f in self.floor) + b"\r\n")
        elif letter == "N":
            add(b"n,%d,%d,%d,%d,%d,%d,%d,%d\r\n" % tuple(self.proximity))
        elif letter == "O":
            add(b"o,%d,%d,%d,%d,%d,%d,%d,%d\r\n" % tuple(self.ambient))
        elif letter == "P":                                # positionl/r keep their old value
            left, right = self._scan(text, "P", self._position)
            self._position = (left, right)
            self._set_counters(left, right)
            add(b"p\r\n")
        elif letter == "Q":
            add(b"q,%d,%d\r\n" % self.counters())
        elif letter == "R":
            if not e2:  # e-puck1 answers and reboots (banner again); Asercom2.c: commented out
                add(b"r\r\n")
                self._reboot_pending = True
        elif letter == "S":
            # e_set_speed_left(0); e_set_speed_right(0); e_set_led(8, 0): the wheels stop and
            # the ring LEDs go off, but speedl/speedr are not touched, so E repeats the last D
            self._motor(0, 0)
            self._set_led(8, 0)
            add(b"s\r\n")
        elif letter == "T":
            (self.sound,) = self._scan(text, "T", (self.sound,))
            add(b"t\r\n")
        elif letter == "U":
            add(b"u,%d,%d,%d\r\n" % tuple(self.mics[:3]))
        elif letter == "V":
            add(proto.VERSION_LINE[self.model] + b"HW version: %X\r\n" % self.hw_version)
        elif letter == "W":
            add(b"w\r\n")
        elif letter == "Y":
            self._i2c_mod, self._i2c_reg = self._scan(text, "Y", (self._i2c_mod, self._i2c_reg))
            add(b"y,%d,%d\r\ny,0\r\n" % (self._i2c_mod, self._i2c_reg))
        elif letter == "Z":
            pass  # I2C scan: no device answers on the fake's bus
        else:
            add(proto.NOT_FOUND)

    def _cam_size(self) -> int:
        """``cam_size``: w·h for GREY_SCALE_MODE (0), w·h·2 otherwise."""
        return self.cam_width * self.cam_height * (2 if self.cam_mode else 1)

    def _battery_pct(self) -> int:
        # linear between 3.3 V and 4.2 V equivalents of the raw ADC value (a fake's choice)
        return int(max(0, min(100, (self.battery_raw - 3000) * 100 / 1100)))

    # ---- e-puck2 radio: socket_task (WiFi) and advsercom_task (UART to the main processor) ----
    def _uart_get(self) -> bytes:
        """``uart_get_data_ptr``: hand over the sample of the last UART exchange and start the
        next one, which reads the sensors (``F8``) and then sets the actuators (``F7`` + the last
        command's bytes 2–20).

        ``uart_e-puck2.c``: 103 bytes from the F407; byte [102] (spare) moves to [103] and the
        ESP32's own button state goes to [102].
        """
        out = self._uart_filled
        self._uart_filled = self._sensors().encode_wifi()
        if out is None:
            out = self._uart_filled
        act = self._uart_tx
        left, right = struct.unpack("<HH", act[1:5])
        if act[0] & 0x04:
            self._set_counters(left, right)
        else:
            self.speed_command = (left, right)
            self._motor(left, right, log=False)
        self._actuators_leds(act)
        return out

    def _actuators_leds(self, act: bytes) -> None:
        """Actuator bytes 5–18: LED1/3/5/7 (ring LEDs 0, 2, 4, 6), body, front; RGB; sound."""
        bits = act[5]
        for k, led in enumerate((0, 2, 4, 6)):
            self.leds[led] = (bits >> k) & 1
        self.body_led, self.front_led = (bits >> 4) & 1, (bits >> 5) & 1
        self.rgb, self.sound = bytes(act[6:18]), act[18]

    def _wifi_take(self, n: int) -> bytes:
        """``recv``: up to ``n`` bytes already received (``MSG_DONTWAIT``)."""
        out = bytearray()
        while self._rx and len(out) < n:
            b = self._rx.popleft()[0]
            if self._drop_next:
                self._drop_next = False
                continue
            out.append(b)
        return bytes(out)

    def _wifi_send(self, data: bytes) -> None:
        if self._stall_next:
            self._stall_next = False
            self._stopping.wait(self.stall_s)
        self.transcript.append(("TX", bytes(data)))
        self.wifi_packets += 1
        self._write(data)

    def _wifi_loop(self) -> None:
        """``socket_task``: one state per pass, then ``vTaskDelay(10)`` (``wifi_loop_s``)."""
        n = proto.WIFI_COMMAND_BYTES
        while True:
            if self._stopping.wait(self.wifi_loop_s):
                raise _StoppedError
            state = self._wifi_state
            if self._client is None or state == 2:         # case 2: wait for a connection
                self._fill(0.0)
                if self._client is not None:
                    self._wifi_state, self._wifi_valid = 3, False
                    self._wifi_last = bytes(n)             # memset(actuators_buff_last, 0, …)
                continue
            if state == 3:                                 # case 3: receive commands
                self._fill(0.0)
                if self._client is None:                   # the peer went away
                    self._wifi_state = 2
                    continue
                if len(self._rx) >= 5 * n:                 # keep only the newest command
                    whole = len(self._rx) // n
                    self._wifi_take(n * (whole - 1 if whole * n == len(self._rx) else whole))
                cmd = self._wifi_take(n)
                if cmd:
                    self._request_started(cmd[0])
                    if self._client is None:               # a close fault
                        self._wifi_state = 2
                        continue
                    if len(cmd) == n and cmd[0] == proto.WIFI_HEADER:
                        self._wifi_valid = True
                    else:                                  # MSG_WAITALL for the rest
                        cmd += bytes(self._getc() for _ in range(n - len(cmd)))
                    self._rx_log = bytearray(cmd)
                    self.transcript.append(("RX", cmd))
                    self._wifi_last = cmd
                elif not self.wifi_stream:
                    continue                               # (switch) one answer per command
                if not self._wifi_valid:
                    continue                               # nothing before a first valid one
                if cmd or self.wifi_stream:
                    self._uart_tx = self._wifi_last[2:]    # uart_set_actuators_state
                    req = self._wifi_last[1]
                    self._wifi_state = (6 if req == 0 else 4 if req & proto.WIFI_REQ_IMAGE
                                        else 5 if req & proto.WIFI_REQ_SENSORS else 3)
            elif state == 4:                               # case 4: the image
                self._wifi_send(bytes([proto.WIFI_REPLY_IMAGE])
                                + bytes([0x84, 0x10]) * (proto.WIFI_IMAGE_BYTES // 2))
                if self._wifi_last[1] & proto.WIFI_REQ_SENSORS:
                    self._wifi_state = 5
                else:
                    self._uart_get()
                    self._wifi_state = 3
            elif state == 5:                               # case 5: the sensors
                self._wifi_send(bytes([proto.WIFI_REPLY_SENSORS]) + self._uart_get())
                self._wifi_state = 3
            elif state == 6:                               # case 6: empty packet, id only
                self._wifi_send(bytes([proto.WIFI_REPLY_EMPTY]))
                self._uart_get()
                self._wifi_state = 3
