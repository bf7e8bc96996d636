"""Every path the project uses, defined once. Nothing else builds paths.

The project root is the checkout (the folder holding ``notebooks/`` and ``data/``). For a
non-editable install, where the package no longer sits inside the checkout, set
``NITE_ROOT`` to the checkout. Outputs go only below :data:`REPORTS` and :data:`BUILD`;
:func:`output_dir` refuses any other place.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

__all__ = [
    "ROOT", "PACKAGE", "TEMPLATES", "NOTEBOOKS", "LABS", "DATA", "REFERENCE", "FIGURE_REFERENCE",
    "QUICK_REFERENCE", "REPORTS", "FIGURES", "RESULTS", "COURSE", "REPORT_HTML", "REPORT_PDF",
    "BENCH_JSON", "BUILD", "EXECUTED", "FAILED", "PARAMS", "STAGING", "LOCK",
    "MANIFESTS", "VERDICT",
    "notebook_path", "notebook_names", "check_notebook", "output_dir",
    "scratch_dir", "sweep_scratch",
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
LOCK = BUILD / "build.lock"
#: what each notebook's last successful execution wrote, with digests (``<nb>.json``)
MANIFESTS = BUILD / "manifests"
#: the checks' verdict of the report last rendered (its exit status and the report's digest)
VERDICT = BUILD / "verdict.json"


#: what a notebook's name looks like: ``03_theorem`` (no separators, no dots, bounded)
NOTEBOOK_NAME = re.compile(r"[0-9][0-9A-Za-z_-]{0,63}")


def notebook_path(notebook: str, notebooks_dir: Path | None = None) -> Path:
    """``notebooks/<notebook>.ipynb`` (no check that it exists).

    Raises
    ------
    NiteError
        ``notebook`` is not a notebook's name (a path, a dot, a separator, too long): a name
        never builds a path outside the notebooks folder.
    """
    if not isinstance(notebook, str) or not NOTEBOOK_NAME.fullmatch(notebook):
        from ..errors import NiteError

        raise NiteError(f"{str(notebook)[:60]!r} is not a notebook name (like 03_theorem)")
    return Path(notebooks_dir or NOTEBOOKS) / f"{notebook}.ipynb"


def notebook_names(notebooks_dir: Path | None = None) -> list[str]:
    """The section notebooks, sorted (``notebooks/[0-9]*.ipynb``)."""
    d = Path(notebooks_dir or NOTEBOOKS)
    return sorted(p.stem for p in d.glob("[0-9]*.ipynb") if NOTEBOOK_NAME.fullmatch(p.stem))


def check_notebook(notebook, notebooks_dir: Path | None = None) -> str:
    """``notebook`` if it names an existing section notebook.

    Raises
    ------
    NiteError
        No such notebook; the message lists the valid names.
    """
    names = notebook_names(notebooks_dir)
    if not isinstance(notebook, str) or notebook not in names:
        from ..errors import NiteError
        from ..validate import show

        raise NiteError(f"no notebook {show(notebook, 60)}; valid: {', '.join(names)}")
    return notebook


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


# ---- scratch folders in the system's temporary folder --------------------------------------
# A process's own scratch (the browser's throw-away profile) goes to
# ``$TMPDIR/nite-<kind>-<pid>-XXXXXXXX``: the name says which process made it, so what a
# process killed outright (SIGKILL, OOM) could not remove is removed by the next of its kind.

_SCRATCH_KINDS = ("chromium",)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:          # another user's process
        return True
    except (OverflowError, ValueError):
        return False
    return True


def sweep_scratch(kind: str) -> list[Path]:
    """Remove the scratch folders of ``kind`` whose process is gone; return them.

    Only folders named as :func:`scratch_dir` names them, owned by this user, not links, and
    whose process id names no live process (a live process of another user counts as
    live; a reused id only leaves a folder for later).

    Raises
    ------
    ValueError
        ``kind`` is not one of the scratch kinds.
    """
    if kind not in _SCRATCH_KINDS:
        raise ValueError(f"scratch kind {kind!r} is not one of {', '.join(_SCRATCH_KINDS)}")
    removed = []
    pattern = re.compile(rf"nite-{kind}-(\d{{1,10}})-[A-Za-z0-9_]+")
    for p in Path(tempfile.gettempdir()).glob(f"nite-{kind}-*"):
        m = pattern.fullmatch(p.name)
        try:
            st = p.lstat()
        except OSError:
            continue
        if (m is None or not p.is_dir() or p.is_symlink() or st.st_uid != os.getuid()
                or _alive(int(m.group(1)))):
            continue
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


def scratch_dir(kind: str) -> Path:
    """A new private folder (mode 0700) for this process's scratch files of ``kind``
    (``"chromium"``), made after :func:`sweep_scratch` has removed the ones
    left by processes of that kind that are gone. The caller removes it when done."""
    sweep_scratch(kind)
    return Path(tempfile.mkdtemp(prefix=f"nite-{kind}-{os.getpid()}-"))
