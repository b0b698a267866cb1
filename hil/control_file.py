"""How ``hil stop`` finds a running run: each run writes a control file (0600) with its bus
endpoint and the control login, into its result folder and into a per-user directory of the
runs going on this host. The login may only put the run's stop (the router's ACL)."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from hil.bus import BusEndpoints

NAME = ".hil-control.json"


def runs_dir() -> Path:
    """``$TMPDIR/hil-<uid>/runs`` (0700): the runs going on this host, one file each."""
    path = Path(tempfile.gettempdir()) / f"hil-{os.getuid()}" / "runs"
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(path.parent, 0o700)
    return path


def write(folder: Path, run_id: str, prefix: str, endpoints: BusEndpoints) -> list[Path]:
    """Write the control file of a run that has started; return where (to remove at its end)."""
    data = {"run": run_id, "prefix": prefix, "pid": os.getpid(), "folder": str(folder),
            "connect": endpoints.connect, "mode": endpoints.mode, "user": endpoints.user,
            "password": endpoints.password, "zenoh": endpoints.extra_json5}
    paths = [folder / NAME, runs_dir() / f"{run_id}.json"]
    for path in paths:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(data, fh)
    return paths


def read(path: Path) -> dict[str, Any] | None:
    try:
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data


def endpoints_of(data: dict[str, Any]) -> BusEndpoints:
    return BusEndpoints(listen=[], connect=list(data["connect"]), mode=data.get("mode", "client"),
                        user=data.get("user"), password=data.get("password"),
                        extra_json5=dict(data.get("zenoh", {})), identity="control")


def alive(data: dict[str, Any]) -> bool:
    try:
        os.kill(int(data["pid"]), 0)
    except (OSError, KeyError, ValueError):
        return False
    return True


def find(target: str | None) -> list[dict[str, Any]]:
    """The running runs ``target`` names: a result folder (or a folder of them), a run id, or
    None for every run going on this host."""
    if target is None:
        files = sorted(runs_dir().glob("*.json"))
    else:
        path = Path(target)
        if path.is_dir():
            files = sorted(path.glob(NAME)) + sorted(path.glob(f"*/{NAME}"))
        else:
            files = sorted(runs_dir().glob(f"{target}*.json"))
    found = [d for d in (read(f) for f in files) if d is not None and alive(d)]
    return found
