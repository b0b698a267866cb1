"""The agents of one process, stepped one tick at a time: the same code inline (in the
runner's process) and in ``hil agent`` processes, so both give the same commands.

A tick has two phases. Phase 1: each agent waits for the tick's states of the robots it reads
(through its port's link schedules), marks late ones stale and publishes its phase-1 (aux)
message if its controller has one. Phase 2: each waits for the aux messages it reads and
computes its command. What comes out is an ``Answer`` per robot; the runner passes it through
the safety layer to the device.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from hil.bus import AgentPort, BusTimeoutError
from hil.faults import FaultPlan
from hil.studies.base import AgentLogic


@dataclass
class Answer:
    """One agent's part of a tick, as the runner needs it (and as ``want/<robot>`` carries it
    from an agent process)."""

    robot: str
    tick: int
    #: The command, or None when the agent gives none: ``reason`` says why.
    cmd: dict[str, float] | None = None
    #: ``agent_dead`` (its robot is stopped) or ``no_state`` (a robot it reads never arrived).
    reason: str = ""
    #: Robots whose state of this tick did not arrive in time (their last sample is used).
    late: list[str] = field(default_factory=list)
    #: Robots of ``late`` of which nothing at all has arrived yet.
    missing: list[str] = field(default_factory=list)
    #: Aux messages this agent published this tick (the recorder's barrier counts them).
    aux_sent: int = 0
    #: Wall time the controller took (phase 1 + phase 2) [s].
    compute_s: float = 0.0

    def message(self) -> dict[str, Any]:
        return {"robot": self.robot, "tick": self.tick, "cmd": self.cmd, "reason": self.reason,
                "late": self.late, "missing": self.missing, "aux_sent": self.aux_sent,
                "compute_s": self.compute_s}

    @classmethod
    def from_message(cls, msg: Mapping[str, Any]) -> Answer:
        cmd = msg.get("cmd")
        return cls(robot=str(msg["robot"]), tick=int(msg["tick"]),
                   cmd=None if cmd is None else {str(k): float(v) for k, v in cmd.items()},
                   reason=str(msg.get("reason", "")),
                   late=[str(s) for s in msg.get("late", [])],
                   missing=[str(s) for s in msg.get("missing", [])],
                   aux_sent=int(msg.get("aux_sent", 0)),
                   compute_s=float(msg.get("compute_s", 0.0)))


class AgentHost:
    """Agents of one process and their ports; ``step`` runs one tick of all of them."""

    def __init__(self, agents: Iterable[AgentLogic], ports: Mapping[str, AgentPort],
                 faults: FaultPlan) -> None:
        self.agents = list(agents)
        self.ports = dict(ports)
        self.faults = faults

    def step(self, k: int, t: float, wait_s: float, lockstep: bool,
             dead: Iterable[str] = ()) -> list[Answer]:
        """Tick ``k`` at run time ``t``: every agent's answer, in the agents' order. Lockstep
        waits up to ``wait_s`` and raises when a sample does not come (a peer is gone)."""
        gone = set(dead)
        answers = {a.robot: Answer(a.robot, k) for a in self.agents}
        received: dict[str, dict[str, Any]] = {}
        for agent in self.agents:  # phase 1: local terms of coupled controllers
            answer = answers[agent.robot]
            states = self._receive(agent, k, t, wait_s, lockstep, answer)
            received[agent.robot] = states
            if agent.robot in gone or answer.missing:
                continue
            began = time.perf_counter()
            pre = agent.pre(t, states)
            answer.compute_s += time.perf_counter() - began
            if pre is not None:
                self.ports[agent.robot].publish_aux({"robot": agent.robot, "tick": k,
                                                     "t_s": t, **pre})
                answer.aux_sent = 1
        for agent in self.agents:  # phase 2: commands
            answer = answers[agent.robot]
            if agent.robot in gone:
                answer.reason = "agent_dead"
            elif answer.missing:
                answer.reason = "no_state"
            else:
                aux = self._aux(agent, k, t, wait_s, lockstep, gone)
                began = time.perf_counter()
                answer.cmd = agent.command(t, received[agent.robot], aux)
                answer.compute_s += time.perf_counter() - began
        return [answers[a.robot] for a in self.agents]

    def _receive(self, agent: AgentLogic, k: int, t: float, wait_s: float, lockstep: bool,
                 answer: Answer) -> dict[str, Any]:
        """The states the agent reads at tick ``k``; late sources' last samples marked stale."""
        port = self.ports[agent.robot]
        late = port.states.wait_tick(k, wait_s)
        if late and lockstep:
            raise BusTimeoutError(f"bus: {agent.robot} did not receive tick {k} from "
                                  f"{', '.join(late)}")
        states = self.faults.delivered(t, agent.robot, port.states.delivered(t))
        if late:
            answer.late = late
            states = stale_marked(states, late)
            answer.missing = [s for s in late if s not in states]
        return states

    def _aux(self, agent: AgentLogic, k: int, t: float, wait_s: float, lockstep: bool,
             gone: set[str]) -> dict[str, dict[str, Any]]:
        if not agent.aux_inputs:
            return {}
        port = self.ports[agent.robot]
        late = port.aux.wait_tick(k, wait_s, ignore=gone)
        if late and lockstep:
            raise BusTimeoutError(f"bus: {agent.robot} did not receive aux of tick {k} "
                                  f"from {', '.join(late)}")
        return {s: m for s, m in port.aux.delivered(t).items() if m.get("tick") == k}


def stale_marked(states: Mapping[str, Any], late: list[str]) -> dict[str, Any]:
    """The states an agent received, those of ``late`` sources (last sample, not this
    tick's) marked ``stale`` = 1."""
    return {src: ({**msg, "stale": 1.0} if src in late else msg) for src, msg in states.items()}
