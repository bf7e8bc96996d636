"""Checking recorded results against ``data/reference`` (``make check``, ``make accept``).

* :mod:`.data` — reading and validating reference files, the bounds on tolerances, the
  ``ReferenceError``, writing locks (a leaf);
* :mod:`.numbers` — number checks (``Check``, :func:`run_checks`);
* :mod:`.curves` — figure-data checks (``FigureCheck``, :func:`run_figure_checks`, overlays);
* :mod:`.accept` — re-locking (``make accept``, ``accept --quick``);
* :mod:`.selftest` — showing every check can fail;
* :mod:`.sensitivity` — measured tolerances (``make sensitivity``);
* :mod:`.__main__` — ``python -m nite.pipeline.reference check|accept|selftest|sensitivity``.

This package imports only the first four: the selftest and the sensitivity run notebooks
(:mod:`nite.pipeline.build`), which the report, importing this package, must not pull in.

What a notebook saves (results, figure data) is :mod:`nite.pipeline.results`, which imports
none of this; drawing is :mod:`nite.plotting`.
"""

from ..results import load_figure_data  # saved by results, read by the checks
from .accept import accept, accept_figures, accept_quick, lock_figure
from .curves import (
    FigureCheck,
    compare_figure,
    draw_overlay,
    format_figure_table,
    run_figure_checks,
)
from .data import (
    FLOOR_ULPS,
    K_STDERR,
    SCHEMA_PATH,
    SPREAD_MULTIPLE,
    ReferenceError,
    format_value,
    load_figure_reference,
    load_reference,
    read_reference_json,
    sensitivity_problem,
    sensitivity_tolerance,
    series_tolerance_problem,
    tolerance_problem,
    validate_reference,
)
from .numbers import (
    Check,
    check_rows,
    environment_notes,
    format_table,
    run_checks,
    verdict_exit_code,
)

__all__ = ["run_checks", "check_rows", "format_value", "format_table", "verdict_exit_code",
           "environment_notes", "Check", "FigureCheck", "ReferenceError", "read_reference_json",
           "validate_reference", "load_reference", "load_figure_reference", "load_figure_data",
           "run_figure_checks", "compare_figure", "format_figure_table", "draw_overlay",
           "accept", "accept_quick", "accept_figures", "lock_figure",
           "tolerance_problem", "sensitivity_tolerance", "sensitivity_problem",
           "series_tolerance_problem", "SCHEMA_PATH", "SPREAD_MULTIPLE", "FLOOR_ULPS",
           "K_STDERR"]

