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

import numba
import numpy as np
from scipy import integrate

from . import _hfun
from .errors import NiteError

__all__ = ["sat", "h_gaussian", "h_uniform", "h_expectation", "smoothed_saturation",
           "dh_du", "NOISE_KINDS"]

NOISE_KINDS = ("gaussian", "uniform")

_SIG = ["float64(float64, float64, float64, float64)"]
_h_gauss = numba.vectorize(_SIG, cache=True)(_hfun.h_gauss_scalar.py_func)
_h_unif = numba.vectorize(_SIG, cache=True)(_hfun.h_unif_scalar.py_func)
_dh_gauss = numba.vectorize(_SIG, cache=True)(_hfun.dh_gauss_scalar.py_func)
_dh_unif = numba.vectorize(_SIG, cache=True)(_hfun.dh_unif_scalar.py_func)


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
    """sat_alpha^beta(u) = min(max(u, alpha), beta) (Eq. 1)."""
    return np.clip(np.asarray(u, dtype=float), alpha, beta)


def h_gaussian(u, alpha, beta, kappa):
    """h_alpha^beta(u; kappa) for Gaussian noise, Eq. (4). Vectorised; sat at kappa = 0."""
    alpha, beta, kappa = _check(alpha, beta, kappa)
    return _h_gauss(np.asarray(u, dtype=float), alpha, beta, kappa)


def h_uniform(u, alpha, beta, kappa):
    """h for zero-mean uniform noise of std kappa/(C_inf+W_inf) (closed form, see module)."""
    alpha, beta, kappa = _check(alpha, beta, kappa)
    return _h_unif(np.asarray(u, dtype=float), alpha, beta, kappa)


def smoothed_saturation(u, alpha, beta, kappa, noise: str = "gaussian"):
    """h for ``noise`` in :data:`NOISE_KINDS`."""
    if noise == "gaussian":
        return h_gaussian(u, alpha, beta, kappa)
    if noise == "uniform":
        return h_uniform(u, alpha, beta, kappa)
    raise NiteError(f"unknown noise kind {noise!r}: choose one of {', '.join(NOISE_KINDS)}")


def dh_du(u, alpha, beta, kappa, noise: str = "gaussian"):
    """d h / d u: the probability that u - c n lies in the linear region (alpha, beta)."""
    alpha, beta, kappa = _check(alpha, beta, kappa)
    fn = {"gaussian": _dh_gauss, "uniform": _dh_unif}.get(noise)
    if fn is None:
        raise NiteError(f"unknown noise kind {noise!r}: choose one of {', '.join(NOISE_KINDS)}")
    return fn(np.asarray(u, dtype=float), alpha, beta, kappa)


def h_expectation(u, alpha, beta, noise, gain: float = 1.0):
    """E[sat_alpha^beta(u - gain * n)] for n ~ ``noise`` (a frozen ``scipy.stats`` distribution).

    Integrated numerically over the noise's support with the saturation's kinks given to
    the quadrature as break points. With ``gain = C_inf + W_inf`` this is h(u; kappa).
    """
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
