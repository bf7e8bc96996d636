"""Statistics of Monte Carlo estimates, defined once (the 95 % interval, the standard error).

Every interval nite reports, in tables, figures and reference checks, comes from here.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Z95", "ci95_halfwidth", "ci95"]

#: the two-sided 95 % quantile of the standard normal distribution
Z95 = 1.959963984540054


def ci95_halfwidth(stderr):
    """Half-width of the normal-approximation 95 % interval: ``Z95 * stderr``.

    Parameters
    ----------
    stderr : float or array_like
        Standard errors of the mean.

    Returns
    -------
    numpy.ndarray
        ``Z95 * stderr``, elementwise.
    """
    return Z95 * np.asarray(stderr, dtype=float)


def ci95(mean, stderr):
    """``[..., (lo, hi)]``: the 95 % interval ``mean -+ Z95 * stderr``.

    Parameters
    ----------
    mean : float or array_like
        The estimates.
    stderr : float or array_like
        Their standard errors, broadcast against ``mean``.

    Returns
    -------
    numpy.ndarray
        The intervals, ``(..., 2)``: lower and upper ends in the last axis.
    """
    mean = np.asarray(mean, dtype=float)
    half = ci95_halfwidth(stderr)
    return np.stack([mean - half, mean + half], axis=-1)
