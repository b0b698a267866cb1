"""The example's metrics (from the recorded tables) and its claim, checked over every run."""

from __future__ import annotations

import numpy as np

from hil.studies.base import Check, RunData, RunResult


def gap_metrics(data: RunData, leader: str, follower: str, gap_m: float) -> dict[str, float]:
    """Final and RMS gap error [m] of ``follower`` behind ``leader`` along x."""
    lead, own = data.states[leader]["x_m"], data.states[follower]["x_m"]
    n = min(len(lead), len(own))
    if n == 0:
        return {"final_gap_error_m": float("nan"), "rms_gap_error_m": float("nan")}
    err = lead[:n] - own[:n] - gap_m
    return {"final_gap_error_m": float(abs(err[-1])),
            "rms_gap_error_m": float(np.sqrt(np.mean(err ** 2)))}


def follow_checks(results: list[RunResult], tolerance_m: float) -> list[Check]:
    """The follower converges under its law (and the standing-still control does not)."""
    checks = []
    for r in results:
        final = r.metrics.get("final_gap_error_m", float("nan"))
        passed = bool(final < tolerance_m)
        if r.spec.controller == "none":
            checks.append(Check(f"{r.spec.label}: the negative control does not converge",
                                not passed, f"final gap error {final:.4g} m"))
        else:
            checks.append(Check(f"{r.spec.label}: gap error below {tolerance_m:g} m", passed,
                                f"final gap error {final:.4g} m"))
    return checks
