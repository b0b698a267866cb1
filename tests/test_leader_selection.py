"""Paper P4 leader selection, pure part: line-of-travel metrics, the three FIS, the pick."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hil.control.leader_selection import (
    FISSpec,
    SetSpec,
    VariableSpec,
    build_fis,
    capabilities,
    line_metrics,
    normalise,
    parallel_weights,
    select_leader,
    wrap_rad,
)
from hil.control.mamdani import Rule
from hil.experiment import load_experiment

EXP = Path(__file__).resolve().parent.parent / "experiments" / "p4_leader_selection.yaml"
LINE = math.radians(45.0)
R2 = math.sqrt(2.0)


@pytest.fixture(scope="module")
def study():
    return load_experiment(EXP).study


def case(study, name):
    arr = np.array([study.cases[name][v] for v in study.vehicles], dtype=float)
    return arr[:, :2], arr[:, 2:]


# metrics -------------------------------------------------------------------------------------
def test_case1_metrics_by_hand(study):
    p, v = case(study, "case1")
    m = line_metrics(p, v, LINE)
    # centroid (66.67, 116.67); u = (1, 1)/√2, n = (−1, 1)/√2
    assert m.alpha_rad == pytest.approx([0, 0, 0], abs=1e-12)
    raw_par = np.array([100, 250, 200]) / R2      # (x + y)/√2
    assert m.d_par_m == pytest.approx(raw_par - raw_par.mean())
    assert m.d_par_m == pytest.approx([-58.926, 47.140, 11.785], abs=1e-3)
    assert m.d_per_m == pytest.approx([-106.066, 0.0, 106.066], abs=1e-3)
    assert m.w_par == pytest.approx([1 / 3, 1.0, 0.5])
    # eq. 7 with the population σ: ±√1.5
    assert m.d_pern == pytest.approx([-math.sqrt(1.5), 0.0, math.sqrt(1.5)])
    assert m.fis_inputs()["d_pern"] == pytest.approx([math.sqrt(1.5), 0.0, math.sqrt(1.5)])


def test_case3_alpha_and_outlier(study):
    p, v = case(study, "case3")
    m = line_metrics(p, v, LINE)
    # headings −90°, 180°, 0° against a 45° line
    assert np.degrees(m.alpha_rad) == pytest.approx([-135.0, 135.0, -45.0])
    assert m.fis_inputs()["abs_alpha_deg"] == pytest.approx([135.0, 135.0, 45.0])
    raw_per = np.array([-100, 50, 600]) / R2
    assert m.d_per_m == pytest.approx(raw_per - raw_per.mean())
    assert np.abs(m.d_pern) == pytest.approx([0.9416, 0.4430, 1.3846], abs=1e-4)
    assert m.d_parn == pytest.approx([-1.3363, 1.0690, 0.2673], abs=1e-4)
    assert m.w_par == pytest.approx([1 / 3, 1.0, 0.5])


def test_wrap_normalise_weights():
    assert wrap_rad(np.array([-math.pi, 3 * math.pi, -0.5]))[:2] == pytest.approx([math.pi,
                                                                                  math.pi])
    m = line_metrics(np.zeros((2, 2)) + [[0, 0], [1, 0]], np.array([[0, -1], [-1, 1]]),
                     math.radians(135.0))
    assert np.degrees(m.alpha_rad) == pytest.approx([135.0, 0.0])  # −225° wraps to +135°
    assert normalise(np.array([3.0, 3.0, 3.0])) == pytest.approx([0, 0, 0])
    assert normalise(np.array([-1.0, 0.0, 1.0]), ddof=1) == pytest.approx([-1, 0, 1])
    # equal parallel distances keep the vehicles' order
    assert parallel_weights(np.array([5.0, 5.0, 9.0])) == pytest.approx([0.5, 1 / 3, 1.0])
    with pytest.raises(ValueError):
        line_metrics(np.zeros((3, 2)), np.zeros((2, 2)), 0.0)


# the three FIS -------------------------------------------------------------------------------
def lc(study, fis, weighted=None, **inputs):
    f = study.fis[fis]
    return float(f(**{k: np.atleast_1d(v) for k, v in inputs.items()})[0])


def test_fis1_heading_sets(study):
    # NZ → VeryHigh: mean of maxima of the full VeryHigh set (peak at 1)
    assert lc(study, "fis1", alpha_deg=0.0) == pytest.approx(1.0)
    assert lc(study, "fis1", alpha_deg=50.0) == pytest.approx(0.6667, abs=1e-3)   # PS → High
    assert lc(study, "fis1", alpha_deg=-100.0) == pytest.approx(0.3333, abs=1e-3)  # NM → Med
    assert lc(study, "fis1", alpha_deg=180.0) < 0.01                              # PH → Small
    a = np.linspace(-180, 180, 73)
    out = study.fis["fis1"](alpha_deg=a)
    assert out == pytest.approx(out[::-1], abs=2e-3)            # symmetric in α (Fig. 8)
    assert np.all(np.diff(out[36:]) <= 1e-9)                   # falls with |α|
    # w_par truncates the output range (eq. 5, Figs. 6-7)
    m = line_metrics(np.array([[0.0, 0.0], [-10.0, -10.0]]), np.array([[1.0, 1.0]] * 2), LINE)
    assert capabilities(study.fis["fis1"], m, True) == pytest.approx([1.0, 0.5])


def test_fis2_perpendicular_distance_limits_capability(study):
    assert lc(study, "fis2", abs_alpha_deg=0.0, d_pern=0.0) == pytest.approx(1.0)
    d = np.linspace(0, 4, 41)
    out = study.fis["fis2"](abs_alpha_deg=np.zeros_like(d), d_pern=d)
    assert np.all(np.diff(out) <= 1e-9) and out[-1] < 0.1      # large d_pern → Small
    a = np.linspace(0, 180, 37)
    out_a = study.fis["fis2"](abs_alpha_deg=a, d_pern=np.zeros_like(a))
    assert np.all(np.diff(out_a[a <= 120]) <= 1e-9)            # falls with |α| (Fig. 17)
    # beyond 120° every rule says Small: mean of maxima ripples (as the thesis notes) but stays low
    assert out_a[a >= 120].max() < 0.15
    # d_pern > 2: distinctly less than any d_pern < 1 at α = 0
    assert out[d > 2].max() < 0.5 * out[d < 1].min()


def test_fis3_parallel_distance_and_centroid(study):
    f = study.fis["fis3"]
    base = dict(abs_alpha_deg=0.0, d_pern=0.0)
    ahead = lc(study, "fis3", **base, d_parn=3.0)
    middle = lc(study, "fis3", **base, d_parn=0.0)
    behind = lc(study, "fis3", **base, d_parn=-3.0)
    assert ahead > middle > behind
    # centroid: never exactly 0 or 1 (Figs. 27-28)
    grid = np.meshgrid(np.linspace(0, 180, 7), np.linspace(0, 4, 9), np.linspace(-4, 4, 9))
    out = f(abs_alpha_deg=grid[0].ravel(), d_pern=grid[1].ravel(), d_parn=grid[2].ravel())
    assert 0.0 < out.min() and out.max() < 1.0
    # α = 180° truncates the peaks of α = 0 (Fig. 28)
    assert lc(study, "fis3", abs_alpha_deg=180.0, d_pern=0.0, d_parn=3.0) < ahead
    # a large d_pern lowers LC
    assert lc(study, "fis3", abs_alpha_deg=0.0, d_pern=3.0, d_parn=0.0) < middle


def test_build_fis_from_parameters():
    a = VariableSpec("abs_alpha_deg", 0, 180, {"Z": SetSpec("tri", (0, 0, 90)),
                                               "B": SetSpec("tri", (0, 180, 180))})
    out = VariableSpec("LC", 0, 1, {"S": SetSpec("tri", (0, 0, 1)), "H": SetSpec("tri", (0, 1, 1))})
    spec = FISSpec((a,), out, (Rule((("abs_alpha_deg", "Z"),), "H"),
                               Rule((("abs_alpha_deg", "B"),), "S")), defuzz="centroid")
    f = build_fis(spec)
    assert f.evaluate(abs_alpha_deg=0.0) > f.evaluate(abs_alpha_deg=180.0)
    bad = VariableSpec("speed", 0, 1, {"Z": SetSpec("tri", (0, 0, 1))})
    with pytest.raises(ValueError, match="unknown input 'speed'"):
        build_fis(FISSpec((bad,), out, (Rule((("speed", "Z"),), "H"),)))
    with pytest.raises(ValueError, match="set 'Z'"):
        build_fis(FISSpec((VariableSpec("d_pern", 0, 4, {"Z": SetSpec("tri", (2, 1, 3))}),),
                          out, (Rule((("d_pern", "Z"),), "H"),)))


# selection -----------------------------------------------------------------------------------
def test_select_leader_argmax_and_ties():
    s = select_leader([0.5, 0.505, 0.2], tie_tol=0.01)
    assert s.tied == (0, 1) and s.pick == 0 and s.is_tie
    s = select_leader([0.5, 0.505, 0.2])
    assert s.tied == (1,) and s.pick == 1 and not s.is_tie
    with pytest.raises(ValueError):
        select_leader([0.1, float("nan")])


@pytest.mark.parametrize("fis,name,picks", [
    ("fis1", "case1", (2,)), ("fis1", "case2", (3,)), ("fis1", "case3", (3,)),
    ("fis2", "case1", (2,)), ("fis2", "case2", (3,)), ("fis2", "case3", (2,)),
    ("fis3", "case1", (2,)), ("fis3", "case3", (2, 3)),
    ("fis3", "case4", (1,)), ("fis3", "case5", (2,)),
])
def test_initial_picks_match_the_thesis(study, fis, name, picks):
    p, v = case(study, name)
    m = line_metrics(p, v, study.options.line_of_travel_rad, study.options.ddof)
    s = select_leader(capabilities(study.fis[fis], m, study.fis_specs[fis].weighted),
                      study.options.tie_tol)
    assert tuple(i + 1 for i in s.tied) == picks == study.paper[fis][name]


def test_three_input_case2_is_a_tie_with_the_figure_read_sets(study):
    """3-input case 2 (published V3): V2 and V3 within 0.0015 of each other, inside tie_tol 0.01
    (the tuned sets of p4_leader_selection_tuned.yaml give V3 by 0.08)."""
    p, v = case(study, "case2")
    m = line_metrics(p, v, LINE)
    s = select_leader(capabilities(study.fis["fis3"], m, False), study.options.tie_tol)
    assert s.tied == (1, 2) and abs(s.lc[2] - s.lc[1]) < 0.002
    assert study.paper["fis3"]["case2"] == (3,)


def test_two_input_case4_is_not_reproduced(study):
    """V1 and V2 share |α| = 135°, so every firing rule says Small; V1 has w_par 1 and V2 1/2:
    with mean of maxima V2 can only win if LC(135°, d_pern 0) > 2 LC(135°, 1.22), which these
    (evenly spaced) sets never give. The thesis itself also recalls this case as a V3 pick."""
    p, v = case(study, "case4")
    m = line_metrics(p, v, LINE)
    s = select_leader(capabilities(study.fis["fis2"], m, True), study.options.tie_tol)
    assert s.tied == (0,) and study.paper["fis2"]["case4"] == (2,)
