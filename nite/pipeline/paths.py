"""Every path the project uses, defined once. Nothing else builds paths.

The root is the checkout (the folder holding ``notebooks/`` and ``data/``); for an install
outside the checkout set ``NITE_ROOT`` to it. Outputs go only below :data:`REPORTS` and
:data:`BUILD`: :func:`output_dir` refuses any other place.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
import stat
from pathlib import Path

from ..errors import NiteError

__all__ = ["read_file", "write_atomic", "remove_dead", "uninterrupted", "report_digests",
           "verdict_checksum", "ROOT", "PACKAGE", "TEMPLATES", "NOTEBOOKS", "LABS", "DATA",
           "REFERENCE", "FIGURE_REFERENCE", "QUICK_REFERENCE", "REPORTS", "FIGURES", "RESULTS",
           "COURSE", "REPORT_HTML", "REPORT_PDF", "BENCH_JSON", "BUILD", "EXECUTED", "FAILED",
           "PARAMS", "STAGING", "LOCK", "LOCKS", "RENDER_STAMP", "MANIFESTS", "VERDICT",
           "NOTEBOOK_NAME", "notebook_path", "notebook_names", "check_notebook", "output_dir"]


def _root() -> Path:
    if os.environ.get("NITE_ROOT"):
        return Path(os.environ["NITE_ROOT"]).expanduser().resolve()
    here = Path(__file__).resolve().parents[2]
    return here if (here / "notebooks").is_dir() else Path.cwd().resolve()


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
LOCKS = BUILD / "locks"             # <nb>.lock: held while a build executes it
RENDER_STAMP = BUILD / "render.stamp"   # touched to have make render the report again
MANIFESTS = BUILD / "manifests"     # <nb>.json: what its last run wrote, with digests
VERDICT = BUILD / "verdict.json"    # the report's verdict, with the report's digest

#: what a notebook's name looks like: ``03_theorem`` (no separators, no dots, bounded)
NOTEBOOK_NAME = re.compile(r"[0-9][0-9A-Za-z_-]{0,63}")


def notebook_path(notebook: str, notebooks_dir: Path | None = None) -> Path:
    """``notebooks/<notebook>.ipynb``, not checked to exist; a NiteError when ``notebook`` is
    not a notebook's name (a path, a dot, a separator, too long), so that a name never builds
    a path outside the notebooks folder."""
    if not isinstance(notebook, str) or not NOTEBOOK_NAME.fullmatch(notebook):
        raise NiteError(f"{str(notebook)[:60]!r} is not a notebook name (like 03_theorem)")
    return Path(notebooks_dir or NOTEBOOKS) / f"{notebook}.ipynb"


def notebook_names(notebooks_dir: Path | None = None) -> list[str]:
    """The section notebooks, sorted (``notebooks/[0-9]*.ipynb``)."""
    d = Path(notebooks_dir or NOTEBOOKS)
    return sorted(p.stem for p in d.glob("[0-9]*.ipynb") if NOTEBOOK_NAME.fullmatch(p.stem))


def check_notebook(notebook, notebooks_dir: Path | None = None) -> str:
    """``notebook`` if it names an existing section notebook, else a NiteError listing the
    valid names."""
    names = notebook_names(notebooks_dir)
    if not isinstance(notebook, str) or notebook not in names:
        from ..validate import show

        raise NiteError(f"no notebook {show(notebook, 60)}; valid: {', '.join(names)}")
    return notebook


def output_dir(path, what: str = "output folder") -> Path:
    """``path`` resolved, if it lies inside ``reports/`` or ``build/`` (or a folder of
    ``NITE_EXTRA_OUTPUT``, the test suite's temporary folders); otherwise a NiteError."""
    p = Path(path).expanduser().resolve()
    extra = [Path(e) for e in os.environ.get("NITE_EXTRA_OUTPUT", "").split(os.pathsep) if e]
    allowed = [a.resolve() for a in (REPORTS, BUILD, *extra)]
    if not any(p == a or a in p.parents for a in allowed):
        raise NiteError(f"{what} {str(p)[:200]} is outside reports/ and build/: outputs stay "
                        "inside the build's own folders")
    return p


def read_file(path, limit: int = 256 << 20) -> bytes:
    """The bytes of ``path`` when it is a regular file of at most ``limit`` bytes; else an
    OSError that says what stands there, at once: a FIFO, a device or a folder put where
    the build keeps a file is neither waited on nor read without end."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        kind = "a folder" if stat.S_ISDIR(mode) else "not a regular file"
        raise OSError(errno.EINVAL, f"{kind} where a file belongs", str(path))
    with open(fd, "rb") as fh:
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise OSError(errno.EFBIG, f"larger than {limit} bytes", str(path))
    return data


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all: into ``.<name>.<pid>.tmp`` beside it,
    then renamed over it (what a killed writer leaves, :func:`remove_dead` and the build's
    debris sweep remove)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        try:
            tmp.replace(path)
        except IsADirectoryError:         # the error names the temporary file: name the path
            raise IsADirectoryError(errno.EISDIR, "is a folder", str(path)) from None
    finally:
        tmp.unlink(missing_ok=True)


def uninterrupted(cleanup) -> None:
    """Run ``cleanup()`` (which must be safe to run again) to its end: a stop by SIGINT or
    SIGTERM (a KeyboardInterrupt) during it starts it again, and is raised once it is done,
    so that repeated signals cannot leave half of what it removes behind."""
    stop = None
    while True:
        try:
            cleanup()
            break
        except KeyboardInterrupt as exc:
            stop = exc
    if stop is not None:
        raise stop


def remove_dead(folder: Path, prefix: str) -> list[Path]:
    """Remove what a killed process left in ``folder``: the files and folders named
    ``<prefix><pid>.<rest>`` or ``<prefix><pid>-<rest>`` (temporary names carry their
    writer's pid) whose process no longer runs; one still running is left alone, and so is
    anything another user owns or a symbolic link (``/tmp`` is shared)."""
    out = []
    for p in sorted(Path(folder).glob(f"{prefix}*")) if Path(folder).is_dir() else []:
        m = re.match(rf"{re.escape(prefix)}(\d+)[.-]", p.name)
        if m is None or p.is_symlink() or p.lstat().st_uid != os.getuid():
            continue
        try:
            os.kill(int(m.group(1)), 0)
            continue                                  # its writer runs: not debris
        except ProcessLookupError:
            pass
        except (PermissionError, OverflowError):
            continue
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        out.append(p)
    return out


def verdict_checksum(rc, line, digests: dict) -> str:
    """The sha256 of a verdict record's status, line and report digests, recorded with them:
    a record edited by hand (``"rc": 1`` made 0) no longer matches and the report is
    rendered, and checked, again. A checksum against edits, not a signature."""
    text = json.dumps([rc, line, digests.get("html"), digests.get("pdf")])
    return hashlib.sha256(text.encode()).hexdigest()


def report_digests() -> dict:
    """The sha256 of ``reports/report.html`` and of ``reports/report.pdf`` (None when there
    is none): what the report step records with its verdict and the build compares, so that
    a report or PDF changed, emptied or deleted since is rendered again."""
    return {k: hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None
            for k, p in (("html", REPORT_HTML), ("pdf", REPORT_PDF))}
