"""nite: noise-induced tracking error in DOB loops with saturating actuators.

A reproduction of G. Na, N. H. Jo, Y. Eun, J. Franklin Inst. 356 (2019) 3922-3947.
"""

from .averaging import dh_du, h_expectation, h_gaussian, h_uniform, sat, smoothed_saturation
from .errors import (
                     AssumptionError,
                     DivergenceError,
                     ExpressionError,
                     LoopError,
                     NiteError,
                     NiteWarning,
                     SimulationError,
)
from .expr import parse_tf
from .loop import DOBLoop
from .realization import HallSensor, LoopRealization
from .simulation import SimulationResult, simulate
from .stability import LMIResult, assumption1
from .theory import SteadyState, assumption2, theorem1

__version__ = "0.1.0"

__all__ = [
    "DOBLoop", "LoopRealization", "HallSensor", "parse_tf",
    "sat", "h_gaussian", "h_uniform", "h_expectation", "smoothed_saturation", "dh_du",
    "theorem1", "assumption2", "SteadyState", "assumption1", "LMIResult",
    "simulate", "SimulationResult",
    "NiteError", "ExpressionError", "LoopError", "AssumptionError", "SimulationError",
    "DivergenceError", "NiteWarning",
]
