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
* ``render``: every file is written under a temporary name beside its target and moved
  into place only when complete, so a failed render leaves the last good report intact.
"""

from ...errors import NiteError, exit_on_import_failure

try:                    # a venv missing a package: one line and "run make install", exit 2
    from .checks import verdict_line
    from .html import MARGIN_MM, PAPER, TocEntry, mathjax_js, page_resources, render_html
    from .pdf import (
        BROWSERS,
        add_outline,
        dump_dom,
        find_chromium,
        mathjax_errors,
        pdf_outline,
        pdf_words,
        print_pdf,
        short_pages,
        text_overflow,
    )
    from .provenance import execution_seconds
    from .render import Rendered, main, read_verdict, render, stale_pdf_path
except ImportError as _exc:
    raise exit_on_import_failure(_exc, "report", __name__) from None

__all__ = ["main", "render", "render_html", "read_verdict", "verdict_line", "Rendered",
           "TocEntry", "mathjax_js", "page_resources", "find_chromium", "print_pdf",
           "dump_dom", "mathjax_errors", "add_outline", "pdf_outline", "pdf_words",
           "text_overflow", "short_pages", "stale_pdf_path", "execution_seconds", "BROWSERS",
           "PAPER", "MARGIN_MM", "NiteError"]
