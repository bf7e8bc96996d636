"""Exceptions, grouped by area. Every message says what is wrong and how to fix it.

All of them derive from :class:`ValueError`, so ``except ValueError`` catches any
bad-input error from nite; the command line turns them into one line on stderr
and exit status 2.
"""

__all__ = [
    "NiteError",
    "NiteTypeError",
    "ExpressionError",
    "LoopError",
    "AssumptionError",
    "SimulationError",
    "DivergenceError",
    "NiteWarning",
]


class NiteError(ValueError):
    """Base class of every error nite raises on purpose."""


class NiteTypeError(NiteError, TypeError):
    """An argument of the wrong type (a string where a number belongs, a fraction where a
    whole number does). Also a ``TypeError``, so ``except TypeError`` catches it."""


class ExpressionError(NiteError):
    """A transfer-function expression is malformed or not plain arithmetic in ``s``."""


class LoopError(NiteError):
    """The loop (P, Pn, C, Q, limits) cannot be a DOB loop of the paper's Fig. 1."""


class AssumptionError(NiteError):
    """A hypothesis of Theorem 1 (Assumption 2, Eq. 9, or C0P0 + W0P0 > 0) fails."""


class SimulationError(NiteError):
    """The simulation was asked for something it cannot do (bad dt, horizon, runs...)."""


class DivergenceError(SimulationError):
    """The simulated state left every bound: the loop is unstable for these inputs."""


class NiteWarning(UserWarning):
    """Something is allowed but suspicious (a relative-degree mismatch, a coarse dt)."""
