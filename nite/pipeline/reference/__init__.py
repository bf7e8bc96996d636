"""Checking recorded results against ``data/reference`` (``make check``, ``make accept``).

:mod:`.data` reads and validates reference files and bounds their tolerances (a leaf);
:mod:`.checks` holds the number and figure-data checks; :mod:`.accept` re-locks;
:mod:`.selftest` shows every check can fail; :mod:`.sensitivity` measures tolerances;
:mod:`.__main__` is the command line. This package imports only the first three: the
selftest and the sensitivity run notebooks, which the report, importing this, must not.
"""

from .accept import accept, accept_quick, lock_figure
from .checks import (
    Check,
    FigureCheck,
    compare_figure,
    draw_overlay,
    format_figure_table,
    format_table,
    run_checks,
    run_figure_checks,
    verdict_exit_code,
)
from .data import (
    FLOOR_ULPS,
    K_STDERR,
    SPREAD_MULTIPLE,
    ReferenceError,
    format_value,
    load_figure_reference,
    load_reference,
    sensitivity_tolerance,
    series_tolerance_problem,
    tolerance_problem,
)

__all__ = ["run_checks", "run_figure_checks", "verdict_exit_code", "format_value",
           "format_table", "format_figure_table", "draw_overlay", "Check", "FigureCheck",
           "ReferenceError", "load_reference", "load_figure_reference", "compare_figure",
           "accept", "accept_quick", "lock_figure", "tolerance_problem",
           "sensitivity_tolerance", "series_tolerance_problem", "SPREAD_MULTIPLE",
           "FLOOR_ULPS", "K_STDERR"]
