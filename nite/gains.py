"""Exact limits of SISO transfer functions: dc gain (s -> 0), high-frequency gain (s -> inf).

The paper writes X0 = lim_{s->0} X(s) and X_inf = lim_{s->inf} X(s) (Theorem 1).  A pole at
the origin is an infinite dc gain, returned as ``±inf``, never as a large finite number:
the count of zero roots in numerator and denominator decides, as in the limit itself.

Every function takes a :class:`nite.expr.Rational` (numpy polynomials, no python-control
needed) or a python-control SISO ``TransferFunction``.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import LoopError

__all__ = ["poly", "dc_gain", "hf_gain", "relative_degree", "origin_poles"]

_RTOL = 1e-12


def poly(sys) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of a SISO transfer function, leading zeros removed.

    Parameters
    ----------
    sys : Rational or control.TransferFunction
        A SISO transfer function.

    Returns
    -------
    num, den : numpy.ndarray
        The coefficients, highest power first; a zero numerator is [0.0].
    """
    num, den = sys.num, sys.den
    if not isinstance(num, np.ndarray):        # python-control: num[0][0]
        num, den = num[0][0], den[0][0]
    num = np.trim_zeros(np.atleast_1d(np.asarray(num, dtype=float)), "f")
    den = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)), "f")
    if num.size == 0:
        num = np.zeros(1)
    return num, den


def _trailing_zeros(c: np.ndarray, exact: bool = False) -> int:
    """Zero roots of a polynomial: trailing coefficients that are 0 (``exact``: the
    coefficients are a Rational's, rounded from exact values, so a zero is a true zero and
    1e-13 is not one) or below 1e-12 of the largest (python-control's float coefficients)."""
    scale = np.max(np.abs(c)) if c.size else 0.0
    if scale == 0.0:
        return 0
    k = 0
    for value in c[::-1]:
        if (value != 0.0) if exact else (abs(value) > _RTOL * scale):
            break
        k += 1
    return k


def origin_poles(sys) -> int:
    """Net number of poles at s = 0 (negative for zeros at the origin).

    Parameters
    ----------
    sys : Rational or control.TransferFunction
        A SISO transfer function.

    Returns
    -------
    int
        Poles at s = 0 less zeros at s = 0 (the zero function has none).
    """
    num, den = poly(sys)
    if not np.any(num):
        return 0
    exact = hasattr(sys, "qnum")
    return _trailing_zeros(den, exact) - _trailing_zeros(num, exact)


def dc_gain(sys) -> float:
    """lim_{s->0} sys(s): finite, 0, or ±inf for a net pole at the origin.

    Parameters
    ----------
    sys : Rational or control.TransferFunction
        A SISO transfer function.

    Returns
    -------
    float
        X0 of Theorem 1: finite, 0, or ±inf for a net pole at the origin.
    """
    num, den = poly(sys)
    if not np.any(num):
        return 0.0
    exact = hasattr(sys, "qnum")
    kn, kd = _trailing_zeros(num, exact), _trailing_zeros(den, exact)
    lead_n, lead_d = num[len(num) - 1 - kn], den[len(den) - 1 - kd]
    if kn > kd:
        return 0.0
    if kn < kd:
        return math.copysign(math.inf, lead_n / lead_d)
    return float(lead_n / lead_d)


def relative_degree(sys) -> int:
    """deg(den) - deg(num); negative means improper.

    Parameters
    ----------
    sys : Rational or control.TransferFunction
        A SISO transfer function.

    Returns
    -------
    int
        deg(den) - deg(num); a very large number for the zero function.
    """
    num, den = poly(sys)
    if not np.any(num):
        return 10**6  # the zero function is as proper as it gets
    return (len(den) - 1) - (len(num) - 1)


def hf_gain(sys, name: str = "system") -> float:
    """lim_{s->inf} sys(s): the direct feedthrough. Improper systems are an error.

    Parameters
    ----------
    sys : Rational or control.TransferFunction
        A SISO transfer function.
    name : str
        The system's name, for the message.

    Returns
    -------
    float
        X_inf of Theorem 1 (0 for a strictly proper system).

    Raises
    ------
    LoopError
        The system is improper.
    """
    num, den = poly(sys)
    rd = relative_degree(sys)
    if rd < 0:
        raise LoopError(
            f"{name} is improper (relative degree {rd}): its limit at s->inf is infinite")
    if rd > 0:
        return 0.0
    return float(num[0] / den[0])
