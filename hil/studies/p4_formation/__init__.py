"""Paper P4 (thesis §4): fuzzy leader-follower formation of turn-rate-limited vehicles.

  config.py   the sections (vehicle, formation, tunings, controllers, cases, only_cases,
              checks, paper) as typed models; experiments/p4_formation_linear.yaml shows them
  agents.py   the leader on its case's path, the followers under the DR/CR/Velocity FIS
  scoring.py  final DR/CR percent errors (eqs. 15-16) and the paper's claims
  plots.py    paths per run and the followers' DR/CR over time (Figs. 55-58)
  study.py    the ``Study`` wiring them
"""

from hil.studies.p4_formation.study import P4Formation

__all__ = ["P4Formation"]
