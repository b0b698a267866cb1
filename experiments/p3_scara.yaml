# Paper P3 — Farrage, Sharkawy, Ali, Soliman, Mohamed, "Trajectory tracking of SCARA robot with an
# adaptive neuro-fuzzy control scheme", IJOER (seed 002, papers.md §P3).
# Waist (joint 1) and elbow (joint 2) of a SCARA track θ_d = 50° sin(0.056·2π t) for 30 s from an
# initial error of 10° on both joints, under PD, FLC (eq. 10) and ANFC (adaptive FLC + ANN
# feed-forward). Runs: paper-PD, paper-FLC, paper-ANFC.
#
# The arm is driven through the motion-card interface over CAN (CiA 402, cyclic synchronous
# torque, one SYNC per period): on the sim backend `scara+fake://` runs the same driver against
# simulated CiA 402 drives on a virtual CAN bus backed by the SCARA plant (sim_backends/scara.py),
# so every tick crosses real CANopen frames. In the lab, the lab file names e.g.
# `scara+canopen://socketcan/can0?nodes=1,2`.

experiment: p3_scara
study: p3_scara
description: >
  SCARA joint tracking (paper P3): PD vs FLC vs ANFC through a CiA 402 motion card; RMS and e_max
  per joint must decrease PD > FLC > ANFC (Figs. 21-22).
# Control period 5 ms (ours: the paper does not give its LabVIEW loop rate). It is well inside the
# 1-10 ms band of a PC motion-card loop, 20x faster than the closed loop's ~15 rad/s bandwidth,
# and keeps a lockstep run cheap: 6000 ticks per controller, each crossing Zenoh and one CAN
# SYNC cycle (≈ 0.15–0.3 ms of CAN work per tick on a 2-core machine, benchmarks/bench_scara.py).
period_s: 0.005
duration_s: 30
seed: 3
# The arm's own encoders (0x6064 position, 0x606C velocity from each drive's TPDOs), read by the
# runner through device.read(). Transport delay: one period (CiA 402 latches at SYNC).
pose_source: {kind: device}
sim: {device: "scara+fake://?nodes=1,2"}

# q(0) = [10°, −10°]: with θ_d(0) = 0 that is the paper's e(0) = [0.175, −0.175] rad.
robots:
  arm: {role: arm, model: scara, initial: {q1_rad: 0.174533, q2_rad: -0.174533}}

reference: {amplitude_deg: 50, frequency_hz: 0.056}

# Gains are ours (the paper gives none), one value per joint [joint 1, joint 2]. The plant is a
# direct-drive arm whose load is mostly friction (F_c 0.6 / 0.3 N·m, F_v 0.8 / 0.4 N·m·s/rad), so
# a PD tracks with a friction-sized error F/K_p; the FLC's small-signal gain 2·k·a1 = 60 / 30
# N·m/rad is three times the PD's K_p yet bounded by 2k (no saturation at the 10° start); the
# ANFC adds the identified feed-forward and grows k (eq. 15, lost in the paper, reconstructed:
# dk/dt = γ(|e| + λ|ė|), k ∈ [k_min, k_max], k(0) = the FLC's k).
controllers:
  PD:   {kind: pd, kp: [20, 10], kd: [2, 1]}
  FLC:  {kind: flc, k: [3, 1.5], a1: [10, 10], a2: [1, 1]}
  ANFC: {kind: anfc, k: [3, 1.5], a1: [10, 10], a2: [1, 1],
         gamma: [10, 5], lambda: [0.1, 0.1], k_min: [3, 1.5], k_max: [9, 4.5]}

# The ANN feed-forward (4-10-2, tanh hidden, linear out), trained off-line. p3_ff.npz was made by
# our own tool from a PD run of this file on the sim backend (p3_pd_only.yaml runs PD alone):
#   hil run experiments/p3_pd_only.yaml --backend sim --out /tmp/p3_pd
#   hil train-feedforward /tmp/p3_pd -o experiments/p3_ff.npz      (LM least squares, seed 0)
# In the lab, retrain it from a PD (or open-loop) run of the real arm the same way.
feedforward: {path: p3_ff.npz}

# One case, the paper's. Plant overrides (sim_backends.scara.ScaraParams field names) go here,
# e.g. {plant: {fc1_nm: 0.9}} for a stickier waist.
cases:
  paper: {}

# The paper publishes bar charts only (Figs. 21, 22): no numbers to print beside ours; the claim
# is the ordering, checked per metric. RMS over the whole run, e_max after the first 2 s.
paper:
  emax_after_s: 2.0
  figures: "Figs. 8-22"
  claim: "RMS and e_max decrease PD > FLC > ANFC on both joints; e_max drops sharply after PD"
