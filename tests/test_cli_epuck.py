"""`hil fake epuck` serves ptys a raw client can talk to and exits 0 on SIGINT; `hil probe`."""

from __future__ import annotations

import os
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

HIL = [sys.executable, "-m", "hil.cli"]


def _ready(f: object, timeout_s: float) -> bool:
    """poll(2), not select(): select() fails for descriptors >= 1024."""
    with selectors.PollSelector() as sel:
        sel.register(f, selectors.EVENT_READ)  # type: ignore[arg-type]
        return bool(sel.select(timeout_s))
ROOT = Path(__file__).resolve().parents[1]


def _lines(proc: subprocess.Popen[str], n: int, timeout_s: float = 15.0) -> list[str]:
    assert proc.stdout is not None
    out: list[str] = []
    end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        if _ready(proc.stdout, 0.2):
            line = proc.stdout.readline()
            if not line:
                break
            out.append(line.strip())
    return out


def _raw(path: str, data: bytes) -> bytes:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        while _ready(fd, 0.05):
            os.read(fd, 4096)                       # the boot banner
        os.write(fd, data)
        got = b""
        while _ready(fd, 0.3):
            got += os.read(fd, 4096)
            if got.endswith(b"\r\n") and b"HW version" in got:
                break
        return got
    finally:
        os.close(fd)


def test_fake_epuck_serves_ptys_and_exits_cleanly_on_sigint():
    proc = subprocess.Popen([sys.executable, "-X", "faulthandler", "-m", "hil.cli", "fake",
                             "epuck", "--count", "2", "--pty"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = _lines(proc, 2)
        assert len(lines) == 2, lines
        paths = [line.split()[1] for line in lines]
        assert all(p.startswith("/dev/pts/") for p in paths) and paths[0] != paths[1]
        assert all(line.split()[2] == f"epuck://{p}" for line, p in zip(lines, paths,
                                                                        strict=True))
        for path in paths:
            assert _raw(path, b"V\r").startswith(b"v,Version 1.2.2 August 2008 GCtronic\r\n")
        probe = subprocess.run(HIL + ["probe", paths[1]], cwd=ROOT, capture_output=True,
                               text=True, timeout=30)
        assert probe.returncode == 0, probe.stderr
        assert "Version 1.2.2 August 2008 GCtronic" in probe.stdout
        assert "wheels:" in probe.stdout and ": ok" in probe.stdout
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)  # -X faulthandler: the child prints its stacks
            _, err = proc.communicate(timeout=10)
            raise AssertionError(f"hil fake epuck did not exit on SIGINT:\n{err[-6000:]}") \
                from None
        assert code == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_probe_of_a_missing_device_is_one_line_and_non_zero():
    res = subprocess.run(HIL + ["probe", "/dev/no-such-epuck", "--no-spin"], cwd=ROOT,
                         capture_output=True, text=True, timeout=30)
    assert res.returncode != 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "no such device" in lines[0] and "Traceback" not in res.stderr


def test_probe_of_a_silent_port_says_no_answer():
    master, slave = os.openpty()
    try:
        res = subprocess.run(HIL + ["probe", os.ttyname(slave), "--timeout", "0.3"], cwd=ROOT,
                             capture_output=True, text=True, timeout=30)
    finally:
        os.close(master)
        os.close(slave)
    assert res.returncode != 0
    assert "no answer" in res.stderr and len(res.stderr.strip().splitlines()) == 1
