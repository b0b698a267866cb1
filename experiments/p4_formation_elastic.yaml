# Paper P4 — the elasticity feature (thesis §4.2.4, Tables 22-25): cases 1a and 2a of the linear
# leader motion under the `elastic` controller: Table 23's DR rules 11/18/25 (one set lower:
# at e_DR ≈ 0 the follower is slower than the leader) and error sets whose NZ ends at
# elastic_nz_fraction·S where NS/PS start (no overlap; Figs. 74-75 suggest
# 95 <= |DR_des| <= 105 and 47.5 <= |CR_des| <= 52.5, i.e. half of S).
# Final percent errors vs Table 25 (the thesis divides by the largest desired value the
# elastic sets allow, 105 m and 52.5 m; we divide by |DR_des|, |CR_des|).
# KNOWN RESULT: with our vehicle reconstruction the elastic DR oscillation is about -3 … +28 m
# (the thesis' final errors are up to 8.7 %), so the < 10 % check can fail at the final
# instant depending on the phase of the oscillation.
extends: p4_formation_linear.yaml
experiment: p4_formation_elastic
description: >
  Fuzzy formation controller with the elasticity feature (no-overlap NZ sets, DR rules
  11/18/25 one set lower), cases 1a/2a of Table 24; final percent errors vs Table 25.
controllers:
  elastic: {elastic: true}
cases:
  1a: {controllers: [elastic]}
  2a: {controllers: [elastic]}
only_cases: [1a, 2a]
checks:
  invariant_pairs: []
paper:
  1a: {F1: {dr_pct: 3.091, cr_pct: 0.564}, F2: {dr_pct: 6.090, cr_pct: 2.656}}
  2a: {F1: {dr_pct: 5.632, cr_pct: 0.446}, F2: {dr_pct: 0.024, cr_pct: 8.658}}
