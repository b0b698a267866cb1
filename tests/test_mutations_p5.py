"""P5's checks can fail: one mutation per key equation of the paper, each monkeypatched into the
real agents and run in-process (the same world, agents, devices and scoring as ``hil run``, no
bus: ``test_in_process_loop_is_the_runner`` shows it gives the runner's commands and states),
must make at least the named paper checks fail, while the unmutated controllers pass them all.

| mutation (equation)                                 | checks that must fail                 |
|-----------------------------------------------------|---------------------------------------|
| eq. 6 position term sign flipped (diverges)         | reach, hull, ball, requested limits   |
| eq. 6 α = 0 (no velocity damping)                   | reach, hull, ball, requested limits   |
| eq. 6 β sign flipped (switching term pushes away)   | reach, ball, centroid                 |
| eq. 6 switching term removed (β = 0)                | reach, ball, centroid                 |
| eq. 6 γ = 0 (no position inside the switching term) | reach, ball, centroid                 |
| eq. 6 sigm swapped for sgn in the sigm run          | ball, centroid, smoother than sgn     |
| Laplacian weights all 1 (not solving L·P = 0)       | reach, ball, centroid                 |
| leader terms removed (followers ignore the leaders) | reach, ball, centroid                 |
| kinematic control J# sign flipped                   | reach, hull, ball, requested limits   |
| eq. 15 K sign flipped                               | reach, hull, ball, requested limits   |
| eq. 15 C(v)v compensation removed                   | reach, hull, ball, requested limits   |

The diverging ones also show the limit check reads the requests: their APPLIED commands stay
within the Pioneer limits (the device clamps), the check fails on what the controller asked.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import hil.control.containment_p5 as cp
import hil.studies.p5_containment.agents as ag
from drivers.sim_manipulator import SimMobileManipulator
from hil.cli import main
from hil.experiment import Experiment, load_experiment
from hil.recorder import read_run
from hil.studies.base import RunData, RunResult, RunSpec
from sim_backends.mobile_manipulator import MobileManipulator, VirtualLeader

EXP = Path(__file__).resolve().parent.parent / "experiments" / "p5_containment.yaml"
REACH, HULL, BALL = "reach their places quickly", "inside the leaders' hull", "small ball"
CENTROID, SMOOTH, LIMITS = "centroid error", "smoother than sgn", "requested commands within"


def simulate(exp: Experiment, controller: str, ticks: int | None = None) -> RunData:
    """The run ``hil run`` makes on the sim backend with truth poses, without the bus."""
    study, dt = exp.study, exp.period_s
    ticks = exp.ticks if ticks is None else ticks
    spec = RunSpec("circle", controller)
    world = study.build_world(spec, np.random.default_rng([exp.seed, zlib.crc32(b"circle")]))
    agents = study.agents(spec)
    devices = {n: SimMobileManipulator(n, p) for n, p in world.plants.items()
               if isinstance(p, (MobileManipulator, VirtualLeader))}
    states: dict[str, dict[str, list[float]]] = {n: {} for n in world.plants}
    commands: dict[str, dict[str, list[float]]] = {n: {} for n in world.plants}
    now: dict[str, dict[str, float]] = {}
    for k in range(ticks + 1):
        t = k * dt
        for n, plant in world.plants.items():
            now[n] = study.state_from_reading(n, plant.truth(), now.get(n), dt)
            for key, v in {"t": t, **now[n]}.items():
                states[n].setdefault(key, []).append(v)
        if k == ticks:
            break
        for a in agents:
            cmd = a.command(t, {n: now[n] for n in a.state_inputs}, {})
            applied = devices[a.robot].apply(cmd)
            row = {"t": t, **cmd, **{f"applied_{x}": y for x, y in applied.items()}}
            for key, v in row.items():
                commands[a.robot].setdefault(key, []).append(v)
        world.step(dt)

    def arrays(d: dict[str, dict[str, list[float]]]) -> dict[str, dict[str, np.ndarray]]:
        return {r: {k: np.asarray(v, dtype=float) for k, v in c.items()} for r, c in d.items()}
    return RunData(spec, arrays(states), arrays(commands))


@pytest.fixture(scope="module")
def exp() -> Experiment:
    return load_experiment(EXP)


@pytest.fixture(scope="module")
def sgn_run(exp: Experiment) -> RunResult:
    d = simulate(exp, "sgn")
    return RunResult(d.spec, exp.study.metrics(d), {})


def failed_checks(exp: Experiment, sigm: RunData, sgn: RunResult) -> list[str]:
    res = [RunResult(sigm.spec, exp.study.metrics(sigm), {}), sgn]
    return [c.name for c in exp.study.checks(res) if not c.passed and c.name.startswith("sigm")]


def test_unmutated_controllers_pass_every_check(exp, sgn_run):
    assert failed_checks(exp, simulate(exp, "sigm"), sgn_run) == []


def test_in_process_loop_is_the_runner(exp, tmp_path):
    """5 s through ``hil run`` (bus, recorder) and in-process: the same commands and states."""
    short = tmp_path / "short.yaml"
    short.write_text(f"extends: {EXP}\nduration_s: 5\n")
    assert main(["run", str(short), "--out", str(tmp_path / "o"), "--no-progress",
                 "--no-plots"]) in (0, 1)
    ran = read_run(tmp_path / "o" / "circle-sigm", RunSpec("circle", "sigm"))
    ours = simulate(exp, "sigm", ticks=50)
    for robot in ("F1", "F6", "L2"):
        for key, col in ours.states[robot].items():
            assert np.array_equal(ran.states[robot][key], col), (robot, key)
        for key, col in ours.commands[robot].items():
            assert np.array_equal(ran.commands[robot][key], col), (robot, key)


# the mutations ------------------------------------------------------------------------------
Law = Callable[..., np.ndarray]
LAW, SWITCH = ag.containment_accel_m_s2, cp.switch
KIN, DYN = ag.kinematic_control, ag.dynamic_compensation_request


def _law(**params: Any) -> Law:
    def law(r: Any, v: Any, rn: Any, vn: Any, a: Any, p: cp.ContainmentParams) -> np.ndarray:
        return LAW(r, v, rn, vn, a, dataclasses.replace(p, **params))
    return law


def _position_sign(r: Any, v: Any, rn: Any, vn: Any, a: Any, p: Any) -> np.ndarray:
    r = np.asarray(r, dtype=float)  # r_i − r_j → −(r_i − r_j) in both terms
    return LAW(r, v, 2 * r - np.asarray(rn, dtype=float).reshape(-1, r.size), vn, a, p)


def _unit_weights(r: Any, v: Any, rn: Any, vn: Any, a: Any, p: Any) -> np.ndarray:
    return LAW(r, v, rn, vn, np.ones_like(np.asarray(a, dtype=float)), p)


def _dyn(**params: Any) -> Callable[..., np.ndarray]:
    def dyn(vc: Any, vd: Any, v: Any, p: cp.DynamicParams) -> np.ndarray:
        return DYN(vc, vd, v, dataclasses.replace(p, **params))
    return dyn


def _without_leaders(monkeypatch: pytest.MonkeyPatch, leaders: tuple[str, ...]) -> None:
    init = ag.FollowerAgent.__init__

    def no_leader_terms(self: Any, robot: str, nbrs: tuple[str, ...], a_row: tuple[float, ...],
                        *rest: Any) -> None:
        keep = [k for k, n in enumerate(nbrs) if n not in leaders]
        init(self, robot, tuple(nbrs[k] for k in keep), tuple(a_row[k] for k in keep), *rest)
    monkeypatch.setattr(ag.FollowerAgent, "__init__", no_leader_terms)


def _patch(target: Any, name: str, value: Any) -> Callable[[pytest.MonkeyPatch, Any], None]:
    return lambda mp, exp: mp.setattr(target, name, value)


MUTATIONS: dict[str, tuple[Callable[[pytest.MonkeyPatch, Any], None], tuple[str, ...]]] = {
    "eq6_position_sign": (_patch(ag, "containment_accel_m_s2", _position_sign),
                          (REACH, HULL, BALL, LIMITS)),
    "eq6_alpha_zero": (_patch(ag, "containment_accel_m_s2", _law(alpha_s=0.0)),
                       (REACH, HULL, BALL, LIMITS)),
    "eq6_beta_sign": (_patch(ag, "containment_accel_m_s2", _law(beta_m_s2=-0.2)),
                      (REACH, BALL, CENTROID)),
    "eq6_switch_removed": (_patch(ag, "containment_accel_m_s2", _law(kind="none")),
                           (REACH, BALL, CENTROID)),
    "eq6_gamma_zero": (_patch(ag, "containment_accel_m_s2", _law(gamma_1_s=0.0)),
                       (REACH, BALL, CENTROID)),
    "eq6_sigm_as_sgn": (_patch(cp, "switch", lambda x, kind, eps: SWITCH(
        x, "sgn" if kind == "sigm" else kind, eps)), (BALL, CENTROID, SMOOTH)),
    "laplacian_unit_weights": (_patch(ag, "containment_accel_m_s2", _unit_weights),
                               (REACH, BALL, CENTROID)),
    "leader_terms_removed": (lambda mp, exp: _without_leaders(mp, exp.study.leaders),
                             (REACH, BALL, CENTROID)),
    "kinematics_sign": (_patch(ag, "kinematic_control", lambda *a: -KIN(*a)),
                        (REACH, HULL, BALL, LIMITS)),
    "eq15_K_sign": (_patch(ag, "dynamic_compensation_request", _dyn(k_u=-2.0, k_w=-2.0)),
                    (REACH, HULL, BALL, LIMITS)),
    "eq15_no_C_term": (_patch(ag, "dynamic_compensation_request",
                              _dyn(theta=(0.2604, 0.2509, 0.0, 0.0, 0.0, 0.0))),
                       (REACH, HULL, BALL, LIMITS)),
}


@pytest.mark.parametrize("name", list(MUTATIONS))
def test_mutation_fails_a_paper_check(name, exp, sgn_run, monkeypatch):
    patch, must_fail = MUTATIONS[name]
    patch(monkeypatch, exp)
    run = simulate(exp, "sigm")
    monkeypatch.undo()
    failed = failed_checks(exp, run, sgn_run)
    missing = [want for want in must_fail if not any(want in f for f in failed)]
    assert not missing, f"{name}: {missing} passed (failed: {failed})"
    if LIMITS in must_fail:  # the applied (clamped) commands alone would have passed
        met = exp.study.metrics(run)
        assert met["max_abs_u_m_s"] <= 1.2 and met["max_abs_w_rad_s"] <= 5.24
