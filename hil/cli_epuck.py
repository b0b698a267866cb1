"""`hil fake epuck` serves protocol-exact fake e-pucks; `hil probe DEVICE` checks a robot."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType

from drivers.epuck import EPuckRobot
from drivers.epuck_fake import FakeEPuck
from drivers.errors import DeviceError
from drivers.factory import open_device
from hil.errors import HilError
from sim_backends.diffdrive import DiffDrive, geometry_for_model

#: Speed of the probe's wheel-spin check [steps/s] and its duration [s].
PROBE_SPEED_STEPS_S = 200
PROBE_SPIN_S = 0.5


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    fake = subparsers.add_parser("fake", help="serve simulated devices (fake e-pucks)")
    kinds = fake.add_subparsers(dest="fake_kind", metavar="KIND", required=True)
    ep = kinds.add_parser(
        "epuck", help="fake e-pucks on ptys or TCP, in wall-clock time, until Ctrl-C",
        description="Serve protocol-exact fake e-pucks (ASCII + binary sercom, e-puck2 packets) "
                    "on ptys or TCP ports on 127.0.0.1. Prints one line per robot: name, "
                    "device path or address, device string. Runs until interrupted.")
    ep.add_argument("--count", type=int, default=1, help="number of robots (default 1)")
    ep.add_argument("--model", choices=("epuck1", "epuck2"), default="epuck1")
    where = ep.add_mutually_exclusive_group()
    where.add_argument("--pty", action="store_true", help="serve each robot on a pty (default)")
    where.add_argument("--tcp", type=int, metavar="PORT",
                       help="serve on TCP 127.0.0.1:PORT, PORT+1, … (0: any free ports)")
    ep.add_argument("--wifi", action="store_true",
                    help="with --tcp and --model epuck2: speak the WiFi protocol, not sercom")
    ep.add_argument("--baud-emulation", action="store_true",
                    help="each byte takes its 115200 8N1 wire time")
    ep.add_argument("--no-wifi-stream", action="store_true",
                    help="with --wifi: one answer per command instead of the radio's stream")
    ep.add_argument("--wifi-loop-s", type=float, default=0.010, metavar="S",
                    help="with --wifi: period of the radio's loop [s] (firmware: 0.010)")
    ep.add_argument("--robots", metavar="NAMES",
                    help="name the fakes as an experiment's robots, e.g. F1,F2,F3,L (sets "
                         "--count)")
    ep.add_argument("--lab-out", type=Path, metavar="LAB.yaml",
                    help="once every fake answers, write a lab file naming them (pose source: "
                         "odometry), for hil run --backend hardware --lab LAB.yaml")
    ep.set_defaults(func=cmd_fake_epuck)

    probe = subparsers.add_parser(
        "probe", help="check that an e-puck answers: model, firmware, selector, battery, wheels",
        description="Connect to an e-puck, print its model, firmware version, selector, battery "
                    "and proximity, and spin both wheels for 0.5 s. Exit 0 when it answered.")
    probe.add_argument("device", help="a serial device (/dev/rfcomm0), HOST:PORT, or a device "
                                      "string (epuck:///dev/rfcomm0, epuck+wifi://192.168.1.5)")
    probe.add_argument("--timeout", type=float, default=2.0, help="connect timeout [s]")
    probe.add_argument("--no-spin", action="store_true", help="skip the wheel-spin check")
    probe.set_defaults(func=cmd_probe)


#: Robots one ``hil fake epuck`` serves at most.
MAX_FAKES = 64


def write_lab(path: Path, names: list[str], urls: list[str]) -> None:
    """A lab file naming each fake as a robot, poses from odometry (no camera needed)."""
    text = ("# written by hil fake epuck: the fakes it serves, as a lab\n"
            "pose_source: {kind: odometry}\nrobots:\n" +
            "".join(f"  {n}: {{device: '{u}'}}\n" for n, u in zip(names, urls, strict=True)))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)  # whole or not at all: a script may wait for the file to appear


def _names(args: argparse.Namespace) -> list[str]:
    if args.robots is None:
        if not 1 <= args.count <= MAX_FAKES:  # before a list of --count names is made
            raise HilError(f"fake epuck: --count must be 1 to {MAX_FAKES}, got {args.count}")
        return [f"{args.model}-{i}" for i in range(args.count)]
    names = [n.strip() for n in args.robots.split(",") if n.strip()]
    if not names or len(set(names)) != len(names) or not all(n.isidentifier() for n in names):
        raise HilError(f"fake epuck: --robots must be distinct names (letters, digits, _), "
                       f"got '{args.robots}'")
    args.count = len(names)
    return names


def cmd_fake_epuck(args: argparse.Namespace) -> int:
    names = _names(args)
    if not 1 <= args.count <= MAX_FAKES:
        raise HilError(f"fake epuck: --count must be 1 to {MAX_FAKES}, got {args.count}")
    if args.tcp is not None and args.tcp != 0 and not (
            1 <= args.tcp and args.tcp + args.count - 1 <= 65535):
        top = args.tcp + args.count - 1
        last = "" if args.count == 1 else f" (robot {args.count - 1} on {top})"
        raise HilError(f"fake epuck: --tcp must be a port 1 to 65535 (0: any free port), got "
                       f"{args.tcp}{last}")
    if args.wifi and (args.tcp is None or args.model != "epuck2"):
        raise HilError("fake epuck: --wifi needs --tcp PORT and --model epuck2")
    if not args.wifi_loop_s > 0:
        raise HilError("fake epuck: --wifi-loop-s must be > 0")
    fakes: list[FakeEPuck] = []
    stop = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    old_int = signal.signal(signal.SIGINT, _on_signal)
    old_term = signal.signal(signal.SIGTERM, _on_signal)
    try:
        urls: list[str] = []
        for i, name in enumerate(names):
            plant = DiffDrive(geometry_for_model(args.model))
            port = 0 if args.tcp in (None, 0) else args.tcp + i
            fake = FakeEPuck(plant, model=args.model,
                             transport="tcp" if args.tcp is not None else "pty", tcp_port=port,
                             wifi=args.wifi, time_mode="wall",
                             baud_emulation=args.baud_emulation,
                             wifi_stream=not args.no_wifi_stream, wifi_loop_s=args.wifi_loop_s,
                             name=name)
            try:
                fake.start()
            except OSError as exc:
                raise HilError(f"fake epuck: cannot serve {name}: {exc}") from None
            fakes.append(fake)
            where = fake.pty_path if fake.transport == "pty" else f"127.0.0.1:{fake.port}"
            url = (f"epuck://{fake.pty_path}" if fake.transport == "pty" else fake.url)
            print(f"{name} {where} {url}", flush=True)
            urls.append(url)
        if args.lab_out is not None:
            write_lab(args.lab_out, names, urls)
        while not stop.wait(0.2):
            pass
        return 0
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
        for fake in fakes:
            fake.request_stop()
        for fake in fakes:
            fake.stop()


def _device_string(device: str) -> str:
    if "://" in device:
        return device
    if device.startswith("/") or device.startswith("."):
        return f"epuck://{device}"
    host, sep, port = device.rpartition(":")
    if sep and port.isdigit():
        return f"epuck+tcp://{host}:{port}"
    return f"epuck://{device}"


def cmd_probe(args: argparse.Namespace) -> int:
    if args.device.startswith("scara+"):      # a CAN arm: CiA 402 node probe (hil.cli_scara)
        from hil.cli_scara import probe_arm

        return probe_arm(args.device, wait_s=args.timeout)
    url = _device_string(args.device)
    sep = "&" if "?" in url else "?"
    if "connect_timeout_s" not in url:
        url = f"{url}{sep}connect_timeout_s={args.timeout:g}"
    try:
        dev = open_device(url, name=args.device)
    except ValueError as exc:
        raise HilError(f"probe: {exc}") from None
    if not isinstance(dev, EPuckRobot):
        dev.close()
        raise HilError(f"probe: {url} is not an e-puck")
    try:
        info = dev.snapshot()
        print(f"device:    {args.device}")
        print(f"model:     {info['model']} (protocol {info['protocol']})")
        version = info["version"] or "(WiFi: no version command)"
        print(f"firmware:  Version {version}"
              + (f", HW version {info['hw_version']}" if info["hw_version"] else ""))
        print(f"selector:  {info['selector']}")
        pct = f" ({info['battery_pct']}%)" if info.get("battery_pct") is not None else ""
        print(f"battery:   {info['battery_raw']} raw{pct}")
        print(f"proximity: {' '.join(str(v) for v in info['proximity'])}")
        if not args.no_spin:
            before = dev.read()
            w = PROBE_SPEED_STEPS_S * 2 * 3.141592653589793 / 1000
            dev.set_wheel_speeds_rad_s(w, w)
            time.sleep(PROBE_SPIN_S)
            dev.stop()
            after = dev.read()
            dl = after["steps_left"] - before["steps_left"]
            dr = after["steps_right"] - before["steps_right"]
            expect = PROBE_SPEED_STEPS_S * PROBE_SPIN_S
            ok = all(0.5 * expect <= d <= 2.0 * expect for d in (dl, dr))
            print(f"wheels:    left {dl:+.0f} steps, right {dr:+.0f} steps in {PROBE_SPIN_S} s "
                  f"at {PROBE_SPEED_STEPS_S} steps/s (expected ~{expect:.0f}): "
                  f"{'ok' if ok else 'CHECK THE MOTORS'}")
        stats = dev.link_stats()
        print(f"link:      {stats['exchanges']:.0f} exchanges, mean "
              f"{stats['mean_exchange_ms']:.1f} ms, {stats['timeouts']:.0f} timeouts")
    except DeviceError:
        raise
    finally:
        dev.close()
    sys.stdout.flush()
    return 0
