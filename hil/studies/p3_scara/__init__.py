"""Paper P3: SCARA joint tracking under PD, FLC (eq. 10) and ANFC (adaptive FLC + ANN
feed-forward).

  config.py   sections: ``reference`` (θ_d = A sin(2π f t) on both joints); ``controllers``
              (name → kind pd | flc | anfc and gains; ``enabled: false`` leaves one out);
              ``feedforward`` (the trained 4-10-2 network); ``cases`` (name → plant
              overrides); ``paper`` (``emax_after_s``; figures only, no published numbers)
  agents.py   the arm's agent around the pure laws of ``hil/control/scara.py``
  scoring.py  RMS_joint{1,2}_rad over the run, emax_joint{1,2}_rad after ``emax_after_s``;
              checks: PD > FLC > ANFC on each
  plots.py    the paper's figures (tracking, errors, torques, gain, bars)
  study.py    the ``Study`` wiring them
"""

from hil.studies.p3_scara.study import P3Scara

__all__ = ["P3Scara"]
