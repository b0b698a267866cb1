# Paper P4 leader selection, the DOCUMENTED ALTERNATIVE break-points: the d_pern / d_parn sets
# chosen on a coarse grid of shapes (shoulders at 0.25-2.5) FOR the published picks (the
# earlier default of p4_leader_selection.yaml). 11/12 published picks against 10/12 with the
# sets read from the figures; the 3-input case-3 tie hinges on d_pern High rising between
# 1.25 and 1.5 (V3 sits at 1.39). Everything else as p4_leader_selection.yaml.
extends: p4_leader_selection.yaml
experiment: p4_leader_selection_tuned
description: >
  Fuzzy leader selection of paper P4 with break-points tuned for the published picks (the
  documented alternative to the figure-read sets).
fis:
  fis2:
    inputs:
      d_pern:
        sets:
          Low: [trap, 0, 0, 0, 1.5]
          Medium: [tri, 1.0, 1.5, 2.0]
          High: [trap, 1.5, 2.5, 4, 4]
  fis3:
    inputs:
      d_pern:
        sets:
          Low: [trap, 0, 0, 0.25, 1.5]
          High: [trap, 1.25, 1.5, 4, 4]
      d_parn:
        sets:
          Low: [tri, -1, 0, 1]
