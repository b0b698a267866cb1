# Paper P4 — fuzzy formation controller (seed 003, papers.md §P4, thesis §4.2.2-4.2.4):
# nonlinear leader motion, Table 18 (cases 1a, 3a, 1b, 3b), final percent errors vs Table 19;
# the elasticity feature is in p4_formation_elastic.yaml. Everything not specific to these cases is as in p4_formation_linear.yaml
# (see its comments). p4_formation_random_dt.yaml extends this file with random Δt (Table 20).
# Runs: 1a-fuzzy, 3a-fuzzy, 1b-fuzzy, 3b-fuzzy.

experiment: p4_formation_nonlinear
study: p4_formation
description: >
  Fuzzy formation controller with a sinusoidal leader path (L_x = b t, L_y = (a/ω) sin ωt),
  leader data every Δt = 2 s over the bus; final DR/CR percent errors vs Table 19.
# Period = the thesis' Δt = 2 s: its dynamics model is stepped once per Δt and the follower
# commands once per leader update. The bus still delivers the leader's samples (update_s);
# p4_formation_random_dt.yaml runs at 1 s where the hold between updates shows.
period_s: 2.0
# The thesis' run lengths are not given ("depends on the initial states"); case 3b needs
# about 2000 s before its CR error is small (leader at 4.45 of 5 m/s: the Velocity FIS
# leaves little room for the cross-range part).
duration_s: 2400
seed: 4
pose_source: {kind: truth}
sim: {device: "vehicle+sim://"}
# Δt between follower data updates: a follower takes a new leader sample every 2 s and holds it.
bus: {links: {default: {update_s: 2.0}}}

# Initial states are per case (cases.<case>.leader / followers), so `initial` stays empty.
robots:
  L:  {role: leader,   model: vehicle, initial: {}}
  F1: {role: follower, model: vehicle, initial: {}}
  F2: {role: follower, model: vehicle, initial: {}}

# The vehicle model of §3.2 (sim_backends/vehicle.py). The thesis gives no numbers: our choice
# r_limit 20 m (turn rate V/r_limit), k 0.05 m/s per degree turned (γ' = k γ); a vehicle below
# min_turn_speed turns as if it moved at that speed.
vehicle: {r_limit_m: 20.0, k_m_s_per_deg: 0.05, min_turn_speed_m_s: 1.0}

# Desired positions in the leader's frame (Table 11: DR_des = -100 m, CR_des = 50 m; F2 on the
# other side, CR_des = -50 m: our reading of the V formation). CR > 0 is to the leader's left.
#   recompute: on_update → a follower recomputes its command when a new leader sample arrives
#     (once per Δt, as the thesis' loop) and holds it; every_tick → each period from the held
#     sample.
#   guard: true → if the Velocity FIS still leaves |V_F| > V_max the CR part is scaled down
#     (our safety net; `guard_scale` < 1 in commands.csv shows when it acts).
formation:
  leader: L
  followers:
    F1: {dr_des_m: -100.0, cr_des_m: 50.0}
    F2: {dr_des_m: -100.0, cr_des_m: -50.0}
  recompute: on_update
  guard: true

# Table 11 tunings. Error sets by eqs. 17-29 (NZ half-width = nz_fraction·|desired|, NM/PM
# centres c_m·e(1|2), NH/PH c_h·e(1|2), outer feet ±100000). e_dr_range_m: Table 11 prints
# [-90, 1100] (eq. 19 from dr_range [-1000, -10] would give [-90, 900]); we use the printed
# value; e_CR comes from eq. 19 per follower ([-950, 1050] for CR_des 50).
# Velocity and leader-speed sets exist only in Figs. 40-42: our reconstruction uses the same
# construction on [V_min, V_max] with the S centre at v_s_fraction·V_max = V_max/3 (an even
# partition 0, 1/3, 2/3, 1 matching c_m = 2/3; with 0.1 the centroid of the NZ-rule outputs
# lags the leader speed and the CR error oscillates at 10 %) and symmetric end triangles
# centred on ±V_max (symmetric_velocity_ends: a fully fired PH gives V_max; with the ±100000
# foot a fully fired PH gives only 8.9 m/s < the 8.98 m/s leader of case 3a).
tunings:
  a:
    v_max_m_s: 10.0
    dr_range_m: [-1000.0, -10.0]
    cr_range_m: [-1000.0, 1000.0]
    e_dr_range_m: [-90.0, 1100.0]
    nz_fraction: 0.1
    c_m: 0.6666666666666666
    c_h: 1.0
    v_s_fraction: 0.3333333333333333
    symmetric_velocity_ends: true
    resolution: 201
  b:
    v_max_m_s: 5.0
    dr_range_m: [-1000.0, -10.0]
    cr_range_m: [-1000.0, 1000.0]
    e_dr_range_m: [-90.0, 1100.0]
    nz_fraction: 0.1
    c_m: 0.6666666666666666
    c_h: 1.0
    v_s_fraction: 0.3333333333333333
    symmetric_velocity_ends: true
    resolution: 201

# fuzzy: Tables 12 (with Table 22's rows 11/18/25), 13, 14; Mamdani, product AND, min
# implication, probor aggregation, centroid (Table 10).
controllers:
  fuzzy: {elastic: false}
  # Negative control: the Velocity FIS (Table 14) bypassed and the guard off, on the fast-leader
  # cases. It must fail the claim the Velocity FIS exists for (|V_F| <= V_max before the guard:
  # the guard check); its < 10 % result is printed in its check's detail.
  no_velocity_fis: {velocity_fis: false, guard: false, negative_control: true, cases: [3a, 3b]}

# Table 18: the leader moves L_x = b t + L_x(0), L_y = (a/ω) sin(ωt) + L_y(0) (eqs. 35-37) with
# b = min |V_L| and sqrt(b² + a²) = max |V_L| of the table's speed range.
cases:
  1a:
    description: followers close, leader speed 3-5 m/s, ω = π/200
    tuning: a
    leader: {motion: sine, x_m: 0.0, y_m: 0.0, b_m_s: 3.0, a_m_s: 4.0, omega_rad_s: pi/200}
    followers: {F1: {x_m: -200.0, y_m: 100.0}, F2: {x_m: -200.0, y_m: -100.0}}
    follower_velocity_m_s: [7.5, 0.0]
  3a:
    description: followers far, leader speed 7-9 m/s, ω = π/200
    tuning: a
    leader: {motion: sine, x_m: 0.0, y_m: 0.0, b_m_s: 7.0, a_m_s: 5.656854249492381, omega_rad_s: pi/200}
    followers: {F1: {x_m: -1000.0, y_m: 0.0}, F2: {x_m: 0.0, y_m: -1000.0}}
    follower_velocity_m_s: [7.5, 0.0]
  1b:
    description: followers close, leader speed 1.5-2.5 m/s, ω = π/400, V_max 5 m/s
    tuning: b
    leader: {motion: sine, x_m: 0.0, y_m: 0.0, b_m_s: 1.5, a_m_s: 2.0, omega_rad_s: pi/400}
    followers: {F1: {x_m: -200.0, y_m: 100.0}, F2: {x_m: -200.0, y_m: -100.0}}
    follower_velocity_m_s: [3.75, 0.0]
  3b:
    description: followers far, leader speed 2.45-4.45 m/s, ω = π/400
    tuning: b
    leader: {motion: sine, x_m: 0.0, y_m: 0.0, b_m_s: 2.45, a_m_s: 3.714835124201342, omega_rad_s: pi/400}
    followers: {F1: {x_m: -1000.0, y_m: 0.0}, F2: {x_m: 0.0, y_m: -1000.0}}
    follower_velocity_m_s: [3.75, 0.0]
checks:
  max_pct: 10.0

# Table 19: final percent errors per follower.
paper:
  1a: {F1: {dr_pct: 0.040, cr_pct: 0.085}, F2: {dr_pct: 0.097, cr_pct: 0.012}}
  3a: {F1: {dr_pct: 6.066, cr_pct: 0.326}, F2: {dr_pct: 4.822, cr_pct: 0.334}}
  1b: {F1: {dr_pct: 0.044, cr_pct: 3.662}, F2: {dr_pct: 0.538, cr_pct: 0.077}}
  3b: {F1: {dr_pct: 5.077, cr_pct: 0.322}, F2: {dr_pct: 5.946, cr_pct: 0.377}}
