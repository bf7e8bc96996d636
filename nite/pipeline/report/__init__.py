"""The report: every executed notebook in one HTML file (offline) and, where a browser is
found, one PDF.

``python -m nite.pipeline.report`` reads ``build/executed/*.ipynb``, ``reports/results/`` and
``reports/figures/``, runs the reference checks, writes ``reports/report.html`` and
``reports/report.pdf``, and ends with one line naming each failing notebook and the kind of
check (also recorded in ``build/verdict.json``; :func:`read_verdict`). Exit 0 when every
check passes, 1 when one failed or is missing, 2 on an error.

* ``checks``: the check tables (figure-data checks with drift overlays), the links between
  checks and figures, the status banner and the verdict line.
* ``provenance``: commit, versions, environment, per-notebook times and parameters.
* ``html``: nbconvert's HTML exporter with the ``nite_report`` template (MathJax 3
  inlined, nothing loaded from a network), the table of contents and the figures' alt text.
* ``pdf``: headless Chromium's ``--print-to-pdf`` after MathJax typeset (every collapsed
  section opened for print), its ``--dump-dom`` for MathJax's errors, bookmarks for every
  table-of-contents entry with pypdf, and text measurements for the layout tests. Without a
  browser the HTML is still written, one line says how to get the PDF, and an older PDF is
  renamed ``report.stale.pdf`` so it cannot pass for current.
* ``step``: the report step; every file is written under a temporary name beside its
  target and moved into place only when complete, so a failed render leaves the last good
  report intact. ``verdict``: the record of the step's verdict.
"""

import importlib

from ...errors import NiteError, exit_on_import_failure

#: where each name lives: imported on first use, so that reading the verdict
#: (:func:`read_verdict`, for the driver) does not import nbconvert and the checks
_WHERE = {"main": "step", "render": "step", "Rendered": "step",
          "stale_pdf_path": "step", "read_verdict": "verdict", "verdict_line": "checks",
          "render_html": "html", "TocEntry": "html", "mathjax_js": "html",
          "page_resources": "html", "PAPER": "html", "MARGIN_MM": "html",
          "execution_seconds": "provenance",
          **dict.fromkeys(("BROWSERS", "find_chromium", "print_pdf", "dump_dom",
                           "mathjax_errors", "add_outline", "pdf_outline", "pdf_words",
                           "text_overflow", "short_pages"), "pdf")}

__all__ = [*_WHERE, "NiteError"]


def __getattr__(name):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    try:                # a venv missing a package: one line and "run make install", exit 2
        module = importlib.import_module(f".{_WHERE[name]}", __name__)
    except ImportError as exc:
        raise exit_on_import_failure(exc, "report", __name__) from None
    return getattr(module, name)
