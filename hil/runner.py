"""The one loop: pose source → states on the bus → agents → devices → (sim) world step.

One ``Runner`` runs every (case, controller) of an experiment, each in its own result folder,
and writes ``summary.json`` (see the README for the contract) when done or interrupted.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Mapping
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import yaml
import zenoh

from drivers.base import Device
from drivers.errors import DeviceError, SafetyStop
from drivers.factory import open_device
from hil import control_file
from hil.affinity import pinned
from hil.agent_host import AgentHost, Answer
from hil.agent_proc import AgentProcesses, groups_of
from hil.bus import (
    AgentPort,
    AgentSession,
    BusEndpoints,
    BusTimeoutError,
    Pulled,
    RunBus,
    decode,
    poll_until,
    zenoh_config,
)
from hil.bus_watch import BusWatch
from hil.clock import Clock, SimClock, WallClock
from hil.device_io import DeviceIO
from hil.errors import ConfigError, HilError
from hil.experiment import Experiment
from hil.faults import DEVICE_FAULTS, FaultPlan, FaultSection
from hil.lab import Lab, load_lab
from hil.pose_sources import PoseContext, PoseSpec, checked, lab_pose_source
from hil.recorder import RunRecorder, read_run
from hil.safety import SafetyLayer, SafetySection, tightened
from hil.studies.base import AgentLogic, Check, RunResult, RunSpec, case_rng
from hil.summary import write_summary
from hil.verifier import verify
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
    #: Replace an earlier result in ``out`` (otherwise a folder holding one is refused).
    overwrite: bool = False
    endpoints: BusEndpoints | None = None
    #: Lockstep waits longer than this mean a peer is gone [s].
    lockstep_timeout_s: float = 10.0
    #: Serve the run live on the Foxglove WebSocket protocol at ``HOST:PORT`` (None: not).
    live: str | None = None
    #: Where the agents run: ``inline`` (in this process, one bus session), ``process`` (one
    #: ``hil agent`` process per robot, over the bus: hil/agent_proc.py) or ``external``
    #: (the same, started by hand: ``hil agent --run RUN_ID --robot NAME``, on any host).
    agents: str = "inline"
    #: How long agent processes may take to join [s] (None: 30 s spawned, 300 s external).
    join_timeout_s: float | None = None
    #: With ``agents="process"``: how many processes share the robots (None: one per robot).
    agent_processes: int | None = None
    #: What of the router's refusals become events (hil/bus_watch.py): ``logins`` (sessions
    #: turned away: no cost per sample), ``acl`` (also puts the ACL drops: zenoh then traces
    #: every message it checks, a cost per sample), or ``off``.
    bus_watch: str = "logins"
    #: Pin the run's process to this CPU (hil/affinity.py; None: not).
    cpu: int | None = None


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
    #: The error that ended the run, re-raised after the summary when it is the user's input.
    error: BaseException | None = None
    #: Safety interventions: robot → kind → count.
    safety: dict[str, dict[str, int]] = field(default_factory=dict)
    #: The post-run verifier's findings (hil/verifier.py).
    verifier: dict[str, Any] = field(default_factory=dict)
    #: Agent processes: robot → how their answers' Zenoh timestamps compared with this
    #: host's clock (``AgentProcesses.clock_offsets``).
    agents: dict[str, dict[str, float]] = field(default_factory=dict)


class _Tap:
    """The recorder's subscription to everything under the run prefix, counted per tick: a
    pulled channel of the runner's own session (what the runner puts is in it when the put
    returns; what agent processes put comes through the router), read on the runner's
    thread only."""

    #: Samples between two pulls, lossless (the runner pulls every tick; a full channel would
    #: hold up the runner's put rather than lose a record).
    CAPACITY = 1 << 18

    def __init__(self, session: Any, prefix: str,
                 check: Callable[[zenoh.Sample], str | None]) -> None:
        self.prefix = prefix
        self._check = check
        self.rejections: list[str] = []  # samples that are not the run's: events, not data
        self._pending: list[tuple[str, dict[str, Any], bytes]] = []
        self._counts: dict[tuple[str, int], int] = {}
        self._hello: set[str] = set()
        self._sub = Pulled(session, f"{prefix}/**", self.CAPACITY, lossless=True)

    def _pull(self) -> None:
        self._sub.pump(self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        reason = self._check(sample)
        if reason is not None:
            self.rejections.append(f"{sample.key_expr}: {reason}")
            return
        kind = str(sample.key_expr)[len(self.prefix) + 1:].split("/", 1)[0]
        if kind in ("tick", "want"):
            return  # the agent processes' barrier: the command rows record what was asked
        raw = sample.payload.to_bytes()
        msg = decode(raw)
        if msg.get("hello"):
            self._hello.add(f"{kind}/{msg.get('robot', '')}")
        else:
            self._pending.append((kind, msg, raw))
            key = (kind, int(msg.get("tick", -1)))
            self._counts[key] = self._counts.get(key, 0) + 1

    @property
    def hello(self) -> set[str]:
        """The ``kind/robot`` of every hello heard so far (the join handshake)."""
        self._pull()
        return self._hello

    def wait_all(self, sent: Mapping[int, Mapping[str, int]], timeout_s: float) -> bool:
        """Wait until every message counted in ``sent`` (tick → kind → n) has arrived (the
        end-of-run barrier)."""
        return poll_until(self._pull, lambda: all(
            self._counts.get((kind, tick), 0) >= n
            for tick, kinds in sent.items() for kind, n in kinds.items()), timeout_s)

    def wait_counts(self, tick: int, expected: Mapping[str, int], timeout_s: float) -> bool:
        return poll_until(self._pull, lambda: all(
            self._counts.get((k, tick), 0) >= n for k, n in expected.items()), timeout_s)

    def drain_rejections(self) -> list[str]:
        self._pull()
        out, self.rejections = self.rejections, []
        return out

    def drain(self, upto: int | None = None) -> list[tuple[str, dict[str, Any], bytes]]:
        """Received messages (kind, decoded, the bytes as received) in a deterministic order
        (tick, kind, robot, sequence); with ``upto``, only those of ticks up to it."""
        self._pull()
        if upto is None:
            items, self._pending = self._pending, []
        else:
            items = [m for m in self._pending if int(m[1].get("tick", -1)) <= upto]
            self._pending = [m for m in self._pending if int(m[1].get("tick", -1)) > upto]
        items.sort(key=lambda km: (int(km[1].get("tick", -1)), KIND_ORDER.get(km[0], 9),
                                   str(km[1].get("robot", "")), int(km[1].get("seq", 0))))
        return items

    def close(self) -> None:
        self._sub.undeclare()


class _Interrupt:
    """SIGINT, SIGTERM and SIGHUP set a flag the loop checks every tick, so the run stops
    cleanly; outside the loop (opening devices) and on a second signal they raise
    KeyboardInterrupt at once. ``cause`` names the signal for the events."""

    SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")

    def __init__(self) -> None:
        self.flag = threading.Event()
        self.cause = ""
        self.in_loop = False
        self.requested_unix_s: float | None = None  # when a remote stop was sent

    def set(self, cause: str, requested_unix_s: float | None = None) -> None:
        self.cause = cause
        self.requested_unix_s = requested_unix_s
        self.flag.set()

    @contextmanager
    def installed(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def handler(signum: int, frame: FrameType | None) -> None:
            again = self.flag.is_set()
            self.set(signal.Signals(signum).name)
            if again or not self.in_loop:
                raise KeyboardInterrupt(self.cause)

        old = {name: signal.signal(getattr(signal, name), handler) for name in self.SIGNALS}
        try:
            yield
        finally:
            for name, previous in old.items():
                signal.signal(getattr(signal, name), previous)


def _progress(total: int, enabled: bool | None, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, disable=(None if enabled is None else not enabled), desc=desc,
                unit="tick", leave=False, dynamic_ncols=True)


class Runner:
    def __init__(self, exp: Experiment, options: RunOptions) -> None:
        self.exp = exp
        self.opts = options
        self._tick, self._t = -1, 0.0  # where the loop is: stops are recorded there
        self._stop_recorded = False
        self.seed = exp.seed if options.seed is None else options.seed
        self.interrupt = _Interrupt()
        self.lab: Lab | None = None
        pose: PoseSpec = exp.pose
        if options.backend == "hardware":
            if options.lab is None:
                raise HilError("--backend hardware needs --lab LAB.yaml naming each robot's "
                               "device")
            self.lab = load_lab(options.lab, exp.robots)
            if options.endpoints is None:
                options.endpoints = self.lab.endpoints()
            pose = lab_pose_source(self.lab) or pose
        elif options.backend != "sim":
            raise HilError(f"unknown backend '{options.backend}' (sim or hardware)")
        self.pose = checked(pose, self._pose_context(pose))
        self.limits: SafetySection = exp.safety
        if self.lab is not None:
            try:
                self.limits = tightened(exp.safety, self.lab.spec.safety, str(self.lab.path))
            except ConfigError as exc:
                raise self.lab.doc.place(exc) from None
        self.safety = SafetyLayer(self.limits)
        self.faults = FaultPlan(list(exp.faults))
        self._dead: set[str] = set()
        self.run_id = f"{exp.name}-{uuid.uuid4().hex[:8]}"
        self.on_tick: Callable[[RunSpec, int], None] | None = None
        self._sent_at: dict[int, dict[str, int]] = {}  # tick → kind → messages put
        self._io: DeviceIO | None = None  # the loop's device I/O threads
        self._host: AgentHost | None = None  # inline agents
        self._procs: AgentProcesses | None = None  # agent processes (--agents process)
        if options.bus_watch not in ("off", "logins", "acl"):
            raise HilError(f"--bus-watch {options.bus_watch}: off, logins or acl")
        self._watch: BusWatch | None = None
        if options.agents not in ("inline", "process", "external"):
            raise HilError(f"--agents {options.agents}: inline, process or external")
        if options.agents != "inline":
            for f in exp.faults:
                if f.kind == "killed_agent" and f.duration_s is not None:
                    raise HilError(f"{exp.path}: faults: a killed_agent fault with duration_s "
                                   "needs --agents inline (a killed agent process stays dead)")

    def _pose_context(self, pose: PoseSpec, world: World | None = None,
                      devices: Mapping[str, Device] | None = None) -> PoseContext:
        from_lab = self.lab is not None and pose.node.file == self.lab.doc.file
        base = self.lab.folder if from_lab and self.lab is not None else self.exp.path.parent
        return PoseContext(backend=self.opts.backend, node=pose.node, robots=self.exp.robots,
                           study=self.exp.study, base_dir=base, world=world, devices=devices,
                           lab=self.lab)

    def _lab_device(self, name: str) -> str:
        assert self.lab is not None
        return self.lab.devices[name]

    def _put(self, bus: RunBus, kind: str, robot: str | None, msg: dict[str, Any]) -> None:
        """Publish and count, so the lockstep barrier knows what the recorder must receive."""
        self._count_sent(kind, int(msg.get("tick", -1)))
        bus.put(bus.key(kind, robot), msg)

    def _count_sent(self, kind: str, tick: int) -> None:
        per_tick = self._sent_at.setdefault(tick, {})  # a tick's own counts: no rescan of all
        per_tick[kind] = per_tick.get(kind, 0) + 1

    # -------------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Every run of the experiment; whatever happens, ``summary.json`` ends true.

        A run that raises is recorded ``failed`` with a one-line reason and its traceback in
        ``error.log``; the next run goes on. Bad input (a ``ConfigError``, a device string that
        does not open) is re-raised after the summary is written, for the CLI's exit 2.
        """
        out = prepare_folder(self.opts.out, self.opts.overwrite)
        resolved = out / "experiment.resolved.yaml"
        doc = _plain_without_extends(self.exp.doc)
        doc["seed"] = self.seed  # the seed actually used (--seed overrides the file's)
        resolved.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
        outcomes: list[RunOutcome] = []
        status = "completed"
        self._write_summary(outcomes, "running", partial=True)
        with _Guardian(out / "summary.json"), self.interrupt.installed(), pinned(self.opts.cpu):
            for spec in self.exp.study.runs():
                going = RunOutcome(spec, "running", self.opts.out / spec.label)
                self._write_summary([*outcomes, going], "running", partial=True)
                outcome = self._run_guarded(spec)
                outcomes.append(outcome)
                if outcome.status == "interrupted":
                    status = "interrupted"
                    break
                if outcome.status == "failed":
                    status = "failed"
                    if outcome.error is not None:
                        self._write_summary(outcomes, "failed")
                        raise outcome.error
                self._write_summary(outcomes, "running", partial=True)
            return self._write_summary(outcomes, status)

    def _run_guarded(self, spec: RunSpec) -> RunOutcome:
        folder = self.opts.out / spec.label
        try:
            return self.run_one(spec)
        except KeyboardInterrupt:
            return RunOutcome(spec, "interrupted", folder,
                              detail=f"stopped by {self.interrupt.cause or 'the user'}")
        except (ConfigError, _SetupError) as exc:
            return RunOutcome(spec, "failed", folder, detail=str(exc), error=exc)
        except Exception as exc:  # noqa: BLE001 - the failure envelope: record, never lie
            return RunOutcome(spec, "failed", folder, detail=self._log_failure(exc))

    def _log_failure(self, exc: BaseException) -> str:
        """Append the traceback to ``error.log``; the one-line reason for the summary."""
        import traceback

        log = self.opts.out / "error.log"
        with log.open("a", encoding="utf-8") as fh:
            fh.write("".join(traceback.format_exception(exc)))
        text = str(exc).splitlines()[0] if str(exc) else ""
        reason = text if isinstance(exc, HilError | DeviceError) else \
            f"{type(exc).__name__}: {text}" if text else type(exc).__name__
        return f"{reason} (traceback in {log.name})"

    def _write_summary(self, outcomes: list[RunOutcome], status: str,
                       partial: bool = False) -> dict[str, Any]:
        results = [RunResult(o.spec, o.metrics, o.paper) for o in outcomes
                   if o.status == "completed"]
        checks: list[Check] = []
        if not partial:
            try:
                checks = self.exp.study.checks(results)
            except Exception as exc:  # noqa: BLE001 - a broken check must not lose the runs
                checks = [Check("the paper's checks could be computed", False,
                                self._log_failure(exc))]
        for o in outcomes:
            if o.status == "failed":
                checks.append(Check(f"{o.spec.label} ran to the end", False, o.detail))
        summary = {
            "experiment": self.exp.name,
            "backend": self.opts.backend,
            "seed": self.seed,
            "experiment_file": str(self.exp.path.resolve()),
            "status": "running" if partial else status,
            **({"pid": os.getpid()} if partial else {}),
            "runs": [{"case": o.spec.case, "controller": o.spec.controller,
                      "metrics": o.metrics, "paper": o.paper, "status": o.status,
                      "folder": o.folder.name, "wall_time_s": round(o.wall_time_s, 3),
                      "missed_deadlines": o.missed_deadlines,
                      **({"detail": o.detail} if o.detail else {}),
                      **({"safety": o.safety} if o.safety else {}),
                      **({"verifier": o.verifier} if o.verifier else {}),
                      **({"agents": o.agents} if o.agents else {})}
                     for o in outcomes],
            "checks": [c.as_dict() for c in checks],
        }
        return write_summary(self.opts.out / "summary.json", summary)

    # -------------------------------------------------------------------------------------
    def run_one(self, spec: RunSpec) -> RunOutcome:
        exp, opts = self.exp, self.opts
        self._sent_at = {}
        self._tick, self._t, self._stop_recorded = -1, 0.0, False
        self.safety = SafetyLayer(self.limits)  # fresh per run: its counts are the run's
        self.faults = FaultPlan(list(exp.faults))
        self._dead = set()
        folder = opts.out / spec.label
        wall0 = time.perf_counter()
        sim = opts.backend == "sim"
        clock: Clock = SimClock() if sim and not opts.realtime else WallClock()
        # the same disturbance sequence for every controller of a case: a fair comparison
        rng = case_rng(self.seed, spec.case)
        world: World | None = exp.study.build_world(spec, rng) if sim else None
        agents = exp.study.agents(spec)
        meta = {"experiment": exp.name, "case": spec.case, "controller": spec.controller,
                "backend": opts.backend, "seed": self.seed, "period_s": exp.period_s}
        recorder = RunRecorder(folder, spec, meta, live=opts.live, experiment=exp)
        outcome = RunOutcome(spec, "completed", folder)
        devices: dict[str, Device] = {}  # filled as they open: a failure stops those open
        with ExitStack() as stack:
            stack.callback(recorder.close)
            bus, tap, ports = self._open_bus(stack, spec, agents)
            # devices last in, first out: they are stopped and closed before the bus goes
            self._open_devices(stack, devices, clock, world)
            check_commands(agents, devices)
            check_faults(self.exp.faults, devices)
            if world is None:  # hardware: a fresh plant is where it starts; a real arm is not
                self._to_start_pose(spec, devices, outcome.folder)
            pose = self.pose.kind.build(self.pose.config,
                                        self._pose_context(self.pose, world, devices))
            pose.open()
            stack.callback(pose.close)
            if any(f.kind == "duplicate_marker" for f in self.exp.faults) and \
                    not hasattr(pose, "duplicate_markers"):
                raise _SetupError("a duplicate_marker fault needs the camera pose source on the "
                                  "sim backend (it draws a second copy of the marker)")
            recorder.watch_camera(pose)  # camera frames and detections on /camera/*, if any
            self._drive(spec, clock, world, agents, ports, devices, pose, bus, tap, recorder,
                        outcome)
        outcome.wall_time_s = time.perf_counter() - wall0
        return self._score(spec, folder, outcome)

    def _open_bus(self, stack: ExitStack, spec: RunSpec, agents: list[AgentLogic]) -> tuple[
            RunBus, _Tap, dict[str, AgentPort]]:
        """The run's bus (stop requests heard, its control file written), the recorder's tap
        and the agents (inline ports, or ``hil agent`` processes), joined."""
        prefix = f"hil/{self.run_id}/{spec.label}"
        process = self.opts.agents != "inline"
        # by hand (external), one robot per process: ``hil agent --run RUN --robot NAME``
        per = self.opts.agent_processes if self.opts.agents == "process" else None
        groups = groups_of([a.robot for a in agents], per) if process else []
        self._watch = None
        if self.opts.bus_watch != "off":  # opened first: it outlives the router it reads
            self._watch = BusWatch(acl=self.opts.bus_watch == "acl")
            stack.callback(self._watch.close)
        bus = stack.enter_context(RunBus(prefix, self.opts.endpoints, agent_groups=groups))
        if self._watch is not None:
            self._watch.attach(bus)
        bus.on_stop(lambda msg: self.interrupt.set(str(msg.get("by", "hil stop")),
                                                   msg.get("t_unix_s")))
        for path in control_file.write(self.opts.out, self.run_id, prefix,
                                       bus.control_endpoints()):
            stack.callback(path.unlink, missing_ok=True)
        peer = bus.peer_endpoints()
        tap = _Tap(bus.session, prefix, bus.check)
        stack.callback(tap.close)
        bus.watch_liveliness()
        ports: dict[str, AgentPort] = {}
        self._host, self._procs = None, None
        if process:
            self._procs = AgentProcesses(bus, groups, self.opts.out / spec.label)
            stack.callback(self._procs.close)
            study = type(self.exp.study)
            spawn = self.opts.agents == "process"
            joins = self._procs.start(self.exp.path, (self.exp.study.name,
                                                      f"{study.__module__}:{study.__qualname__}"),
                                      spec.label, self.seed, spawn=spawn, run_id=self.run_id)
            if not spawn:
                robots = " ".join(a.robot for a in agents)
                print(f"hil: {spec.label} waits for its agents: for R in {robots}; do hil agent "
                      f"--run {self.run_id} --robot $R & done  (another host: hil agent --join "
                      f"<a copy of {joins[0].parent}/R.json> --connect tcp/<this host>:<port>)",
                      file=sys.stderr, flush=True)
        else:
            ports = self._open_ports(stack, agents, bus, peer, prefix)
            self._host = AgentHost(agents, ports, self.faults)
        self._join(bus, tap, agents, ports)
        for agent in agents:
            if not bus.wait_liveliness(agent.robot, True, self.opts.lockstep_timeout_s):
                raise HilError(f"bus: agent {agent.robot}'s liveliness token did not reach the "
                               "runner")
        return bus, tap, ports

    def _drive(self, spec: RunSpec, clock: Clock, world: World | None,
               agents: list[AgentLogic], ports: Mapping[str, AgentPort],
               devices: Mapping[str, Device], pose: Any, bus: RunBus, tap: _Tap,
               recorder: RunRecorder, outcome: RunOutcome) -> None:
        """The loop; whatever ends it, every robot is stopped and everything is recorded."""
        self._io = DeviceIO(devices)
        try:
            self.interrupt.in_loop = True
            clock.start()  # time 0 once bus, devices and pose source are ready
            self._loop(spec, clock, world, agents, ports, devices, pose, bus, tap, recorder,
                       outcome)
        except SafetyStop as exc:
            outcome.status, outcome.detail = "failed", f"safety stop: {exc}"
            self._stop_robots(devices, bus, f"safety stop: {exc}")
            self._event(bus, "", self._tick, clock.now(), "safety_stop", str(exc))
        except (HilError, DeviceError, BusTimeoutError) as exc:
            outcome.status, outcome.detail = "failed", str(exc)
            self._stop_robots(devices, bus, f"error: {exc}")
            self._event(bus, "", self._tick, clock.now(), "error", str(exc))
        finally:
            self.interrupt.in_loop = False
            self._io.close()
            self._io = None
            self._stop_robots(devices, bus, "end of the run")
            self._bus_rejections(self._tick, clock.now(), {}, tap, bus)
            self._write_link_stats(outcome.folder, devices, bus, clock)
            self._agent_clocks(bus, clock, outcome)
            tap.wait_all(self._sent_at, timeout_s=2.0)  # the last events reach the tap
            for kind, msg, raw in tap.drain():
                recorder.record(kind, msg, raw)
            recorder.flush()
        outcome.missed_deadlines = clock.missed_deadlines
        outcome.safety = self.safety.counts

    def _agent_clocks(self, bus: RunBus, clock: Clock, outcome: RunOutcome) -> None:
        """The agent processes' clocks as their answers' Zenoh timestamps showed them: in the
        summary and, per robot, an ``agent_clock`` event of the recording."""
        if self._procs is None:
            return
        outcome.agents = self._procs.clock_offsets()
        for robot, seen in outcome.agents.items():
            self._event(bus, robot, -1, clock.now(), "agent_clock",
                        f"answers arrived {seen['median_s'] * 1e3:.3g} ms (median) after their "
                        "Zenoh timestamp: clock offset plus one-way latency", **seen)

    def _score(self, spec: RunSpec, folder: Path, outcome: RunOutcome) -> RunOutcome:
        """The verifier's findings and the paper's metrics, from the recorded tables."""
        data = read_run(folder, spec)
        outcome.verifier = verify(data, self.limits)
        if data.states:
            outcome.metrics = self.exp.study.metrics(data)
        outcome.paper = self.exp.study.paper_values(spec)
        return outcome

    def _open_ports(self, stack: ExitStack, agents: list[AgentLogic], bus: RunBus,
                    peer: BusEndpoints, prefix: str) -> dict[str, AgentPort]:
        """Each agent's bus port, subscribed to its inputs through its links' schedules; the
        agents of this process share the runner's own Zenoh session."""
        ports: dict[str, AgentPort] = {}
        shared = AgentSession(peer, prefix, session=bus.session)
        stack.callback(shared.close)
        for agent in agents:
            links = {src: asdict(self.exp.link(src, agent.robot))
                     for src in agent.state_inputs if src != agent.robot}
            port = AgentPort(agent.robot, peer, prefix, state_inputs=agent.state_inputs,
                             aux_inputs=agent.aux_inputs, links=links, seed=self.seed,
                             session=shared)
            stack.callback(port.close)
            ports[agent.robot] = port
        return ports

    def _to_start_pose(self, spec: RunSpec, devices: Mapping[str, Device],
                       folder: Path) -> None:
        """Start the CAN log of every device that keeps one, and move every robot that has a
        start pose and can move there (``move_to``) before the controller starts."""
        for name, dev in devices.items():
            start_log = getattr(dev, "start_can_log", None)
            if start_log is not None:
                start_log(folder / f"can_{name}.asc")
            pose = self.exp.study.start_pose(spec, name)
            move_to = getattr(dev, "move_to", None)
            if pose is not None and move_to is not None:
                reached = move_to(pose, tol_rad=0.01, timeout_s=15.0,
                                  period_s=self.exp.period_s)
                dev.emit("start_pose", f"moved to {[round(q, 4) for q in reached]} rad before "
                         "the controller", **{f"q{i + 1}_rad": q for i, q in enumerate(reached)})

    def _open_devices(self, stack: ExitStack, devices: dict[str, Device], clock: Clock,
                      world: World | None) -> None:
        """Open every robot's device (its fake on the sim backend, the lab's on hardware)."""
        for name in self.exp.robots:
            url = self.exp.sim_device[name] if world is not None else self._lab_device(name)
            context: dict[str, Any] = {"clock": clock}
            if world is not None:
                context.update(plant=world.plants.get(name), world=world)
            try:
                devices[name] = open_device(url, name=name, **context)
            except (DeviceError, ValueError, OSError) as exc:
                raise _SetupError(f"robot {name}: cannot open device '{url}': "
                                 f"{getattr(exc, 'message', exc)}") from None
            stack.callback(devices[name].close)

    def _join(self, bus: RunBus, tap: _Tap, agents: list[AgentLogic],
              ports: Mapping[str, AgentPort]) -> None:
        """Send hello samples until every subscriber has seen one: no first sample is lost."""
        procs = self._procs
        # an agent process starts Python and loads the experiment first; by hand, longer
        wait_s = self.opts.lockstep_timeout_s
        if procs is not None:
            wait_s = self.opts.join_timeout_s or (30.0 if self.opts.agents == "process"
                                                  else 300.0)
        deadline = time.monotonic() + wait_s
        robots = sorted({s for a in agents for s in a.state_inputs} | set(self.exp.robots))
        # every agent may publish aux: the tap must hear each of those sessions too
        wanted = {f"state/{r}" for r in robots} | {f"aux/{a.robot}" for a in agents}
        while True:
            for r in robots:
                bus.put(bus.key("state", r), {"robot": r, "hello": True, "tick": -1, "t_s": 0})
            for r, port in ports.items():
                port.publish_aux({"robot": r, "hello": True, "tick": -1, "t_s": 0})
            if procs is not None:
                procs.hello()
            time.sleep(0.005)
            ready = all(p.states.joined() and p.aux.joined() for p in ports.values()) and \
                (procs is None or procs.joined())
            if ready and wanted <= tap.hello:
                return
            failed = procs.failed_to_start() if procs is not None else None
            if failed is not None:
                raise HilError(failed)
            if time.monotonic() > deadline:
                raise HilError("bus: agents did not join the run's Zenoh session in time")

    def _loop(self, spec: RunSpec, clock: Clock, world: World | None, agents: list[AgentLogic],
              ports: Mapping[str, AgentPort], devices: Mapping[str, Device], pose: Any,
              bus: RunBus, tap: _Tap, recorder: RunRecorder, outcome: RunOutcome) -> None:
        dt = self.exp.period_s
        lockstep = clock.lockstep
        wait_s = self.opts.lockstep_timeout_s if lockstep else 0.5 * dt
        prev: dict[str, dict[str, float]] = {}
        ticks = self.exp.ticks
        bar = _progress(ticks + 1, self.opts.progress, spec.label)
        seq = 0
        stats_every = max(1, int(round(1.0 / dt)))
        try:
            for k in range(ticks + 1):
                t = clock.now() if not lockstep else k * dt
                self._tick, self._t = k, t
                self._faults_at(k, t, devices, bus, pose, ports)
                self._watch_agents(k, t, agents, bus)
                self._publish_states(k, t, self.faults.reading(t, pose.read(t)), prev, bus)
                for robot, kind, detail in pose.drain_events():
                    self._event(bus, robot, k, t, kind, detail)
                if k < ticks:
                    self._agents_step(k, t, agents, devices, bus, wait_s, lockstep, prev)
                    seq = self._device_events(k, t, devices, bus, seq)
                    self._bus_rejections(k, t, ports, tap, bus)
                    if k % stats_every == 0:
                        self._link_stats(k, t, devices, bus)
                self._record_tick(k, ticks, lockstep, wait_s, tap, recorder)
                bar.update(1)
                if self.on_tick is not None:
                    self.on_tick(spec, k)
                if self.interrupt.flag.is_set():
                    outcome.status = "interrupted"
                    self._interrupted(k, t, devices, bus)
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

    def _record_tick(self, k: int, ticks: int, lockstep: bool, wait_s: float, tap: _Tap,
                     recorder: RunRecorder) -> None:
        """Record what the tap received of a complete tick and commit the period. On the wall
        clock that is tick ``k`` (waited for up to a period: a kill loses at most it). In
        lockstep it is tick ``k - 1``, whose samples are in by now: no round trip to the tap
        every tick, and every drain still holds whole ticks in their order (the same tables)."""
        last = k == ticks
        done = k if not lockstep or last else k - 1
        first = done - 1 if lockstep and last else done  # lockstep's last tick completes two
        for tick in range(max(first, 0), done + 1):
            ok = tap.wait_counts(tick, self._sent_at.get(tick, {}),
                                 wait_s if lockstep else self.exp.period_s)
            if not ok and lockstep:
                raise BusTimeoutError(f"bus: the recorder did not receive tick {tick}")
        for kind, msg, raw in tap.drain(upto=done if lockstep else None):
            recorder.record(kind, msg, raw)
        recorder.flush()

    def _publish_states(self, k: int, t: float, reading: Mapping[str, Mapping[str, float]],
                        prev: dict[str, dict[str, float]], bus: RunBus) -> None:
        """Each robot's state of tick ``k`` on the bus; a robot the pose source did not see
        keeps its last state, marked stale."""
        for name in self.exp.robots:
            r = reading.get(name)
            if r is None:
                if name not in prev:
                    raise HilError(f"robot {name} was not seen by the pose source at "
                                   f"t = {t:.3f} s")
                r = {**prev[name], "stale": 1.0}
            state = self.exp.study.state_from_reading(name, r, prev.get(name),
                                                      self.exp.period_s)
            prev[name] = state
            self._put(bus, "state", name, {"robot": name, "tick": k, "t_s": t, **state})

    def _link_stats(self, k: int, t: float, devices: Mapping[str, Device], bus: RunBus) -> None:
        for name, dev in devices.items():
            stats = dev.link_stats()
            if stats:
                self._put(bus, "link_stats", name, {"robot": name, "tick": k, "t_s": t, **stats})

    def _interrupted(self, k: int, t: float, devices: Mapping[str, Device], bus: RunBus) -> None:
        """A signal or ``hil stop``: every robot stopped, the stop recorded with its cause (and,
        for a remote stop, how long after it was sent)."""
        cause = self.interrupt.cause or "the user"
        self._stop_robots(devices, bus, f"interrupted by {cause}")
        sent = self.interrupt.requested_unix_s
        latency = {} if not isinstance(sent, float) else \
            {"latency_s": round(time.time() - sent, 4)}
        self._event(bus, "", k, t, "interrupted", f"stopped by {cause}", **latency)

    def _agents_step(self, k: int, t: float, agents: list[AgentLogic],
                     devices: Mapping[str, Device], bus: RunBus, wait_s: float, lockstep: bool,
                     states_now: Mapping[str, Mapping[str, float]]) -> None:
        """Every agent's answer of tick ``k`` (inline, or from its process), through the safety
        layer, to every device at once."""
        answers = self._answers(k, t, agents, bus, wait_s, lockstep)
        jobs = []
        for agent in agents:
            answer = answers[agent.robot]
            if answer.aux_sent:
                self._count_sent("aux", k)
            if answer.late:
                self._event(bus, agent.robot, k, t, "late_state", ", ".join(answer.late))
            device = devices.get(agent.robot)
            cmd = self._resolve(answer, device, k, t, bus, lockstep)
            seen = _own_stale(states_now, agent.robot) if agent.robot in answer.late \
                else states_now
            jobs.append(self._command(agent, k, t, cmd, device, bus, seen))
        self._apply(jobs, devices, bus)

    def _answers(self, k: int, t: float, agents: list[AgentLogic], bus: RunBus, wait_s: float,
                 lockstep: bool) -> dict[str, Answer]:
        """Tick ``k``'s answers: the inline agents stepped here, or the agent processes'
        answers as they came by the deadline (lockstep: the lockstep timeout)."""
        if self._host is not None:
            return {a.robot: a for a in self._host.step(k, t, wait_s, lockstep, self._dead)}
        procs = self._procs
        assert procs is not None
        sent = procs.tick(k, t, wait_s, lockstep, self._dead)
        budget = self.opts.lockstep_timeout_s if lockstep else self._deadline_s()
        robots = [a.robot for a in agents if a.robot not in self._dead]
        got = procs.gather(k, robots, sent + budget, bus.alive)
        out = {}
        for agent in agents:
            r = agent.robot
            if r in got:
                out[r] = got[r]
            elif r in self._dead or r not in bus.alive:
                self._lose(r, k, t, bus)
                out[r] = Answer(r, k, reason="agent_dead")
            elif lockstep:
                raise BusTimeoutError(f"bus: agent {r} did not answer tick {k}")
            else:
                out[r] = Answer(r, k, reason="missed_tick", compute_s=budget)
        return out

    def _deadline_s(self) -> float:
        return self.limits.agent_deadline_s or 0.5 * self.exp.period_s

    def _resolve(self, answer: Answer, device: Device | None, k: int, t: float, bus: RunBus,
                 lockstep: bool) -> dict[str, float]:
        """The answer's command, or zeros (its robot stops) for a dead agent, one without a
        first sample of a robot it reads (``no_state``), or one that missed its tick."""
        zeros = dict.fromkeys(device.required_command_keys() if device else (), 0.0)
        if answer.reason == "agent_dead" or answer.robot in self._dead:
            return {**zeros, "agent_dead": 1.0}
        if answer.reason == "no_state":
            return {**zeros, "no_state": float(len(answer.missing))}
        late = answer.reason == "missed_tick" or \
            (not lockstep and answer.compute_s > self._deadline_s())
        if answer.cmd is not None and not late:
            return answer.cmd
        self._event(bus, answer.robot, k, t, "agent_missed_tick",
                    f"no command within {self._deadline_s():.3g} s (took "
                    f"{answer.compute_s:.3g} s): the robot is stopped for the tick "
                    f"({self.limits.on_agent_late})")
        if self.limits.on_agent_late == "abort":
            raise HilError(f"agent {answer.robot} missed tick {k} (t = {t:.3f} s)")
        return {**zeros, "agent_missed": 1.0}

    def _command(self, agent: AgentLogic, k: int, t: float, cmd: dict[str, float],
                 device: Device | None, bus: RunBus,
                 states_now: Mapping[str, Mapping[str, float]]) -> tuple[
            dict[str, Any], Device | None, dict[str, float]]:
        """Check the command against the device and pass it through the safety layer: the
        command row (what was asked), the device and what to send it."""
        if device is not None:
            missing = [key for key in device.required_command_keys() if key not in cmd]
            if missing:
                raise HilError(f"robot {agent.robot}: {type(agent).__name__}'s command at "
                               f"tick {k} lacks {', '.join(missing)} (its device "
                               f"'{device.kind}' needs them)")
        sent = cmd
        msg: dict[str, Any] = {"robot": agent.robot, "tick": k, "t_s": t, **cmd}
        if self.safety.active:
            sent, notes = self.safety.filter(agent.robot, cmd, device, states_now,
                                             self.exp.period_s)
            for note in notes:
                self._event(bus, note.robot, k, t, f"safety_{note.kind}", note.detail)
            if notes:
                msg["safety_interventions"] = float(len(notes))
        return msg, device, sent

    def _apply(self, jobs: list[tuple[dict[str, Any], Device | None, dict[str, float]]],
               devices: Mapping[str, Device], bus: RunBus) -> None:
        """Every command to its device at once (``DeviceIO``), recorded in the agents' order
        with what was applied; the first device error is raised once all are recorded."""
        io = self._io if self._io is not None else DeviceIO(devices)
        results = io.apply_all([(dev, sent) for _, dev, sent in jobs])
        error: BaseException | None = None
        for (msg, _, _), applied in zip(jobs, results, strict=True):
            if isinstance(applied, BaseException):
                error = error or applied
                continue
            msg.update({f"applied_{key}": v for key, v in applied.items()})
            self._put(bus, "cmd", msg["robot"], msg)
        if error is not None:
            raise error

    def _watch_agents(self, k: int, t: float, agents: list[AgentLogic], bus: RunBus) -> None:
        """An agent whose liveliness token went (its process died) has its robot stopped for
        the rest of the run, or ends the run (``safety.on_agent_lost``)."""
        for agent in agents:
            if agent.robot not in bus.alive:
                self._lose(agent.robot, k, t, bus)

    def _lose(self, robot: str, k: int, t: float, bus: RunBus) -> None:
        if robot in self._dead:
            return
        self._dead.add(robot)
        self._event(bus, robot, k, t, "agent_lost", "liveliness token gone: the robot is "
                    f"stopped ({self.limits.on_agent_lost})", detected_unix_s=time.time())
        if self.limits.on_agent_lost == "abort":
            raise HilError(f"agent {robot} lost (its liveliness token went) at t = {t:.3f} s")

    def _faults_at(self, k: int, t: float, devices: Mapping[str, Device], bus: RunBus,
                   pose: Any, ports: Mapping[str, AgentPort]) -> None:
        """Start and end the experiment's injected faults due at ``t``; each is an event."""
        start, end = self.faults.transitions(t)
        duplicates = getattr(pose, "duplicate_markers", None)
        for f in start:
            self._event(bus, f.robot or "", k, t, "fault_start", f"{f.kind} injected",
                        fault=f.kind)
            if f.kind in DEVICE_FAULTS and f.robot is not None:
                devices[f.robot].inject_fault(f.kind)
            elif f.kind == "killed_agent" and f.robot is not None:
                if self._procs is not None:
                    self._procs.kill(f.robot)  # SIGKILL: the router sees the process go
                else:
                    ports[f.robot].drop_liveliness()  # as its process dying would
                bus.wait_liveliness(f.robot, False, 2.0)  # seen at this tick: deterministic
            elif f.kind == "foreign_state" and f.robot is not None:
                forge_samples(bus, f.robot, k, t)
            elif f.kind == "duplicate_marker" and duplicates is not None:
                duplicates.add(f.robot)
        for f in end:
            self._event(bus, f.robot or "", k, t, "fault_end", f"{f.kind} ended", fault=f.kind)
            if f.kind == "killed_agent" and f.robot is not None:
                ports[f.robot].restore_liveliness()
                bus.wait_liveliness(f.robot, True, 2.0)
                self._dead.discard(f.robot)
            if f.kind == "duplicate_marker" and duplicates is not None:
                duplicates.discard(f.robot)

    def _bus_rejections(self, k: int, t: float, ports: Mapping[str, AgentPort], tap: _Tap,
                        bus: RunBus) -> None:
        """Samples the agents' ports or the recorder refused (unknown publisher, a tick ahead
        of the clock, not JSON): each is an event, none is data."""
        for robot, port in ports.items():
            for kind, detail in port.drain_rejections():
                self._event(bus, robot, k, t, kind, detail)
        for detail in tap.drain_rejections():
            self._event(bus, "", k, t, "bus_rejected_by_recorder", detail)
        for detail in self._procs.drain_rejections() if self._procs is not None else ():
            self._event(bus, "", k, t, "bus_unknown_publisher", detail)
        for kind, detail in self._watch.drain() if self._watch is not None else ():
            self._event(bus, "", k, t, kind, detail)  # what the router itself refused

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

    def _stop_robots(self, devices: Mapping[str, Device], bus: RunBus, cause: str) -> None:
        """Command every robot to stop; the first stop of a run is recorded as a command row
        per robot (``stop`` = 1, the zeros sent) and an event naming the cause."""
        sent = self._stop_all(devices)
        if self._stop_recorded or not devices:
            return
        self._stop_recorded = True
        k, t = self._tick, self._t
        for name, dev in devices.items():
            self._put(bus, "cmd", name, {"robot": name, "tick": k, "t_s": t, "seq": 10 ** 9,
                                         **dict.fromkeys(dev.required_command_keys(), 0.0),
                                         "stop": 1.0, "stop_sent": float(sent[name])})
        self._event(bus, "", k, t, "stop", f"every robot commanded to stop: {cause}")

    @staticmethod
    def _stop_all(devices: Mapping[str, Device]) -> dict[str, bool]:
        """Stop every device; which ones took the stop (a dead link must not keep the others
        moving)."""
        sent = {}
        for name, dev in devices.items():
            try:
                dev.stop()
                sent[name] = True
            except Exception:  # noqa: BLE001
                sent[name] = False
        return sent


def _own_stale(states_now: Mapping[str, Mapping[str, float]], robot: str) -> dict[
        str, Mapping[str, float]]:
    """What the safety layer sees when ``robot``'s agent did not get its own state in time."""
    return {**states_now, robot: {**states_now.get(robot, {}), "stale": 1.0}}


class _Guardian:
    """``python -m hil.guardian``: marks the summary ``interrupted`` if this process dies."""

    def __init__(self, summary: Path) -> None:
        self.summary = summary
        self.proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> _Guardian:
        self.proc = subprocess.Popen([sys.executable, "-m", "hil.guardian", str(self.summary)],
                                     stdin=subprocess.PIPE, start_new_session=True)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.stdin is not None:
            self.proc.stdin.close()  # the summary is final: the guardian reads it and leaves
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def prepare_folder(out: Path, overwrite: bool) -> Path:
    """The result folder, empty: a folder holding an earlier result is replaced only with
    ``overwrite`` (so no old summary ever stands beside new tables); anything else is kept."""
    if out.exists() and not out.is_dir():
        raise HilError(f"--out {out}: is a file, not a folder")
    if out.exists() and any(out.iterdir()):
        earlier = (out / "summary.json").exists() or (out / "experiment.resolved.yaml").exists()
        if not earlier:
            raise HilError(f"--out {out}: the folder is not empty and holds no hil result; "
                           "choose an empty or new folder")
        if not overwrite:
            raise HilError(f"--out {out}: holds an earlier result; pass --overwrite to "
                           "replace it, or choose another folder")
        shutil.rmtree(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".hil-write-test"
        probe.write_text("", encoding="utf-8")
        probe.unlink()
    except OSError as exc:
        raise HilError(f"--out {out}: cannot write there ({exc.strerror or exc})") from None
    return out


def check_faults(faults: list[FaultSection], devices: Mapping[str, Device]) -> None:
    """Every device fault of the experiment is one its robot's device can take (its fake)."""
    for f in faults:
        if f.kind in DEVICE_FAULTS and f.robot is not None:
            dev = devices[f.robot]
            if f.kind not in dev.fault_kinds():
                raise _SetupError(f"robot {f.robot}: its device '{dev.kind}' cannot take an "
                                  f"injected {f.kind} (it takes: "
                                  f"{', '.join(dev.fault_kinds()) or 'none: a real device'})")


def forge_samples(bus: RunBus, robot: str, k: int, t: float) -> None:
    """The ``foreign_state`` fault: a session with an agent's login but not ``robot``'s
    signature puts a state (the router's ACL refuses it) and an aux sample (the ports drop it,
    as an event) for ``robot``, with a tick far ahead."""
    impostor = "agent_impostor" if robot != "impostor" else "agent_other"
    endpoints = bus.peer_endpoints().for_user(impostor)
    with zenoh.open(zenoh_config(endpoints)) as session:
        for kind in ("state", "aux"):
            key = bus.key(kind, robot)
            payload = json.dumps({"robot": robot, "tick": k + 10 ** 6, "t_s": t,
                                  "x_m": 1e3}).encode()
            session.put(key, payload, attachment=endpoints.sign(key, payload))
        time.sleep(0.02)


class _SetupError(HilError):
    """The run cannot start as wired: a device that does not open, an agent that does not
    command what its device needs (the user's lab or experiment: exit 2)."""


def check_commands(agents: list[AgentLogic], devices: Mapping[str, Device]) -> None:
    """Every agent commands what its robot's device needs: one clear error before anything
    moves, naming the robot, the agent, the device and the keys."""
    for agent in agents:
        device = devices.get(agent.robot)
        if device is None:
            continue
        missing = [k for k in device.required_command_keys() if k not in agent.command_keys]
        if missing:
            raise _SetupError(f"robot {agent.robot}: {type(agent).__name__} commands "
                           f"{', '.join(agent.command_keys)}, but its device '{device.kind}' "
                           f"needs {', '.join(missing)}")


def _plain_without_extends(doc: Any) -> Any:
    value = dict(doc.plain())
    value.pop("extends", None)
    return value


