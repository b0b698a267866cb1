"""The one loop: pose source → states on the bus → agents → devices → (sim) world step.

One ``Runner`` runs every (case, controller) of an experiment, each in its own result folder,
and writes ``summary.json`` (see the README for the contract) when done or interrupted.
"""

from __future__ import annotations

import json
import signal
import threading
import time
import uuid
import zlib
from collections.abc import Callable, Iterator, Mapping
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import yaml
import zenoh

from drivers.base import Device
from drivers.errors import SafetyStop
from drivers.factory import open_device
from hil.bus import AgentPort, BusEndpoints, BusTimeoutError, RunBus, decode, zenoh_config
from hil.clock import Clock, SimClock, WallClock
from hil.config import Node
from hil.errors import HilError
from hil.experiment import Experiment, load_lab, read_bus_endpoints
from hil.pose_sources import make_pose_source
from hil.recorder import RunRecorder, read_run
from hil.studies.base import AgentLogic, Check, RunResult, RunSpec
from sim_backends.base import World

KIND_ORDER = {"state": 0, "aux": 1, "cmd": 2, "event": 3}


@dataclass
class RunOptions:
    backend: str = "sim"
    out: Path = Path("results")
    seed: int | None = None
    realtime: bool = False
    lab: Path | None = None
    progress: bool | None = None  # None: only on a terminal
    endpoints: BusEndpoints | None = None
    #: Lockstep waits longer than this mean a peer is gone [s].
    lockstep_timeout_s: float = 10.0


@dataclass
class RunOutcome:
    spec: RunSpec
    status: str  # completed | interrupted | failed
    folder: Path
    metrics: dict[str, float] = field(default_factory=dict)
    paper: dict[str, float] = field(default_factory=dict)
    wall_time_s: float = 0.0
    missed_deadlines: int = 0
    detail: str = ""


class _Tap:
    """The recorder's own bus session: everything under the run prefix, counted per tick."""

    def __init__(self, endpoints: BusEndpoints, prefix: str) -> None:
        self.prefix = prefix
        self.session = zenoh.open(zenoh_config(endpoints))
        self._cond = threading.Condition()
        self._pending: list[tuple[str, dict[str, Any]]] = []
        self._counts: dict[tuple[str, int], int] = {}
        self.hello: set[str] = set()
        self._sub = self.session.declare_subscriber(f"{prefix}/**", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        kind = str(sample.key_expr)[len(self.prefix) + 1:].split("/", 1)[0]
        msg = decode(sample.payload.to_bytes())
        with self._cond:
            if msg.get("hello"):
                self.hello.add(f"{kind}/{msg.get('robot', '')}")
            else:
                self._pending.append((kind, msg))
                key = (kind, int(msg.get("tick", -1)))
                self._counts[key] = self._counts.get(key, 0) + 1
            self._cond.notify_all()

    def wait_counts(self, tick: int, expected: Mapping[str, int], timeout_s: float) -> bool:
        def done() -> bool:
            return all(self._counts.get((k, tick), 0) >= n for k, n in expected.items())

        with self._cond:
            return self._cond.wait_for(done, timeout=timeout_s)

    def drain(self) -> list[tuple[str, dict[str, Any]]]:
        """Received messages in a deterministic order (tick, kind, robot, sequence)."""
        with self._cond:
            items, self._pending = self._pending, []
        items.sort(key=lambda km: (int(km[1].get("tick", -1)), KIND_ORDER.get(km[0], 9),
                                   str(km[1].get("robot", "")), int(km[1].get("seq", 0))))
        return items

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


class _Interrupt:
    """Ctrl-C sets a flag the loop checks every tick, so the run stops cleanly."""

    def __init__(self) -> None:
        self.flag = threading.Event()

    @contextmanager
    def installed(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def handler(signum: int, frame: FrameType | None) -> None:
            self.flag.set()

        old = signal.signal(signal.SIGINT, handler)
        old_term = signal.signal(signal.SIGTERM, handler)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, old)
            signal.signal(signal.SIGTERM, old_term)


def _progress(total: int, enabled: bool | None, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, disable=(None if enabled is None else not enabled), desc=desc,
                unit="tick", leave=False, dynamic_ncols=True)


class Runner:
    def __init__(self, exp: Experiment, options: RunOptions) -> None:
        self.exp = exp
        self.opts = options
        self.seed = exp.seed if options.seed is None else options.seed
        self.interrupt = _Interrupt()
        self.lab: Node | None = None
        self.lab_devices: dict[str, str] = {}
        if options.backend == "hardware":
            if options.lab is None:
                raise HilError("--backend hardware needs --lab LAB.yaml naming each robot's "
                               "device")
            self.lab, self.lab_devices = load_lab(options.lab, exp.robots)
            if "bus" in self.lab and options.endpoints is None:
                options.endpoints = read_bus_endpoints(self.lab["bus"])
        elif options.backend != "sim":
            raise HilError(f"unknown backend '{options.backend}' (sim or hardware)")
        self.run_id = f"{exp.name}-{uuid.uuid4().hex[:8]}"
        self.on_tick: Callable[[RunSpec, int], None] | None = None
        self._sent: dict[tuple[str, int], int] = {}

    def _put(self, bus: RunBus, kind: str, robot: str | None, msg: dict[str, Any]) -> None:
        """Publish and count, so the lockstep barrier knows what the recorder must receive."""
        key = (kind, int(msg.get("tick", -1)))
        self._sent[key] = self._sent.get(key, 0) + 1
        bus.put(bus.key(kind, robot), msg)

    # -------------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        out = self.opts.out
        out.mkdir(parents=True, exist_ok=True)
        resolved = out / "experiment.resolved.yaml"
        resolved.write_text(yaml.safe_dump(_plain_without_extends(self.exp.doc),
                                           sort_keys=False), encoding="utf-8")
        outcomes: list[RunOutcome] = []
        status = "completed"
        specs = self.exp.study.runs()
        with self.interrupt.installed():
            for spec in specs:
                try:
                    outcome = self.run_one(spec)
                except HilError as exc:
                    # the error is the user's to read (one line); the folder says what happened
                    outcomes.append(RunOutcome(spec, "failed", self.opts.out / spec.label,
                                               detail=str(exc)))
                    self._write_summary(outcomes, "failed")
                    raise
                outcomes.append(outcome)
                self._write_summary(outcomes, "running", partial=True)
                if outcome.status == "interrupted":
                    status = "interrupted"
                    break
                if outcome.status == "failed":
                    status = "failed"
        return self._write_summary(outcomes, status)

    def _write_summary(self, outcomes: list[RunOutcome], status: str,
                       partial: bool = False) -> dict[str, Any]:
        results = [RunResult(o.spec, o.metrics, o.paper) for o in outcomes
                   if o.status == "completed"]
        checks: list[Check] = [] if partial else self.exp.study.checks(results)
        for o in outcomes:
            if o.status == "failed":
                checks.append(Check(f"{o.spec.label} ran to the end", False, o.detail))
        summary = {
            "experiment": self.exp.name,
            "backend": self.opts.backend,
            "seed": self.seed,
            "experiment_file": str(self.exp.path.resolve()),
            "status": status if not partial else "interrupted",
            "runs": [{"case": o.spec.case, "controller": o.spec.controller,
                      "metrics": o.metrics, "paper": o.paper, "status": o.status,
                      "folder": o.folder.name, "wall_time_s": round(o.wall_time_s, 3),
                      "missed_deadlines": o.missed_deadlines}
                     for o in outcomes],
            "checks": [c.as_dict() for c in checks],
        }
        tmp = self.opts.out / "summary.json.tmp"
        tmp.write_text(json.dumps(summary, indent=2, allow_nan=False, default=_json_default)
                       + "\n", encoding="utf-8")
        tmp.replace(self.opts.out / "summary.json")
        return summary

    # -------------------------------------------------------------------------------------
    def run_one(self, spec: RunSpec) -> RunOutcome:
        exp, opts = self.exp, self.opts
        self._sent = {}
        folder = opts.out / spec.label
        wall0 = time.perf_counter()
        sim = opts.backend == "sim"
        clock: Clock = SimClock() if sim and not opts.realtime else WallClock()
        # the same disturbance sequence for every controller of a case: a fair comparison
        rng = np.random.default_rng([self.seed, zlib.crc32(spec.case.encode())])
        world: World | None = exp.study.build_world(spec, rng) if sim else None
        agents = exp.study.agents(spec)
        prefix = f"hil/{self.run_id}/{spec.label}"
        meta = {"experiment": exp.name, "case": spec.case, "controller": spec.controller,
                "backend": opts.backend, "seed": self.seed, "period_s": exp.period_s}
        recorder = RunRecorder(folder, spec, meta)
        outcome = RunOutcome(spec, "completed", folder)
        devices: dict[str, Device] = {}
        with ExitStack() as stack:
            stack.callback(recorder.close)
            bus = stack.enter_context(RunBus(prefix, opts.endpoints))
            peer = bus.peer_endpoints()
            tap = _Tap(peer, prefix)
            stack.callback(tap.close)
            ports: dict[str, AgentPort] = {}
            for agent in agents:
                links = {src: asdict(exp.link(src, agent.robot))
                         for src in agent.state_inputs if src != agent.robot}
                port = AgentPort(agent.robot, peer, prefix, state_inputs=agent.state_inputs,
                                 aux_inputs=agent.aux_inputs, links=links, seed=self.seed)
                stack.callback(port.close)
                ports[agent.robot] = port
            self._join(bus, tap, agents, ports)
            # devices last in, first out: they are stopped and closed before the bus goes
            for name in exp.robots:
                url = exp.sim_device[name] if sim else self.lab_devices[name]
                context: dict[str, Any] = {"clock": clock}
                if world is not None:
                    context.update(plant=world.plants.get(name), world=world)
                try:
                    devices[name] = open_device(url, name=name, **context)
                except (ValueError, OSError) as exc:
                    raise HilError(f"robot {name}: cannot open device '{url}': {exc}") from None
                stack.callback(devices[name].close)
            pose = make_pose_source(exp.pose_source, backend=opts.backend, world=world,
                                    devices=devices, robots=exp.robots, lab=self.lab,
                                    base_dir=exp.path.parent, study=exp.study)
            pose.open()
            stack.callback(pose.close)
            try:
                self._loop(spec, clock, world, agents, ports, devices, pose, bus, tap,
                           recorder, outcome)
            except SafetyStop as exc:
                outcome.status, outcome.detail = "failed", f"safety stop: {exc}"
                self._stop_all(devices)
                self._event(bus, "", -1, clock.now(), "safety_stop", str(exc))
            except (HilError, BusTimeoutError) as exc:
                outcome.status, outcome.detail = "failed", str(exc)
                self._stop_all(devices)
                self._event(bus, "", -1, clock.now(), "error", str(exc))
            finally:
                self._stop_all(devices)
                self._write_link_stats(folder, devices, bus, clock)
                time.sleep(0.02)  # let the last events reach the tap
                for kind, msg in tap.drain():
                    recorder.record(kind, msg)
                recorder.flush()
            outcome.missed_deadlines = clock.missed_deadlines
        outcome.wall_time_s = time.perf_counter() - wall0
        data = read_run(folder, spec)
        if data.states:
            outcome.metrics = exp.study.metrics(data)
        outcome.paper = exp.study.paper_values(spec)
        return outcome

    def _join(self, bus: RunBus, tap: _Tap, agents: list[AgentLogic],
              ports: Mapping[str, AgentPort]) -> None:
        """Send hello samples until every subscriber has seen one: no first sample is lost."""
        deadline = time.monotonic() + self.opts.lockstep_timeout_s
        robots = sorted({s for a in agents for s in a.state_inputs} | set(self.exp.robots))
        # every agent may publish aux: the tap must hear each of those sessions too
        wanted = {f"state/{r}" for r in robots} | {f"aux/{r}" for r in ports}
        while True:
            for r in robots:
                bus.put(bus.key("state", r), {"robot": r, "hello": True, "tick": -1, "t_s": 0})
            for r, port in ports.items():
                port.publish_aux({"robot": r, "hello": True, "tick": -1, "t_s": 0})
            time.sleep(0.005)
            ready = all(p.states.joined() and p.aux.joined() for p in ports.values())
            if ready and wanted <= tap.hello:
                return
            if time.monotonic() > deadline:
                raise HilError("bus: agents did not join the run's Zenoh session in time")

    def _loop(self, spec: RunSpec, clock: Clock, world: World | None, agents: list[AgentLogic],
              ports: Mapping[str, AgentPort], devices: Mapping[str, Device], pose: Any,
              bus: RunBus, tap: _Tap, recorder: RunRecorder, outcome: RunOutcome) -> None:
        exp, dt = self.exp, self.exp.period_s
        lockstep = clock.lockstep
        wait_s = self.opts.lockstep_timeout_s if lockstep else 0.5 * dt
        prev: dict[str, dict[str, float]] = {}
        ticks = exp.ticks
        bar = _progress(ticks + 1, self.opts.progress, spec.label)
        seq = 0
        stats_every = max(1, int(round(1.0 / dt)))
        try:
            for k in range(ticks + 1):
                t = clock.now() if not lockstep else k * dt
                reading = pose.read(t)
                for name in exp.robots:
                    r = reading.get(name)
                    if r is None:
                        if name not in prev:
                            raise HilError(f"robot {name} was not seen by the pose source at "
                                           f"t = {t:.3f} s")
                        r = {**prev[name], "stale": 1.0}
                    state = exp.study.state_from_reading(name, r, prev.get(name), dt)
                    prev[name] = state
                    self._put(bus, "state", name, {"robot": name, "tick": k, "t_s": t, **state})
                if k < ticks:
                    self._agents_step(k, t, agents, ports, devices, bus, wait_s, lockstep)
                    seq = self._device_events(k, t, devices, bus, seq)
                    if k % stats_every == 0:
                        for name, dev in devices.items():
                            stats = dev.link_stats()
                            if stats:
                                self._put(bus, "link_stats", name,
                                          {"robot": name, "tick": k, "t_s": t, **stats})
                expected = {kind: n for (kind, tick), n in self._sent.items() if tick == k}
                ok = tap.wait_counts(k, expected, wait_s if lockstep else dt)
                if not ok and lockstep:
                    raise BusTimeoutError(f"bus: the recorder did not receive tick {k}")
                for kind, msg in tap.drain():
                    recorder.record(kind, msg)
                recorder.flush()
                bar.update(1)
                if self.on_tick is not None:
                    self.on_tick(spec, k)
                if self.interrupt.flag.is_set():
                    outcome.status = "interrupted"
                    self._stop_all(devices)
                    self._event(bus, "", k, t, "interrupted", "stopped by the user (Ctrl-C)")
                    return
                if k == ticks:
                    break
                if world is not None:
                    world.step(dt)
                if not clock.sleep_until((k + 1) * dt):
                    self._event(bus, "", k, t, "deadline_miss",
                                f"tick {k + 1} started late at {clock.now():.4f} s")
        finally:
            bar.close()

    def _agents_step(self, k: int, t: float, agents: list[AgentLogic],
                     ports: Mapping[str, AgentPort], devices: Mapping[str, Device], bus: RunBus,
                     wait_s: float, lockstep: bool) -> None:
        received: dict[str, dict[str, Any]] = {}
        for agent in agents:  # phase 1: local terms of coupled controllers
            port = ports[agent.robot]
            late = port.states.wait_tick(k, wait_s)
            if late and lockstep:
                raise BusTimeoutError(f"bus: {agent.robot} did not receive tick {k} from "
                                      f"{', '.join(late)}")
            if late:
                self._event(bus, agent.robot, k, t, "late_state", ", ".join(late))
            states = port.states.delivered(t)
            received[agent.robot] = states
            pre = agent.pre(t, states)
            if pre is not None:
                port.publish_aux({"robot": agent.robot, "tick": k, "t_s": t, **pre})
                self._sent[("aux", k)] = self._sent.get(("aux", k), 0) + 1
        for agent in agents:  # phase 2: commands
            port = ports[agent.robot]
            aux: dict[str, dict[str, Any]] = {}
            if agent.aux_inputs:
                late = port.aux.wait_tick(k, wait_s)
                if late and lockstep:
                    raise BusTimeoutError(f"bus: {agent.robot} did not receive aux of tick {k} "
                                          f"from {', '.join(late)}")
                aux = {s: m for s, m in port.aux.delivered(t).items() if m.get("tick") == k}
            cmd = agent.command(t, received[agent.robot], aux)
            device = devices.get(agent.robot)
            applied = device.apply(cmd) if device is not None else {}
            msg: dict[str, Any] = {"robot": agent.robot, "tick": k, "t_s": t, **cmd}
            msg.update({f"applied_{key}": v for key, v in applied.items()})
            self._put(bus, "cmd", agent.robot, msg)

    def _device_events(self, k: int, t: float, devices: Mapping[str, Device], bus: RunBus,
                       seq: int) -> int:
        for name, dev in devices.items():
            for ev in dev.drain_events():
                seq += 1
                self._event(bus, name, k, t, ev.kind, ev.detail, seq=seq,
                            **{f"data_{key}": v for key, v in ev.data.items()})
        return seq

    def _event(self, bus: RunBus, robot: str, tick: int, t: float, kind: str, detail: str,
               **extra: Any) -> None:
        self._put(bus, "event", None, {"robot": robot, "tick": tick, "t_s": t, "kind": kind,
                                       "detail": detail, **extra})

    def _write_link_stats(self, folder: Path, devices: Mapping[str, Device], bus: RunBus,
                          clock: Clock) -> None:
        stats = {name: dev.link_stats() for name, dev in devices.items()}
        stats = {k: v for k, v in stats.items() if v}
        if stats:
            (folder / "link_stats.json").write_text(json.dumps(stats, indent=2) + "\n",
                                                    encoding="utf-8")
        for name, dev in devices.items():
            for ev in dev.drain_events():
                self._event(bus, name, -1, clock.now(), ev.kind, ev.detail)

    @staticmethod
    def _stop_all(devices: Mapping[str, Device]) -> None:
        for dev in devices.values():
            try:
                dev.stop()
            except Exception:  # noqa: BLE001 - a dead link must not keep the others moving
                pass


def _plain_without_extends(doc: Node) -> Any:
    value = dict(doc.plain())
    value.pop("extends", None)
    return value


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
