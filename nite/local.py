"""Local stability of the averaged loop at its Theorem 1 equilibrium (beyond the paper).

Theorem 1 gives an *equilibrium* of the averaged loop of Fig. 5; Remark 2 notes that the
analysis is local. This module makes "local" concrete. On the loop's continuous
realization (:class:`nite.realization.LoopRealization`, noise entering additively, so
``Cs = 0``), the averaged loop is

    x' = A x + Bv h(u; kappa) + Br r + Bd d,     u = Cu x + Dur r,

and its linearisation at the equilibrium (x_ss, u_ss) replaces the saturation by its slope
h'(u_ss; kappa) = P(alpha < u_ss - (C_inf + W_inf) n < beta) (:func:`nite.averaging.dh_du`;
1 inside the limits without noise):

    J = A + Bv diag(h'(u_ss; kappa)) Cu.                                    (local)

The equilibrium is locally asymptotically stable iff every eigenvalue of J has a negative
real part. Noise lowers the slope below 1, so it can stabilise an equilibrium that is
unstable without noise (a loop that is unstable only at high gain), or destabilise one
that needs the full gain (an unstable plant).

Internal stability of the blocks is checked on the polynomials *before* any minimal
realization could hide it: an unstable Q, a pole-zero cancellation with Re s >= 0 inside
P, Pn or C, and one hidden in W = Q/Pn (a right-half-plane zero of Pn that Q cancels).
Each finding names the block, the factor and the fix.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .averaging import dh_du
from .loop import DOBLoop
from .validate import choice, number

__all__ = ["Finding", "LocalStability", "internal_findings", "local_stability", "jacobian",
           "characteristic_polynomial"]

# a root with real part >= -_RHP_TOL * max(1, |root|) counts as unstable or marginal
_RHP_TOL = 1e-9
# a decision's number within this factor of its threshold is "undetermined"
_UNDETERMINED_FACTOR = 10.0
# two roots closer than this (relative to max(1, |root|)) are the same factor
_MATCH_RTOL = 1e-6


def _factor(root: complex) -> str:
    if abs(root.imag) <= 1e-9 * max(1.0, abs(root)):
        x = root.real
        return "s" if x == 0 or abs(x) < 1e-12 else (f"(s - {x:.6g})" if x > 0 else
                                                      f"(s + {-x:.6g})")
    return f"(s^2 - {2 * root.real:.6g} s + {abs(root) ** 2:.6g})"


def _unstable(roots) -> list[complex]:
    out = []
    for z in np.asarray(roots, dtype=complex):
        if z.real >= -_RHP_TOL * max(1.0, abs(z)) and not (out and z.imag < 0
                                                            and any(abs(z.conjugate() - w) <
                                                                    1e-9 for w in out)):
            out.append(complex(z))
    return out


def _kind(z: complex) -> str:
    """How :func:`_unstable` counted ``z``: "an unstable" right of the axis, else "a marginal"
    (on the imaginary axis within round-off, e.g. s = -1e-12, which no design may cancel
    either: a perturbation of the coefficients can move it to the right)."""
    return "an unstable" if z.real > _RHP_TOL * max(1.0, abs(z)) else "a marginal"


def _common(a, b) -> list[complex]:
    """Roots of ``a`` matched by a root of ``b`` (each used once)."""
    b = list(np.asarray(b, dtype=complex))
    out = []
    for z in np.asarray(a, dtype=complex):
        for i, w in enumerate(b):
            if abs(z - w) <= _MATCH_RTOL * max(1.0, abs(z)):
                out.append(complex(z))
                del b[i]
                break
    return out


@dataclass(frozen=True)
class Finding:
    """One internal-stability defect of a block: which block, the factor, and the fix."""

    block: str
    root: complex
    message: str

    def as_dict(self) -> dict:
        """The finding as JSON-ready values.

        Returns
        -------
        dict
            ``block``, ``root`` as ``[re, im]`` and ``message``.
        """
        return {"block": self.block, "root": [self.root.real, self.root.imag],
                "message": self.message}


def internal_findings(loop: DOBLoop) -> list[Finding]:
    """Unstable Q, unstable pole-zero cancellations in P, Pn, C, and one hidden in W = Q/Pn.

    Checked on the polynomials as given (``loop.blocks``), never on a minimal realization.

    Parameters
    ----------
    loop : DOBLoop

    Returns
    -------
    list of Finding
        Empty when the blocks are internally sound.
    """
    b = loop.blocks
    found: list[Finding] = []
    for z in _unstable(b["Q"].poles()):
        found.append(Finding("Q", z, (
            f"Q has {_kind(z)} pole at s = {z:.4g} (factor {_factor(z)} in its denominator): "
            "the Q-filter must be stable; use e.g. 1/(tau*s+1)**k with tau > 0")))
    fixes = {
        "P": "the plant has a hidden unstable mode no controller can stabilise; if the "
             "factor is a typing slip, cancel it in the plant",
        "Pn": "cancel the factor in the nominal model (W = Q/Pn would carry it as a hidden "
              "unstable mode)",
        "C": "cancel the factor in C: implemented as written, C has an unstable or undamped "
             "mode that its output does not show",
    }
    for key in ("P", "Pn", "C"):
        sys = b[key]
        for z in _common(_unstable(sys.zeros()), sys.poles()):
            found.append(Finding(key, z, (
                f"{key} cancels the factor {_factor(z)} ({_kind(z)} pole-zero cancellation "
                f"at s = {z:.4g}): {fixes[key]}")))
    # W = Q/Pn = Q * den(Pn) / num(Pn): a right-half-plane zero of Pn becomes an unstable
    # pole of W, which only an exactly equal zero of Q removes.
    for z in _common(_unstable(b["Pn"].zeros()), b["Q"].zeros()):
        found.append(Finding("W", z, (
            f"W = Q/Pn cancels {_kind(z)} factor {_factor(z)} (Pn and Q both vanish at "
            f"s = {z:.4g}): any implementation of W that does not cancel it exactly has an "
            "unstable mode; use a minimum-phase nominal model Pn")))
    return found


@dataclass(frozen=True)
class LocalStability:
    """The linearised averaged loop at its Theorem 1 equilibrium."""

    locally_stable: bool          # every pole of J in the open left half plane, blocks sound
    slowest_pole: complex         # eigenvalue of J with the largest real part
    poles: np.ndarray             # all eigenvalues of J
    slope: float                  # h'(u_ss; kappa)
    u_ss: float                   # the equilibrium's averaged control (Theorem 1)
    kappa: float
    internally_stable: bool       # no finding of internal_findings
    findings: tuple = field(default_factory=tuple)
    hidden: tuple = field(default_factory=tuple)   # unstable poles the slope cannot move
    reason: str = ""
    #: the decision's number: min over poles of -Re(p) / max(1, |p|), against +-_RHP_TOL
    margin: float = float("inf")
    #: False when the margin is within a factor 10 of its threshold (too close to call)
    determined: bool = True

    def as_dict(self) -> dict:
        """The verdict as JSON-ready values.

        Returns
        -------
        dict
            Every field, the slowest pole as ``[re, im]`` and the findings as dicts.
        """
        return {
            "locally_stable": self.locally_stable,
            "slowest_pole": [float(self.slowest_pole.real), float(self.slowest_pole.imag)],
            "slope": self.slope, "u_ss": self.u_ss, "kappa": self.kappa,
            "internally_stable": self.internally_stable,
            "findings": [f.as_dict() for f in self.findings],
            "reason": self.reason, "margin": self.margin, "determined": self.determined,
        }


def characteristic_polynomial(loop: DOBLoop, slope: float) -> np.ndarray:
    """det(sI - J) for J of the blocks' interconnection, from the polynomials as given.

    With v = g u (g the saturation's slope) and the blocks realized separately (P, C,
    W = Q/Pn, Q), the open loop from v to u is Q - (C + W) P, and the closed loop's
    characteristic polynomial is

        chi_g(s) = dP dC dW dQ + g [ (nC dW + nW dC) nP dQ - nQ dC dW dP ],

    every factor kept (no cancellation), so a hidden mode of any block is one of its roots.
    numpy only: the command line evaluates it without python-control. W is taken as Q/Pn
    unreduced; the simulator realizes W minimally, so chi_g may carry extra roots that are
    common factors of Q and Pn (the ones :func:`internal_findings` names when unstable).

    Parameters
    ----------
    loop : DOBLoop
        The loop.
    slope : float
        g, the slope of the (averaged) saturation at the equilibrium, dh/du.

    Returns
    -------
    numpy.ndarray
        chi_g(s)'s coefficients, highest power first.
    """
    b = loop.blocks
    P, C, Q, W = b["P"], b["C"], b["Q"], loop.W_rational
    mul = np.polymul
    open_den = mul(mul(P.den, C.den), mul(W.den, Q.den))
    feedback = np.polysub(mul(mul(np.polyadd(mul(C.num, W.den), mul(W.num, C.den)), P.num),
                              Q.den), mul(mul(Q.num, C.den), mul(W.den, P.den)))
    return np.polyadd(open_den, float(slope) * feedback)


def jacobian(loop: DOBLoop, slope) -> np.ndarray:
    """J = A + Bv diag(slope) Cu on the loop's continuous realization (noise removed).

    Parameters
    ----------
    loop : DOBLoop
        The loop.
    slope : float or array_like
        dh/du at the equilibrium, per actuator.

    Returns
    -------
    numpy.ndarray
        J, ``(nx, nx)``.
    """
    R = loop.realization()
    g = np.broadcast_to(np.asarray(slope, dtype=float), (R.nv,))
    return R.A + R.Bv @ np.diag(g) @ R.Cu


def _roots(c) -> np.ndarray:
    c = np.trim_zeros(np.asarray(c, dtype=float), "f")
    return np.roots(c) if c.size > 1 else np.zeros(0, complex)


def local_stability(loop: DOBLoop, r=1.0, d=0.0, sigma=0.0, noise: str = "gaussian",
                    u_ss: float | None = None) -> LocalStability:
    """Is the Theorem 1 equilibrium of the averaged loop locally asymptotically stable?

    Parameters
    ----------
    loop : DOBLoop
    r, d, sigma : float
        Constant reference, input disturbance and noise std (one operating point).
    noise : {"gaussian", "uniform"}
    u_ss : float, optional
        The averaged steady control (Theorem 1's u_ss, Eq. 11); computed when omitted.

    Returns
    -------
    LocalStability

    Raises
    ------
    AssumptionError
        Theorem 1 does not give an equilibrium at this point (e.g. Assumption 2 fails).
    """
    from .theory import theorem1

    noise = choice("noise", noise, ("gaussian", "uniform"))
    r, d = number("r", r), number("d", d)
    sigma = number("sigma", sigma, minimum=0.0)
    if u_ss is None:
        u_ss = float(theorem1(loop, r, d, sigma, noise).u_bar)
    kappa = float(loop.kappa(sigma))
    slope = float(dh_du(u_ss, loop.alpha, loop.beta, kappa, noise))
    poles = _roots(characteristic_polynomial(loop, slope))
    slowest = complex(poles[int(np.argmax(poles.real))]) if poles.size else complex(-np.inf)
    findings = tuple(internal_findings(loop))
    # each root against its own size (a pole at 1e9 must not make -0.45 look marginal)
    margin = -poles.real / np.maximum(1.0, np.abs(poles)) if poles.size else np.ones(1)
    stable_poles = bool(np.all(margin > _RHP_TOL))
    worst_margin = float(np.min(margin))
    # a margin within a factor 10 of the threshold +-_RHP_TOL is too close to call
    near = (worst_margin != 0 and max(abs(worst_margin) / _RHP_TOL,
                                      _RHP_TOL / abs(worst_margin)) < _UNDETERMINED_FACTOR)
    # unstable poles the slope does not move are hidden modes of the blocks' interconnection
    open_loop = _roots(characteristic_polynomial(loop, 0.5 * slope))
    hidden = tuple(complex(z) for z in _common(_unstable(poles), open_loop))
    ok = stable_poles and not findings and not near
    if findings:
        reason = "not internally stable: " + "; ".join(f.message for f in findings)
    elif near:
        worst = complex(poles[int(np.argmin(margin))])
        reason = (f"undetermined: the slowest pole {worst.real:.4g}{worst.imag:+.4g}j has a "
                  f"relative margin {worst_margin:.3g}, within a factor "
                  f"{_UNDETERMINED_FACTOR:g} of the threshold {_RHP_TOL:g} that separates "
                  "stable from marginal: too close to call in double precision")
    elif not stable_poles:
        kind = "unstable" if np.any(margin < -_RHP_TOL) else "only marginally stable"
        worst = complex(poles[int(np.argmin(margin))])
        reason = (f"the equilibrium is {kind}: the linearised averaged loop, with the "
                  f"saturation's slope h'(u_ss) = {slope:.4g}, has a pole at "
                  f"{worst.real:.4g}{worst.imag:+.4g}j")
        if hidden:
            reason += (" that the slope cannot move (a hidden mode of the blocks' "
                       "interconnection, e.g. an unstable cancellation between C, W and P)")
    else:
        reason = (f"locally stable: with the saturation's slope h'(u_ss) = {slope:.4g} the "
                  f"slowest pole of the linearised averaged loop is "
                  f"{slowest.real:.4g}{slowest.imag:+.4g}j (time constant "
                  f"{-1.0 / slowest.real:.3g} s)")
    return LocalStability(locally_stable=ok, slowest_pole=slowest, poles=poles, slope=slope,
                          u_ss=float(u_ss), kappa=kappa, internally_stable=not findings,
                          findings=findings, hidden=hidden, reason=reason,
                          margin=worst_margin, determined=not near)
