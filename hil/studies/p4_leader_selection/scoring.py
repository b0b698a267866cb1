"""The P4 leader-selection metrics (the agents' recorded votes) and the published picks checked."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hil.studies.base import Check, RunData, RunResult


def vote_metrics(data: RunData, vehicles: tuple[str, ...], decide_at: str) -> dict[str, float]:
    """The vote at ``decide_at`` (first / last tick with a vote): pick (1-based), tie flag,
    every LC and tied flag, the margin (winner's LC − runner-up's), whether all agents voted
    alike at every tick, the final pick and how often the pick changed during the run."""
    votes = [data.commands[v] for v in vehicles if v in data.commands]
    voted = (np.flatnonzero(np.isfinite(np.asarray(votes[0]["pick"], dtype=float)))
             if votes and "pick" in votes[0] else np.array([], dtype=int))
    if voted.size == 0:
        return {"pick": float("nan"), "tie": float("nan"), "agree": 0.0}
    # a tick without a vote (a vehicle not heard from yet) does not count
    row = int(voted[0] if decide_at == "initial" else voted[-1])
    first = votes[0]
    m: dict[str, float] = {"pick": float(first["pick"][row]), "tie": float(first["tie"][row])}
    for v in vehicles:
        m[f"lc_{v}"] = float(first[f"lc_{v}"][row])
        m[f"tied_{v}"] = float(first[f"tied_{v}"][row])
    lcs = sorted((m[f"lc_{v}"] for v in vehicles), reverse=True)
    # the confidence margin: the winner's LC minus the runner-up's (0 for a tie at the top)
    m["margin"] = float(lcs[0] - lcs[1]) if len(lcs) > 1 else float("nan")
    m["agree"] = float(all(np.array_equal(np.asarray(c.get("pick", []), dtype=float),
                                          np.asarray(first["pick"], dtype=float),
                                          equal_nan=True) for c in votes))
    picks = np.asarray(first["pick"], dtype=float)[voted]
    m["pick_final"] = float(picks[-1])
    m["pick_changes"] = float(np.count_nonzero(np.diff(picks)))
    return m


def pick_checks(results: list[RunResult], vehicles: tuple[str, ...],
                published: Callable[[str, str], tuple[int, ...]], tie_tol: float) -> list[Check]:
    """Our pick (with ties) against the published one per run; every agent agrees.

    ``published(case, fis)``: the published 1-based picks (empty: nothing published).
    """
    out = []
    for r in results:
        picks = published(r.spec.case, r.spec.controller)
        if not picks:
            continue
        ours = tuple(i + 1 for i, v in enumerate(vehicles)
                     if r.metrics.get(f"tied_{v}", 0.0) > 0)
        want = "/".join(vehicles[i - 1] for i in picks)
        got = "/".join(vehicles[i - 1] for i in ours) or "none"
        lcs = ", ".join(f"{v} {r.metrics.get(f'lc_{v}', float('nan')):.3f}"
                        for v in vehicles)
        kind = "tie " if len(picks) > 1 else ""
        out.append(Check(f"{r.spec.case} {r.spec.controller}: picks {kind}{want}",
                         ours == picks,
                         f"ours {got} (LC {lcs}; tie within {tie_tol:g}); "
                         f"published {want}"))
    agree = [r for r in results if r.metrics.get("agree", 0.0) < 1]
    out.append(Check("every agent votes the same leader at every tick", not agree,
                     "disagreeing runs: " + (", ".join(r.spec.label for r in agree)
                                             or "none")))
    return out


def _ours(r: RunResult, vehicles: tuple[str, ...]) -> tuple[int, ...]:
    return tuple(i + 1 for i, v in enumerate(vehicles) if r.metrics.get(f"tied_{v}", 0.0) > 0)


def count_check(results: list[RunResult], vehicles: tuple[str, ...],
                published: Callable[[str, str], tuple[int, ...]], min_picks: int) -> Check:
    """The FIS together reproduce at least ``min_picks`` published picks (margins listed)."""
    hits, total, detail = 0, 0, []
    for r in results:
        picks = published(r.spec.case, r.spec.controller)
        if not picks:
            continue
        total += 1
        hit = _ours(r, vehicles) == picks
        hits += hit
        detail.append(f"{r.spec.label} {'hit' if hit else 'miss'} "
                      f"(margin {r.metrics.get('margin', float('nan')):.3g})")
    return Check(f"the FIS reproduce >= {min_picks} published picks", hits >= min_picks,
                 f"{hits}/{total}: " + ", ".join(detail))


def heuristic_check(results: list[RunResult], vehicles: tuple[str, ...],
                    published_for: Callable[[str], dict[str, tuple[int, ...]]],
                    min_picks: int) -> Check:
    """Negative control: the one-line heuristic, its pick per case scored against every FIS's
    published pick of the case, reproduces fewer than ``min_picks`` (passes when it does)."""
    hits, total, misses = 0, 0, []
    for r in results:
        ours = _ours(r, vehicles)
        for fis, picks in published_for(r.spec.case).items():
            total += 1
            if ours == picks:
                hits += 1
            else:
                misses.append(f"{r.spec.case} {fis}: V{'/V'.join(map(str, ours))} "
                              f"(published V{'/V'.join(map(str, picks))})")
    return Check(f"negative control heuristic (smallest |α|, then furthest along): < "
                 f"{min_picks} published picks", total > 0 and hits < min_picks,
                 f"{hits}/{total}; misses: " + (", ".join(misses) or "none"))
