"""The ``hil`` command: run experiments, regenerate reports, and the lab utilities."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from drivers.errors import DeviceError
from hil.errors import HilError

#: Modules that add their own subcommands with ``register(subparsers)``.
_PLUGINS = ("hil.cli_run", "hil.cli_stop", "hil.cli_epuck", "hil.cli_vision", "hil.cli_scara",
            "hil.cli_lab", "hil.cli_sweep", "hil.cli_agent", "hil.docs")


_EPILOG = """\
getting started:
  hil run experiments/p1_formation.yaml                 P1 on the simulated backend
  hil report results/p1_formation                       redo the table and plots
  hil fake epuck --count 4 --pty                        fake e-pucks for any client
  hil probe /dev/rfcomm0                                is a real e-puck answering?
  hil run experiments/p1_formation.yaml --backend hardware --lab my_lab.yaml

Every command has its own --help. Results go to results/<experiment>/ unless --out is given.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hil",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run published multi-robot control experiments on real robots or on "
                    "protocol-exact fakes,\nand compare the results with the papers'.",
        epilog=_EPILOG,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _PLUGINS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue  # that part of hil is not installed in this tree
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        code: int = args.func(args)
        return code
    except (HilError, DeviceError) as exc:
        print(f"hil: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hil: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - a bug in hil still gets one line, not a traceback
        if os.environ.get("HIL_TRACEBACK"):
            raise
        print(f"hil: internal error: {type(exc).__name__}: {exc} (HIL_TRACEBACK=1 shows where)"
              .splitlines()[0], file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
