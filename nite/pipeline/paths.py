"""Every path the project uses, defined once. Nothing else builds paths.

The project root is the checkout (the folder holding ``notebooks/`` and ``data/``). For a
non-editable install, where the package no longer sits inside the checkout, set
``NITE_ROOT`` to the checkout. Outputs go only below :data:`REPORTS` and :data:`BUILD`;
:func:`output_dir` refuses any other place.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "ROOT", "PACKAGE", "TEMPLATES", "NOTEBOOKS", "LABS", "DATA", "REFERENCE", "FIGURE_REFERENCE",
    "QUICK_REFERENCE", "REPORTS", "FIGURES", "RESULTS", "COURSE", "REPORT_HTML", "REPORT_PDF",
    "BENCH_JSON", "BUILD", "EXECUTED", "FAILED", "PARAMS", "STAGING", "JUPYTER", "LOCK",
    "notebook_path", "output_dir",
]


def _root() -> Path:
    env = os.environ.get("NITE_ROOT")
    if env:
        return Path(env).expanduser().resolve()
    here = Path(__file__).resolve().parents[2]
    if (here / "notebooks").is_dir():
        return here
    return Path.cwd().resolve()


PACKAGE = Path(__file__).resolve().parent
TEMPLATES = PACKAGE / "templates"

ROOT = _root()
NOTEBOOKS = ROOT / "notebooks"
LABS = NOTEBOOKS / "labs"
DATA = ROOT / "data"
REFERENCE = DATA / "reference"
FIGURE_REFERENCE = REFERENCE / "figures"
QUICK_REFERENCE = REFERENCE / "quick"

REPORTS = ROOT / "reports"
FIGURES = REPORTS / "figures"
RESULTS = REPORTS / "results"
COURSE = REPORTS / "course"
REPORT_HTML = REPORTS / "report.html"
REPORT_PDF = REPORTS / "report.pdf"
BENCH_JSON = REPORTS / "bench.json"

BUILD = ROOT / "build"
EXECUTED = BUILD / "executed"
FAILED = BUILD / "failed"
PARAMS = BUILD / "params"
STAGING = BUILD / "staging"
JUPYTER = BUILD / "jupyter"
LOCK = BUILD / "build.lock"


def notebook_path(notebook: str, notebooks_dir: Path | None = None) -> Path:
    """``notebooks/<notebook>.ipynb`` (no check that it exists)."""
    return Path(notebooks_dir or NOTEBOOKS) / f"{notebook}.ipynb"


def output_dir(path, what: str = "output folder") -> Path:
    """``path`` resolved, if it lies inside ``reports/`` or ``build/`` (or a temporary
    folder of the test suite, see ``NITE_EXTRA_OUTPUT``); otherwise a ``NiteError``.

    Raises
    ------
    NiteError
        The folder lies outside the build's own folders.
    """
    from ..errors import NiteError

    p = Path(path).expanduser().resolve()
    allowed = [REPORTS.resolve(), BUILD.resolve()]
    extra = os.environ.get("NITE_EXTRA_OUTPUT")
    if extra:
        allowed += [Path(e).resolve() for e in extra.split(os.pathsep) if e]
    if not any(p == a or a in p.parents for a in allowed):
        raise NiteError(f"{what} {str(p)[:200]} is outside reports/ and build/: outputs stay "
                        "inside the build's own folders")
    return p
