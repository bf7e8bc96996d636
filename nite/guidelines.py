"""Section 4's design guidelines, applied to any loop, with their predicted effect.

1. Integral action in C: C0 = inf, so the NITE term of Eq. (10) vanishes.
   :func:`with_integral_action` returns C(s) (1 + z/s), the paper's (4s+1)/s for C = 4,
   z = 0.25.
2. A Q-filter that makes W = Q/Pn strictly proper: W_inf = 0 and kappa falls from
   (C_inf + W_inf) sigma to C_inf sigma. :func:`with_strictly_proper_w` multiplies Q by one
   more pole at its own fastest time constant, the paper's 1/(0.1s+1)^3 for 1/(0.1s+1)^2.

:func:`assess` predicts the steady-state error of the loop as it is and under each
guideline, and says plainly whether the loop suffers NITE.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import control
import numpy as np

from .errors import AssumptionError
from .gains import relative_degree
from .loop import DOBLoop
from .theory import SteadyState, theorem1

__all__ = ["with_integral_action", "with_strictly_proper_w", "assess", "Assessment"]

# |NITE| below this fraction of max(|r|, 1) counts as "no NITE" in the plain verdict.
NITE_THRESHOLD = 0.01


def with_integral_action(loop: DOBLoop, zero: float = 0.25) -> DOBLoop:
    """Guideline 1: C(s) -> C(s) (s + zero) / s (integral action; C0 becomes infinite)."""
    C = loop.C * control.tf([1.0, zero], [1.0, 0.0])
    return DOBLoop(loop.P, loop.Pn, C, loop.Q, loop.alpha, loop.beta,
                   name=f"{loop.name}, C (s + {zero:g})/s")


def with_strictly_proper_w(loop: DOBLoop) -> DOBLoop:
    """Guideline 2: add poles to Q, at its fastest pole, until W = Q/Pn is strictly proper."""
    Q = loop.Q
    poles = np.asarray(control.poles(Q))
    tau = 1.0 / np.max(np.abs(poles)) if poles.size else 0.01
    while relative_degree(Q) <= relative_degree(loop.Pn):
        Q = Q * control.tf([1.0], [tau, 1.0])
    return DOBLoop(loop.P, loop.Pn, loop.C, Q, loop.alpha, loop.beta,
                   name=f"{loop.name}, W strictly proper")


@dataclass(frozen=True)
class Assessment:
    """Predicted steady-state errors (Theorem 1) of a loop and of its two guidelines."""

    e_ss: float
    nite: float
    kappa: float
    suffers_nite: bool
    verdict: str
    integral_applies: bool       # C has no integrator yet
    integral_e_ss: float         # with C (1 + z/s): the NITE term vanishes
    proper_w_applies: bool       # W is not yet strictly proper
    proper_w_kappa: float        # C_inf sigma
    proper_w_e_ss: float         # with the strictly proper W
    lmi: dict | None = None
    integral_note: str = ""      # why guideline 1 has no prediction, if it has none
    proper_w_note: str = ""
    steady: SteadyState | None = None   # Theorem 1's full result for the loop as given

    def as_dict(self):
        return asdict(self)


def assess(loop: DOBLoop, r=1.0, d=0.0, sigma=0.0, noise="gaussian", lmi: bool = False,
           zero: float = 0.25) -> Assessment:
    """Does ``loop`` suffer NITE at (r, d, sigma)? And what would each guideline do?"""
    base = theorem1(loop, r, d, sigma, noise)
    nite = float(base.nite)
    scale = max(abs(r), 1.0)
    suffers = abs(nite) > NITE_THRESHOLD * scale
    def predict(variant):
        try:
            return float(theorem1(variant, r, d, sigma, noise).e_ss), ""
        except AssumptionError as exc:   # e.g. integral action needs more than the limits
            return float("nan"), f"no prediction: {str(exc).split(';')[0]}"

    integral_applies = not np.isinf(loop.C0)
    integral_e, integral_note = predict(with_integral_action(loop, zero)) \
        if integral_applies else (float(base.e_ss), "")
    proper_applies = loop.W_inf != 0.0
    proper_e, proper_note = predict(with_strictly_proper_w(loop)) if proper_applies \
        else (float(base.e_ss), "")
    if suffers:
        share = 100 * abs(nite) / scale
        verdict = (f"yes: a noise-induced tracking error of {nite:.4g} ({share:.1f}% of "
                   f"max(|r|, 1)) at sigma_n = {sigma:g}, d = {d:g}")
    else:
        verdict = (f"no: the noise-induced term is {nite:.2g}, below {NITE_THRESHOLD:.0%} of "
                   f"max(|r|, 1)")
    lmi_out = None
    if lmi:
        from .stability import assumption1

        res = assumption1(loop)
        lmi_out = {"verdict": res.verdict, "feasible": res.feasible, "margin": res.margin,
                   "fdi_max": res.fdi_max, "reason": res.reason}
    return Assessment(
        e_ss=float(base.e_ss), nite=nite, kappa=float(base.kappa), suffers_nite=suffers,
        verdict=verdict, integral_applies=integral_applies, integral_e_ss=integral_e,
        proper_w_applies=proper_applies, proper_w_kappa=float(loop.C_inf * sigma),
        proper_w_e_ss=proper_e, lmi=lmi_out, integral_note=integral_note,
        proper_w_note=proper_note, steady=base)
