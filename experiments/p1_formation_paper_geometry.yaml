# Paper P1 on the paper's own simulation geometry (model p1_paper: r 0.029 m, l_w 0.034 m,
# l_h 0.04 m, no wheel limit), beside the e-puck model of p1_formation.yaml: the same cases,
# controllers, negative controls and checks. No wire: an e-puck's firmware would clamp the
# wheels to ±1000 steps/s, which the paper's simulation does not have, so the robots are
# simulated straight on their plants (diffdrive+sim). Issue 12 asked for this case beside the
# e-puck one; its checks are reported as they come out (see README).
extends: p1_formation.yaml
experiment: p1_formation_paper_geometry
description: >
  P1 on the paper's simulation geometry (no wheel limit), beside the e-puck model.
sim: {device: "diffdrive+sim://"}
robots:
  F1: {model: p1_paper}
  F2: {model: p1_paper}
  F3: {model: p1_paper}
  L: {model: p1_paper}
