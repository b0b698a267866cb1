# Paper P2 — Sheng & Pan 2009 (seed 001, papers.md §P2), four robots (§4.2, Fig. 5): full closed
# chain (5c), closed chain without the diagonals (5b), open chain (5a).
# Keys and the reconstruction are explained in p2_three_robots.yaml; this file lists only data.
# Here B = [0, 1]ᵀ as printed: A_ii = [[0, 1], [0, 0]] is a double integrator (x2 = the offset
# rate [m/s], u an acceleration [m/s²]) and every case converges with the published gains.

experiment: p2_four_robots
study: p2_consensus
description: >
  Consensus of four networked double-integrator agents with a 1 s communication delay: full
  closed chain, closed chain without diagonals, open chain; reconstructed eq. 2 with collision
  avoidance (L = 0.1).
period_s: 0.1          # τ = 1 s = 10 periods
duration_s: 60         # errors start at ~4.8 m; below 1 cm after ~20-27 s
seed: 2009
pose_source: {kind: truth}
sim: {device: "linear+sim://"}

robots:
  R1: {role: agent, model: linear, initial: {x_m: 0.2, y_m: 0.2}}
  R2: {role: agent, model: linear, initial: {x_m: 0.2, y_m: 0.4}}
  R3: {role: agent, model: linear, initial: {x_m: 0.4, y_m: 0.2}}
  R4: {role: agent, model: linear, initial: {x_m: 0.6, y_m: 0.0}}

bus:
  links:
    default: {delay_s: 1.0}

references:
  speed_m_s: 0.05
  start: own_x
  lines:
    R1: {slope: 1.0, intercept_m: 4.0}    # y = x + 4
    R2: {slope: 1.0, intercept_m: 5.0}    # y = x + 5
    R3: {slope: 1.0, intercept_m: 3.0}    # y = x + 3
    R4: {slope: 1.0, intercept_m: 2.5}    # y = x + 2.5

model:
  A_ii: [[0.0, 1.0], [0.0, 0.0]]
  A_ij: [[0.1, 0.0], [0.1, -0.1]]
  B: [0.0, 1.0]

cases:
  full_closed_chain:
    description: every pair talks (Fig. 5c)
    links: ["R1-R2", "R1-R3", "R1-R4", "R2-R3", "R2-R4", "R3-R4"]
    K_ii: [-0.4235, -1.2535]
    K_ij: [-0.5483, -0.2136]
  closed_chain:
    description: ring R1-R2-R3-R4-R1 without the diagonals R1-R3, R2-R4 (Fig. 5b)
    links: ["R1-R2", "R2-R3", "R3-R4", "R1-R4"]
    K_ii: [-0.3164, -1.3412]
    K_ij: [-0.4213, -0.2135]
  open_chain:
    description: chain R1-R2-R3-R4 (Fig. 5a; also A_14 = A_41 = 0)
    links: ["R1-R2", "R2-R3", "R3-R4"]
    K_ii: {R1: [-0.3254, -1.4235], R4: [-0.3254, -1.4235],
           R2: [-1.3176, -0.5176], R3: [-1.3176, -0.5176]}
    K_ij: {"R1<-R2": [-0.2908, -0.3504], "R2<-R1": [-0.2908, -0.3504],
           "R3<-R4": [-0.2908, -0.3504], "R4<-R3": [-0.2908, -0.3504],
           "R2<-R3": [-0.2408, -0.2004], "R3<-R2": [-0.2408, -0.2004]}

controllers:
  delayed_consensus:
    coupling: relative
    collision_avoidance: {enabled: true, L: 0.1, influence_m: 0.15, safety_distance_m: 0.1,
                          position_estimate: extrapolated, fresh_samples_only: true}
  uncoupled:            # the negative control: K_ij = A_ij = 0, each robot on its own line
    coupling: relative
    collision_avoidance: {enabled: true, L: 0.1, influence_m: 0.15, safety_distance_m: 0.1,
                          position_estimate: extrapolated, fresh_samples_only: true}

# The agreement test: every case also runs as <case>+bias, a constant bias b_i added to each
# robot's input along B on (x, y) [u units] (a per-robot actuator offset; simulated plant).
# Isolated robots then settle apart, at −(A_ii + B K_ii)⁻¹ B b_i; the check is that the
# coupling brings the error states together (final disagreement ≤ metrics.agreement_ratio
# of the isolated robots'), and the uncoupled control must fail it.
disturbance:
  bias:
    R1: [0.02, -0.01]
    R2: [-0.02, 0.01]
    R3: [0.01, 0.02]
    R4: [-0.01, -0.02]

# The delay certificate (per case, printed and reconstructed model): radius of the sampled
# delay system at τ, the largest stable τ (scan to max_delay_s), the Jensen LK-LMI.
certificate:
  printed_coupling: absolute   # eq. 1 / Theorem 1 read literally
  max_delay_s: 3.0

metrics:
  threshold_m: 0.01
  window_s: 2.0
  tau_s: 1.0              # the paper's τ: the bus must deliver it
  agreement_ratio: 0.9    # our choice (see the report: the measured ratios are in the checks)
  delay_effect_min: 0.01

plots:
  snapshots_s: [0, 5, 10, 15, 20, 30]   # Fig. 13 shows the first 15 s
