"""The report's PDF: headless Chromium's own ``--print-to-pdf`` (after MathJax typeset,
under ``--virtual-time-budget``) and bookmarks with pikepdf's ``Pdf.open_outline`` (qpdf:
it reads only the objects it needs, where pypdf's writer parses every object of the tagged
PDF). (The layout tests' text measurements are ``tests/pdf_layout.py``.)"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

from ...errors import NiteError
from .. import paths
from .html import TITLE

__all__ = ["BROWSERS", "find_chromium", "print_pdf", "add_outline"]

#: browsers tried, in this order, after ``$CHROME``
BROWSERS = ("chromium", "chromium-browser", "google-chrome")
#: headless, nothing fetched, no crash handler (it would outlive the browser); MathJax
#: typesets inside the virtual time budget (ms of page time before the print or dump)
_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
          "--disable-background-networking", "--disable-component-update", "--disable-sync",
          "--disable-extensions", "--disable-breakpad", "--virtual-time-budget=120000")
#: for the printed copy: once MathJax has typeset, the page's title lists its errors;
#: Chromium writes the title as the PDF's ``/Title``
MATH_STATUS = """<script>
window.MathJax && MathJax.startup.promise.then(() => {
  const bad = Array.from(document.querySelectorAll('[data-mjx-error], [data-mml-node="merror"]'))
    .filter(e => !e.closest('mjx-assistive-mml'))
    .map(e => e.getAttribute('data-mjx-error') || 'merror node');
  document.title = 'nite-mathjax ' + JSON.stringify(bad);
});
</script>"""


def find_chromium() -> str | None:
    """The browser that prints the PDF: ``$CHROME`` if set (a name on PATH or a path),
    else the first of :data:`BROWSERS` on PATH; None when there is none."""
    env = os.environ.get("CHROME")
    return shutil.which(env) if env else next(filter(None, map(shutil.which, BROWSERS)), None)


def no_browser_reason() -> str:
    """Why :func:`find_chromium` found none, in a few words."""
    env = os.environ.get("CHROME")
    if env:
        return f"$CHROME={env[:120]!r} is not an executable browser"
    return f"no browser found ({', '.join(BROWSERS)}, or set $CHROME)"


def _browser(*args: str, timeout: float) -> bytes:
    """Run headless Chromium with a throw-away profile and return its output; on a timeout,
    an error or a stop signal its process group is killed, and the profile always removed."""
    exe = find_chromium()
    if exe is None:
        raise NiteError(no_browser_reason())
    paths.remove_dead(tempfile.gettempdir(), "nite-chromium-")   # a killed run's profiles
    profile = tempfile.mkdtemp(prefix=f"nite-chromium-{os.getpid()}-")
    # Chromium puts a socket in its temporary folder and aborts when that path exceeds the
    # 107 bytes a socket's name may have: with a long $TMPDIR it gets a short one of its own
    short = None if len(tempfile.gettempdir()) < 40 else tempfile.mkdtemp(
        prefix="nite-", dir="/tmp" if os.path.isdir("/tmp") else None)
    proc = subprocess.Popen([exe, *_FLAGS, f"--user-data-dir={profile}", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            stdin=subprocess.DEVNULL, start_new_session=True,
                            env=dict(os.environ, TMPDIR=short) if short else None)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        raise NiteError(f"the browser did not finish within {timeout:g} s") from None
    finally:
        def end():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)     # the browser and its helpers
            proc.wait()
            for folder in (profile, short):
                if folder:
                    shutil.rmtree(folder, ignore_errors=True)

        paths.uninterrupted(end)        # a second SIGINT/SIGTERM cannot cut it short
    if proc.returncode != 0:
        raise NiteError(f"the browser failed (exit {proc.returncode})")
    return out


def print_pdf(html_path: Path, pdf_path: Path, timeout: float = 240,
              math: bool = False) -> list[str] | None:
    """Print ``html_path`` to ``pdf_path`` (the page's CSS ``@page`` size, no header or
    footer) with headless Chromium's ``--print-to-pdf``, after MathJax ran. With ``math``
    the page holds :data:`MATH_STATUS` and MathJax's errors are returned, read back from
    the PDF's ``/Title`` (``--dump-dom`` would be a second browser run, typesetting again).
    A NiteError when there is no browser or it wrote no PDF."""
    _browser("--no-pdf-header-footer", f"--print-to-pdf={Path(pdf_path).resolve()}",
             Path(html_path).resolve().as_uri(), timeout=timeout)
    data = Path(pdf_path).read_bytes() if Path(pdf_path).exists() else b""
    if len(data) < 1000 or not data.startswith(b"%PDF"):
        raise NiteError(f"the browser could not print the PDF ({len(data)} bytes)")
    return _title_errors(data) if math else None


#: what qpdf says of every PDF Chromium writes (its trailer's /Size is one short): harmless
_CHROMIUM_WARNING = "is not one plus the highest object number"


def _damage(pdf) -> None:
    """A NiteError when qpdf had to repair ``pdf`` (a truncated or damaged print is never
    passed on); qpdf's warnings so far, each read once."""
    bad = [str(w) for w in pdf.get_warnings() if _CHROMIUM_WARNING not in str(w)]
    if bad:
        raise NiteError(f"the browser's PDF is damaged ({bad[0][:120]}): print it again")


@contextlib.contextmanager
def _opened(src):
    """The printed PDF (a path or a stream) opened with pikepdf and checked by
    :func:`_damage`; qpdf's errors while it is open are one NiteError."""
    import pikepdf

    try:
        with pikepdf.open(src, attempt_recovery=False) as pdf:
            _damage(pdf)
            yield pdf
    except pikepdf.PdfError as exc:         # "<file or stream>: what qpdf found"
        raise NiteError(f"the browser's PDF cannot be read ({str(exc).split(': ', 1)[-1][:120]}"
                        "): print it again") from None


def _title_errors(data: bytes) -> list[str]:
    """MathJax's errors from the title :data:`MATH_STATUS` gave the printed PDF ``data``."""
    with _opened(io.BytesIO(data)) as pdf:
        title = str(pdf.docinfo.get("/Title", ""))
    try:
        return [str(e) for e in json.loads(title.removeprefix("nite-mathjax "))]
    except ValueError:
        return ["MathJax did not finish typesetting"]


def add_outline(pdf_in: Path, pdf_out: Path, toc) -> tuple[int, int]:
    """Copy ``pdf_in`` to ``pdf_out`` with a bookmark for every table-of-contents entry; the
    number of bookmarks and of pages. Chromium writes a named destination for every linked
    element id and the table of contents links every entry, so each bookmark goes where the
    browser put its heading or figure; a NiteError names an entry without one, and a
    damaged PDF is one too (:func:`_opened`). The same input gives the same bytes (the
    file's /ID is derived from its content)."""
    import pikepdf
    from pikepdf import Name, OutlineItem

    def where(e, d):
        """(page index, top) of destination ``d`` (an array, or a dictionary's /D)."""
        d = d.get("/D") if isinstance(d, pikepdf.Dictionary) else d
        try:
            top = d[3] if len(d) > 3 and d[1] == Name.XYZ else None
            return pikepdf.Page(d[0]).index, float(top or 0)
        except (TypeError, ValueError, IndexError, AttributeError):
            raise NiteError(f"the PDF's destination for {e.id!r} is not a place on a page: "
                            "print it again") from None

    with _opened(pdf_in) as pdf:
        # named destinations: Chromium's /Dests dictionary, or a name tree (PDF 1.2 on)
        names = pdf.Root.get("/Names", {}).get("/Dests")
        tree = pikepdf.NameTree(names) if names is not None else {}
        dests = pdf.Root.get("/Dests", {})
        n = 0

        def add(items, into):
            nonlocal n
            for e in items:
                d = dests.get(f"/{e.id}") or tree.get(e.id)
                if d is None:
                    raise NiteError(f"the PDF has no destination for {e.id!r}: the table of "
                                    "contents must link it")
                page, top = where(e, d)
                item = OutlineItem(e.title, page, "XYZ", left=0, top=top)
                into.append(item)
                n += 1
                add(e.children, item.children)

        with pdf.open_outline() as outline:
            add(toc, outline.root)
        pdf.Root.PageMode = Name.UseOutlines
        pdf.docinfo["/Title"] = TITLE
        _damage(pdf)                        # what reading the destinations found
        with open(pdf_out, "wb") as fh:     # the caller's temporary file, nothing beside it
            pdf.save(fh, deterministic_id=True)
        return n, len(pdf.pages)
