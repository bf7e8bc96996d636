"""The figure-data checks under their old import path: see
:mod:`nite.pipeline.reference.curves` (checking) and :mod:`nite.pipeline.results`
(``figure_data``, ``load_figure_data``: saving)."""

from .reference import (
    FigureCheck,
    draw_overlay,
    format_figure_table,
    load_figure_reference,
    run_figure_checks,
)
from .results import figure_data, load_figure_data

__all__ = ["run_figure_checks", "draw_overlay", "format_figure_table", "load_figure_reference",
           "load_figure_data", "figure_data", "FigureCheck"]
