"""``hil train-feedforward``: identify paper P3's 4-10-2 feed-forward network from a recorded run;
``hil arm status|reset|home|move-to``: the lab workflow around the CiA 402 arm (``scara+…``).

Inputs are the measured (θ1, θ̇1, θ2, θ̇2) of ``states.csv``, targets the torques the motion card
applied (``applied_tau{1,2}_nm`` of ``commands.csv``, else ``tau{1,2}_nm``), matched by tick; the
first ``--skip-s`` seconds (the initial-error transient) are left out.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import HilError


def register(sub: Any) -> None:
    _register_arm(sub)
    p = sub.add_parser("train-feedforward",
                       help="train P3's ANN feed-forward from a recorded open-loop or PD run",
                       description="Train the 4-10-2 tanh feed-forward network of paper P3 "
                                   "(inputs θ1, θ̇1, θ2, θ̇2; outputs τ_FF1, τ_FF2) by "
                                   "Levenberg-Marquardt least squares from a run folder "
                                   "(states.csv + commands.csv) and report the identification "
                                   "error.")
    p.add_argument("result_dir", type=Path, metavar="RESULT_DIR",
                   help="a run folder (states.csv, commands.csv), or an experiment's output "
                        "folder holding exactly one '*-PD' or '*-open_loop' run")
    p.add_argument("-o", "--output", type=Path, required=True, help="the .npz file to write")
    p.add_argument("--robot", default="arm", help="robot name in the tables (default: arm)")
    p.add_argument("--skip-s", type=float, default=2.0,
                   help="leave out the first seconds (initial-error transient; default 2)")
    p.add_argument("--hidden", type=int, default=10, help="hidden neurons (paper: 10)")
    p.add_argument("--seed", type=int, default=0, help="initial-weight seed (default 0)")
    p.add_argument("--max-nfev", type=int, default=2000,
                   help="Levenberg-Marquardt evaluation budget (default 2000)")
    p.set_defaults(func=_train)


def find_run_folder(path: Path) -> Path:
    """``path`` itself if it holds the tables, else its single PD / open-loop run folder."""
    if (path / "states.csv").is_file():
        return path
    if not path.is_dir():
        raise HilError(f"{path}: no such result folder")
    found = sorted(d for d in path.iterdir()
                   if d.is_dir() and (d / "states.csv").is_file()
                   and d.name.lower().endswith(("-pd", "-open_loop", "-openloop")))
    if len(found) != 1:
        names = ", ".join(d.name for d in found) or "none"
        raise HilError(f"{path}: expected one '*-PD' or '*-open_loop' run folder, found {names}; "
                       "name the run folder itself")
    return found[0]


def training_data(folder: Path, robot: str = "arm", skip_s: float = 2.0) \
        -> tuple[np.ndarray, np.ndarray]:
    """(x, y): x = (θ1, θ̇1, θ2, θ̇2) [rad, rad/s], y = applied (τ1, τ2) [N·m], matched by tick."""
    from hil.recorder import read_table

    tables = {}
    for name in ("states", "commands"):
        path = folder / f"{name}.csv"
        if not path.is_file():
            raise HilError(f"{path}: no such file")
        t = read_table(path)
        if robot not in t:
            raise HilError(f"{path}: no rows for robot '{robot}' (has: {', '.join(t) or 'none'})")
        tables[name] = t[robot]
    s, c = tables["states"], tables["commands"]
    need_s = ("tick", "t", "q1_rad", "dq1_rad_s", "q2_rad", "dq2_rad_s")
    for col in need_s:
        if col not in s:
            raise HilError(f"{folder / 'states.csv'}: column '{col}' missing")
    keys = []
    for j in ("1", "2"):
        key = f"applied_tau{j}_nm" if f"applied_tau{j}_nm" in c else f"tau{j}_nm"
        if key not in c:
            raise HilError(f"{folder / 'commands.csv'}: column 'tau{j}_nm' missing")
        keys.append(key)
    if "tick" not in c:
        raise HilError(f"{folder / 'commands.csv'}: column 'tick' missing")
    s_idx = {int(k): i for i, k in enumerate(s["tick"])}
    rows = [(s_idx[int(k)], i) for i, k in enumerate(c["tick"]) if int(k) in s_idx]
    si = np.array([r[0] for r in rows], dtype=int)
    ci = np.array([r[1] for r in rows], dtype=int)
    keep = s["t"][si] >= skip_s
    si, ci = si[keep], ci[keep]
    x = np.column_stack([s["q1_rad"][si], s["dq1_rad_s"][si], s["q2_rad"][si],
                         s["dq2_rad_s"][si]])
    y = np.column_stack([c[keys[0]][ci], c[keys[1]][ci]])
    ok = np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1)
    return x[ok], y[ok]


def _train(args: argparse.Namespace) -> int:
    from hil.control.feedforward import train

    folder = find_run_folder(args.result_dir)
    x, y = training_data(folder, args.robot, args.skip_s)
    if len(x) < 50:
        raise HilError(f"{folder}: only {len(x)} usable samples after {args.skip_s:g} s")
    try:
        net = train(x, y, hidden=args.hidden, seed=args.seed, max_nfev=args.max_nfev)
    except ValueError as exc:
        raise HilError(f"{folder}: {exc}") from None
    args.output.parent.mkdir(parents=True, exist_ok=True)
    net.save(args.output)
    err = net(x) - y
    assert net.rms_error_nm is not None
    print(f"trained 4-{net.hidden}-2 feed-forward on {len(x)} samples of {folder}")
    for j in range(2):
        span = float(np.ptp(y[:, j])) or 1.0
        print(f"  joint {j + 1}: identification error RMS {net.rms_error_nm[j]:.4f} N·m, max "
              f"{np.max(np.abs(err[:, j])):.4f} N·m ({100 * net.rms_error_nm[j] / span:.1f} % of "
              f"the torque range)")
    print(f"wrote {args.output}")
    return 0


# hil arm ------------------------------------------------------------------------------------------
def _register_arm(sub: Any) -> None:
    arm = sub.add_parser("arm", help="the CiA 402 arm between runs: status, fault reset, homing, "
                                     "move to a pose",
                         description="Work on a SCARA arm on CiA 402 drives between runs. TARGET "
                                     "is a lab file (the robot's device string is taken from "
                                     "it) or a device string (scara+canopen://socketcan/can0?"
                                     "nodes=1,2, scara+fake://).")
    cmds = arm.add_subparsers(dest="arm_cmd", metavar="COMMAND", required=True)

    def target(p: Any) -> None:
        p.add_argument("target", metavar="TARGET", help="LAB.yaml or a scara+ device string")
        p.add_argument("--robot", help="robot name in the lab file (default: its only scara+ "
                                       "robot)")

    st = cmds.add_parser("status", help="identity (0x1018), NMT state, drive state, errors of "
                                        "each node, without enabling anything")
    target(st)
    st.set_defaults(func=_arm_status)
    rs = cmds.add_parser("reset", help="reset drives in FAULT (fault reset, then enable) and "
                                       "leave them quick-stopped")
    target(rs)
    rs.set_defaults(func=_arm_reset)
    hm = cmds.add_parser("home", help="home every axis (CiA 402 homing mode)")
    target(hm)
    hm.add_argument("--method", help="0x6098 homing method, one or per joint (e.g. 35 or 19,21; "
                                     "default: the device string's homing_method, else 35)")
    hm.set_defaults(func=_arm_home)
    mv = cmds.add_parser("move-to", help="bring the joints to a pose (host PID in torque mode)")
    target(mv)
    mv.add_argument("q", type=float, nargs="+", metavar="Q_RAD", help="joint positions [rad]")
    mv.add_argument("--tol", type=float, default=0.01, help="tolerance [rad] (default 0.01)")
    mv.add_argument("--timeout", type=float, default=10.0, help="timeout [s] (default 10)")
    mv.set_defaults(func=_arm_move_to)


def arm_device_string(target: str, robot: str | None = None) -> str:
    """The arm's device string: ``target`` itself, or the robot's entry in a lab file."""
    if "://" in target:
        return target
    from hil.lab import load_lab

    lab = load_lab(target, {})
    arms = {n: d for n, d in lab.devices.items() if d.startswith("scara+")}
    if robot is not None:
        if robot not in lab.devices:
            raise HilError(f"{target}: no robot '{robot}' (has: {', '.join(lab.devices)})")
        return lab.devices[robot]
    if len(arms) != 1:
        raise HilError(f"{target}: {len(arms)} scara+ robots ({', '.join(arms) or 'none'}); "
                       "name one with --robot")
    return next(iter(arms.values()))


def build_arm(url: str, extra: str = "") -> Any:
    """A CanopenScara (not opened) for ``url``; a fake gets its own plant, stepped by its drives."""
    from drivers.base import DeviceURL
    from drivers.scara_canopen import CanopenScara

    if extra:
        url = f"{url}{'&' if '?' in url else '?'}{extra}"
    parsed = DeviceURL.parse(url)
    if not parsed.scheme.startswith("scara+"):
        raise HilError(f"{url}: not a scara+ device string")
    context: dict[str, Any] = {}
    if parsed.scheme == "scara+fake":
        from sim_backends.scara import ScaraPlant

        if "plant_step_s" not in parsed.query:
            parsed = DeviceURL.parse(f"{url}{'&' if '?' in url else '?'}plant_step_s=0.005")
        context["plant"] = ScaraPlant()
    try:
        return CanopenScara.from_url(parsed, name="arm", **context)
    except ValueError as exc:
        raise HilError(str(exc)) from None


def probe_arm(url: str, wait_s: float = 1.0) -> int:
    """Print each node's identity, state and errors; 0 when every node answered."""
    from drivers.errors import DeviceError

    dev = build_arm(url)
    try:
        nodes = dev.probe(wait_s)
    except DeviceError as exc:
        raise HilError(str(exc)) from None
    print(f"device: {url}")
    for info in nodes:
        if not info["answers"]:
            print(f"  node {info['node']}: no SDO answer (NMT {info['nmt']})")
            continue
        print(f"  node {info['node']}: device type {info['device_type']}, vendor "
              f"{info['vendor_id']}, product {info['product_code']}, revision "
              f"{info['revision']}, serial {info['serial']}")
        print(f"    NMT {info['nmt']}, {info['state']} (statusword {info['statusword']}), mode "
              f"{info['mode']}, error register {info['error_register']}, error code "
              f"{info['error_code']}")
    return 0 if all(i["answers"] for i in nodes) else 1


def _arm_status(args: argparse.Namespace) -> int:
    return probe_arm(arm_device_string(args.target, args.robot))


def _with_open_arm(args: argparse.Namespace, extra: str, work: Any) -> int:
    from drivers.errors import DeviceError

    url = arm_device_string(args.target, args.robot)
    dev = build_arm(url, extra)
    try:
        dev.open()
    except DeviceError as exc:
        raise HilError(str(exc)) from None
    try:
        return int(work(dev))
    except DeviceError as exc:
        raise HilError(str(exc)) from None
    finally:
        dev.close()


def _arm_reset(args: argparse.Namespace) -> int:
    def work(dev: Any) -> int:
        for a in range(dev.card.n_axes):
            print(f"node {dev.card.node_ids[a]}: {dev.card.status(a).state}")
        return 0
    return _with_open_arm(args, "reset_faults=1", work)


def _arm_home(args: argparse.Namespace) -> int:
    methods: list[int | None] = [None, None]
    if args.method:
        parts: list[int | None] = [int(m) for m in args.method.split(",")]
        methods = parts * 2 if len(parts) == 1 else parts

    def work(dev: Any) -> int:
        ok = True
        for a in range(dev.card.n_axes):
            homed = dev.card.home(a, methods[a])
            ok &= homed
            print(f"node {dev.card.node_ids[a]}: {'homed' if homed else 'homing failed'} "
                  f"(position {dev.card.position_rad(a):+.4f} rad)")
        return 0 if ok else 1
    return _with_open_arm(args, "", work)


def _arm_move_to(args: argparse.Namespace) -> int:
    def work(dev: Any) -> int:
        q = dev.move_to(args.q, tol_rad=args.tol, timeout_s=args.timeout)
        print("reached " + ", ".join(f"{v:+.4f}" for v in q) + " rad")
        return 0
    return _with_open_arm(args, "", work)
