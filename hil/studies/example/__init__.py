"""The example study: copy this package to add a paper.

A leader e-puck drives straight at a constant wheel speed; a follower behind it keeps a gap by
a proportional law on the leader's position as the bus delivers it. Small on purpose: each file
shows one part of the contract a study fills in.

  config.py   the study's sections as typed models (what the experiment file may say)
  agents.py   the controllers' agents: pure step functions behind ``AgentLogic``
  scoring.py  metrics from the recorded tables, and the claims checked over every run
  plots.py    figures written into the result folder
  study.py    the ``Study`` the runner calls, wiring the four together

Register a copy in ``hil/studies/__init__.py`` (or through the ``hil.studies`` entry point from
your own package) and write its experiment file (``experiments/example_follow.yaml``).
"""

from hil.studies.example.study import ExampleFollow

__all__ = ["ExampleFollow"]
