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

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from .errors import AssumptionError, NiteError
from .expr import Rational
from .loop import DOBLoop
from .theory import SteadyState, theorem1
from .validate import flag, number

__all__ = ["with_integral_action", "with_strictly_proper_w", "assess", "Assessment",
           "GuidelineResult"]

# |NITE| below this fraction of max(|r|, 1) counts as "no NITE" in the plain verdict.
NITE_THRESHOLD = 0.01
# a guideline must lower |e_ss| by more than this (absolute) to be recommended
_BETTER = 1e-9


def with_integral_action(loop: DOBLoop, zero: float = 0.25) -> DOBLoop:
    """Guideline 1: C(s) -> C(s) (s + zero) / s (integral action; C0 becomes infinite).

    Parameters
    ----------
    loop : DOBLoop
        The loop.
    zero : float
        The zero of the integral action (> 0); 0.25 turns C = 4 into the paper's (4s+1)/s.

    Returns
    -------
    DOBLoop
        The loop with the new C.
    """
    zero = number("zero", zero, positive=True)
    b = loop.blocks
    C = b["C"] * Rational([1.0, zero], [1.0, 0.0])
    return DOBLoop(b["P"], b["Pn"], C, b["Q"], loop.alpha, loop.beta,
                   name=f"{loop.name}, C (s + {zero:g})/s")


def with_strictly_proper_w(loop: DOBLoop) -> DOBLoop:
    """Guideline 2: add poles to Q, at its fastest pole, until W = Q/Pn is strictly proper.

    Parameters
    ----------
    loop : DOBLoop
        The loop.

    Returns
    -------
    DOBLoop
        The loop with the new Q (the same loop's blocks if W is already strictly proper).
    """
    b = loop.blocks
    Q = b["Q"]
    poles = Q.poles()
    tau = 1.0 / np.max(np.abs(poles)) if poles.size and np.max(np.abs(poles)) > 0 else 0.01
    while Q.relative_degree <= b["Pn"].relative_degree:
        Q = Q * Rational([1.0], [tau, 1.0])
    return DOBLoop(b["P"], b["Pn"], b["C"], Q, loop.alpha, loop.beta,
                   name=f"{loop.name}, W strictly proper")


@dataclass(frozen=True)
class GuidelineResult:
    """One guideline applied to the loop: what changed, what Theorem 1 predicts, and
    whether the changed loop is one we can recommend."""

    name: str                 # "integral_action" or "strictly_proper_w"
    applies: bool             # False when the loop already follows it
    changed: str              # "C" or "Q"
    modified: str             # the modified C or Q, as text in s
    e_ss: float               # Theorem 1 on the modified loop (NaN: no prediction)
    kappa: float
    locally_stable: bool | None    # of the modified loop's equilibrium (None: no equilibrium)
    assumption1: str | None        # LMI verdict of the modified loop (only with lmi=True)
    recommended: bool
    advice: str               # one sentence a user can act on
    note: str = ""            # why there is no prediction, if there is none

    def as_dict(self):
        """The result as plain values (``dataclasses.asdict``).

        Returns
        -------
        dict
            Every field, nested dataclasses as dicts.
        """
        return asdict(self)


@dataclass(frozen=True)
class Assessment:
    """Predicted steady-state errors (Theorem 1) of a loop and of its two guidelines."""

    e_ss: float
    nite: float
    kappa: float
    suffers_nite: bool | None    # None: no locally stable equilibrium, so no steady error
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
    e_ss_noise_free: float = math.nan   # Theorem 1 at sigma = 0 (same r, d)
    noise_effect: str = ""       # "increases" / "decreases" / "does not change" |e_ss|
    local: object = None         # nite.local.LocalStability of the loop's equilibrium
    guidelines: dict = field(default_factory=dict)   # name -> GuidelineResult

    def as_dict(self):
        """The result as plain values (``dataclasses.asdict``).

        Returns
        -------
        dict
            Every field, nested dataclasses as dicts.
        """
        return asdict(self)


def _predict(variant, r, d, sigma, noise, lmi):
    from .local import local_stability

    try:
        ss = theorem1(variant, r, d, sigma, noise)
    except AssumptionError as exc:   # e.g. integral action needs more than the limits
        return math.nan, None, None, f"no prediction: {str(exc).split(';')[0]}"
    try:
        stable = local_stability(variant, r, d, sigma, noise, u_ss=float(ss.u_bar))
        ok = stable.locally_stable
    except NiteError:
        ok = None
    lmi_verdict = None
    if lmi:
        from .stability import assumption1

        lmi_verdict = assumption1(variant).verdict
    return float(ss.e_ss), ok, lmi_verdict, ""


def _guideline(name, applies, changed, variant, base_e, base_stable, r, d, sigma, noise,
               lmi, effect):
    modified = variant.blocks[changed].text() if variant is not None else ""
    if not applies:
        return GuidelineResult(name, False, changed, modified, base_e, math.nan, base_stable,
                               None, False, "already applied")
    e, stable, lmi_verdict, note = _predict(variant, r, d, sigma, noise, lmi)
    kappa = float(variant.kappa(sigma))
    if note:
        advice = f"not recommended: {note}"
        rec = False
    elif stable is False:
        advice = (f"not recommended: with {changed} = {modified} the equilibrium is not "
                  "locally stable")
        rec = False
    elif abs(e) < abs(base_e) - _BETTER:
        advice = (f"recommended: {effect}; |e_ss| falls from {abs(base_e):.4g} to "
                  f"{abs(e):.4g} with {changed} = {modified}")
        rec = True
    elif abs(e) > abs(base_e) + _BETTER:
        advice = (f"not recommended: it makes |e_ss| worse ({abs(base_e):.4g} -> "
                  f"{abs(e):.4g}); here the noise-induced term partly cancels the linear "
                  "error, and removing it leaves the larger one")
        rec = False
    else:
        advice = f"no effect on e_ss here ({e:.4g})"
        rec = False
    if lmi_verdict == "infeasible" and rec:
        advice += "; note that Assumption 1 (global stability, Eq. 7) fails for it"
    return GuidelineResult(name, True, changed, modified, e, kappa, stable, lmi_verdict, rec,
                           advice, note)


def assess(loop: DOBLoop, r=1.0, d=0.0, sigma=0.0, noise="gaussian", lmi: bool = False,
           zero: float = 0.25) -> Assessment:
    """Does ``loop`` suffer NITE at (r, d, sigma)? And what would each guideline do?

    Parameters
    ----------
    loop : DOBLoop
        The loop of Fig. 1.
    r, d, sigma : float
        One operating point (Theorem 1, Eqs. 10-11): reference, disturbance, noise std.
    noise : {"gaussian", "uniform"}
        The noise's distribution.
    lmi : bool
        Also test Assumption 1 (Eq. 7) for the loop and each modified loop.
    zero : float
        The zero of guideline 1's integral action, C (s + zero)/s.

    Returns
    -------
    Assessment
        The loop's predicted e_ss and NITE term, a plain verdict, and each guideline's
        predicted effect and advice (``guidelines``).

    Raises
    ------
    NiteError
        An argument of the wrong type or value.
    AssumptionError
        Theorem 1 does not apply to ``loop`` at this point.

    Examples
    --------
    Eq. (3) at Section 4's operating point suffers NITE; either guideline removes it.

    >>> from nite import paper, assess
    >>> a = assess(paper.eq3(), r=1, d=0.4, sigma=0.04)
    >>> a.suffers_nite, round(a.nite, 4)
    (True, -0.4506)
    >>> print(a.verdict)
    yes: a noise-induced tracking error of -0.4506 (45.1% of max(|r|, 1)) at sigma_n = 0.04, ...
    >>> a.guidelines["integral_action"].recommended, abs(a.integral_e_ss) < 1e-9
    (True, True)
    >>> a.guidelines["strictly_proper_w"].recommended, abs(a.proper_w_e_ss) < 1e-5
    (True, True)
    """
    from .local import local_stability

    r, d = number("r", r), number("d", d)
    sigma = number("sigma", sigma, minimum=0.0)
    lmi = flag("lmi", lmi)
    base = theorem1(loop, r, d, sigma, noise)
    free = theorem1(loop, r, d, 0.0, noise)
    e_base, e_free = float(base.e_ss), float(free.e_ss)
    local = local_stability(loop, r, d, sigma, noise, u_ss=float(base.u_bar))
    nite = float(base.nite)
    scale = max(abs(r), 1.0)
    suffers = abs(nite) > NITE_THRESHOLD * scale
    tol = 1e-9 * scale
    effect = ("increases" if abs(e_base) > abs(e_free) + tol else
              "decreases" if abs(e_base) < abs(e_free) - tol else "does not change")

    integral_applies = not np.isinf(loop.C0)
    proper_applies = loop.W_inf != 0.0
    g1 = _guideline("integral_action", integral_applies, "C",
                    with_integral_action(loop, zero) if integral_applies else loop,
                    e_base, local.locally_stable, r, d, sigma, noise, lmi,
                    "C0 = inf removes the NITE term of Eq. (10)")
    g2 = _guideline("strictly_proper_w", proper_applies, "Q",
                    with_strictly_proper_w(loop) if proper_applies else loop,
                    e_base, local.locally_stable, r, d, sigma, noise, lmi,
                    "W_inf = 0 lowers kappa to C_inf sigma")
    if not local.locally_stable:
        verdict = ("the predicted error does not describe this loop: its equilibrium is not "
                   f"locally stable, so there is no steady state to settle at ({local.reason})")
    elif suffers:
        share = 100 * abs(nite) / scale
        verdict = (f"yes: a noise-induced tracking error of {nite:.4g} ({share:.1f}% of "
                   f"max(|r|, 1)) at sigma_n = {sigma:g}, d = {d:g}; the noise {effect} |e_ss| "
                   f"({abs(e_free):.4g} without noise, {abs(e_base):.4g} with it)")
    else:
        verdict = (f"no: the noise-induced term is {nite:.2g}, below {NITE_THRESHOLD:.0%} of "
                   f"max(|r|, 1)" + (" (sigma_n = 0: no noise was given)" if sigma == 0
                                     else ""))
    lmi_out = None
    if lmi:
        from .stability import assumption1

        res = assumption1(loop)
        lmi_out = {"verdict": res.verdict, "feasible": res.feasible, "margin": res.margin,
                   "fdi_max": res.fdi_max, "reason": res.reason}
    return Assessment(
        e_ss=e_base, nite=nite, kappa=float(base.kappa),
        suffers_nite=suffers if local.locally_stable else None,
        verdict=verdict, integral_applies=integral_applies, integral_e_ss=g1.e_ss,
        proper_w_applies=proper_applies, proper_w_kappa=float(loop.C_inf * sigma),
        proper_w_e_ss=g2.e_ss, lmi=lmi_out, integral_note=g1.note,
        proper_w_note=g2.note, steady=base, e_ss_noise_free=e_free, noise_effect=effect,
        local=local, guidelines={"integral_action": g1, "strictly_proper_w": g2})
