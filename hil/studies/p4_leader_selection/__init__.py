"""Paper P4 (thesis §3): fuzzy leader selection among three vehicles, 1-, 2- and 3-input FIS.

  config.py   the sections (vehicle, selection, cases, fis, paper) as typed models;
              experiments/p4_leader_selection.yaml shows them
  agents.py   every vehicle's voter: all LC_i from what the bus delivered, and its motion
  scoring.py  the vote at decide_at, and the published picks checked
  plots.py    one figure per FIS: trajectories, centroid line, LCs and the pick
  study.py    the ``Study`` wiring them
"""

from hil.studies.p4_leader_selection.study import P4LeaderSelection

__all__ = ["P4LeaderSelection"]
