"""Theorem 1 (Eqs. 10-11), Corollary 1 (Eqs. 12-13) and Assumption 2 (Eq. 9).

For constant r and d inside the linear region (Assumption 2), the averaged loop of Fig. 5
settles at

    e_ss = r / (1 + C0 Pn0) + (u_ss - h(u_ss; kappa)) / (C0 + W0)          (10)

where u_ss solves Eq. (11), written here in the normalised form of Eq. (A.19),

    (u_ss - h(u_ss)) / G + h(u_ss) = u_ss^0,   G = C0 P0 + W0 P0,
    u_ss^0 = lim_{s->0} [C / (C P + W P)] r - d                            (9)

whose left side is strictly increasing when G > 0. When P has a pole at the origin
G is infinite and the equation is h(u_ss) = -d (Corollary 1, Eq. 13); an integrator in C
likewise gives h(u_ss) = u_ss^0 and removes the NITE term (guideline 1). All limits are
taken exactly (:mod:`nite.gains`), so ``inf`` is a real infinity, never 1e12.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from .averaging import NOISE_KINDS, dh_du, smoothed_saturation
from .errors import AssumptionError, NiteError, NiteTypeError
from .gains import dc_gain
from .loop import DOBLoop
from .validate import broadcast, choice, finite_array, flag

__all__ = ["SteadyState", "LoopGains", "loop_gains", "assumption2", "theorem1", "d_range"]


@dataclass(frozen=True)
class LoopGains:
    """The dc limits Theorem 1 needs, each taken exactly from the transfer functions."""

    G: float                 # C0 P0 + W0 P0
    ref_to_u: float          # lim C / (C P + W P)   (Eq. 9)
    C0_plus_W0: float
    C0_Pn0: float
    corollary: bool          # P has a pole at the origin (Corollary 1)


def _check_loop(loop):
    if not isinstance(loop, DOBLoop):
        raise NiteTypeError(f"loop must be a nite.DOBLoop, got {type(loop).__name__}: build "
                            "one with DOBLoop(plant=..., nominal=..., controller=..., "
                            "filter=..., limits=(alpha, beta))")
    return loop


def loop_gains(loop: DOBLoop) -> LoopGains:
    """Compute the gains of Eqs. (9)-(11) for ``loop`` (numpy polynomials, exact limits).

    Parameters
    ----------
    loop : DOBLoop
        The loop of Fig. 1.

    Returns
    -------
    LoopGains
        G = C0 P0 + W0 P0, lim C/(CP + WP) (Eq. 9), C0 + W0, C0 Pn0, and whether Corollary 1
        applies.

    Raises
    ------
    NiteTypeError
        ``loop`` is not a DOBLoop.
    """
    b = _check_loop(loop).blocks
    C, P, Pn, W = b["C"], b["P"], b["Pn"], loop.W_rational
    CP_WP = (C + W) * P
    return LoopGains(
        G=dc_gain(CP_WP),
        ref_to_u=dc_gain(C / CP_WP) if not CP_WP.is_zero else math.inf,
        C0_plus_W0=dc_gain(C + W),
        C0_Pn0=dc_gain(C * Pn),
        corollary=loop.integrating_plant,
    )


@dataclass(frozen=True)
class SteadyState:
    """Steady state of the averaged loop (Fig. 5), broadcast over the inputs r, d, sigma."""

    r: np.ndarray
    d: np.ndarray
    sigma: np.ndarray
    kappa: np.ndarray          # (C_inf + W_inf) sigma
    u_ss_noise_free: np.ndarray  # Eq. (9): u_ss without noise
    assumption2: np.ndarray    # alpha < u_ss_noise_free < beta
    u_bar: np.ndarray          # averaged steady control, solution of Eq. (11) / (13)
    v_bar: np.ndarray          # h(u_bar; kappa), the mean saturated control
    linear_error: np.ndarray   # r / (1 + C0 Pn0)
    nite: np.ndarray           # (u_bar - h(u_bar)) / (C0 + W0): the noise-induced term
    e_ss: np.ndarray           # linear_error + nite, Eq. (10)
    noise: str
    corollary: bool

    def as_dict(self) -> dict:
        """Plain Python values (scalars where the inputs were scalars).

        Returns
        -------
        dict
            ``{field: value}``, arrays as (nested) lists.
        """
        out = {}
        for f in fields(self):
            val = getattr(self, f.name)
            if isinstance(val, (np.ndarray, np.generic)):
                val = np.asarray(val)
                val = val.item() if val.ndim == 0 else val.tolist()
            out[f.name] = val
        return out


def _as_array(name, value):
    return finite_array(name, value)


def d_range(loop: DOBLoop, r=1.0) -> tuple[float, float]:
    """The open interval of constant d for which Assumption 2 (Eq. 9) holds at ``r``.

    u_ss = lim C/(CP+WP) r - d must lie in (alpha, beta), so d lies in
    (lim C/(CP+WP) r - beta, lim C/(CP+WP) r - alpha); with an integrating plant
    (Corollary 1) u_ss = -d.

    Parameters
    ----------
    loop : DOBLoop
        The loop of Fig. 1.
    r : float
        The constant reference.

    Returns
    -------
    lo, hi : float
        The open interval of d where Assumption 2 holds.
    """
    gains = loop_gains(loop)
    r = float(finite_array("r", r))
    ref = 0.0 if gains.corollary else float(_ref_term(gains.ref_to_u, np.asarray(r)))
    return ref - loop.beta, ref - loop.alpha


def assumption2(loop: DOBLoop, r, d):
    """Assumption 2 (Eq. 9): the noise-free steady control is inside (alpha, beta).

    Returns ``(holds, u_ss)`` broadcast over r and d.

    Parameters
    ----------
    loop : DOBLoop
        The loop of Fig. 1.
    r, d : float or array_like
        Constant reference and disturbance.

    Returns
    -------
    holds : numpy.ndarray of bool
        alpha < u_ss < beta, broadcast over ``r`` and ``d``.
    u_ss : numpy.ndarray
        The noise-free steady control of Eq. (9).
    """
    gains = loop_gains(loop)
    r, d = _as_array("r", r), _as_array("d", d)
    u_ss = (np.zeros_like(r) if gains.corollary else _ref_term(gains.ref_to_u, r)) - d
    return (loop.alpha < u_ss) & (u_ss < loop.beta), u_ss


def _ref_term(gain, r):
    # lim C/(CP+WP) * r, with 0 * r = 0 even when the limit is 0 and r is large
    return np.where(r == 0, 0.0, gain * r) if math.isfinite(gain) else np.full_like(r, np.nan)


def _increasing_root(f, fprime, lo, hi, args, dargs, xatol=1e-13, xrtol=4e-16,
                     maxiter=200):
    """Root of an increasing function f on [lo, hi], elementwise: Newton steps kept inside
    a shrinking bracket, bisection when a step would leave it.

    Eq. (11) (normalised as Eq. A.19) is strictly increasing in u when G > 0, and its
    derivative is known in closed form (h' = dh/du), so this converges in a few steps; it
    replaces scipy.optimize's bracketing solver only to keep ``nite analyze`` from importing
    scipy.optimize (tests check both agree to the tolerance below).
    """
    shape = np.broadcast(*args).shape
    lo = np.array(np.broadcast_to(lo, shape), dtype=float)
    hi = np.array(np.broadcast_to(hi, shape), dtype=float)
    x = 0.5 * (lo + hi)
    for _ in range(maxiter):
        fx = f(x, *args)
        lo = np.where(fx < 0, x, lo)
        hi = np.where(fx > 0, x, hi)
        done = (fx == 0) | (hi - lo <= 2 * (xatol + xrtol * np.abs(x)))
        if np.all(done):
            break
        d = fprime(x, *dargs)
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = x - fx / d
        inside = np.isfinite(newton) & (newton > lo) & (newton < hi)
        x = np.where(done, x, np.where(inside, newton, 0.5 * (lo + hi)))
    return x


def theorem1(loop: DOBLoop, r=1.0, d=0.0, sigma=0.0, noise: str = "gaussian",
             strict: bool = True) -> SteadyState:
    """Steady-state error of the averaged loop, Theorem 1 (Eqs. 10-11) / Corollary 1 (12-13).

    ``r``, ``d`` and ``sigma`` broadcast against each other, so a whole curve of Fig. 9
    (over d) or Fig. 10 (over sigma) is one call. ``noise`` is ``"gaussian"`` (the paper's
    Eq. 4) or ``"uniform"`` (same std, closed form of :func:`nite.averaging.h_uniform`).

    With ``strict`` (the default) a point violating Assumption 2 is an error that names it;
    otherwise such points are NaN and flagged in ``assumption2``.

    Parameters
    ----------
    loop : DOBLoop
        The loop of Fig. 1.
    r, d : float or array_like
        Constant reference and input disturbance.
    sigma : float or array_like
        The measurement noise's standard deviation sigma_n (>= 0).
    noise : {"gaussian", "uniform"}
        The noise's distribution.
    strict : bool
        Refuse a point where Assumption 2 fails (else it is NaN).

    Returns
    -------
    SteadyState
        u_ss (Eq. 11 or 13), h(u_ss), the linear and noise-induced terms and e_ss (Eq. 10),
        broadcast over ``r``, ``d`` and ``sigma``.

    Raises
    ------
    NiteTypeError
        ``loop`` is not a DOBLoop, or an argument of the wrong type.
    NiteError
        A negative ``sigma``, arrays that do not broadcast, or an unknown ``noise``.
    AssumptionError
        Assumption 2 fails at a point (with ``strict``), or Theorem 1 does not apply to the
        loop (C0 P0 + W0 P0 <= 0, C0 + W0 = 0 or 1 + C0 Pn0 = 0).

    Examples
    --------
    The running example of Section 4 (paper, p. 3931): with r = 1, d = 0.4 and sigma_n = 0.04
    the noise alone moves the steady state by about -0.45.

    >>> from nite import paper, theorem1
    >>> ss = theorem1(paper.eq3(), r=1, d=0.4, sigma=0.04)
    >>> round(float(ss.nite), 4), round(float(ss.e_ss), 4)
    (-0.4506, -0.4506)

    Inputs broadcast: one call gives a curve of Fig. 10, over sigma_n.

    >>> [round(float(e), 3) for e in theorem1(paper.eq3(), d=0.4, sigma=[0, 0.02, 0.04]).e_ss]
    [0.0, -0.183, -0.451]
    """
    noise = choice("noise", noise, NOISE_KINDS)
    strict = flag("strict", strict)
    gains = loop_gains(loop)
    r, d, sigma = broadcast(("r", "d", "sigma"), (_as_array("r", r), _as_array("d", d),
                                                  _as_array("sigma", sigma)))
    if np.any(sigma < 0):
        raise NiteError(f"sigma_n must be >= 0 (a standard deviation), got min {sigma.min():g}")
    if not gains.corollary and not gains.G > 0:
        raise AssumptionError(
            f"C0 P0 + W0 P0 = {gains.G:g} <= 0: the solution of Eq. (11) need not be unique "
            "(Appendix, Eq. A.19); Theorem 1 does not apply to this loop"
        )
    if gains.C0_plus_W0 == 0:
        raise AssumptionError("C0 + W0 = 0: the NITE term of Eq. (10) is undefined")
    if gains.C0_Pn0 == -1:
        raise AssumptionError("1 + C0 Pn0 = 0: the linear term of Eq. (10) is undefined")

    alpha, beta = loop.alpha, loop.beta
    u0 = (np.zeros_like(r) if gains.corollary else _ref_term(gains.ref_to_u, r)) - d
    ok = (alpha < u0) & (u0 < beta)
    if strict and not np.all(ok):
        i = np.flatnonzero(~ok.ravel())[0]
        raise AssumptionError(
            f"Assumption 2 (Eq. 9) fails at r={r.ravel()[i]:g}, d={d.ravel()[i]:g}: the "
            f"noise-free steady-state control u_ss = {u0.ravel()[i]:g} is not inside the "
            f"linear region ({alpha:g}, {beta:g}); reduce |d| or r, or pass strict=False"
        )
    kappa = loop.noise_gain * sigma
    G = gains.G
    infinite_G = gains.corollary or math.isinf(G)

    def f(u, u0_, kappa_):
        hu = smoothed_saturation(u, alpha, beta, kappa_, noise)
        return hu - u0_ if infinite_G else (u - hu) / G + hu - u0_

    def fprime(u, kappa_):
        g = dh_du(u, alpha, beta, kappa_, noise)
        return g if infinite_G else (1.0 - g) / G + g

    span = (beta - alpha) + 40.0 * kappa + 1.0
    u0_safe = np.where(ok, u0, 0.5 * (alpha + beta))
    root = _increasing_root(f, fprime, alpha - span, beta + span, (u0_safe, kappa), (kappa,))
    u_bar = np.where(ok, root, np.nan)
    v_bar = smoothed_saturation(np.where(ok, u_bar, 0.0), alpha, beta, kappa, noise)
    v_bar = np.where(ok, v_bar, np.nan)
    C0Pn0 = gains.C0_Pn0
    linear = r / (1.0 + C0Pn0) if math.isfinite(C0Pn0) else np.zeros_like(r)
    nite_term = ((u_bar - v_bar) / gains.C0_plus_W0 if math.isfinite(gains.C0_plus_W0)
                 else np.where(ok, 0.0, np.nan))
    linear = np.where(ok, linear, np.nan)
    return SteadyState(
        r=r, d=d, sigma=sigma, kappa=kappa, u_ss_noise_free=u0, assumption2=ok, u_bar=u_bar,
        v_bar=v_bar, linear_error=linear, nite=nite_term, e_ss=linear + nite_term, noise=noise,
        corollary=gains.corollary,
    )
