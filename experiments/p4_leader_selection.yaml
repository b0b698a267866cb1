# Paper P4 — fuzzy leader selection (thesis §3, seed 003, papers.md §P4 "Leader selection FIS").
# Three vehicles; which one should lead a formation travelling along a known line of travel?
# Runs: case × FIS for the pairs the thesis evaluates (case1-fis1, case1-fis2, case1-fis3, ...).
# Each vehicle's agent hears every vehicle's state on the bus (all-to-all), computes every
# vehicle's leader capability LC_i with the run's FIS and publishes its vote (commands.csv:
# lc_V1.., pick = 1-based index, tie, tied_V1..).

experiment: p4_leader_selection
study: p4_leader_selection
description: >
  Fuzzy leader selection of paper P4 (thesis §3.3-3.5): 1-input (α, parallel-rank weights),
  2-input (|α|, d_pern, weights) and 3-input (|α|, d_pern, d_parn) Mamdani systems on the test
  cases of Tables 4, 6 and 9; our pick against the published one.
period_s: 0.5
duration_s: 2.0        # a short run of the testing algorithm (Fig. 9); the vote is read at decide_at
seed: 4
pose_source: {kind: truth}
sim: {device: "vehicle+sim://"}

# Positions and velocities come from the cases, so `initial` stays empty.
robots:
  V1: {role: vehicle, model: vehicle, initial: {}}
  V2: {role: vehicle, model: vehicle, initial: {}}
  V3: {role: vehicle, model: vehicle, initial: {}}

# The thesis's §3.2 dynamics model; it gives no numbers: r_limit 20 m, 0.05 (m/s)/deg (ours).
vehicle:
  r_limit_m: 20.0
  k_m_s_per_deg: 0.05

# line_of_travel_deg: the known formation direction. The thesis never states it; case 1 is
#   "initial α_i = 0 for all vehicles" with every velocity (5, 5) m/s, so the line is at 45°.
# ddof: σ of eqs. 7, 9 over the vehicles (0: population, 1: sample). With 3 vehicles |z| ≤ √2
#   (ddof 0), so the d_pern sets beyond ~1.4 never fire here.
# tie_tol: LCs within this of the largest count as tied (the thesis reads LC off figures to two
#   decimals; 0.01 = one unit of the last printed digit). Ties are reported, pick = lowest index.
# decide_at: initial → the vote of the first tick (the initial states that name the cases:
#   Tables 4/6/9 give only these states; the run length and vehicle parameters of the thesis's
#   trajectory figures are not given, so any later tick is read on our unpublished vehicle);
#   final → the last tick. Scores: these sets 10/12 (tie_tol 0: 10, ddof 1: 10); the tuned
#   sets (p4_leader_selection_tuned.yaml) 11/12 (tie_tol 0: 10, ddof 1: 8; issue 12 measured
#   final, t = 1.5 s: 9/12 and a 60 s run: 5/12 with them). Note
#   §3.3.2 says of 1-input case 2 that "vehicle 2 starts out as the best candidate" and V3 wins
#   "as time elapses": our first-tick vote is already V3 (LC V3 0.35, V2 0.10), so that
#   sentence is not reproduced at the tick we read.
# motion: turn_to_line → keep the speed and command the line's heading (the testing algorithm:
#   "vehicles moved with constant speed to match the desired formation direction"); hold → keep
#   the initial velocity.
selection:
  line_of_travel_deg: 45.0
  ddof: 0
  tie_tol: 0.01
  decide_at: initial
  motion: turn_to_line

# Tables 4, 6, 9 (position m, velocity m/s).
cases:
  case1:
    description: initial α_i = 0 for all vehicles
    vehicles:
      V1: {x_m: 100, y_m: 0, vx_m_s: 5, vy_m_s: 5}
      V2: {x_m: 100, y_m: 150, vx_m_s: 5, vy_m_s: 5}
      V3: {x_m: 0, y_m: 200, vx_m_s: 5, vy_m_s: 5}
  case2:
    description: initial α_i ≠ 0 for all vehicles
    vehicles:
      V1: {x_m: 100, y_m: 0, vx_m_s: 0, vy_m_s: -5}
      V2: {x_m: 100, y_m: 150, vx_m_s: -5, vy_m_s: 0}
      V3: {x_m: 0, y_m: 200, vx_m_s: 5, vy_m_s: 0}
  case3:
    description: perpendicular outlier
    vehicles:
      V1: {x_m: 100, y_m: 0, vx_m_s: 0, vy_m_s: -5}
      V2: {x_m: 100, y_m: 150, vx_m_s: -5, vy_m_s: 0}
      V3: {x_m: -200, y_m: 400, vx_m_s: 5, vy_m_s: 0}
  case4:
    description: parallel outlier
    vehicles:
      V1: {x_m: 500, y_m: 400, vx_m_s: 0, vy_m_s: -5}
      V2: {x_m: 100, y_m: 150, vx_m_s: -5, vy_m_s: 0}
      V3: {x_m: 0, y_m: 200, vx_m_s: 5, vy_m_s: 0}
  case5:
    description: perpendicular outlier, smaller parallel distance of V3
    vehicles:
      V1: {x_m: 100, y_m: 0, vx_m_s: 0, vy_m_s: -5}
      V2: {x_m: 100, y_m: 150, vx_m_s: -5, vy_m_s: 0}
      V3: {x_m: -300, y_m: 400, vx_m_s: 5, vy_m_s: 0}

# The three FIS. Sets: [tri, a, b, c] | [trap, a, b, c, d] | [gauss, mean, sigma].
# Rules: one set name (or '-' = don't care) per input, in the order of `inputs`, then the
# output set. Inputs: alpha_deg (signed α), abs_alpha_deg (|α|), d_pern (|eq. 7|), d_parn (eq. 9).
# Settings (Tables 1, 7): AND product, implication min, aggregation probor (fixed);
# defuzz mom (1-, 2-input) or centroid (3-input). weighted: LC scaled by w_par (eq. 5).
# BREAK-POINTS ARE OURS, read from the figures BEFORE looking at the picks (the thesis shows the
# sets only in Figs. 5-7, 14-16, 24-26: axes, set names, "concentrated near small values"), by
# one rule: n triangles whose peaks are evenly spaced over the drawn range, each foot at the
# neighbouring peak (complete overlap), the end sets flat to the universe's ends.
# - α (Fig. 5): peaks at its ticks -150, -100, ..., 150°, NH/PH flat to ±180°;
# - |α| (Figs. 14, 24): peaks at 0, 60, 120, 180°;
# - d_pern, 2-input (Fig. 15): peaks at 0, 1, 2, High flat beyond 2 (§3.4.1: "the Small output
#   ... is assigned to all values of alpha for dperni > 2" - only High fires there);
# - d_pern, 3-input (Fig. 24, "remove a membership function" from Fig. 15): peaks at 0, 2;
# - d_parn (Fig. 25, symmetric): peaks at -2, 0, 2;
# - outputs (Figs. 6, 16, 26): evenly spaced triangles on [0, 1].
# With these sets 10/12 published picks (2-input case 4 and 3-input case 2 - a V2/V3 tie
# within 0.0015 instead of V3 - are missed). The earlier set, chosen on a coarse grid of shapes
# FOR the published picks, scores 11/12: experiments/p4_leader_selection_tuned.yaml keeps it.
# How much the score owes to the break-points: benchmarks/bench_p4_family.py draws 200 seeded
# sets around these (hil/studies/p4_leader_selection/family.py): median 9/12, 5-95 % 8-10,
# 2 % reach 11, none 12; the one-line heuristic (negative control, `checks`) gets 7/12.
fis:
  fis1:
    label: 1-input (Table 3)
    weighted: true
    defuzz: mom
    inputs:
      alpha_deg:
        range: [-180, 180]
        sets:
          NH: [trap, -180, -180, -150, -100]
          NM: [tri, -150, -100, -50]
          NS: [tri, -100, -50, 0]
          NZ: [tri, -50, 0, 50]
          PS: [tri, 0, 50, 100]
          PM: [tri, 50, 100, 150]
          PH: [trap, 100, 150, 180, 180]
    output:
      range: [0, 1]
      sets:
        Small: [tri, 0, 0, 0.3333]
        Med: [tri, 0, 0.3333, 0.6667]
        High: [tri, 0.3333, 0.6667, 1]
        VeryHigh: [tri, 0.6667, 1, 1]
    rules:
      - [NH, Small]
      - [NM, Med]
      - [NS, High]
      - [NZ, VeryHigh]
      - [PS, High]
      - [PM, Med]
      - [PH, Small]
  fis2:
    label: 2-input (Table 5)
    weighted: true
    defuzz: mom
    inputs:
      abs_alpha_deg:
        range: [0, 180]
        sets:
          NearZero: [tri, 0, 0, 60]
          Small: [tri, 0, 60, 120]
          Medium: [tri, 60, 120, 180]
          High: [tri, 120, 180, 180]
      d_pern:
        range: [0, 4]
        sets:
          Low: [trap, 0, 0, 0, 1]
          Medium: [tri, 0, 1, 2]
          High: [trap, 1, 2, 4, 4]
    output:
      range: [0, 1]
      sets:
        Small: [tri, 0, 0, 0.5]
        Medium: [tri, 0, 0.5, 1]
        High: [tri, 0.5, 1, 1]
    rules:
      - [NearZero, Low, High]
      - [Small, Low, Medium]
      - [Medium, Low, Small]
      - [High, Low, Small]
      - [NearZero, Medium, Medium]
      - [Small, Medium, Small]
      - [Medium, Medium, Small]
      - [High, Medium, Small]
      - [NearZero, High, Small]
      - [Small, High, Small]
      - [Medium, High, Small]
      - [High, High, Small]
  fis3:
    label: 3-input (Table 8)
    weighted: false
    defuzz: centroid
    inputs:
      abs_alpha_deg:
        range: [0, 180]
        sets:
          NearZero: [tri, 0, 0, 60]
          Small: [tri, 0, 60, 120]
          Medium: [tri, 60, 120, 180]
          High: [tri, 120, 180, 180]
      d_pern:
        range: [0, 4]
        sets:
          Low: [trap, 0, 0, 0, 2]
          High: [trap, 0, 2, 4, 4]
      d_parn:
        range: [-4, 4]
        sets:
          NegHigh: [trap, -4, -4, -2, 0]
          Low: [tri, -2, 0, 2]
          PosHigh: [trap, 0, 2, 4, 4]
    output:
      range: [0, 1]
      sets:
        Small: [tri, 0, 0, 0.5]
        Medium: [tri, 0, 0.5, 1]
        High: [tri, 0.5, 1, 1]
    rules:
      - [NearZero, Low, "-", High]
      - [Small, Low, "-", Medium]
      - [Medium, Low, "-", Small]
      - [High, Low, "-", Small]
      - [NearZero, High, "-", Small]
      - [Small, High, "-", Small]
      - [Medium, High, "-", Small]
      - [High, High, "-", Small]
      - ["-", "-", NegHigh, Small]
      - ["-", "-", Low, Medium]
      - ["-", "-", PosHigh, High]

# min_picks: the FIS together must reproduce at least this many of the 12 published picks, and
#   the negative control must not: 10 = above the family's median (9) and the heuristic's 7;
#   the figure-read sets reach exactly 10 (the family's 95th percentile).
# heuristic: run the negative control "smallest |α|, then furthest along the line" (run label
#   <case>-heuristic) on every case, scored against every FIS's published pick of that case.
checks:
  min_picks: 10
  heuristic: true

# Published picks (§3.3.2, §3.4.2, §3.5.2); a list is a tie. Only these (case, FIS) are run.
# 2-input case 4: §3.4.2 says V2, §3.5.2 recalls it as V3 (the thesis contradicts itself);
# we compare with V2 (papers.md).
paper:
  fis1: {case1: V2, case2: V3, case3: V3}
  fis2: {case1: V2, case2: V3, case3: V2, case4: V2}
  fis3: {case1: V2, case2: V3, case3: [V2, V3], case4: V1, case5: V2}
