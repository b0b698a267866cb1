"""Paper P1 (Lin et al. 2013): leader-follower e-puck formation under CA, NFC and ANFFC.

  config.py   the sections of experiments/p1_formation.yaml as typed models
  agents.py   the leader's and followers' agents around hil/control/formation_p1
  scoring.py  ITSE/ITAE and the other indices, and the paper's claims with negative controls
  conformance.py  eq. 21 written out from the file against the recorded commands
  sweep.py    the baselines' unstated gains swept, both geometries, the metric definitions
  plots.py    figures in the style of Figs. 5-6
  study.py    the ``Study`` wiring them
"""

from hil.studies.p1_formation.study import P1Formation

__all__ = ["P1Formation"]
