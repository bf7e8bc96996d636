"""The report step: write the HTML and the PDF through temporary files (a failed render
leaves the last good report as it was), end with the verdict line and record it in
``build/verdict.json``; ``python -m nite.pipeline.report`` runs :func:`main`."""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from ...errors import EnvironmentFailure, NiteError, entry_point, writing
from .. import paths
from ..build import _signals_interrupt, stopped_by
from .checks import exit_code, verdict_line
from .html import FOLDED_CODE, PAPER, render_html
from .pdf import MATH_STATUS, add_outline, find_chromium, no_browser_reason, print_pdf

__all__ = ["Rendered", "render", "main"]


@dataclass
class Rendered:
    """What :func:`render` wrote."""
    html: Path
    pdf: Path | None
    checks: list
    figure_checks: list
    toc: list
    bookmarks: int = 0
    pages: int = 0
    pdf_skipped: str = ""       # why no PDF was written ("" when it was)
    stale_pdf: Path | None = None
    seconds: dict = field(default_factory=dict)   # {"html": s, "pdf": s, "outline": s}
    #: MathJax's errors in the printed page (empty when none, or when no PDF was printed)
    mathjax_errors: list = field(default_factory=list)


def _for_print(body: str) -> str:
    """The page as printed: without the code (print's CSS hides it: less for the browser to
    parse and style), every other ``<details>`` open, so every row is on paper, marked
    ``nite-print`` (MathJax then skips the hidden MathML the template's config describes),
    and MathJax's errors reported in its title (:data:`~.pdf.MATH_STATUS`)."""
    body = re.sub(r"<html\b", '<html class="nite-print"', FOLDED_CODE.sub("", body), count=1)
    head, sep, tail = re.sub(r"<details\b(?![^>]*\bopen\b)", "<details open",
                             body).rpartition("</body>")
    return head + MATH_STATUS + sep + tail if sep else tail + MATH_STATUS


def _tmp_beside(target: Path, suffix: str, tmp: list) -> Path:
    fd, name = tempfile.mkstemp(prefix=f".{target.stem}.{os.getpid()}.", suffix=f".tmp{suffix}",
                                dir=target.parent)
    os.close(fd)
    tmp.append(Path(name))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(name, 0o666 & ~umask)   # mkstemp makes 0600: the report is for sharing
    return Path(name)


def render(html_out=None, pdf_out=None, pdf: bool | None = None, **kw) -> Rendered:
    """Write the HTML report (default ``reports/report.html``) and, if a browser is found
    (``pdf`` None) or ``pdf`` is True, the PDF (by default beside the HTML); ``kw`` are
    the folders of :func:`~.html.render_html`. Without a new PDF an old one is renamed
    ``report.stale.pdf``. A NiteError when there are no executed notebooks, the references
    are invalid, or a wanted PDF could not be printed (the HTML is written all the same)."""
    html_out = Path(html_out or paths.REPORT_HTML)
    # an HTML written elsewhere never touches (or renames as stale) the report's own PDF
    pdf_target = Path(pdf_out) if pdf_out else html_out.with_suffix(".pdf")
    with writing(html_out):
        html_out.parent.mkdir(parents=True, exist_ok=True)
    for t in (html_out, pdf_target):            # what a killed render left beside them
        paths.remove_dead(t.parent, f".{t.stem}.")
    want = (find_chromium() is not None) if pdf is None else pdf
    t0 = time.perf_counter()
    body, checks, fig_rows, toc = render_html(**kw)
    r = Rendered(html_out, None, checks, fig_rows, toc,
                 seconds={"html": time.perf_counter() - t0})
    r.pdf_skipped = "--no-pdf" if pdf is False else "" if want else no_browser_reason()
    tmp: list[Path] = []
    try:
        # a full disk or an unwritable folder: one line naming the file and the fix
        # (EnvironmentFailure), nothing replaced, the temporary files removed
        with writing(html_out):
            tmp_html = _tmp_beside(html_out, ".html", tmp)
            tmp_html.write_text(body, encoding="utf-8")
        if want:
            with writing(pdf_target):
                pdf_target.parent.mkdir(parents=True, exist_ok=True)
                page = _tmp_beside(html_out, ".html", tmp)
                page.write_text(_for_print(body), encoding="utf-8")
                printed, final = (_tmp_beside(pdf_target, ".pdf", tmp) for _ in range(2))
                try:
                    t1 = time.perf_counter()
                    r.mathjax_errors = print_pdf(page, printed, math=True)
                    t2 = time.perf_counter()
                    r.bookmarks, r.pages = add_outline(printed, final, toc)
                    r.seconds.update(pdf=t2 - t1, outline=time.perf_counter() - t2)
                    r.pdf = pdf_target
                except EnvironmentFailure:
                    raise       # a full disk is not "no PDF this time": nothing is replaced
                except NiteError as exc:
                    r.pdf_skipped = str(exc)
        tmp_html.replace(html_out)
        if r.pdf:
            final.replace(pdf_target)
        elif pdf_target.exists():
            r.stale_pdf = pdf_target.with_name(f"{pdf_target.stem}.stale{pdf_target.suffix}")
            pdf_target.replace(r.stale_pdf)
    finally:
        paths.uninterrupted(lambda: [t.unlink(missing_ok=True) for t in tmp])
    if want and not r.pdf:
        raise NiteError(f"{r.pdf_skipped} (the HTML was written: {html_out})")
    return r


def _record(rc: int | None, line: str = "") -> None:
    """Write ``{"rc", "html", "pdf", "line", "checksum"}`` to ``build/verdict.json`` whole
    or not at all (the digests of the report and its PDF,
    :func:`~nite.pipeline.paths.report_digests`, and their checksum, so that a build that
    renders nothing can say the verdict again, :func:`nite.pipeline.build.read_verdict`);
    with ``rc`` None remove it (no report was rendered, so the next build renders again)."""
    target = paths.VERDICT
    if rc is None:
        target.unlink(missing_ok=True)
        return
    paths.remove_dead(target.parent, f".{target.name}.")     # a killed step's record
    digests = paths.report_digests()
    paths.write_atomic(target, json.dumps({"rc": rc, **digests, "line": line, "checksum":
                                           paths.verdict_checksum(rc, line, digests)}) + "\n")


@entry_point("report")
def main(argv=None) -> int:
    """``python -m nite.pipeline.report``: exit 0 when every check passes, 1 when a check
    failed or is missing (the report is written and shows it), 2 on an error."""
    ap = argparse.ArgumentParser(prog="python -m nite.pipeline.report")
    for opt in ("--executed", "--results", "--figures"):
        ap.add_argument(opt)
    ap.add_argument("--html", help="the HTML report (default: reports/report.html)")
    ap.add_argument("--pdf", help="the PDF (default: beside the HTML, with its name)")
    ap.add_argument("--no-pdf", action="store_true")
    ns = ap.parse_args(argv)
    default = ns.html is None or Path(ns.html).resolve() == paths.REPORT_HTML.resolve()
    rc, line = None, ""
    try:
        # the build stops this step with SIGTERM: unwind (KeyboardInterrupt), so that the
        # browser is ended and its profile and the temporary files are removed on the way out
        with _signals_interrupt():
            rc, line = _main(ns, time.perf_counter())
        return rc
    finally:
        if default:
            _record(rc if rc in (0, 1) else None, line)


def _main(ns, t0: float) -> tuple[int, str]:
    try:
        for opt, what in ((ns.html, "--html folder"), (ns.pdf, "--pdf folder")):
            if opt:
                paths.output_dir(Path(opt).parent, what)
        r = render(ns.html, ns.pdf, pdf=False if ns.no_pdf else None,
                   executed_dir=ns.executed, results_dir=ns.results, figures_dir=ns.figures)
    except NiteError as exc:
        print(f"report: error: {exc}", file=sys.stderr)
        return 2, ""
    except KeyboardInterrupt as exc:               # SIGINT, or SIGTERM (named)
        print("report: stopped; the last good report is kept", file=sys.stderr)
        return 128 + stopped_by(exc), ""
    pages = f" ({r.pages} {PAPER} pages, {r.bookmarks} bookmarks)" if r.pdf else ""
    split = ", ".join(f"{k} {v:.1f} s" for k, v in r.seconds.items())
    print(f"report: wrote {r.html}" + (f" and {r.pdf}{pages}" if r.pdf else "")
          + f" in {time.perf_counter() - t0:.1f} s ({split})")
    moved = f"; the old PDF is now {r.stale_pdf.name}" if r.stale_pdf else ""
    if r.pdf is None and r.pdf_skipped == "--no-pdf" and r.stale_pdf:
        print(f"report: --no-pdf{moved}")
    elif r.pdf is None and r.pdf_skipped != "--no-pdf":
        print(f"report: PDF skipped: {r.pdf_skipped}; to get it, install Chromium (as root: "
              f"apt-get install chromium) or set CHROME=/path/to/chrome and rerun{moved}")
    if r.mathjax_errors:
        print(f"report: MathJax could not typeset {len(r.mathjax_errors)} formulas in the "
              f"PDF: {'; '.join(r.mathjax_errors[:3])[:300]}", file=sys.stderr)
    rc = exit_code(list(r.checks) + list(r.figure_checks))
    sys.stdout.flush()
    line = verdict_line(r.checks, r.figure_checks)
    print(line, file=sys.stdout if rc == 0 else sys.stderr, flush=True)
    return rc, line
