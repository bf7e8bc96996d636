"""Scalar kernels of the saturation and its noise-averaged versions (numba, one source).

Both closed forms are written through the ramp expectation E[(m + noise)^+] and the
identities  sat(x) = alpha + (x - alpha)^+ - (x - beta)^+ = beta - (beta - x)^+ + (alpha - x)^+ ;
the first is used below the midpoint, the second above, so no term ever grows with |u|
and nothing cancels catastrophically for |u|/kappa large.

``erfc`` and ``exp`` are :mod:`nite._libm`'s (IEEE-exact operations only), not libm's:
glibc picks an FMA or a non-FMA variant of them by CPU, which moved the averaged loop's
last bits on a CPU without FMA/AVX2.
"""

import math

import numba

from nite._libm import erfc, exp, stamp_caches

__all__ = ["sat_scalar", "h_gauss_scalar", "h_unif_scalar", "nonlin_scalar",
           "dh_gauss_scalar", "dh_unif_scalar"]

_SQRT2 = math.sqrt(2.0)
_INV_SQRT2PI = 1.0 / math.sqrt(2.0 * math.pi)
_SQRT3 = math.sqrt(3.0)

jit = numba.njit(cache=True, nogil=True, inline="always")


@jit
def sat_scalar(u, alpha, beta):
    """sat_alpha^beta(u) of Eq. (1)."""
    return min(max(u, alpha), beta)


@jit
def _ramp_gauss(m, kappa):
    """E[(m + kappa Z)^+], Z ~ N(0, 1): m Phi(m/kappa) + kappa phi(m/kappa)."""
    if m > 38.0 * kappa:  # Phi(z) = 1 and phi(z) = 0 to double precision
        return m
    if m < -38.0 * kappa:
        return 0.0
    z = m / kappa
    return m * 0.5 * erfc(-z / _SQRT2) + kappa * _INV_SQRT2PI * exp(-0.5 * z * z)


@jit
def _ramp_unif(m, a):
    """E[(m + a U)^+], U ~ U(-1, 1)."""
    if m >= a:
        return m
    if m <= -a:
        return 0.0
    return (m + a) * (m + a) / (4.0 * a)


@jit
def h_gauss_scalar(u, alpha, beta, kappa):
    """h_alpha^beta(u; kappa) of Eq. (4): E[sat(u - c n)], c n ~ N(0, kappa^2)."""
    if kappa <= 0.0:
        return min(max(u, alpha), beta)
    if u <= 0.5 * (alpha + beta):
        return alpha + _ramp_gauss(u - alpha, kappa) - _ramp_gauss(u - beta, kappa)
    return beta - _ramp_gauss(beta - u, kappa) + _ramp_gauss(alpha - u, kappa)


@jit
def h_unif_scalar(u, alpha, beta, kappa):
    """E[sat(u - c n)] for c n uniform on [-sqrt(3) kappa, sqrt(3) kappa] (std kappa)."""
    if kappa <= 0.0:
        return min(max(u, alpha), beta)
    a = _SQRT3 * kappa
    if u <= 0.5 * (alpha + beta):
        return alpha + _ramp_unif(u - alpha, a) - _ramp_unif(u - beta, a)
    return beta - _ramp_unif(beta - u, a) + _ramp_unif(alpha - u, a)


@jit
def dh_gauss_scalar(u, alpha, beta, kappa):
    """d h / d u = P(alpha < u - c n < beta) for Gaussian noise."""
    if kappa <= 0.0:
        return 1.0 if alpha < u < beta else 0.0
    return 0.5 * (erfc((alpha - u) / (_SQRT2 * kappa))
                  - erfc((beta - u) / (_SQRT2 * kappa)))


@jit
def dh_unif_scalar(u, alpha, beta, kappa):
    """d h / d u for uniform noise: the overlap of [u - a, u + a] with [alpha, beta] over 2a."""
    if kappa <= 0.0:
        return 1.0 if alpha < u < beta else 0.0
    a = _SQRT3 * kappa
    lo = max(u - a, alpha)
    hi = min(u + a, beta)
    return max(hi - lo, 0.0) / (2.0 * a)


@jit
def nonlin_scalar(kind, u, alpha, beta, kappa):
    """0: sat (Fig. 1); 1: Gaussian h (Fig. 5); 2: uniform h."""
    if kind == 0:
        return min(max(u, alpha), beta)
    if kind == 1:
        return h_gauss_scalar(u, alpha, beta, kappa)
    return h_unif_scalar(u, alpha, beta, kappa)


# they inline nite._libm's erfc and exp (and its nite._philox bit casts)
stamp_caches((sat_scalar, _ramp_gauss, _ramp_unif, h_gauss_scalar, h_unif_scalar,
              dh_gauss_scalar, dh_unif_scalar, nonlin_scalar),
             ("_hfun.py", "_libm.py", "_philox.py"))
