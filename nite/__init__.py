"""nite: noise-induced tracking error in DOB loops with saturating actuators.

A reproduction of G. Na, N. H. Jo, Y. Eun, J. Franklin Inst. 356 (2019) 3922-3947.

The public names below, and the science modules, are imported on first use (PEP 562), so
that ``import nite`` and light tools such as the CLI's ``--help`` start without loading numba,
python-control, cvxpy, scipy or matplotlib; each of those loads in the function that needs it.
"""

from importlib import import_module

__version__ = "0.1.0"

_EXPORTS = {
    "DOBLoop": "loop", "LoopRealization": "realization", "HallSensor": "realization",
    "parse_tf": "expr", "Rational": "expr", "parse_rational": "expr",
    "local_stability": "local", "internal_findings": "local", "LocalStability": "local",
    "assess": "guidelines", "with_integral_action": "guidelines",
    "with_strictly_proper_w": "guidelines",
    "sat": "averaging", "h_gaussian": "averaging", "h_uniform": "averaging",
    "h_expectation": "averaging", "smoothed_saturation": "averaging", "dh_du": "averaging",
    "theorem1": "theory", "assumption2": "theory", "SteadyState": "theory",
    "assumption1": "stability", "LMIResult": "stability",
    "simulate": "simulation", "SimulationResult": "simulation",
    "NiteError": "errors", "NiteTypeError": "errors", "ExpressionError": "errors",
    "LoopError": "errors",
    "AssumptionError": "errors", "SimulationError": "errors", "DivergenceError": "errors",
    "NiteWarning": "errors",
}

#: the science modules, also reachable as attributes (``nite.paper.eq3()``) after ``import nite``
_SUBMODULES = ("averaging", "expr", "gains", "guidelines", "local", "loop", "mimo", "noise",
               "paper", "realization", "simulation", "stability", "stats", "sweep", "theory",
               "timing", "validate")

__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    elif name in _SUBMODULES:
        value = import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'nite' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__) | set(_SUBMODULES))
