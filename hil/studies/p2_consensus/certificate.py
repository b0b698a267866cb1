"""P2's delay-stability certificate per case (hil/control/delay_certificate.py): the group's
linear closed loop without repulsion (hil/control/consensus_p2.network_matrices), sampled at
the experiment's period with the neighbours d = τ/T periods late, for the model as printed
(``certificate.printed_B``, ``printed_coupling``) and as reconstructed (the file's B and
``controllers.delayed_consensus.coupling``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.control.consensus_p2 import AgentGains, CouplingForm, network_matrices
from hil.control.delay_certificate import (
    lk_lmi_feasible,
    max_stable_delay,
    sampled_matrices,
    spectral_radius,
)
from hil.studies.p2_consensus.config import CaseData, Certificate


@dataclass(frozen=True)
class ModelCertificate:
    """One model of one case: radius at τ, largest stable τ (inf: up to the scan's end), LMI."""

    radius: float
    max_tau_s: float
    lmi_feasible: bool

    @property
    def stable(self) -> bool:
        return self.radius < 1.0

    def text(self, scan_s: float) -> str:
        tau = (f"stable for every τ ≤ {scan_s:g} s scanned" if math.isinf(self.max_tau_s) else
               "unstable already at τ = 0" if self.max_tau_s < 0 else
               f"stable for τ ≤ {self.max_tau_s:.1f} s")
        return (f"radius {self.radius:.4f}, {tau}, LK-LMI "
                f"{'feasible' if self.lmi_feasible else 'infeasible'}")


def certify(case: CaseData, B: np.ndarray | None, form: CouplingForm, period_s: float,
            tau_s: float, scan_s: float) -> ModelCertificate:
    """The certificate of ``case`` with every robot's B replaced by ``B`` (None: the case's)."""
    gains = {r: case.gains(r) for r in case.neighbours}
    if B is not None:
        gains = {r: AgentGains(g.K_ii, np.asarray(B, dtype=float), g.neighbours)
                 for r, g in gains.items()}
    A0, A1, Ap = network_matrices(case.A_ii, gains, form)
    D0, D1 = sampled_matrices(A0, A1, Ap, period_s)
    d = int(round(tau_s / period_s))
    return ModelCertificate(spectral_radius(D0, D1, d), max_stable_delay(D0, D1, period_s, scan_s),
                            lk_lmi_feasible(A0, A1, tau_s))


def case_certificates(case: CaseData, cfg: Certificate, form: CouplingForm, period_s: float,
                      tau_s: float) -> dict[str, ModelCertificate]:
    """{"printed": …, "reconstructed": …} of one case."""
    printed_B = None if cfg.printed_B is None else np.asarray(cfg.printed_B, dtype=float)
    return {"printed": certify(case, printed_B, cfg.printed_coupling, period_s, tau_s,
                               cfg.max_delay_s),
            "reconstructed": certify(case, None, form, period_s, tau_s, cfg.max_delay_s)}
