"""``hil stop [RUN]``: stop every robot of a running run from another terminal, over its bus."""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import zenoh

from hil import control_file
from hil.bus import zenoh_config
from hil.errors import HilError


def register(sub: Any) -> None:
    p = sub.add_parser("stop", help="stop a running run's robots over its bus",
                       description="Send a stop to a running run (or to every run going on "
                                   "this host): it commands every robot to stop within a "
                                   "period, records the stop and ends the run 'interrupted'.")
    p.add_argument("run", nargs="?", help="a result folder, or a run id (prefix); default: "
                                          "every run going on this host")
    p.set_defaults(func=_cmd)


def send_stop(data: dict[str, Any], by: str) -> None:
    """Put the stop on the run's control key, as its control login."""
    with zenoh.open(zenoh_config(control_file.endpoints_of(data))) as session:
        msg = {"by": by, "t_unix_s": time.time()}
        session.put(f"{data['prefix']}/control/stop", json.dumps(msg).encode())
        time.sleep(0.05)  # let the put leave before the session closes


def _cmd(args: argparse.Namespace) -> int:
    runs = control_file.find(args.run)
    if not runs:
        where = f"'{args.run}'" if args.run else "this host"
        raise HilError(f"no running hil run found for {where}")
    for data in runs:
        try:
            send_stop(data, f"hil stop (pid {os.getpid()})")
        except zenoh.ZError as exc:
            raise HilError(f"run {data['run']}: cannot reach its bus: {exc}") from None
        print(f"stop sent to {data['run']} ({data['folder']})")
    return 0
