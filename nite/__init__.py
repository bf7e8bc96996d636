"""nite: noise-induced tracking error in DOB loops with saturating actuators.

A reproduction of G. Na, N. H. Jo, Y. Eun, J. Franklin Inst. 356 (2019) 3922-3947.

The public names below are imported on first use (PEP 562), so that light tools such as
``python -m nite.pipeline.build params`` start without loading numba, python-control or cvxpy.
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

__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'nite' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + __all__)
