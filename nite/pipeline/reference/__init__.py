"""Checking recorded results against ``data/reference`` (``make check``, ``make accept``).

* :mod:`.data` — reading and validating reference files, the bounds on tolerances, the
  ``ReferenceError``, writing locks (a leaf);
* :mod:`.checks` — number checks (``Check``, :func:`run_checks`) and figure-data checks
  (``FigureCheck``, :func:`run_figure_checks`, :func:`draw_overlay`);
* :mod:`.accept` — re-locking (``make accept``, ``accept --quick``);
* :mod:`.selftest` — showing every check can fail;
* :mod:`.sensitivity` — measured tolerances (``make sensitivity``);
* :mod:`.__main__` — ``python -m nite.pipeline.reference check|accept|selftest|sensitivity``.

This package imports only the first three: the selftest and the sensitivity run notebooks
(:mod:`nite.pipeline.build`), which the report, importing this package, must not pull in.
What a notebook saves is :mod:`nite.pipeline.results`, which imports none of this.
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
