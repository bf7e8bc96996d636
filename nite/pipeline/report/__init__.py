"""The report: every executed notebook in one offline HTML file and, where a browser is
found, one PDF. ``python -m nite.pipeline.report`` runs the reference checks on
``build/executed/``, ``reports/results/`` and ``reports/figures/``, writes
``reports/report.html`` and ``.pdf`` and ends with one line naming each failing notebook and
kind of check (recorded in ``build/verdict.json``); exit 0 when every check passes, 1 when
one failed or is missing, 2 on an error.

``checks``: check tables, banner, verdict line; ``provenance``: commit, versions, times;
``html``: nbconvert with the ``nite_report`` template, table of contents; ``pdf``: headless
Chromium's ``--print-to-pdf``, pikepdf bookmarks; ``step``: the step,
every file written under a temporary name and moved into place only when complete.
"""

import importlib

from ...errors import NiteError, exit_on_import_failure

#: where each name lives, imported on first use: ``python -m`` imports this package before
#: ``__main__`` can turn a missing package into one line
_WHERE = {**dict.fromkeys(("main", "render", "Rendered"), "step"),
          **dict.fromkeys(("render_html", "TocEntry", "mathjax_js", "page_resources", "PAPER",
                           "MARGIN_MM"), "html"),
          **dict.fromkeys(("BROWSERS", "find_chromium", "print_pdf", "add_outline"), "pdf"),
          "verdict_line": "checks"}

__all__ = [*_WHERE, "NiteError"]


def __getattr__(name):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    try:
        module = importlib.import_module(f".{_WHERE[name]}", __name__)
    except ImportError as exc:
        raise exit_on_import_failure(exc, "report", __name__) from None
    return getattr(module, name)
