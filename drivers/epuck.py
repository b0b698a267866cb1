"""e-puck driver on a pyserial stream: Bluetooth rfcomm, USB serial, TCP bridge, pty, e-puck2 WiFi.

Device strings (query keys after ``?``):
  epuck:///dev/rfcomm0            serial device (rfcomm, USB CDC, pty)
  epuck+tcp://HOST:PORT           a TCP serial bridge (``?protocol=wifi``: e-puck2 WiFi, port 1000)
  epuck+wifi://HOST[:PORT]        e-puck2 WiFi (port 1000 by default)
  epuck+fake://                   a ``FakeEPuck`` on a pty backed by the ``plant=`` of the context;
                                  ``model=epuck1|epuck2``, ``protocol=``, ``baud_emulation=1``,
                                  ``faults=drop@3,close@9``, ``stall_s``, ``outage_s``,
                                  ``transport=pty|tcp``, ``time=lockstep|wall``
Common keys: ``model`` (default: detected from ``V``), ``protocol=ascii|binary|packet|wifi``
(default binary on e-puck1, packet on e-puck2), ``timeout_s`` (read timeout, 0.25),
``connect_timeout_s`` (1.0), ``reconnect_timeout_s`` (5.0), ``sensors=prox,battery`` (also read
on ascii/binary), ``wheel_radius_m``, ``half_axle_m``.

Link management follows what GCtronic's hosts do: ``V`` + drain on connect, input flushed before
every request, read timeouts, resync (a run of 0x00 and ``\\r``, drain, ``V``) after a timeout or a
reply that does not fit, reconnect with back-off after a lost link (a stop is the first command
on the new link), and a stop on every exit path (``close()``, errors, interpreter exit).
Every speed command gets a reply (binary ``D`` + ``E`` echo, ASCII ``d``, the e-puck2 sensor
packet), so when ``set_wheel_speeds_rad_s`` returns the robot has the speed.

WiFi: the radio streams the last command's answer every loop and a sensor packet carries the
sample of the previous UART exchange (``socket_e-puck2.c`` ``socket_task``,
``uart_e-puck2.c`` ``uart_get_data_ptr``), so a packet read after a command may predate it. The
driver keeps the stream framed (headers 0x01/0x02/0x03, never a raw flush) and matches by
sequence: it sends the command with request 0 and waits for a 0x03 header — proof the robot has
it and has run an exchange with it — then asks for sensors and takes the first 0x02 packet after
that (sampled at or after that exchange). Packets before the marker are counted as
``stale_packets`` and dropped. This works with streaming on or off and with any network delay.

Reads and writes wait in poll(2) (``selectors``), not pyserial's select(): descriptors ≥ 1024
work.
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import fcntl
import math
import os
import selectors
import socket
import struct
import termios
import time
import weakref
from collections import deque
from collections.abc import Callable
from typing import Any, TypeVar

import serial
from serial.urlhandler import protocol_socket

from drivers import epuck_protocol as proto
from drivers.base import DeviceURL, DiffDriveRobot
from drivers.epuck_fake import FakeEPuck
from drivers.errors import DeviceError, DeviceOpenError, DeviceOperationError, SafetyStop
from sim_backends.diffdrive import EPUCK_GEOMETRY, MODELS, DiffDrive, geometry_for_model

T = TypeVar("T")
PROTOCOLS = ("ascii", "binary", "packet", "wifi")
WIFI_PORT = 1000
#: Consecutive failed exchanges after which the link counts as lost (GCtronic's drivers: 3).
MAX_CONSECUTIVE_FAILURES = 3
RESYNC = b"\x00" * 32 + b"\r"

_OPEN_ROBOTS: weakref.WeakSet[EPuckRobot] = weakref.WeakSet()


@atexit.register
def _stop_all_at_exit() -> None:
    for robot in list(_OPEN_ROBOTS):
        with contextlib.suppress(Exception):
            robot.close()


class _TimeoutError(Exception):
    """The reply did not arrive in time (``partial`` holds what did)."""

    def __init__(self, partial: bytes):
        self.partial = partial
        super().__init__(f"timeout after {len(partial)} bytes")


class _DesyncError(Exception):
    """A reply arrived but does not fit the request."""


class _LinkLostError(Exception):
    """The transport is gone (closed, unplugged, 0-byte read)."""


def _wait_fd(fd: int, events: int, timeout_s: float | None) -> bool:
    """Wait in poll(2) until ``fd`` is ready (select() fails for descriptors ≥ 1024)."""
    with selectors.PollSelector() as sel:
        sel.register(fd, events)
        return bool(sel.select(timeout_s))


def _deadline(timeout_s: float | None) -> float | None:
    return None if timeout_s is None else time.monotonic() + timeout_s


def _left(deadline: float | None) -> float | None:
    return None if deadline is None else max(0.0, deadline - time.monotonic())


class _PollSerial(serial.Serial):
    """pyserial's POSIX port whose ``read``/``write`` wait in poll(2), not select()."""

    def _fd(self) -> int:
        fd = self.fd
        if fd is None:
            raise serial.PortNotOpenError()
        return int(fd)

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise serial.PortNotOpenError()
        fd = self._fd()
        out = bytearray()
        deadline = _deadline(self.timeout)
        while len(out) < size:
            left = _left(deadline)
            if not _wait_fd(fd, selectors.EVENT_READ, left):
                break
            try:
                chunk = os.read(fd, size - len(out))
            except BlockingIOError:
                continue
            except OSError as exc:
                raise serial.SerialException(f"read failed: {exc}") from None
            if not chunk:
                raise serial.SerialException("device reports readiness to read but returned no "
                                             "data (device disconnected?)")
            out += chunk
            if left == 0.0:
                break
        return bytes(out)

    def write(self, data: Any) -> int:
        if not self.is_open:
            raise serial.PortNotOpenError()
        fd = self._fd()
        view = memoryview(bytes(data))
        deadline = _deadline(self.write_timeout)
        while view:
            if not _wait_fd(fd, selectors.EVENT_WRITE, _left(deadline)):
                raise serial.SerialTimeoutException("write timeout")
            try:
                n = os.write(fd, view)
            except BlockingIOError:
                continue
            except OSError as exc:
                raise serial.SerialException(f"write failed: {exc}") from None
            view = view[n:]
        return len(data)


class _PollSocket(protocol_socket.Serial):
    """pyserial's ``socket://`` port waiting in poll(2); ``in_waiting`` is the real byte count."""

    @property
    def _sock(self) -> socket.socket:
        return self._socket  # type: ignore[attr-defined,no-any-return]

    @property
    def in_waiting(self) -> int:
        if not self.is_open:
            raise serial.PortNotOpenError()
        buf = fcntl.ioctl(self._sock.fileno(), termios.FIONREAD, b"\0\0\0\0")
        return int(struct.unpack("i", buf)[0])

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise serial.PortNotOpenError()
        out = bytearray()
        deadline = _deadline(self.timeout)
        while len(out) < size:
            left = _left(deadline)
            if not _wait_fd(self._sock.fileno(), selectors.EVENT_READ, left):
                break
            try:
                chunk = self._sock.recv(size - len(out))
            except BlockingIOError:
                continue
            except OSError as exc:
                raise serial.SerialException(f"read failed: {exc}") from None
            if not chunk:
                raise serial.SerialException("socket disconnected")
            out += chunk
            if left == 0.0:
                break
        return bytes(out)

    def write(self, data: Any) -> int:
        if not self.is_open:
            raise serial.PortNotOpenError()
        view = memoryview(bytes(data))
        deadline = _deadline(self.write_timeout)
        while view:
            if not _wait_fd(self._sock.fileno(), selectors.EVENT_WRITE, _left(deadline)):
                raise serial.SerialTimeoutException("write timeout")
            try:
                n = self._sock.send(view)
            except BlockingIOError:
                continue
            except OSError as exc:
                raise serial.SerialException(f"write failed: {exc}") from None
            view = view[n:]
        return len(data)

    def reset_input_buffer(self) -> None:
        if not self.is_open:
            raise serial.PortNotOpenError()
        while _wait_fd(self._sock.fileno(), selectors.EVENT_READ, 0.0):
            try:
                if not self._sock.recv(4096):
                    break
            except BlockingIOError:
                break
            except OSError as exc:
                raise serial.SerialException(f"read failed: {exc}") from None


def _open_error(device: str, exc: BaseException) -> DeviceOpenError:
    """A one-line, actionable message for a failed open."""
    text = str(exc)
    code = getattr(exc, "errno", None)
    if code == errno.ENOENT or "No such file" in text:
        return DeviceOpenError(device, "no such device (is the rfcomm port bound? "
                                   "`rfcomm bind 0 MAC 1`, or channel 2 on an e-puck2)")
    if "exclusively lock" in text or code == errno.EBUSY or "Errno 16" in text:
        return DeviceOpenError(device, "port busy (another program has it open)")
    if code == errno.EACCES or "Permission denied" in text:
        return DeviceOpenError(device, "permission denied (add yourself to the 'dialout' group)")
    if "Connection refused" in text or isinstance(exc, ConnectionRefusedError):
        return DeviceOpenError(device, "connection refused (nothing listens on that port)")
    first = text.splitlines()[0] if text else type(exc).__name__
    return DeviceOpenError(device, f"cannot open: {first}")


def _plausible(s: proto.Sensors) -> bool:
    """The packet has no framing: check fields whose range is known (a shifted packet fails)."""
    floats = (s.acceleration, s.orientation, s.inclination, *s.magnetometer)
    return (all(math.isfinite(f) and abs(f) < 1e5 for f in floats) and s.selector <= 15
            and max(s.proximity) < 8192 and s.battery_raw < 8192 and -40 <= s.temperature_c <= 85)


class EPuckRobot(DiffDriveRobot):
    """An e-puck (1 or 2) commanded by wheel speeds over its serial protocols."""

    def __init__(self, name: str, port_url: str, *, model: str | None = None,
                 protocol: str | None = None, timeout_s: float = 0.25,
                 connect_timeout_s: float = 1.0, reconnect_timeout_s: float = 5.0,
                 sensors: tuple[str, ...] = (), wheel_radius_m: float | None = None,
                 half_axle_m: float | None = None, fake: FakeEPuck | None = None) -> None:
        super().__init__(name)
        if model is not None and model not in proto.MODELS:
            raise ValueError(f"e-puck model {model!r}: use one of {', '.join(proto.MODELS)}")
        if protocol is not None and protocol not in PROTOCOLS:
            raise ValueError(f"e-puck protocol {protocol!r}: use one of {', '.join(PROTOCOLS)}")
        if protocol in ("packet", "wifi") and model == "epuck1":
            raise ValueError(f"protocol={protocol} is e-puck2 only")
        self.port_url = port_url
        self.requested_model = model
        self.model = model or ("epuck2" if protocol in ("packet", "wifi") else "epuck1")
        self.protocol = protocol or ""
        self.timeout_s = timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.reconnect_timeout_s = reconnect_timeout_s
        self.sensors = tuple(sensors)
        geom = fake.plant.geometry if fake is not None else EPUCK_GEOMETRY
        self.wheel_radius_m = wheel_radius_m or geom.wheel_radius_m
        self.half_axle_m = half_axle_m or geom.half_axle_m
        self.fake = fake
        self.version: proto.VersionInfo | None = None
        self._ser: Any = None
        self._speed = (0, 0)
        self._clamping = False
        self._failures = 0
        self._unwrap = (proto.StepUnwrapper(16), proto.StepUnwrapper(16))
        self.last_sensors: proto.Sensors | None = None
        self._wifi_buf = bytearray()         # the WiFi stream, kept framed between exchanges
        self._stats = {"exchanges": 0, "timeouts": 0, "desyncs": 0, "resyncs": 0,
                       "reconnects": 0, "clamps": 0, "bytes_tx": 0, "bytes_rx": 0,
                       "stale_packets": 0}
        self._times_ms: deque[float] = deque(maxlen=100_000)
        self.max_wheel_rad_s = proto.SPEED_LIMIT_STEPS_S[self.model] * proto.RAD_PER_STEP

    # ---- construction from a device string -------------------------------------------------
    @classmethod
    def from_url(cls, url: DeviceURL, *, name: str, **context: Any) -> EPuckRobot:
        q = url.query
        model = q.get("model") or None
        protocol = q.get("protocol") or None
        sensors = tuple(s for s in q.get("sensors", "").split(",") if s)
        for s in sensors:
            if s not in ("prox", "battery"):
                raise ValueError(f"{url.raw}: sensors={s!r}: use prox and/or battery")
        kw: dict[str, Any] = dict(
            timeout_s=url.q_float("timeout_s", 0.25),
            connect_timeout_s=url.q_float("connect_timeout_s", 1.0),
            reconnect_timeout_s=url.q_float("reconnect_timeout_s", 5.0),
            sensors=sensors,
            wheel_radius_m=url.q_float("wheel_radius_m", 0.0) or None,
            half_axle_m=url.q_float("half_axle_m", 0.0) or None)
        if model is not None and model not in proto.MODELS:
            if model in MODELS:
                raise ValueError(f"{url.raw}: model={model!r} is a plant geometry, not an e-puck "
                                 f"firmware; use model=epuck1 or model=epuck2")
            raise ValueError(f"{url.raw}: model={model!r}: use epuck1 or epuck2")
        scheme = url.scheme
        if scheme == "epuck":
            if not url.path:
                raise ValueError(f"{url.raw}: give the serial device, e.g. epuck:///dev/rfcomm0")
            return cls(name, url.path, model=model, protocol=protocol, **kw)
        if scheme in ("epuck+tcp", "epuck+wifi"):
            if scheme == "epuck+wifi":
                protocol = "wifi"
            port = url.port or (WIFI_PORT if protocol == "wifi" else None)
            if not url.host or port is None:
                raise ValueError(f"{url.raw}: give HOST:PORT, e.g. {scheme}://192.168.1.5:1000")
            return cls(name, f"socket://{url.host}:{port}", model=model, protocol=protocol, **kw)
        if scheme == "epuck+fake":
            return cls._fake_from_url(url, name, model, protocol, kw, context)
        raise ValueError(f"{url.raw}: not an e-puck scheme")

    @classmethod
    def _fake_from_url(cls, url: DeviceURL, name: str, model: str | None, protocol: str | None,
                       kw: dict[str, Any], context: dict[str, Any]) -> EPuckRobot:
        q = url.query
        model = model or "epuck1"
        plant = context.get("plant")
        if plant is not None and not isinstance(plant, DiffDrive):
            raise ValueError(f"{url.raw}: a fake e-puck needs a differential-drive plant")
        time_mode = q.get("time") or ("lockstep" if plant is not None else "wall")
        if plant is None:
            plant = DiffDrive(geometry_for_model(model))
        wifi = protocol == "wifi"
        transport = "tcp" if wifi else q.get("transport", "pty")
        fake = FakeEPuck(plant, model=model, transport=transport, wifi=wifi,
                         time_mode=time_mode,
                         wifi_stream=q.get("wifi_stream", "1") not in ("0", "", "false"),
                         wifi_loop_s=url.q_float("wifi_loop_s", 0.010),
                         baud_emulation=q.get("baud_emulation", "0") not in ("0", "", "false"),
                         faults=q.get("faults", ""), stall_s=url.q_float("stall_s", 1.0),
                         outage_s=url.q_float("outage_s", 0.2), name=name or "epuck")
        port_url = ""  # known once the fake is started (in _open)
        return cls(name, port_url, model=model, protocol=protocol, fake=fake, **kw)

    # ---- lifecycle -----------------------------------------------------------------------
    def _open(self) -> None:
        if self.fake is not None:
            self.fake.start()
            self.port_url = (self.fake.device_path if self.fake.transport == "pty"
                             else f"socket://127.0.0.1:{self.fake.port}")
        try:
            self._connect(self.connect_timeout_s)
        except BaseException:
            self._drop_serial()
            if self.fake is not None:
                self.fake.stop()
            raise
        _OPEN_ROBOTS.add(self)

    def _close(self) -> None:
        _OPEN_ROBOTS.discard(self)
        self._drop_serial()
        if self.fake is not None:
            self.fake.stop()

    def _drop_serial(self) -> None:
        if self._ser is not None:
            with contextlib.suppress(Exception):
                self._ser.close()
        self._ser = None

    def _open_serial(self) -> Any:
        """The transport: a poll-waiting serial port or ``socket://`` (DeviceOpenError)."""
        self._wifi_buf.clear()
        kw: dict[str, Any] = dict(baudrate=proto.BAUD, timeout=self.timeout_s,
                                  write_timeout=max(1.0, 4 * self.timeout_s))
        try:
            if self.port_url.startswith("socket://"):
                sock = _PollSocket(None, **kw)
                sock.port = self.port_url
                sock.open()
                return sock
            return _PollSerial(self.port_url, exclusive=True, **kw)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise _open_error(self.port_url, exc) from None

    def _connect(self, budget_s: float) -> None:
        """Open the transport and shake hands (``V`` + drain).

        :raises DeviceOpenError: no port, or no e-puck answers on it.
        """
        self._drop_serial()
        self._ser = self._open_serial()
        if self.protocol == "wifi":
            self._failures = 0
            try:
                self._exchange_speed(*self._speed, reconnect=False)
            except (_LinkLostError, SafetyStop) as exc:
                raise DeviceOpenError(self.port_url, f"no answer to a WiFi command: {exc}") \
                    from None
            return
        info = self._ask_version(budget_s)
        self.version = info
        if self.requested_model is None:
            self.model = info.model
            self.max_wheel_rad_s = proto.SPEED_LIMIT_STEPS_S[self.model] * proto.RAD_PER_STEP
        elif info.model != self.requested_model:
            self.emit("model_mismatch", f"configured {self.requested_model}, the robot answered "
                                        f"Version {info.version}")
        if not self.protocol:
            self.protocol = "packet" if self.model == "epuck2" else "binary"
        if self.protocol == "packet" and self.model != "epuck2":
            raise DeviceOpenError(self.port_url, f"protocol=packet needs an e-puck2 (the robot "
                                             f"answered Version {info.version})")
        bits = 32 if (self.protocol == "ascii" and self.model == "epuck2") else 16
        if self._unwrap[0].bits != bits:
            self._unwrap = (proto.StepUnwrapper(bits), proto.StepUnwrapper(bits))
        self._failures = 0

    def _ask_version(self, budget_s: float) -> proto.VersionInfo:
        """Resync bytes, ``V``, read until ``HW version``; the first answer is often garbled."""
        ser = self._ser
        deadline = time.monotonic() + budget_s
        got = bytearray()
        for attempt in range(2):
            with contextlib.suppress(serial.SerialException, OSError):
                ser.reset_input_buffer()
            try:
                ser.write(RESYNC + b"V\r")
            except (serial.SerialException, OSError) as exc:
                raise _open_error(self.port_url, exc) from None
            got = bytearray()
            while time.monotonic() < deadline:
                try:
                    chunk = ser.read(max(1, ser.in_waiting))
                except (serial.SerialException, OSError) as exc:
                    raise DeviceOpenError(self.port_url, f"link lost during handshake: {exc}") \
                        from None
                got += chunk
                if b"HW version:" in got and got.endswith(b"\r\n"):
                    break
            try:
                info = proto.parse_version(bytes(got))
            except ValueError:
                continue
            # the link is ordered: after a whole first answer only what is already here is
            # stale; after a retry the first V's late answer may still be on the wire
            self._drain_quiet(0.01 if attempt else 0.0)
            return info
        if not got:
            raise DeviceOpenError(self.port_url, "no answer (robot off, wrong selector position, "
                                             "or not an e-puck)")
        printable = sum(32 <= b < 127 or b in (9, 10, 13) for b in got) / len(got)
        if printable < 0.8:
            raise DeviceOpenError(self.port_url, f"garbled answer {bytes(got[:8]).hex(' ')}… "
                                             f"(wrong baud rate? the e-puck talks 115200 8N1)")
        raise DeviceOpenError(self.port_url, f"unexpected answer to V: {bytes(got[:40])!r}")

    def _drain_quiet(self, quiet_s: float = 0.01) -> None:
        """Read and discard until the line has been quiet for ``quiet_s``."""
        ser = self._ser
        old = ser.timeout
        ser.timeout = quiet_s
        try:
            for _ in range(200):
                if not ser.read(4096):
                    break
        finally:
            ser.timeout = old

    # ---- exchanges -----------------------------------------------------------------------
    def _read_exact(self, n: int) -> bytes:
        data = self._ser.read(n)
        if len(data) < n:
            raise _TimeoutError(data)
        return bytes(data)

    def _read_line(self) -> bytes:
        data = self._ser.read_until(b"\r\n")
        if not data.endswith(b"\r\n"):
            raise _TimeoutError(data)
        return bytes(data)

    def _flush_input(self) -> None:
        """Drop what arrived before a request: raw bytes on sercom; whole packets on WiFi."""
        if self.protocol != "wifi":
            self._ser.reset_input_buffer()
            return
        waiting = self._ser.in_waiting
        if waiting:
            chunk = self._ser.read(waiting)
            self._stats["bytes_rx"] += len(chunk)
            self._wifi_buf += chunk
        while self._wifi_buf:
            size = self._wifi_size(self._wifi_buf[0])
            if len(self._wifi_buf) < 1 + size:
                break                                     # a packet still arriving: keep it
            del self._wifi_buf[:1 + size]
            self._stats["stale_packets"] += 1

    @staticmethod
    def _wifi_size(header: int) -> int:
        size = proto.WIFI_REPLY_BYTES.get(header)
        if size is None:
            raise _DesyncError(f"WiFi stream byte 0x{header:02x} where a packet header "
                               f"(0x01, 0x02 or 0x03) belongs")
        return size

    def _wifi_until(self, header: int) -> bytes:
        """Payload of the next WiFi packet with ``header``; earlier packets are stale."""
        buf = self._wifi_buf
        deadline = time.monotonic() + self.timeout_s
        while True:
            if buf:
                size = self._wifi_size(buf[0])
                if len(buf) >= 1 + size:
                    head, payload = buf[0], bytes(buf[1:1 + size])
                    del buf[:1 + size]
                    if head == header:
                        return payload
                    self._stats["stale_packets"] += 1
                    continue
            if time.monotonic() >= deadline:
                raise _TimeoutError(bytes(buf))
            chunk = self._ser.read(max(1, self._ser.in_waiting))
            self._stats["bytes_rx"] += len(chunk)
            buf += chunk

    def _exchange(self, request: bytes, parse: Callable[[], T], what: str, *,
                  reconnect: bool = True) -> T:
        """Flush, send, read and check one reply; resync/retry, reconnect on a lost link."""
        attempts = 0
        while True:
            attempts += 1
            try:
                if self._ser is None:
                    raise _LinkLostError("not connected")
                t0 = time.perf_counter()
                try:
                    self._flush_input()
                    self._ser.write(request)
                    result = parse()
                except (serial.SerialException, OSError) as exc:
                    raise _LinkLostError(str(exc).splitlines()[0] if str(exc) else "lost") \
                        from None
                self._times_ms.append((time.perf_counter() - t0) * 1000.0)
                self._stats["exchanges"] += 1
                self._stats["bytes_tx"] += len(request)
                self._failures = 0
                return result
            except _TimeoutError as exc:
                self._stats["timeouts"] += 1
                self.emit("timeout", f"{what}: no full reply within {self.timeout_s:g} s "
                                     f"({len(exc.partial)} bytes)", request=request.hex())
                failure = "timeout"
            except _DesyncError as exc:
                self._stats["desyncs"] += 1
                self.emit("desync", f"{what}: {exc}", request=request.hex())
                failure = "desync"
            except _LinkLostError as exc:
                if not reconnect:
                    raise
                self._reconnect(f"{what}: {exc}")
                continue
            self._failures += 1
            if attempts > 2 * MAX_CONSECUTIVE_FAILURES:
                raise SafetyStop(self.name, f"e-puck link unusable: {what} keeps failing "
                                            f"({failure})")
            if self._failures >= MAX_CONSECUTIVE_FAILURES:
                if not reconnect:
                    raise _LinkLostError(f"{self._failures} consecutive failures")
                self._reconnect(f"{self._failures} consecutive failed exchanges ({failure})")
                continue
            try:
                self._resync()
            except _LinkLostError as exc:
                if not reconnect:
                    raise
                self._reconnect(f"resync failed: {exc}")

    def _resync(self) -> None:
        """Bring the firmware back to its command loop: 0x00 run + ``\\r``, drain, ``V``."""
        self._stats["resyncs"] += 1
        self.emit("resync", f"resynchronising the link ({self.protocol})")
        ser = self._ser
        if ser is None:
            raise _LinkLostError("not connected")
        try:
            if self.protocol == "wifi":
                # the stream never goes quiet: a new connection restarts it framed (the radio
                # sends nothing until the next valid command; the robot keeps its speeds)
                self._drop_serial()
                self._ser = self._open_serial()
                return
            self._drain_quiet()
            self._ask_version(max(4 * self.timeout_s, 0.5))
        except DeviceError as exc:
            raise _LinkLostError(str(exc)) from None
        except (serial.SerialException, OSError) as exc:
            raise _LinkLostError(str(exc)) from None

    def _reconnect(self, reason: str) -> None:
        """Reopen with back-off until ``reconnect_timeout_s``, then stop first; else SafetyStop."""
        self.emit("link_lost", reason)
        self._drop_serial()
        t0 = time.monotonic()
        delay = 0.02
        last = ""
        while True:
            try:
                self._connect(max(0.2, min(self.connect_timeout_s, 1.0)))
                break
            except DeviceError as exc:
                last = str(exc)
                self._drop_serial()
            if time.monotonic() - t0 + delay > self.reconnect_timeout_s:
                raise SafetyStop(self.name, f"e-puck link lost ({reason}); reconnect failed "
                                            f"for {self.reconnect_timeout_s:g} s: {last}")
            time.sleep(delay)
            delay = min(2 * delay, 1.0)
        self._stats["reconnects"] += 1
        outage = time.monotonic() - t0
        # the robot kept its last speeds during the outage: stop it before anything else
        try:
            self._exchange_speed(0, 0, reconnect=False)
            stopped = "stop commanded"
        except (_LinkLostError, SafetyStop) as exc:
            stopped = f"stop failed: {exc}"
        self.emit("reconnect", f"link back after {outage:.3f} s ({reason}); {stopped}",
                  outage_s=outage)

    # ---- protocol-specific requests ------------------------------------------------------
    def _exchange_speed(self, left: int, right: int, *, reconnect: bool = True) -> None:
        proto_ = self.protocol or "binary"
        if proto_ == "binary":
            req = proto.binary_request((proto.CMD_SET_SPEED, proto.set_speed_args(left, right)),
                                       (proto.CMD_GET_SPEED, b""))

            def parse() -> None:
                echo = proto.decode_int16s(self._read_exact(4))
                self._stats["bytes_rx"] += 4
                if echo != [left, right]:
                    raise _DesyncError(f"speed echo {echo} != sent {[left, right]}")
            self._exchange(req, parse, "set speed", reconnect=reconnect)
        elif proto_ == "ascii":
            def parse_d() -> None:
                line = self._read_line()
                self._stats["bytes_rx"] += len(line)
                if line != b"d\r\n":
                    raise _DesyncError(f"expected b'd\\r\\n', got {line[:24]!r}")
            self._exchange(proto.ascii_command("D", left, right), parse_d, "set speed",
                           reconnect=reconnect)
        else:
            self._packet_exchange(left, right, reconnect=reconnect)
        self._speed = (left, right)

    def _packet_exchange(self, left: int, right: int, *, reconnect: bool = True) -> proto.Sensors:
        if self.protocol == "wifi":
            req = proto.WifiCommand(request=0, left=left, right=right).encode()
            fetch = proto.WifiCommand(request=proto.WIFI_REQ_SENSORS, left=left,
                                      right=right).encode()

            def parse() -> proto.Sensors:
                self._wifi_until(proto.WIFI_REPLY_EMPTY)   # the robot has run the command
                self._ser.write(fetch)
                self._stats["bytes_tx"] += len(fetch)
                sensors = proto.Sensors.decode(self._wifi_until(proto.WIFI_REPLY_SENSORS))
                if not _plausible(sensors):
                    raise _DesyncError("WiFi sensor packet out of frame (implausible fields)")
                return sensors
        else:
            req = proto.packet_request(proto.Actuators(left, right))

            def parse() -> proto.Sensors:
                data = self._read_exact(proto.SENSOR_BYTES)
                self._stats["bytes_rx"] += len(data)
                sensors = proto.Sensors.decode(data)
                if data[102] != 0 or not _plausible(sensors) or self._ser.in_waiting:
                    raise _DesyncError("sensor packet out of frame (implausible fields or "
                                       "extra bytes)")
                return sensors
        sensors = self._exchange(req, parse, "sensor packet", reconnect=reconnect)
        self.last_sensors = sensors
        return sensors

    def _ascii_query(self, letter: str) -> list[int]:
        def parse() -> list[int]:
            line = self._read_line()
            self._stats["bytes_rx"] += len(line)
            try:
                return proto.parse_ascii_reply(line, letter.lower())
            except ValueError as exc:
                raise _DesyncError(str(exc)) from None
        return self._exchange(proto.ascii_command(letter), parse, f"{letter} query")

    # ---- public API ----------------------------------------------------------------------
    def set_wheel_speeds_rad_s(self, left_rad_s: float, right_rad_s: float) -> tuple[float, float]:
        """Command wheel speeds [rad/s]; returns the applied speeds (whole steps/s, clamped).

        :raises SafetyStop: the link stayed unusable or did not come back (the robot was told
            to stop where the link allowed it).
        """
        cmd = proto.speed_command_rad_s(left_rad_s, right_rad_s, self.model)
        if cmd.clamped:
            self._stats["clamps"] += 1
            if not self._clamping:
                self.emit("clamp", f"wheel speeds {cmd.requested_left_steps_s:.0f}, "
                                   f"{cmd.requested_right_steps_s:.0f} steps/s clamped to "
                                   f"{cmd.left_steps_s}, {cmd.right_steps_s} (±"
                                   f"{proto.SPEED_LIMIT_STEPS_S[self.model]} on {self.model})")
        self._clamping = cmd.clamped
        self._guarded(lambda: self._exchange_speed(cmd.left_steps_s, cmd.right_steps_s))
        return cmd.left_rad_s, cmd.right_rad_s

    def set_wheel_speeds_m_s(self, left_m_s: float, right_m_s: float) -> tuple[float, float]:
        """Command wheel rim speeds [m/s]; returns the applied ones [m/s]."""
        r = self.wheel_radius_m
        left, right = self.set_wheel_speeds_rad_s(left_m_s / r, right_m_s / r)
        return left * r, right * r

    def _guarded(self, fn: Callable[[], T]) -> T:
        """Run an exchange; on an unexpected error try to stop the robot, then re-raise."""
        try:
            return fn()
        except SafetyStop:
            raise
        except Exception:
            self._stop_quietly()
            raise

    def stop(self) -> None:
        """Zero speed; never raises (a dead link only records an event)."""
        self._stop_quietly()

    def _stop_quietly(self) -> None:
        if self._ser is None:
            self.emit("stop_failed", "stop not sent: no link")
            return
        try:
            self._exchange_speed(0, 0, reconnect=False)
        except Exception as exc:  # noqa: BLE001 - stopping must not raise
            self.emit("stop_failed", f"stop not confirmed: {exc}")

    def read(self) -> dict[str, float]:
        """Unwrapped step counters, wheel angles [rad] and (when asked) proximity and battery.

        :raises DeviceOperationError: a reply that parses but makes no sense (``Q`` not 2 values).
        :raises SafetyStop: the link stayed unusable or did not come back.
        """
        return self._guarded(self._read)

    def _read(self) -> dict[str, float]:
        out: dict[str, float] = {}
        sensors: proto.Sensors | None = None
        if self.protocol in ("packet", "wifi"):
            sensors = self._packet_exchange(*self._speed)
            raw = (sensors.steps_left, sensors.steps_right)
        elif self.protocol == "ascii":
            q = self._ascii_query("Q")
            if len(q) != 2:
                raise DeviceOperationError(self.port_url, f"Q answered {q}")
            raw = (q[0], q[1])
            if "prox" in self.sensors:
                for i, v in enumerate(self._ascii_query("N")[:8]):
                    out[f"proximity_{i}"] = float(v)
            if "battery" in self.sensors:
                out["battery_raw"] = float(self._ascii_query("b")[0])
        else:
            cmds: list[tuple[int, bytes]] = [(proto.CMD_GET_STEPS, b"")]
            n = 4
            if "prox" in self.sensors:
                cmds.append((proto.CMD_PROXIMITY, b""))
                n += 16
            if "battery" in self.sensors:
                cmds.append((proto.CMD_BATTERY, b""))
                n += 2

            def parse() -> bytes:
                data = self._read_exact(n)
                self._stats["bytes_rx"] += n
                return data
            data = self._exchange(proto.binary_request(*cmds), parse, "read counters")
            vals = proto.decode_int16s(data[:4])
            raw = (vals[0], vals[1])
            pos = 4
            if "prox" in self.sensors:
                for i, v in enumerate(proto.decode_int16s(data[pos:pos + 16])):
                    out[f"proximity_{i}"] = float(v & 0xFFFF)
                pos += 16
            if "battery" in self.sensors:
                out["battery_raw"] = float(int.from_bytes(data[pos:pos + 2], "little"))
        left = self._unwrap[0].update(raw[0])
        right = self._unwrap[1].update(raw[1])
        out.update(steps_left=float(left), steps_right=float(right),
                   wheel_left_rad=left * proto.RAD_PER_STEP,
                   wheel_right_rad=right * proto.RAD_PER_STEP)
        if sensors is not None:
            for i, v in enumerate(sensors.proximity):
                out[f"proximity_{i}"] = float(v)
            out["battery_raw"] = float(sensors.battery_raw)
        return out

    def snapshot(self) -> dict[str, Any]:
        """Model, firmware, selector, battery and proximity (what ``hil probe`` prints).

        :raises SafetyStop: the link stayed unusable or did not come back.
        """
        info: dict[str, Any] = {"model": self.model, "protocol": self.protocol,
                                "version": self.version.version if self.version else "",
                                "hw_version": self.version.hw_version if self.version else ""}
        if self.protocol in ("packet", "wifi"):
            s = self._packet_exchange(*self._speed)
            info.update(selector=s.selector, battery_raw=s.battery_raw, battery_pct=None,
                        proximity=list(s.proximity))
        else:
            info["selector"] = self._ascii_query("C")[0]
            batt = self._ascii_query("b")
            info["battery_raw"] = batt[0] if batt else None
            info["battery_pct"] = batt[1] if len(batt) > 1 else None
            info["proximity"] = self._ascii_query("N")
        return info

    #: injected fault (hil/faults.py) → the fake's own fault (drivers/epuck_fake.py)
    _FAKE_FAULTS = {"link_drop": "close", "dropped_bytes": "drop", "garbage": "garbage",
                    "stall": "stall"}

    def fault_kinds(self) -> tuple[str, ...]:
        return tuple(self._FAKE_FAULTS) if self.fake is not None else ()

    def inject_fault(self, kind: str) -> None:
        if self.fake is None or kind not in self._FAKE_FAULTS:
            super().inject_fault(kind)
            return
        self.fake.inject(self._FAKE_FAULTS[kind])

    def link_stats(self) -> dict[str, float]:
        """exchanges, timeouts, desyncs, resyncs, reconnects, clamps, bytes, mean/p99 ms."""
        out = {k: float(v) for k, v in self._stats.items()}
        times = sorted(self._times_ms)
        if times:
            out["mean_exchange_ms"] = sum(times) / len(times)
            out["p99_exchange_ms"] = times[min(len(times) - 1, int(0.99 * len(times)))]
        else:
            out["mean_exchange_ms"] = out["p99_exchange_ms"] = 0.0
        return out
