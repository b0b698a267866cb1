# Paper P5 — Vizuete, Abad Torres, Leica, "Trajectory Tracking based on Containment Algorithm
# Applied to a Formation of Mobile Manipulators", ICINCO 2017 (seed 004, papers.md §P5).
# 4 virtual leaders on the corners of a square inscribed in a circle of radius 3 m ride on the
# reference; 8 mobile manipulators (Pioneer 3-DX + 3-DOF arm) contain themselves in the hull.
# Runs: circle-sigm (the paper's smooth law), circle-sgn (Cao et al.'s sign law, the
# chattering baseline) and circle-no_switch (the negative control: no switching term), from
# the same random starts.

experiment: p5_containment
study: p5_containment
description: >
  Containment-based formation tracking of 8 mobile manipulators inside the hull of 4 virtual
  leaders moving along x = 4 cos 0.08t, y = 4 sin 0.08t, z = 0.3 + 0.1 sin 0.15t; the sigm
  containment law (eq. 6) against sgn, pseudo-inverse kinematic control and dynamic
  compensation of the platform (eq. 15).
# The paper gives no sampling time: 0.1 s (a Pioneer's usual 10 Hz command rate). 12 agents
# cross Zenoh every tick, so the run is kept to 60 s (the followers settle in ~25 s; the
# reference turns 4.8 rad/ 0.76 of a lap).
period_s: 0.1
duration_s: 60
seed: 2017
pose_source: {kind: truth}
sim: {device: "manipulator+sim://"}

# Robots. Leaders are VIRTUAL (model: virtual): their plant is the reference plus the corner
# offset, evaluated exactly at the world's time; they have an agent (which commands nothing)
# and their state crosses the bus like everyone's. Followers (model: pioneer3dx_arm) start at
# RANDOM positions drawn from the seed (section `start`); any of x_m, y_m, theta_rad, q1_rad,
# q2_rad, q3_rad given under `initial` overrides the draw.
robots:
  L1: {role: leader, model: virtual, initial: {}}
  L2: {role: leader, model: virtual, initial: {}}
  L3: {role: leader, model: virtual, initial: {}}
  L4: {role: leader, model: virtual, initial: {}}
  F1: {role: follower, model: pioneer3dx_arm, initial: {}}
  F2: {role: follower, model: pioneer3dx_arm, initial: {}}
  F3: {role: follower, model: pioneer3dx_arm, initial: {}}
  F4: {role: follower, model: pioneer3dx_arm, initial: {}}
  F5: {role: follower, model: pioneer3dx_arm, initial: {}}
  F6: {role: follower, model: pioneer3dx_arm, initial: {}}
  F7: {role: follower, model: pioneer3dx_arm, initial: {}}
  F8: {role: follower, model: pioneer3dx_arm, initial: {}}

# The leaders' square: corners on a circle of radius_m, counter-clockwise from first_corner_deg
# (135° puts L1 at (−s, s), L2 (−s, −s), L3 (s, −s), L4 (s, s), s = 3/√2, as in Fig. 5).
hull:
  radius_m: 3.0
  first_corner_deg: 135
  corners: [L1, L2, L3, L4]

# Desired follower positions relative to the reference point (Table 1) [m].
formation:
  F1: {x_m: 0.0, y_m: 1.75}
  F2: {x_m: -1.5, y_m: 1.0}
  F3: {x_m: -1.0, y_m: -1.25}
  F4: {x_m: 1.0, y_m: -1.25}
  F5: {x_m: 1.5, y_m: 1.0}
  F6: {x_m: -0.5, y_m: 0.5}
  F7: {x_m: 0.5, y_m: 0.5}
  F8: {x_m: 0.0, y_m: -0.5}

# The edge set of Fig. 5 / the paper's Laplacian: 'LEADER -> FOLLOWER' directed (leaders only
# transmit), 'FOLLOWER - FOLLOWER' undirected (one weight both ways). The weights are COMPUTED
# from the desired positions: every follower row of L·[x_des, y_des] = 0 (16 equations) with the
# pinned weights fixed (least squares; an edge set with no exact positive solution, or a follower
# no leader reaches, is rejected at load time).
# RECONSTRUCTION: the paper pins one weight (L2 -> F3 = 1), but with this edge set the 16 × 16
# system that remains has rank 15: one degree of freedom is left, and the minimum-norm member
# of that family (L1->F1 = 0.308, F6-F7 = 0.323, ...) is not the paper's table. The paper's
# table lies on the family (within 0.004 per weight); pinning a second weight to its published
# value, L1 -> F1 = 0.57, reproduces all the others within rounding (test_containment_p5).
graph:
  edges: ["L1 -> F1", "L4 -> F1", "L1 -> F2", "L2 -> F3", "L3 -> F4", "L4 -> F5",
          "F1 - F8", "F2 - F3", "F2 - F6", "F3 - F4", "F3 - F6", "F3 - F8", "F4 - F5",
          "F4 - F7", "F4 - F8", "F5 - F7", "F6 - F7"]
  pins: {"L2 -> F3": 1.0, "L1 -> F1": 0.57}
  tolerance_m: 1.0e-6

# The reference (§5), expressions of t [s]; the leaders' velocity is its central difference.
reference:
  x_m: "4*cos(0.08*t)"
  y_m: "4*sin(0.08*t)"
  z_m: "0.3 + 0.1*sin(0.15*t)"

# Containment law (eq. 6, RECONSTRUCTED from the garbled text as Cao et al. 2010's algorithm
# for leaders with nonidentical velocities, per effector axis x, y, z):
#   u_i = −Σ a_ij[(r_i − r_j) + α(v_i − v_j)] − β f(Σ a_ij[γ(r_i − r_j) + (v_i − v_j)])
# f = sigm(x) = x/(|x| + ε) (the paper) or sgn (Cao et al.). The paper gives no α, β, γ, ε:
# ours (α = 1 s, β = 0.2 m/s² > the leaders' 0.026 m/s² acceleration, γ = 1 1/s, ε = 0.05).
# no_switch is the NEGATIVE CONTROL: the same law with the switching term removed (f = 0; β
# and ε unused). The switching term is what lets the followers keep up with accelerating
# leaders: without it the errors must leave the small ball (checked), and do (0.198 m).
controllers:
  sigm: {alpha_s: 1.0, beta_m_s2: 0.2, gamma_1_s: 1.0, eps: 0.05, switch: sigm}
  sgn:  {alpha_s: 1.0, beta_m_s2: 0.2, gamma_1_s: 1.0, eps: 0.05, switch: sgn}
  no_switch: {alpha_s: 1.0, beta_m_s2: 0.2, gamma_1_s: 1.0, eps: 0.05, switch: none}

# Arm geometry (§5) [m]: a (platform centre to arm base), l1 (base height), l2, l3.
arm: {a_m: 0.2, l1_m: 0.383, l2_m: 0.233, l3_m: 0.203}

# Kinematic controller (our choices; the paper says only "pseudo-inverse"):
#   [u_c, ω_c, q̇1, q̇2, q̇3] = J# v_ref + (I − J#J) ν,  J# = W⁻¹Jᵀ(JW⁻¹Jᵀ + λ I)⁻¹,
#   ν = posture_gain (posture − q) on the arm joints (keeps the arm off its stretched
#   singularity). velocity_reference: integrate → v_ref += u_i dt (the double integrator of
#   eq. 5 is the effector's commanded velocity); measured → v_ref = v_i + u_i dt.
kinematics:
  weights: [1.0, 1.0, 1.0, 1.0, 1.0]     # (u, ω, q̇1, q̇2, q̇3)
  posture_rad: [0.0, 0.3, -1.2]
  posture_gain_1_s: 1.0
  damping: 1.0e-4
  velocity_reference: integrate

# Platform dynamics and eq. 15 (dynamic compensation with sigm saturation):
#   [u_ref, ω_ref] = H(v̇_c + K sigm(v_c − v)) + C(v) v,  H = diag(θ1, θ2),
#   C = [[θ4, −θ3 ω], [θ5 ω, θ6]]. θ: the paper cites De la Cruz 2006 without values; we use
# the identified Pioneer 3-DX values of Martins et al. 2008 (same model), both in the plant and
# the controller (exact compensation). Gains: k = 2, ε = 0.5 (slope k/ε = 4 1/s; with ε = 0.1
# the loop rings at the 10 Hz period). Limits: Pioneer 3-DX datasheet (§5); the arm's joint
# rates are clamped at 2 rad/s (our choice; the paper neglects the arm's dynamics).
dynamics:
  theta: [0.2604, 0.2509, -0.000499, 0.9965, 0.00263, 1.0768]
  k_u: 2.0
  k_w: 2.0
  eps: 0.5
  max_u_m_s: 1.2
  max_w_rad_s: 5.24
  max_joint_rate_rad_s: 2.0

# Random follower starts (the paper: "random positions"): platform uniform in a square of
# half-width half_width_m around centre_m (the reference's start), at least min_separation_m
# apart, heading uniform in [−π, π), arm at posture_rad.
start:
  centre_m: [4.0, 0.0]
  half_width_m: 3.0
  min_separation_m: 0.8
  posture_rad: [0.0, 0.3, -1.2]

# Metrics: desired effector r_f* = −L_ff⁻¹ L_fl r_l (the containment goal; equals reference +
# Table 1 offset). "last part" = the last last_fraction of the run. Reach time: after it every
# follower stays within reach_tol_m. Chattering: total variation of the applied u and ω per
# follower per second over the last part. Checks (each its own): reach ≤ reach_time_s; inside
# the hull (point-in-convex-hull of every effector against the leaders' square at every tick of
# the last part: not implied by the error check, tests/test_study_p5); max error < error_tol_m;
# centroid error < centroid_tol_m; TV(sigm) < smooth_ratio × TV(sgn); the controller's REQUESTS
# before any clamp (J# v_ref and eq. 15; agents.py records them) |u| ≤ 1.2 m/s, |ω| ≤ 5.24 rad/s
# over the last part. CHOICE: over the whole run the requests are NOT within the limits (from
# the random starts up to 4.2 m/s and 5.9 rad/s, beyond a limit for ~7 s: our clamps and the
# device's did the work); the check's detail prints both.
# THE CENTROID BIAS (1.69 cm, outward of the leaders' turn) is the sigm law's own: the leaders
# accelerate (4 · 0.08² = 0.0256 m/s² centripetal), and a smooth switching term can only
# produce that acceleration with a nonzero argument, so a steady error remains ("a ball whose
# size shrinks with ε"). The same law on ideal double integrators (no arm, no platform, no
# dynamics) gives the same 1.69 cm (test_containment_p5); the arm's offset a in the controller
# changes nothing (1.67 cm with a = 0). The other choices: ε = 0.02 → 0.95 cm (robots; 0.85 cm
# ideal), ε = 0.01 → 1.16 cm (the 10 Hz sampling then dominates), sgn → 4.85 cm (chattering at
# 10 Hz), no switching term → 9.9 cm. centroid_tol_m = 1.8 cm is the law's ball + 1 mm: it fails
# for β = 0.15 (2.14 cm), α = 0.5 (2.08 cm) or ε = 0.06 (1.93 cm).
metrics:
  last_fraction: 0.5
  error_tol_m: 0.05
  centroid_tol_m: 0.018
  reach_tol_m: 0.1
  reach_time_s: 40
  smooth_ratio: 0.5

plots:
  snapshots_s: [0, 10, 20, 40, 59.9]
