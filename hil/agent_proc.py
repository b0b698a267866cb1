"""Agents as processes (``hil run --agents process``, ``hil agent``): each agent process joins
the run's bus with a login of its own, runs its robots' controllers tick by tick, and answers
the runner with their commands; the runner keeps the devices and the safety layer.

The tick barrier over the bus: the runner puts the tick's states, then ``<prefix>/tick``
(``{tick, t_s, wait_s, lockstep, dead}``); every agent process steps its agents (``AgentHost``:
the same code as inline) and puts one answer per robot on ``<prefix>/want/<robot>``; the runner
waits for every live agent's answer (lockstep: as long as it takes, up to the lockstep timeout;
wall clock: until ``safety.agent_deadline_s``), so a seeded run gives the same commands as
inline. ``{"end": true}`` on the tick key ends the processes.

An agent process's login may put only its own robots' aux and answers and hold only their
liveliness tokens (the router's ACL, ``RunAuth.groups``), and it gets only their signing keys:
it cannot sign as another robot or as the runner. A process that dies drops its tokens; the
runner sees that through liveliness (``safety.on_agent_lost``).
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import IO, Any

import zenoh

from hil import control_file
from hil.agent_host import AgentHost, Answer
from hil.bus import AgentPort, AgentSession, BusEndpoints, RunBus, decode, encode
from hil.errors import HilError
from hil.faults import FaultPlan

#: How long an agent process waits for the next tick before it takes the runner for gone [s].
IDLE_S = 30.0


class AgentProcesses:
    """The runner's side: the agent processes of one run and their answers."""

    def __init__(self, bus: RunBus, groups: list[tuple[str, ...]], folder: Path) -> None:
        self.bus = bus
        self.groups = groups
        self.folder = folder
        self.robots = [r for g in groups for r in g]
        self._cond = threading.Condition()
        self._answers: dict[int, dict[str, Answer]] = {}
        self.ready: set[str] = set()
        self.rejected: list[str] = []
        self._procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: list[IO[bytes]] = []
        self._log_of: dict[str, Path] = {}
        self._tick_key = bus.key("tick")
        self._sub = bus.session.declare_subscriber(bus.key("want", "*"), self._on_answer)
        self._join_dir: str | None = None
        self._offsets: dict[str, list[float]] = {}

    def _on_answer(self, sample: zenoh.Sample) -> None:
        received_unix_s = time.time()
        why = self.bus.check(sample)
        try:
            msg = decode(sample.payload.to_bytes()) if why is None else {}
            robot = str(msg.get("robot", ""))
            answer = None if msg.get("hello") or why else Answer.from_message(msg)
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            why = f"{sample.key_expr}: bad answer ({str(exc)[:80]})"
        with self._cond:
            if why is not None:
                self.rejected.append(why)
            elif answer is None:
                self.ready.add(robot)
            elif robot in self.robots:
                self._answers.setdefault(answer.tick, {})[robot] = answer
                if sample.timestamp is not None:  # the agent's session stamps its samples
                    sent = sample.timestamp.get_time().timestamp()
                    self._offsets.setdefault(robot, []).append(received_unix_s - sent)
            self._cond.notify_all()

    def join_data(self, group: tuple[str, ...], experiment: Path, study: tuple[str, str],
                  label: str, seed: int) -> dict[str, Any]:
        """What ``hil agent --join`` reads: the run, its bus and this process's login/keys."""
        auth = self.bus.auth
        peer = self.bus.peer_endpoints()
        data: dict[str, Any] = {"experiment": str(experiment.resolve()), "study": list(study),
                                "runner_pid": os.getpid(), "runner_host": socket.gethostname(),
                                "summary": str((self.folder.parent / "summary.json").resolve()),
                                "label": label, "seed": seed, "prefix": self.bus.prefix,
                                "connect": peer.connect, "zenoh": peer.extra_json5,
                                "robots": list(group), "user": None, "password": None,
                                "keys": {}}
        if auth is not None:
            role = auth.group_of(group[0])
            assert role is not None
            data["user"], data["password"] = auth.logins[role]
            data["keys"] = {r: auth.signing_key(f"agent_{r}").hex() for r in group}
        return data

    def start(self, experiment: Path, study: tuple[str, str], label: str, seed: int,
              spawn: bool = True, run_id: str = "") -> list[Path]:
        """One ``hil agent`` process per group (``spawn``; else the join files are left for
        agents started by hand: ``hil agent --run RUN_ID --robot NAME``, or ``--join FILE``
        on another host). Join files are 0600 in a 0700 dir, removed at close; a spawned
        process's output goes to ``agent_<robots>.log`` of the run's folder."""
        if spawn:
            self._join_dir = tempfile.mkdtemp(prefix="hil-agents-")
        else:  # where ``hil agent --run`` looks
            where = control_file.runs_dir() / run_id / label
            where.mkdir(parents=True, mode=0o700)
            self._join_dir = str(where)
        paths = []
        for group in self.groups:
            path = Path(self._join_dir) / f"{_name(group)}.json"
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump(self.join_data(group, experiment, study, label, seed), fh)
            paths.append(path)
            if not spawn:
                continue
            log_path = self.folder / f"agent_{_name(group)}.log"
            log = open(log_path, "wb")  # noqa: SIM115 - the process writes it until close
            self._logs.append(log)
            proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "agent", "--join",
                                     str(path)],
                                    stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                                    start_new_session=True)  # Ctrl-C reaches the runner only
            for robot in group:
                self._procs[robot] = proc
                self._log_of[robot] = log_path
        return paths

    def joined(self) -> bool:
        with self._cond:
            return self.ready >= set(self.robots)

    def failed_to_start(self) -> str | None:
        """A process that exited before joining, with the last line of its log."""
        for robot, proc in self._procs.items():
            if proc.poll() is not None and robot not in self.ready:
                log = self._log_of[robot]
                lines = log.read_text(errors="replace").strip().splitlines() \
                    if log.exists() else []
                return f"agent {robot}'s process exited ({proc.returncode})" + \
                    (f": {lines[-1]}" if lines else "")
        return None

    def drain_rejections(self) -> list[str]:
        """Answers refused (not signed by their robot's agent, not well formed)."""
        with self._cond:
            out, self.rejected = self.rejected, []
        return out

    def hello(self) -> None:
        self.bus.put(self._tick_key, {"hello": True, "tick": -1, "t_s": 0})

    def tick(self, k: int, t: float, wait_s: float, lockstep: bool,
             dead: Iterable[str]) -> float:
        """Put tick ``k``'s barrier; when it was sent (``time.monotonic``)."""
        self.bus.put(self._tick_key, {"tick": k, "t_s": t, "wait_s": wait_s,
                                      "lockstep": lockstep, "dead": sorted(dead)})
        return time.monotonic()

    def gather(self, k: int, robots: Iterable[str], deadline: float,
               alive: set[str]) -> dict[str, Answer]:
        """The answers of tick ``k`` that came by ``deadline`` (``time.monotonic``); stops
        waiting for a robot whose agent's liveliness went."""
        wanted = set(robots)

        def done() -> bool:
            got = self._answers.get(k, {})
            return all(r in got or r not in alive for r in wanted)

        with self._cond:
            # liveliness changes on Zenoh's thread without telling this condition: look again
            # every few ms, so a dead agent costs that much, not the whole timeout
            while not done() and time.monotonic() < deadline:
                self._cond.wait(timeout=min(0.005, max(0.0, deadline - time.monotonic())))
            got = self._answers.pop(k, {})
            for old in [tick for tick in self._answers if tick < k]:
                del self._answers[old]  # late answers of past ticks: never applied
            return {r: a for r, a in got.items() if r in wanted}

    def clock_offsets(self) -> dict[str, dict[str, float]]:
        """Per robot: this host's clock at an answer's arrival minus the answer's Zenoh
        timestamp (the agent host's clock): offset between the hosts plus one-way latency."""
        with self._cond:
            seen = {r: sorted(v) for r, v in self._offsets.items() if v}
        return {r: {"answers": float(len(v)), "min_s": round(v[0], 6),
                    "median_s": round(v[len(v) // 2], 6), "max_s": round(v[-1], 6)}
                for r, v in seen.items()}

    def kill(self, robot: str) -> None:
        """SIGKILL the process of ``robot`` (the ``killed_agent`` fault)."""
        proc = self._procs.get(robot)
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGKILL)

    def close(self) -> None:
        try:
            self.bus.put(self._tick_key, {"end": True, "tick": -1, "t_s": 0})
        except Exception:  # noqa: BLE001 - a closed bus: the processes time out by themselves
            pass
        deadline = time.monotonic() + 3.0
        for proc in set(self._procs.values()):
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self._sub.undeclare()
        for log in self._logs:
            log.close()
        if self._join_dir is not None:
            for f in Path(self._join_dir).glob("*.json"):
                f.unlink(missing_ok=True)
            os.rmdir(self._join_dir)
            if Path(self._join_dir).parent.parent == control_file.runs_dir():
                with contextlib.suppress(OSError):  # the run's dir, once its last run is done
                    Path(self._join_dir).parent.rmdir()
            self._join_dir = None


def _name(group: tuple[str, ...]) -> str:
    """A group's file name: its robot, or its first and last robots and how many."""
    return group[0] if len(group) == 1 else f"{group[0]}..{group[-1]}+{len(group)}"


def groups_of(robots: list[str], processes: int | None = None) -> list[tuple[str, ...]]:
    """The robots with agents split over ``processes`` processes (None: one each), in order
    and as even as can be."""
    n = len(robots) if processes is None else max(1, min(processes, len(robots)))
    size, extra = divmod(len(robots), n)
    out, i = [], 0
    for g in range(n):
        j = i + size + (1 if g < extra else 0)
        out.append(tuple(robots[i:j]))
        i = j
    return [g for g in out if g]


# ---------------------------------------------------------------------------------------------
# the agent process's side
def read_join(path: Path) -> dict[str, Any]:
    try:
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise HilError(f"{path}: cannot read the join file ({exc})") from None
    missing = [k for k in ("experiment", "study", "label", "seed", "prefix", "connect",
                           "robots") if not isinstance(data, dict) or k not in data]
    if missing:
        raise HilError(f"{path}: not a hil join file (no {', '.join(missing)})")
    return data


def follow(run_id: str, robot: str, connect: list[str] | None = None) -> int:
    """``hil agent --run RUN --robot NAME``: serve ``robot`` in each run of ``run_id`` (one
    per case and controller) as the runner opens them, until the run is over."""
    served: set[Path] = set()
    last: dict[str, Any] = {}
    idle_until = time.monotonic() + IDLE_S
    while time.monotonic() < idle_until:
        files = [f for f in control_file.runs_dir().glob(f"{run_id}*/*/{robot}.json")
                 if f not in served]
        if files:
            path = min(files, key=lambda f: f.stat().st_mtime)
            served.add(path)
            last = read_join(path)
            code = serve(last, connect)
            if code != 0:
                return code
            idle_until = time.monotonic() + IDLE_S
        elif last and _run_over(last):
            return 0
        time.sleep(0.1)
    raise HilError(f"agent: no run {run_id} is waiting for robot {robot} (see the runner's "
                   "output for the run id)" if not served else
                   f"agent: run {run_id} opened no further run for {robot} in {IDLE_S:.0f} s")


def _run_over(data: Mapping[str, Any]) -> bool:
    """The whole run is over (not just one of its runs): its summary is final, or its runner
    is gone. Between two runs the runner has no control file: that is not the end."""
    if not control_file.alive({"pid": data.get("runner_pid", 0)}):
        return True
    try:
        status = json.loads(Path(str(data.get("summary"))).read_text(encoding="utf-8"))["status"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return bool(status != "running")


def serve(data: Mapping[str, Any], connect: list[str] | None = None) -> int:
    """Run the join file's robots' agents until the runner ends the run (0) or is gone (1)."""
    from hil.experiment import load_experiment
    from hil.studies import register_study

    name, target = data["study"]
    register_study(name, target)  # the class the runner used, even a test's own study
    exp = load_experiment(data["experiment"])
    spec = next((s for s in exp.study.runs() if s.label == data["label"]), None)
    if spec is None:
        raise HilError(f"{data['experiment']}: no run {data['label']}")
    robots = list(data["robots"])
    agents = [a for a in exp.study.agents(spec) if a.robot in robots]
    endpoints = BusEndpoints(listen=[], connect=list(connect or data["connect"]), mode="client",
                             user=data.get("user"), password=data.get("password"),
                             # answers carry Zenoh timestamps: the runner states the offsets
                             extra_json5={**data.get("zenoh", {}),
                                          "timestamping/enabled": "true"},
                             own_keys={f"agent_{r}": bytes.fromhex(k)
                                       for r, k in data.get("keys", {}).items()})
    prefix = str(data["prefix"])
    ticks: queue.Queue[dict[str, Any]] = queue.Queue()
    with AgentSession(endpoints, prefix) as shared:
        ports = {a.robot: AgentPort(
            a.robot, endpoints, prefix, state_inputs=a.state_inputs, aux_inputs=a.aux_inputs,
            links={s: asdict(exp.link(s, a.robot)) for s in a.state_inputs if s != a.robot},
            seed=int(data["seed"]), session=shared) for a in agents}
        sub = shared.session.declare_subscriber(
            f"{prefix}/tick", lambda s: ticks.put(decode(s.payload.to_bytes())))
        try:
            host = AgentHost(agents, ports, FaultPlan(list(exp.faults)))
            answer = _Answerer(shared, ports, prefix)
            first = _join(ticks, ports, answer)
            local = data.get("runner_host") == socket.gethostname()
            return _serve_ticks(first, ticks, host, answer,
                                int(data.get("runner_pid", 0)) if local else 0)
        finally:
            sub.undeclare()
            for port in ports.values():
                port.close()


class _Answerer:
    """Puts each robot's answer, signed as its agent."""

    def __init__(self, shared: AgentSession, ports: Mapping[str, AgentPort],
                 prefix: str) -> None:
        keys = {r: f"{prefix}/want/{r}" for r in ports}
        self._pubs = {r: (shared.publisher(key), ports[r].endpoints.signer(key))
                      for r, key in keys.items()}

    def put(self, robot: str, msg: Mapping[str, Any]) -> None:
        pub, sign = self._pubs[robot]
        payload = encode(msg)
        pub.put(payload, attachment=sign(payload))


def _join(ticks: queue.Queue[dict[str, Any]], ports: Mapping[str, AgentPort],
          answer: _Answerer) -> dict[str, Any]:
    """Say hello (aux to the recorder and the other agents; ``want`` to the runner once this
    process hears the runner and every robot it reads) until the first tick comes."""
    heard = False
    deadline = time.monotonic() + IDLE_S
    while time.monotonic() < deadline:
        for robot, port in ports.items():
            port.publish_aux({"robot": robot, "hello": True, "tick": -1, "t_s": 0})
            if heard and port.states.joined() and port.aux.joined():
                answer.put(robot, {"robot": robot, "hello": True, "tick": -1})
        try:
            msg = ticks.get(timeout=0.01)
        except queue.Empty:
            continue
        if msg.get("hello"):
            heard = True
        else:
            return msg
    raise HilError("agent: no tick from the runner: is the run still going?")


def _serve_ticks(msg: dict[str, Any], ticks: queue.Queue[dict[str, Any]], host: AgentHost,
                 answer: _Answerer, runner_pid: int) -> int:
    """Step the agents on each tick until the runner's end; 1 when the runner is gone (its
    process died — ``runner_pid`` on this host, 0 when it runs elsewhere — or no tick came for
    ``IDLE_S``)."""
    while not msg.get("end"):
        if not msg.get("hello"):
            k = int(msg["tick"])
            for ans in host.step(k, float(msg["t_s"]), float(msg["wait_s"]),
                                 bool(msg["lockstep"]), msg.get("dead", ())):
                answer.put(ans.robot, {**ans.message(), "t_s": float(msg["t_s"])})
        idle_until = time.monotonic() + IDLE_S
        while True:
            try:
                msg = ticks.get(timeout=1.0)
                break
            except queue.Empty:
                gone = bool(runner_pid) and not control_file.alive({"pid": runner_pid})
                if gone or time.monotonic() > idle_until:
                    print("hil agent: the runner is gone" + ("" if gone else
                          f" (no tick for {IDLE_S:.0f} s)"), file=sys.stderr)
                    return 1
    return 0
