"""Stochastic averaging of the saturation: h_alpha^beta(u; kappa) (Eq. 4, Fig. 6).

Averaging replaces v = sat(u - (C_inf + W_inf) n) by its expectation over the noise,
h(u; kappa) = E_n[sat_alpha^beta(u - (C_inf + W_inf) n)], kappa = (C_inf + W_inf) sigma_n.

* :func:`h_gaussian` is Eq. (4) (Gaussian n), evaluated in a form that is stable for
  |u|/kappa large and equal to sat at kappa = 0.
* :func:`h_uniform` is the same expectation for zero-mean uniform n of the same std
  (not in the paper; derived here). With a = sqrt(3) kappa, the ramp expectation is
  E[(m + a U)^+] = 0 (m <= -a), (m + a)^2 / (4a) (|m| < a), m (m >= a), U ~ U(-1, 1).
* :func:`h_expectation` integrates sat against any ``scipy.stats`` distribution; the tests
  use it to check both closed forms.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import NiteError

__all__ = ["sat", "h_gaussian", "h_uniform", "h_expectation", "smoothed_saturation",
           "dh_du", "NOISE_KINDS"]

NOISE_KINDS = ("gaussian", "uniform")

# numpy versions of the scalar kernels in nite._hfun (same formulas, same branch points):
# the theory needs no numba, which only the simulator's kernel compiles.
_SQRT2 = np.sqrt(2.0)
_INV_SQRT2PI = 1.0 / np.sqrt(2.0 * np.pi)
_SQRT3 = np.sqrt(3.0)
_MATH_ERFC = np.frompyfunc(math.erfc, 1, 1)
# below this many points the standard library's erfc is used (no scipy import: the command
# line starts fast); above it scipy.special.erfc (vectorised C). Both are correctly rounded
# to within an ulp or two.
_SMALL = 256


def erfc(x):
    """Complementary error function, elementwise (math.erfc or scipy.special.erfc)."""
    x = np.asarray(x, dtype=float)
    if x.size <= _SMALL:
        return np.asarray(_MATH_ERFC(x), dtype=float)
    from scipy.special import erfc as _erfc

    return _erfc(x)


def _ramp_gauss(m, kappa):
    """E[(m + kappa Z)^+], Z ~ N(0, 1): m Phi(m/kappa) + kappa phi(m/kappa) (kappa > 0)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        z = m / kappa
        val = m * 0.5 * erfc(-z / _SQRT2) + kappa * _INV_SQRT2PI * np.exp(-0.5 * z * z)
    return np.where(m > 38.0 * kappa, m, np.where(m < -38.0 * kappa, 0.0, val))


def _ramp_unif(m, a):
    """E[(m + a U)^+], U ~ U(-1, 1) (a > 0)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        val = (m + a) * (m + a) / (4.0 * a)
    return np.where(m >= a, m, np.where(m <= -a, 0.0, val))


def _smoothed(u, alpha, beta, kappa, ramp, scale):
    u, alpha, beta, kappa = np.broadcast_arrays(u, alpha, beta, kappa)
    k = np.where(kappa > 0, kappa * scale, 1.0)
    low = alpha + ramp(u - alpha, k) - ramp(u - beta, k)
    high = beta - ramp(beta - u, k) + ramp(alpha - u, k)
    out = np.where(u <= 0.5 * (alpha + beta), low, high)
    out = np.where(kappa > 0, out, np.clip(u, alpha, beta))
    return out[()] if out.ndim == 0 else out


def _dh(u, alpha, beta, kappa, kind):
    u, alpha, beta, kappa = np.broadcast_arrays(u, alpha, beta, kappa)
    inside = ((alpha < u) & (u < beta)).astype(float)
    with np.errstate(divide="ignore", invalid="ignore"):
        if kind == "gaussian":
            k = _SQRT2 * np.where(kappa > 0, kappa, 1.0)
            val = 0.5 * (erfc((alpha - u) / k) - erfc((beta - u) / k))
        else:
            a = _SQRT3 * np.where(kappa > 0, kappa, 1.0)
            lo, hi = np.maximum(u - a, alpha), np.minimum(u + a, beta)
            val = np.maximum(hi - lo, 0.0) / (2.0 * a)
    out = np.where(kappa > 0, val, inside)
    return out[()] if out.ndim == 0 else out


def _check(alpha, beta, kappa):
    alpha = np.asarray(alpha, dtype=float)
    beta = np.asarray(beta, dtype=float)
    kappa = np.asarray(kappa, dtype=float)
    if np.any(~(alpha < beta)):
        raise NiteError(f"saturation limits need alpha < beta, got alpha={alpha}, beta={beta}")
    if np.any(~np.isfinite(kappa)) or np.any(kappa < 0):
        raise NiteError(f"kappa must be finite and >= 0 (kappa = (C_inf + W_inf) sigma_n), "
                        f"got {kappa}")
    return alpha, beta, kappa


def sat(u, alpha, beta):
    """sat_alpha^beta(u) = min(max(u, alpha), beta) (Eq. 1).

    Parameters
    ----------
    u : float or array_like
        The control before the actuator.
    alpha, beta : float or array_like
        The saturation's limits, ``alpha < beta``.

    Returns
    -------
    numpy.ndarray
        ``u`` clipped to [alpha, beta].
    """
    return np.clip(np.asarray(u, dtype=float), alpha, beta)


def h_gaussian(u, alpha, beta, kappa):
    """h_alpha^beta(u; kappa) for Gaussian noise, Eq. (4). Vectorised; sat at kappa = 0.

    Parameters
    ----------
    u : float or array_like
        The control before the actuator.
    alpha, beta : float or array_like
        The saturation's limits, ``alpha < beta``.
    kappa : float or array_like
        (C_inf + W_inf) sigma_n, the std of the noise the saturation sees; 0 gives sat.

    Returns
    -------
    numpy.ndarray
        h(u; kappa), broadcast over the arguments.
    """
    alpha, beta, kappa = _check(alpha, beta, kappa)
    return _smoothed(np.asarray(u, dtype=float), alpha, beta, kappa, _ramp_gauss, 1.0)


def h_uniform(u, alpha, beta, kappa):
    """h for zero-mean uniform noise of std kappa/(C_inf+W_inf) (closed form, see module).

    Parameters
    ----------
    u : float or array_like
        The control before the actuator.
    alpha, beta : float or array_like
        The saturation's limits, ``alpha < beta``.
    kappa : float or array_like
        (C_inf + W_inf) sigma_n, the std of the noise the saturation sees; 0 gives sat.

    Returns
    -------
    numpy.ndarray
        h(u; kappa) for uniform noise, broadcast over the arguments.
    """
    alpha, beta, kappa = _check(alpha, beta, kappa)
    return _smoothed(np.asarray(u, dtype=float), alpha, beta, kappa, _ramp_unif, _SQRT3)


def smoothed_saturation(u, alpha, beta, kappa, noise: str = "gaussian"):
    """h for ``noise`` in :data:`NOISE_KINDS`.

    Parameters
    ----------
    u : float or array_like
        The control before the actuator.
    alpha, beta : float or array_like
        The saturation's limits, ``alpha < beta``.
    kappa : float or array_like
        (C_inf + W_inf) sigma_n, the std of the noise the saturation sees; 0 gives sat.
    noise : {"gaussian", "uniform"}
        The noise's distribution.

    Returns
    -------
    numpy.ndarray
        h(u; kappa) (Eq. 4 for Gaussian noise), broadcast over the arguments.

    Raises
    ------
    NiteError
        ``alpha >= beta``, a negative or non-finite ``kappa``, or an unknown ``noise``.
    """
    if noise == "gaussian":
        return h_gaussian(u, alpha, beta, kappa)
    if noise == "uniform":
        return h_uniform(u, alpha, beta, kappa)
    raise NiteError(f"unknown noise kind {noise!r}: choose one of {', '.join(NOISE_KINDS)}")


def dh_du(u, alpha, beta, kappa, noise: str = "gaussian"):
    """d h / d u: the probability that u - c n lies in the linear region (alpha, beta).

    Parameters
    ----------
    u : float or array_like
        The control before the actuator.
    alpha, beta : float or array_like
        The saturation's limits, ``alpha < beta``.
    kappa : float or array_like
        (C_inf + W_inf) sigma_n, the std of the noise the saturation sees; 0 gives sat.
    noise : {"gaussian", "uniform"}
        The noise's distribution.

    Returns
    -------
    numpy.ndarray
        dh/du, in [0, 1], broadcast over the arguments.

    Raises
    ------
    NiteError
        ``alpha >= beta``, a negative or non-finite ``kappa``, or an unknown ``noise``.
    """
    alpha, beta, kappa = _check(alpha, beta, kappa)
    if noise not in NOISE_KINDS:
        raise NiteError(f"unknown noise kind {noise!r}: choose one of {', '.join(NOISE_KINDS)}")
    return _dh(np.asarray(u, dtype=float), alpha, beta, kappa, noise)


def h_expectation(u, alpha, beta, noise, gain: float = 1.0):
    """E[sat_alpha^beta(u - gain * n)] for n ~ ``noise`` (a frozen ``scipy.stats`` distribution).

    Integrated numerically over the noise's support with the saturation's kinks given to
    the quadrature as break points. With ``gain = C_inf + W_inf`` this is h(u; kappa).

    Parameters
    ----------
    u : float or array_like
        The control before the actuator.
    alpha, beta : float or array_like
        The saturation's limits, ``alpha < beta``.
    noise : scipy.stats frozen distribution
        The distribution of n.
    gain : float
        The factor of n at the saturation's input, C_inf + W_inf.

    Returns
    -------
    numpy.ndarray
        E[sat(u - gain n)], one value per entry of ``u``.
    """
    from scipy import integrate

    u = np.atleast_1d(np.asarray(u, dtype=float))
    out = np.empty_like(u)
    lo, hi = noise.support()
    for i, ui in enumerate(u):
        if gain == 0:
            out[i] = float(np.clip(ui, alpha, beta))
            continue
        # sat(ui - gain x) changes slope where ui - gain x = alpha or beta.
        kinks = sorted({(ui - alpha) / gain, (ui - beta) / gain})
        a = lo if np.isfinite(lo) else min(kinks[0], noise.ppf(1e-14)) - 10 * noise.std()
        b = hi if np.isfinite(hi) else max(kinks[-1], noise.ppf(1 - 1e-14)) + 10 * noise.std()
        pts = [a] + [k for k in kinks if a < k < b] + [b]
        total = 0.0
        def integrand(x, ui=ui):
            return np.clip(ui - gain * x, alpha, beta) * noise.pdf(x)

        for x0, x1 in zip(pts[:-1], pts[1:], strict=True):
            val, _ = integrate.quad(integrand, x0, x1, epsabs=1e-13, epsrel=1e-12, limit=200)
            total += val
        # mass outside [a, b] (infinite support) sits at the saturation limits
        tail_lo, tail_hi = noise.cdf(a), noise.sf(b)
        total += tail_lo * np.clip(ui - gain * a, alpha, beta) + tail_hi * np.clip(
            ui - gain * b, alpha, beta)
        out[i] = total
    return out
