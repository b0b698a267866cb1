"""Paper P2 (Sheng & Pan 2009): consensus of networked linear agents under a 1 s network delay.

Reads the sections ``references, model, cases, controllers, metrics, plots`` of an experiment
file (experiments/p2_three_robots.yaml explains every key and the reconstruction), builds one
linear agent per robot (sim_backends/linear_agent.py) riding on its reference line, one
controller agent per robot, the consensus metrics, the paper's claims as checks and figures in
the style of its Figs. 6-14.

  config.py   the sections as typed models, and the cases resolved over ``model``
  agents.py   the consensus agent around eq. 2 (hil/control/consensus_p2.py)
  scoring.py  the consensus metrics and the paper's claims
  plots.py    group movement, errors and pairwise distances per run
  study.py    the ``Study`` wiring them

The delay is the bus's: each agent subscribes to its own state and its graph neighbours'
(``state_inputs``); the runner's per-link schedules hand it the neighbours' samples τ late
(``bus.links``). τ must be a whole number of periods; ``bus`` is a generic section, so that
check runs in ``configure`` and its error names the field but no line.
"""

from hil.studies.p2_consensus.study import P2Consensus

__all__ = ["P2Consensus"]
