"""What the report tests measure in a browser's output: the typeset DOM of a page
(headless Chromium's ``--dump-dom``), MathJax's errors in it, and the words of a PDF with
their boxes. Hand-written: :func:`pdf_words` reads poppler's ``pdftotext -bbox``, because
pypdf cannot measure text widths in the subset fonts Chromium embeds."""

from __future__ import annotations

import html
import re
import shutil
import subprocess
from pathlib import Path

from nite.errors import NiteError
from nite.pipeline.report.html import MARGIN_MM
from nite.pipeline.report.pdf import _browser


def dump_dom(html_path: Path, timeout: float = 180) -> str:
    """The DOM of ``html_path`` after its scripts (MathJax) ran, from headless Chromium."""
    out = _browser("--dump-dom", Path(html_path).resolve().as_uri(), timeout=timeout)
    if not out.strip():
        raise NiteError(f"the browser could not load {html_path} (an empty page)")
    return out.decode("utf-8", "replace")


def mathjax_errors(dom: str) -> list[str]:
    """Every MathJax error in a typeset ``dom`` (``data-mjx-error``, ``merror`` nodes),
    and a note if MathJax never finished."""
    # MathJax's own code and style sheet name merror too, and each formula's hidden MathML
    # copy repeats its error
    dom = re.sub(r"<(script|style|mjx-assistive-mml)\b.*?</\1>", "", dom, flags=re.S | re.I)
    out = [html.unescape(m) for m in re.findall(r'data-mjx-error="([^"]*)"', dom)]
    out += ["merror node"] * max(0, dom.count('data-mml-node="merror"') - len(out))
    return out + ([] if 'data-mathjax="done"' in dom else ["MathJax did not finish typesetting"])


def pdf_words(pdf_path: Path) -> list[dict]:
    """Every word of ``pdf_path`` with its box from poppler's ``pdftotext -bbox``: page
    (from 1), width, height, x0, y0, x1, y1 (points, y downward), text."""
    exe = shutil.which("pdftotext")
    if exe is None:
        raise NiteError("pdftotext is needed to measure text positions: install "
                        "poppler-utils (as root: apt-get install poppler-utils)")
    proc = subprocess.run([exe, "-bbox", str(pdf_path), "-"], capture_output=True, text=True,
                          timeout=120)
    if proc.returncode != 0:
        raise NiteError(f"pdftotext failed on {pdf_path} (exit {proc.returncode})")
    words, page, size = [], 0, (0.0, 0.0)
    for m in re.finditer(r'<page width="([\d.]+)" height="([\d.]+)"|<word xMin="([-\d.]+)" '
                         r'yMin="([-\d.]+)" xMax="([-\d.]+)" yMax="([-\d.]+)">(.*)</word>',
                         proc.stdout):
        if m[1]:
            page, size = page + 1, (float(m[1]), float(m[2]))
        else:
            words.append({"page": page, "width": size[0], "height": size[1],
                          "x0": float(m[3]), "y0": float(m[4]), "x1": float(m[5]),
                          "y1": float(m[6]), "text": html.unescape(m[7])})
    return words


def text_overflow(pdf_path: Path, right_margin_mm: float = MARGIN_MM[1],
                  slack: float = 1.0) -> list[str]:
    """One message per word of ``pdf_path`` that ends in the right margin (``slack``
    points allowed) or starts left of the page: Chromium does not draw text past the page
    edge, so clipped text shows as text in the margin. Empty when all text fits."""
    out = []
    for w in pdf_words(pdf_path):
        limit = w["width"] - right_margin_mm * 72 / 25.4 + slack
        if w["x1"] > limit or w["x0"] < -slack:
            out.append(f"page {w['page']}: {w['text'][:60]!r} spans x = {w['x0']:.0f}.."
                       f"{w['x1']:.0f} pt, past the printable width ({limit - slack:.0f} pt "
                       f"of {w['width']:.0f})")
    return out


def short_pages(words: list[dict], min_lines: int = 3) -> list[str]:
    """One message per page of ``words`` (:func:`pdf_words`) holding fewer than
    ``min_lines`` lines (a lone line left over); words within 3 pt of height are a line."""
    pages: dict[int, list] = {}
    for w in words:
        pages.setdefault(w["page"], []).append(w)
    out = []
    for p, ws in sorted(pages.items()):
        ys = sorted(w["y1"] for w in ws)
        n = 1 + sum(b - a > 3 for a, b in zip(ys, ys[1:], strict=False))
        if n < min_lines:
            out.append(f"page {p}: {n} line(s): {' '.join(w['text'] for w in ws)[:120]!r}")
    return out
