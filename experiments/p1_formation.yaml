# Paper P1 — Lin, Chan, Chang, Yang, Chang, "Adaptive Neuro-Fuzzy Formation Control for
# Leader-Follower Mobile Robots", Int. J. Fuzzy Systems 15(3), 2013 (seed 000, papers.md §P1).
# Three followers and one leader (e-puck1), head-point control, CA vs NFC vs ANFFC, cases C1/C2.
# Runs: every case × controller (C1-CA, C1-NFC, C1-ANFFC, C1-NFC_eq21, C1-ANFFC_fixed, C2-CA, ...);
# NFC_eq21 and ANFFC_fixed are the negative controls (see controllers and metrics).
#
# To run against the protocol-level fake e-puck change only `sim.device`; a camera variant is a
# sibling file with `extends: p1_formation.yaml` that overrides `pose_source`.

experiment: p1_formation
study: p1_formation
description: >
  Leader-follower formation of four e-pucks (3 followers, 1 leader) under conventional
  consensus (CA), a fixed neuro-fuzzy controller (NFC) and the adaptive neuro-fuzzy formation
  controller (ANFFC, eqs. 21/25/35); ITSE and ITAE compared with Table 2.
period_s: 0.1          # the paper's sampling time (100 ms)
duration_s: 10         # simulation length of Table 2 (the e-puck experiments ran 15 s)
seed: 2013
pose_source: {kind: truth}
sim: {device: "epuck+fake://?model={model}"}   # protocol-exact fake e-puck on a pty (binary sercom); "diffdrive+sim://" skips the wire

# Robots. `initial` is the HEAD point (x_h, y_h) [m] of the paper plus the heading [rad].
# The paper gives no headings: we start every robot facing +x (theta_rad: 0), the direction of
# the leader's main motion in both cases. Model epuck1: r = 0.02 m, l_w = 0.0265 m,
# l_h = 0.04 m, wheels clamped to ±1000 steps/s = ±2π rad/s (|v| ≤ 0.126 m/s), so wheel
# speeds do saturate (the leader's 0.108 m/s is close to the limit). The paper's own
# simulation geometry (r 0.029, l_w 0.034, l_h 0.04, no limit) is model `p1_paper`.
robots:
  F1: {role: follower, model: epuck1, initial: {x_m: 0.0, y_m: 1.1, theta_rad: 0.0}}
  F2: {role: follower, model: epuck1, initial: {x_m: 0.0, y_m: 0.8, theta_rad: 0.0}}
  F3: {role: follower, model: epuck1, initial: {x_m: 0.0, y_m: 0.3, theta_rad: 0.0}}
  L:  {role: leader,   model: epuck1, initial: {x_m: 0.0, y_m: 0.6, theta_rad: 0.0}}

# Communication graph (Fig. 4): a_ij = 1 means robot j sends its position to robot i.
# Rows and columns in the order followers..., leader (the paper's agents 1, 2, 3, 4).
# Alternatively `edges: ["F2 -> F1", "L -> F1", "F1 -> F2", "L -> F3"]`.
# The file is rejected if some follower has no directed path from the leader (then L̄+B is
# singular and eq. 35 has no solution).
graph:
  leader: L
  followers: [F1, F2, F3]
  adjacency:
    - [0, 1, 0, 1]
    - [1, 0, 0, 0]
    - [0, 0, 0, 1]
    - [0, 0, 0, 0]

# Desired formation p_i of the head points [m] (relative to a common reference; p4 = leader).
formation:
  F1: {x_m: -0.2, y_m: 0.2}
  F2: {x_m: -0.4, y_m: 0.0}
  F3: {x_m: -0.2, y_m: -0.2}
  L:  {x_m: 0.0, y_m: 0.0}

controllers:
  # CA — "conventional consensus" of ref. [25], not given in the paper. RECONSTRUCTED as the
  # first-order leader-following consensus u_i = −k e_i (e_i of eq. 12), no leader velocity
  # feed-forward: it lags a moving leader by ≈ v/k. The paper leaves k open; we take k = 1 1/s,
  # the protocol u_i = −Σ a_ij(ξ_i − ξ_j) − b_i(ξ_i − ξ_n) with the paper's unit weights and no
  # extra gain. The ordering depends on k: with k = 2 or 3 our CA beats the NFC (scale 1) on
  # both geometries; NFC scale 2 restores it, 0.5 breaks it even at k = 0.5 (sweep.py).
  CA:
    k_1_s: 1.0
  # NFC — the fixed neuro-fuzzy controller of Fig. 2 / Table 1: input S = c1 e + c2 ∫e,
  # 6 Gaussian sets NB NM NS PS PM PB, centroid of singletons; rules NB→PB … PB→NB, i.e.
  # `theta` is listed paired with the centres (NB first): the NB set's singleton is +1.
  # Parameters are the ANFFC's initial values, never adapted.
  # law: direct → u_i = g_i θᵀξ(S_i) is the head-point velocity (no leader or neighbour
  # feed-forward; papers.md §P1). The paper does not give the output gain: with
  # normalise: true, g_i = output_scale_m_s / (c1 (b_i + Σ_j a_ij)) — eq. 21's factor, so the
  # fuzzy term drives Ṡ_i exactly as in the ANFFC and NFC differs from ANFFC only by the
  # missing feed-forward, adaptation and robust term. (normalise: false, scale 1 makes NFC a
  # high-gain controller that beats ANFFC on the unlimited p1_paper geometry on every index,
  # and on epuck1 in C2 ITSE.)
  # law: eq21 would use eq. 21 with fixed parameters (an ablation, not the baseline).
  NFC:
    c1: 3.0
    c2: 2.0
    centres: [-1.0, -0.67, -0.33, 0.33, 0.67, 1.0]
    sigmas: 0.5
    theta: [1.0, 0.67, 0.33, -0.33, -0.67, -1.0]
    output_scale_m_s: 1.0
    normalise: true
    law: direct
  # ANFFC — eq. 21 with the coupled solve of eq. 35 and the adaptive laws of eq. 25. The
  # extraction lost the laws' signs; RECONSTRUCTED Lyapunov-consistent (papers.md):
  # dÊ = r1|S|, dĈ = −r2 S Gᵀθ̂, dσ̂ = −r3 S Hᵀθ̂, dθ̂ = −r4 S ξ̂ (forward Euler per period).
  # The paper lists θ̂(0) = [−1 −0.67 −0.33 0.33 0.67 1] in its reversed output indexing
  # (Fig. 3b); paired with the centres NB…PB that is theta0 below.
  # robust: u_c = −Ê sgn(S); kind: boundary replaces sgn(S) by sat(S/boundary_width)
  # (our choice against chattering at 10 Hz; the paper uses sgn).
  # sigma_min keeps the adapted widths positive (not in the paper).
  # coupling: solve → two-phase bus protocol, each connected follower component solves
  # c1(L̄+B)U = R (eq. 35) from its members' brackets; previous → fully local eq. 21 with the
  # neighbours' commands of the previous period.
  ANFFC:
    c1: 3.0
    c2: 2.0
    r1: 0.03
    r2: 0.19
    r3: 0.19
    r4: 0.19
    E0: 0.0
    centres0: [-1.0, -0.67, -0.33, 0.33, 0.67, 1.0]
    sigmas0: 0.5
    theta0: [1.0, 0.67, 0.33, -0.33, -0.67, -1.0]
    robust: {kind: boundary, boundary_width: 0.05}
    sigma_min: 0.05
    coupling: solve
  # The NEGATIVE CONTROLS, run and scored like the others (checks "... (negative control)"):
  # NFC_eq21 — eq. 21 with the NFC's fixed parameters: leader and neighbour feed-forward,
  #   −c2 e and the coupled solve, no adaptation, no robust term;
  # ANFFC_fixed — the ANFFC above with its learning rates r1..r4 = 0 (with E0 = 0 its robust
  #   term stays 0, so it is the same law as NFC_eq21 reached through the ANFFC's code).
  # The claim that the ANFFC is better BECAUSE it adapts is the check "ANFFC beats eq. 21 with
  # fixed parameters"; ANFFC_fixed must fail it.
  NFC_eq21:
    c1: 3.0
    c2: 2.0
    centres: [-1.0, -0.67, -0.33, 0.33, 0.67, 1.0]
    sigmas: 0.5
    theta: [1.0, 0.67, 0.33, -0.33, -0.67, -1.0]
    output_scale_m_s: 1.0
    law: eq21
  ANFFC_fixed:
    c1: 3.0
    c2: 2.0
    r1: 0.0
    r2: 0.0
    r3: 0.0
    r4: 0.0
    E0: 0.0
    centres0: [-1.0, -0.67, -0.33, 0.33, 0.67, 1.0]
    sigmas0: 0.5
    theta0: [1.0, 0.67, 0.33, -0.33, -0.67, -1.0]
    robust: {kind: boundary, boundary_width: 0.05}
    sigma_min: 0.05
    coupling: solve

# How agents turn the head-point velocity into wheel speeds and where u_n comes from.
#   saturation: scale → if a wheel exceeds the model's limit both wheels are scaled by the same
#     factor (direction kept); clip → clamp each wheel (as the firmware does); none → leave it
#     to the plant / firmware.
#   leader_velocity: broadcast → the leader publishes its commanded velocity (the paper's u_n)
#     on the bus to the followers that need it; measured → backward difference of its head
#     point (one period late, includes δ_n).
#   anti_windup: true → in a period whose command saturates a wheel, neither the error
#     integral of S nor the ANFFC estimates advance (conditional integration). The paper's
#     simulation has no wheel limit; on an e-puck without this S and θ̂ wind up.
agents:
  saturation: scale
  leader_velocity: broadcast
  anti_windup: true

# Leader head-point velocity per case, as expressions of t [s] (numbers, t, + - * / **,
# sin cos tan exp sqrt abs pi).
cases:
  C1:
    description: constant leader velocity (0.1, 0.04) m/s
    leader_velocity: {x_m_s: "0.1", y_m_s: "0.04"}
  C2:
    description: time-varying leader velocity (0.06, 0.08 cos 0.2t) m/s
    leader_velocity: {x_m_s: "0.06", y_m_s: "0.08*cos(0.2*t)"}

# δ_x, δ_y = amplitude · rand(), rand ∈ [−1, 1] uniform, drawn anew every period per axis and
# added to the head-point velocity of the robots listed (the paper's eq. 11 has δ on every
# robot, the leader included: ε_i contains δ_n). Each robot has its own random stream derived
# from the run seed and its name.
uncertainty:
  amplitude_m_s: 0.03
  distribution: uniform
  robots: [F1, F2, F3, L]

# ITSE = ∫ t Σ_i (e_xi² + e_yi²) dt, ITAE = ∫ t Σ_i (|e_xi| + |e_yi|) dt over followers 1..3
# (the extraction leaves the inner sum ambiguous; these are our reading), e from the recorded
# head points; trapezoid rule at the period. Convergence check: RMS error over the last
# converge_window_s below converge_ratio × the initial RMS error.
# saturated_max: the wheel-limit check — every controller's wheel commands (counted BEFORE the
# scaling and the anti-windup) saturated in at most this fraction of the periods. Our choice;
# the paper's simulation has no limit. On epuck1 it FAILS (C1: NFC 47%, ANFFC 29%): the e-puck
# comparison is made with the safety nets active; on p1_paper nothing saturates.
# The checks besides Table 2's ordering and convergence, and what each negative control shows:
#   "ANFFC beats eq. 21 with fixed parameters" — FAILS on epuck1 (ITSE ratio 1.012 / 1.018,
#     ITAE 1.034 / 1.050 in C1 / C2) and on p1_paper (ITSE 0.0679 vs 0.0619): ANFFC's advantage
#     over its own law with the adaptation off is not reproduced; the ordering comes from eq.
#     21's structure (feed-forward, −c2 e, coupled solve), which the ordering's negative control
#     (ANFFC_fixed in ANFFC's place) shows: it passes the ordering too.
#   "eq. 25 moves the ANFFC's output against S" — Σ S·Δ < 0, Δ what one period's adaptation
#     changed in the bracket of eq. 21; ANFFC_fixed has Δ = 0 and fails it.
#   "the ANFFC's commands are eq. 21 written out" — eq. 21 from this file's c1, c2, graph and
#     the recorded e, S, û_NFC, Ê, u_n reproduces the recorded commands; the direct NFC does not.
#   "C1 → C2: CA and NFC get worse" — the paper's text and Table 2; FAILS here (a leader
#     slower on average in C2 means a smaller lag); Table 3 (the e-puck experiment) has them
#     better too (CA ITSE 408.9 → 50.1), against the paper's own text.
# Table 3 (15 s, camera) is not compared number by number: our runs last 10 s (duration_s is
# shared with Table 2's cases); its ordering is the same claim as Table 2's and its figures are
# printed beside ours in the ordering and C1 → C2 checks.
# The report carries the ordering for CA k ∈ {0.5, 1, 2, 3} × NFC scale ∈ {0.5, 1, 2,
# unnormalised} (check "gain map", direct-plant runs, figure p1_gain_map.png) and ITSE/ITAE
# under the candidate definitions (dt or not, m or cm, Σe inside) against Table 2 (check
# "... under every reading"); `python -m hil.studies.p1_formation.sweep` does both through the
# bus for epuck1 and p1_paper at once.
metrics:
  integration: trapezoid
  converge_window_s: 1.0
  converge_ratio: 0.2
  saturated_max: 0.05

plots:
  snapshots_s: [0.0, 5.0, 9.9]

# Published values. table2 = simulation (compared by default), table3 = the e-puck
# experiment (15 s, camera noise as uncertainty), kept for reference.
paper:
  compare: table2
  table2:
    C1: {CA: {ITSE: 47.4, ITAE: 256.7}, NFC: {ITSE: 10.4, ITAE: 113.6}, ANFFC: {ITSE: 1.2, ITAE: 18.3}}
    C2: {CA: {ITSE: 50.9, ITAE: 418.0}, NFC: {ITSE: 11.4, ITAE: 188.6}, ANFFC: {ITSE: 1.6, ITAE: 37.8}}
  table3:
    C1: {CA: {ITSE: 408.9, ITAE: 326.4}, NFC: {ITSE: 231.6, ITAE: 246.6}, ANFFC: {ITSE: 191.2, ITAE: 220.9}}
    C2: {CA: {ITSE: 50.1, ITAE: 182.3}, NFC: {ITSE: 4.5, ITAE: 73.7}, ANFFC: {ITSE: 3.4, ITAE: 73.4}}
