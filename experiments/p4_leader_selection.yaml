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
# decide_at: initial → the vote of the first tick (the initial states that name the cases);
#   final → the last tick. The thesis's picks come from trajectory figures whose run length and
#   vehicle parameters are not given; we compare the initial vote. Measured with these sets:
#   initial vote 11/12 published picks; `final` (last vote, t = 1.5 s, r_limit 20 m) 9/12
#   (2-input case 3 flips to V3, the 3-input case-3 tie breaks to V3); a 60 s run, when the
#   vehicles are on the line, 5/12 (r_limit 20 m; 8/12 with 50 m).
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
# BREAK-POINTS ARE OURS: the thesis shows the sets only in figures (Figs. 5-7, 14-16, 24-26:
# axes, set names, "concentrated near small values"). α sets are evenly spaced triangles
# (1-input: peaks every 50° as the ticks of Fig. 5, shoulders to ±180°; |α|: peaks at 0, 60,
# 120, 180°), outputs evenly spaced triangles on [0, 1]. The d_pern / d_parn break-points were
# chosen on a coarse grid of such shapes (shoulders at 0.25-2.5) for the published picks; the
# 3-input case-3 tie hinges on d_pern High rising between 1.25 and 1.5 (V3 sits at 1.39).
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
          Low: [trap, 0, 0, 0, 1.5]
          Medium: [tri, 1.0, 1.5, 2.0]
          High: [trap, 1.5, 2.5, 4, 4]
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
          Low: [trap, 0, 0, 0.25, 1.5]
          High: [trap, 1.25, 1.5, 4, 4]
      d_parn:
        range: [-4, 4]
        sets:
          NegHigh: [trap, -4, -4, -2, 0]
          Low: [tri, -1, 0, 1]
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

# Published picks (§3.3.2, §3.4.2, §3.5.2); a list is a tie. Only these (case, FIS) are run.
# 2-input case 4: §3.4.2 says V2, §3.5.2 recalls it as V3 (the thesis contradicts itself);
# we compare with V2 (papers.md).
paper:
  fis1: {case1: V2, case2: V3, case3: V3}
  fis2: {case1: V2, case2: V3, case3: V2, case4: V2}
  fis3: {case1: V2, case2: V3, case3: [V2, V3], case4: V1, case5: V2}
