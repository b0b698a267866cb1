# Paper P4 — random time between follower data (thesis §4.2.3, Table 20): the nonlinear cases
# 1a and 3a with Δt ~ N(2 s, 0.5 s) truncated to positive values, drawn by the bus link
# (update_std_s; the thesis writes the standard deviation as √(1/2) or 1/2 — the extraction
# is ambiguous; we take 0.5 s). Final percent errors vs Table 21.
# Period 1 s: update instants fall on whole periods (the first period at or after each drawn
# instant), and the follower recomputes when a new leader sample arrives.
extends: p4_formation_nonlinear.yaml
experiment: p4_formation_random_dt
description: >
  Fuzzy formation controller, nonlinear leader motion, random Δt ~ N(2, 0.5) s between leader
  samples delivered by the bus; final DR/CR percent errors vs Table 21.
period_s: 1.0
bus: {links: {default: {update_s: 2.0, update_std_s: 0.5}}}
only_cases: [1a, 3a]
paper:
  1a: {F1: {dr_pct: 0.641, cr_pct: 1.080}, F2: {dr_pct: 0.223, cr_pct: 1.003}}
  3a: {F1: {dr_pct: 5.725, cr_pct: 1.076}, F2: {dr_pct: 5.256, cr_pct: 1.093}}
