"""The report: every executed notebook in one HTML file (offline) and, where a browser is
found, one PDF.

``python -m nite.pipeline.report`` reads ``build/executed/*.ipynb``, ``reports/results/`` and
``reports/figures/``, runs the reference checks, writes ``reports/report.html`` and
``reports/report.pdf``, and ends with one line naming each failing notebook and the kind of
check (also recorded in ``build/verdict.json``). Exit 0 when every check passes, 1 when one
failed or is missing, 2 on an error.

* ``checks``: the check tables, the links between checks and figures, the status banner
  and the verdict line. ``provenance``: commit, versions, environment, per-notebook times.
* ``html``: nbconvert's HTML exporter with the ``nite_report`` template (MathJax 3 inlined,
  nothing loaded from a network), the table of contents and the figures' alt text.
* ``pdf``: headless Chromium's ``--print-to-pdf`` (every collapsed section opened for
  print, MathJax's errors carried back), bookmarks with pypdf, text measurements for the
  layout tests. Without a browser the HTML is still written, one line says how to get the
  PDF, and an older PDF is renamed ``report.stale.pdf`` so it cannot pass for current.
* ``step``: the step; every file is written under a temporary name beside its target and
  moved into place only when complete, so a failed render leaves the last good report.
"""

import importlib

from ...errors import NiteError, exit_on_import_failure

#: where each name lives, imported on first use: ``python -m`` imports this package before
#: ``__main__`` can turn a missing package into one line
_WHERE = {**dict.fromkeys(("main", "render", "Rendered", "stale_pdf_path"), "step"),
          **dict.fromkeys(("render_html", "TocEntry", "mathjax_js", "page_resources", "PAPER",
                           "MARGIN_MM"), "html"),
          **dict.fromkeys(("BROWSERS", "find_chromium", "print_pdf", "dump_dom",
                           "mathjax_errors", "add_outline", "pdf_outline", "pdf_words",
                           "text_overflow", "short_pages"), "pdf"),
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
