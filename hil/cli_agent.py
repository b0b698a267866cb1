"""``hil agent``: one process's agents of a running run, joined over the run's bus."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hil.agent_proc import follow, read_join, serve
from hil.errors import HilError


def register(sub: Any) -> None:
    agent = sub.add_parser(
        "agent", help="run robots' agents as a process of a running run",
        description="Join a running run's bus with the login of a join file (written, 0600, by "
                    "`hil run --agents process`, which starts these processes itself) and run "
                    "its robots' controllers tick by tick; the runner keeps the devices and the "
                    "safety layer. On another host give --connect with the address this host "
                    "reaches the runner's router at.")
    which = agent.add_mutually_exclusive_group(required=True)
    which.add_argument("--join", type=Path, metavar="FILE",
                       help="the join file: the run, its bus, this process's login and robots")
    which.add_argument("--run", metavar="RUN_ID",
                       help="a run of `hil run --agents external` on this host: serve --robot in "
                            "each of its runs (cases × controllers) as they open")
    agent.add_argument("--robot", metavar="NAME", help="the robot to serve (with --run)")
    agent.add_argument("--connect", action="append", metavar="ENDPOINT",
                       help="the runner's Zenoh endpoint as seen from here, e.g. "
                            "tcp/lab-pc.local:7447 (default: the join file's)")
    agent.set_defaults(func=_agent)


def _agent(args: argparse.Namespace) -> int:
    if args.run is not None:
        if not args.robot:
            raise HilError("hil agent --run needs --robot NAME")
        return follow(args.run, args.robot, connect=args.connect)
    return serve(read_join(args.join), connect=args.connect)
