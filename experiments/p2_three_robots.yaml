# Paper P2 — Sheng & Pan, "Distributed control for consensus of networked multi-agent robotic
# systems with time delays", Int. J. Information and Systems Sciences 5(2) (seed 001,
# papers.md §P2). Three robots, closed chain (Fig. 4a, §4.1.1) and open chain (Fig. 4b, §4.1.2).
# Runs: every case × controller (delayed_consensus, uncoupled), nominal and biased (<case>+bias).
#
# The delay τ = 1 s is delivered by the BUS (`bus.links.default.delay_s`): an agent receives each
# neighbour's state 1 s after it was published; before the first delayed sample is due it holds
# the neighbour's first sample (constant initial history). Controllers never delay anything
# themselves; they record the tick and age of every neighbour sample they used.

experiment: p2_three_robots
study: p2_consensus
description: >
  Consensus of three networked linear agents with a 1 s communication delay, closed and open
  chain, reconstructed eq. 2 with collision avoidance (L = 0.1); time to consensus, minimum
  pairwise distance, common-velocity spread.
period_s: 0.1          # our choice: τ = 1 s is 10 periods (τ must be a whole number of periods)
duration_s: 40         # errors fall below 1 mm within ~20 s in both cases
seed: 2009
pose_source: {kind: truth}
sim: {device: "linear+sim://"}

# Start positions [m] (the paper's [x0, y0]); the model's second state starts at 0.
robots:
  R1: {role: agent, model: linear, initial: {x_m: 0.2, y_m: 0.2}}
  R2: {role: agent, model: linear, initial: {x_m: 0.0, y_m: 0.6}}
  R3: {role: agent, model: linear, initial: {x_m: 0.2, y_m: 0.0}}

bus:
  links:
    default: {delay_s: 1.0}     # τ = 1 s on every link

# Reference lines y = slope·x + intercept_m. The paper gives the lines, not how their points
# move: each robot's reference point starts at the point of its line above/below its start
# (start: own_x, so the initial error is along y only; R1 and R3 start on their lines) and all
# move along +x of the lines at speed_m_s (common velocity; the error dynamics do not depend on
# it). start: common_x puts every reference point at x = x0_m instead.
references:
  speed_m_s: 0.05
  start: own_x
  lines:
    R1: {slope: 1.0, intercept_m: 0.0}    # y = x
    R2: {slope: 1.0, intercept_m: 0.2}    # y = x + 0.2
    R3: {slope: 1.0, intercept_m: -0.2}   # y = x − 0.2

# eq. 1/2 data shared by the cases (a case may override any key). Per axis, the same for x, y.
# A_ii / B / K_ii: one value for every robot, or {ROBOT: value, default: value};
# A_ij / K_ij: one value for every link, or {"Ri<-Rj": value, default: value} (what Ri applies
# to Rj's delayed state: the paper's A_ij, K_ij).
#
# DEVIATION — B = [1, 0]ᵀ for the 3-robot group (the paper prints B = [0, 1]ᵀ). With B = [0, 1]ᵀ
# the published gains cannot stabilise the published A_ii: A_ii + B K_ii = [[0.2, 0.1],
# [−0.2244, −1.5224]] has det −0.282 (eigenvalues +0.19, −1.51), so even an isolated robot
# diverges, and so does the synchronous mode of either coupling reading (we simulated
# absolute and relative readings, with and without τ: all diverge; test
# test_published_b_diverges). With B = [1, 0]ᵀ (control on the offset rate: a
# velocity-commanded robot) A_ii + B K_ii (eigenvalues −0.21 ± 0.32i) and the open chain's
# A_ii + B K_22 are Hurwitz and both cases converge under τ = 1 s. `B: [0.0, 1.0]` restores the
# print.
model:
  A_ii: [[0.2, 0.1], [0.1, -0.3]]
  A_ij: [[0.1, 0.0], [0.1, -0.1]]
  B: [1.0, 0.0]
  K_ii: [-0.3244, -1.2224]
  K_ij: [-0.7463, -0.3176]

# Cases: `links` are the communication pairs (both directions; every other A_ij, K_ij is 0).
cases:
  closed_chain:
    description: all-to-all (Fig. 4a)
    links: ["R1-R2", "R1-R3", "R2-R3"]
  open_chain:
    description: R2 and R3 talk only to R1 (Fig. 4b); A_23 = A_32 = 0, K_23 = K_32 = 0
    links: ["R1-R2", "R1-R3"]
    K_ii: {R2: [-3.5431, -4.4995], R3: [-3.5431, -4.4995]}
    K_ij: {"R2<-R1": [-0.0094, -0.1083], "R3<-R1": [-0.0094, -0.1083]}

# The reconstructed eq. 2 (hil/control/consensus_p2.py):
#   u_i = K_ii x_i + Σ_j K_ij (x_i(t) − x_j(t − τ)) + u_ca,i,   w_i = Σ_j A_ij (x_i(t) − x_j(t − τ))
# coupling: relative → the neighbour terms act on the relative state exchanged over the network
#   (the proof's x̄_ij; the introduction's "relative position term"); absolute → the literal
#   x_j(t − τ) of eq. 1 / Theorem 1's closed loop, which with the published gains diverges for
#   both 3-robot cases and the 4-robot ring (any B). x_i(t) is sampled each period (ZOH).
# collision_avoidance (per agent, from its neighbours only — what the network tells it):
#   u_ca,i = L Σ_j (1/d_ij − 1/influence_m)(p_i − p_j)/d_ij for d_ij < influence_m (L = 0.1
#   from the paper; the rest is our choice). influence_m must stay below the final spacing
#   (0.2 m here) or the formation cannot settle. safety_distance_m is the claim checked: the
#   minimum distance between any two robots over the run stays above it (0.1 m > an e-puck's
#   7.5 cm diameter, so "no collision" follows).
#   position_estimate: extrapolated → p_j = p_j(t − τ) + age·v_j(t − τ) from the delivered
#   position and velocity; delayed → the delivered p_j(t − τ) as is (a neighbour moving 0.5 m/s
#   is then seen 0.5 m behind, and the repulsion pushes a robot into the real neighbour).
#   Measured minimum distances of delayed_consensus (closed/open; 4 robots full/ring/open):
#   extrapolated 0.180/0.179 m, 0.169/0.170/0.196 m; delayed 0.179/0.170 m, 0.169/0.170/0.132 m
#   (d_s = 0.1 m: both pass; extrapolation misjudges a neighbour that turned within τ).
#   fresh_samples_only: true → a neighbour enters the repulsion only in a period that brought a
#   new sample of it. Before the first delayed sample is due the bus holds the neighbour's first
#   sample (constant initial history): that is where it STARTED. With false, in the 4-robot
#   ring R1 runs through R2's stale start position in the first second, is kicked sideways
#   and passes R3 at 0.058 m (open chain 0.082 m; the same with influence 0.12-0.18 m and
#   either estimate) — closer than without any repulsion (0.170 / 0.196 m). Measured, not tuned:
#   see the report.
# Controllers: delayed_consensus; no_collision_avoidance (an ablation: the same without u_ca);
# uncoupled (the negative control: K_ij = A_ij = 0 on every link, u_ca kept).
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

# The delay certificate (per case, printed and reconstructed model): radius of the sampled
# delay system at τ, the largest stable τ (scan to max_delay_s), the Jensen LK-LMI.
certificate:
  printed_B: [0.0, 1.0]       # the paper's B (this file uses [1, 0])
  printed_coupling: absolute   # eq. 1 / Theorem 1 read literally
  max_delay_s: 3.0

# Consensus: max_i,axis |x_i1| (the offsets from the references) below threshold_m for good;
# time_to_consensus_s is the first time after which it stays below. Velocity spread: the largest
# pairwise difference of the robots' table velocities, averaged over the last window_s.
metrics:
  threshold_m: 0.01
  window_s: 2.0
  tau_s: 1.0              # the paper's τ: the bus must deliver it
  agreement_ratio: 0.9    # our choice (see the report: the measured ratios are in the checks)
  delay_effect_min: 0.01

plots:
  snapshots_s: [0, 4, 8, 12, 16, 20]    # Fig. 6 shows the group every 4 s
