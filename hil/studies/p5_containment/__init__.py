"""Paper P5 (Vizuete et al. 2017): containment-based formation tracking of mobile manipulators.

experiments/p5_containment.yaml has every key and the reconstructions. 4 virtual leaders at
the corners of a square inscribed in a circle ride on the reference; 8 followers (Pioneer
3-DX + 3-DOF arm) run the containment law (eq. 6) on their effectors, the pseudo-inverse
kinematic controller and the platform's dynamic compensation (eq. 15).

Virtual leaders: robots of the file with ``model: virtual`` whose plant
(``sim_backends.mobile_manipulator.VirtualLeader``) is its reference point plus the corner
offset, evaluated exactly at the world's time; their device (``manipulator+sim://`` on that
plant) ignores commands. They are agents too: their agent subscribes to nothing but its own
state and publishes no actuation. Their states cross the bus like everyone's, so a follower
reads leaders and neighbours only through the bus (``state_inputs`` = itself + graph
neighbours). The reference velocity of a leader is the central difference of the reference
expressions (step 1e-4 s).

  config.py   the sections (hull, formation, graph, reference, controllers, arm, kinematics,
              dynamics, start, metrics, plots) and the robots, as typed models
  agents.py   the virtual leader's and the follower's agents
  scoring.py  errors against the containment goal, reach, chattering; the paper's claims
  plots.py    Figs. 6-13 in the paper's style
  study.py    the ``Study`` wiring them
"""

from hil.studies.p5_containment.study import P5Containment

__all__ = ["P5Containment"]
