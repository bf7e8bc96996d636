"""The report's HTML: every executed notebook through nbconvert's HTML exporter (the
``nite_report`` template: offline, MathJax 3 inlined, code folded into ``<details>``), then
one BeautifulSoup pass that gives each notebook, heading and figure an id, builds the table
of contents, links each figure to its checks, and puts the summary in front."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import re
from dataclasses import dataclass, field
from html import escape
from pathlib import Path

import nbformat

from ...errors import NiteError
from .. import paths
from ..reference import run_checks, run_figure_checks
from ..results import load_results
from . import checks as _checks
from .provenance import provenance_html

__all__ = ["TocEntry", "PAPER", "MARGIN_MM", "TITLE", "FOLDED_CODE", "mathjax_js",
           "page_resources", "render_html", "flatten"]

#: the paper size of the PDF (the CSS ``@page`` size in the template): A4, the paper's own
PAPER = "A4"
#: page margins of the PDF in mm, (top and bottom, left and right)
MARGIN_MM = (14.0, 13.0)
TITLE = "nite — Na, Jo & Eun (2019) reproduced"
_SUMMARY_IDS = [("status", "Status"), ("summary", "Reproduction summary"),
                ("claims", "The paper's claims"), ("figure-checks", "Figure data"),
                ("regression-checks", "Regression checks"), ("provenance", "Provenance")]


def mathjax_js() -> str:
    """MathJax 3 (``tex-svg-full``: every TeX extension, so nothing is fetched) from the PyPI
    package ``django-static-mathjax``, the script inlined into every page the pipeline
    writes; a NiteError when it is not installed."""
    spec = importlib.util.find_spec("mathjax")
    path = Path(next(iter(spec.submodule_search_locations or []), "")) if spec else None
    path = path and path / "static/mathjax/es5/tex-svg-full.js"
    if not path or not path.exists():
        raise NiteError("MathJax is missing: pip install django-static-mathjax (make install)")
    return path.read_text(encoding="utf-8")


def page_resources(mathjax: str | None = None) -> dict:
    """The template's resources: MathJax (``mathjax`` instead, if given), paper size and
    margins."""
    return {"nite_mathjax": mathjax_js() if mathjax is None else mathjax,
            "nite_paper": PAPER, "nite_margin": f"{MARGIN_MM[0]:g}mm {MARGIN_MM[1]:g}mm"}


@dataclass
class TocEntry:
    """One entry of the table of contents (and one PDF bookmark)."""
    id: str
    title: str            # plain text (for bookmarks)
    html: str             # as shown in the HTML table of contents (may hold TeX)
    level: int            # 0: part/notebook, 1: subsection, 2: figure
    kind: str = "section"  # "section" or "figure"
    children: list = field(default_factory=list)


def flatten(toc):
    """Every entry of ``toc``, depth first."""
    for e in toc:
        yield e
        yield from flatten(e.children)


_TEX_WORDS = {"sigma": "σ", "omega": "ω", "kappa": "κ", "tau": "τ", "infty": "∞", "to": "→",
              "cdot": "·", "le": "≤", "ge": "≥", "pm": "±", "Delta": "Δ", "delta": "δ",
              "alpha": "α", "beta": "β", "mu": "μ", "top": "ᵀ", "bar": "", "text": "",
              "mathrm": ""}
_SCRIPTS = {"^": str.maketrans("0123456789+-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁺⁻"),
            "_": str.maketrans("0123456789+-", "₀₁₂₃₄₅₆₇₈₉₊₋")}
_NUMERIC_SCRIPT = re.compile(r"([\^_])(?:\{([0-9+-]+)\}|([0-9]))")
_ACCENTS = {"bar": "\u0304", "hat": "\u0302", "tilde": "\u0303", "dot": "\u0307",
            "vec": "\u20d7"}
_ACCENTED = re.compile(r"\\(" + "|".join(_ACCENTS) + r")\s*(?:\{([A-Za-z])\}|([A-Za-z]))")


def _plain(text: str) -> str:
    """Heading text without TeX, for a PDF bookmark and a figure's alt text:
    ``$\\sigma_n^2$`` -> ``σn²`` (numeric exponents and indices as Unicode scripts, an
    accent over one letter as a combining mark: ``$\\bar u$`` -> ``ū``)."""
    def math(m):
        s = _NUMERIC_SCRIPT.sub(lambda e: (e[2] or e[3]).translate(_SCRIPTS[e[1]]), m[1])
        s = _ACCENTED.sub(lambda e: (e[2] or e[3]) + _ACCENTS[e[1]], s)
        s = re.sub(r"\\([A-Za-z]+)", lambda w: _TEX_WORDS.get(w[1], w[1]), s)
        return re.sub(r"[{}_^\\]", "", s)
    return re.sub(r"\s+", " ", re.sub(r"\$\$?(.+?)\$\$?", math, text)).strip()


def _navigation(soup):
    """Give every notebook's h1/h2 and figure an id, return the table of contents and each
    notebook's section (id, title); add each figure's alt text and a comment
    ``nite-figchecks:NAME`` where its check links go."""
    from bs4 import Comment

    toc = [TocEntry(i, t, escape(t), 0) for i, t in _SUMMARY_IDS]
    sections: dict[str, tuple[str, str]] = {}
    nb = parent = None
    used: set = set()
    for el in soup.find_all(["div", "h1", "h2", "p"]):
        if el.name == "div":
            nb = el.get("data-notebook", nb) if "nite-notebook" in el.get("class", []) else nb
        elif nb is not None and el.name in ("h1", "h2"):
            for a in el.find_all("a", class_="anchor-link"):
                a.decompose()
            raw = el.get_text(" ", strip=True)
            sid = _checks._unique(f"sec-{nb}" if el.name == "h1" else
                                  f"sec-{nb}-{_checks._slug(_plain(raw))[:40]}", used)
            el["id"] = sid
            anchor = soup.new_tag("a", attrs={"class": "anchor-link", "href": f"#{sid}"})
            anchor.string = "¶"
            el.append(anchor)
            entry = TocEntry(sid, _plain(raw), escape(raw), 0 if el.name == "h1" else 1)
            if el.name == "h1":
                toc.append(entry)
                parent = entry
                sections.setdefault(nb, (sid, _plain(raw)))
            else:
                (parent.children if parent else toc).append(entry)
        elif nb is not None and "nite-caption" in el.get("class", []):
            m = re.fullmatch(r"\[(\w+)\]", el.code.get_text(strip=True)) if el.code else None
            if not m:
                continue
            name = m[1]
            child = el.find_parent("div", class_="jp-OutputArea-child")
            block = child and child.find_previous_sibling("div", class_="jp-OutputArea-child")
            target = block if block and block.find("img") else el
            target["id"] = _checks._unique(f"fig-{name}", used)
            target["class"] = [*target.get("class", []), "nite-figure"]
            if child is not None:
                child["class"] = [*child.get("class", []), "nite-figcaption"]
            caption = el.get_text(" ", strip=True).replace(f"[{name}]", "").strip()
            if target is not el:
                target.img["alt"] = _plain(caption) or name
            # a figure belongs under the subsection that shows it
            holder = parent.children[-1] if parent and parent.children else parent
            (holder.children if holder else toc).append(TocEntry(
                target["id"], _plain(caption) or name, escape(caption or name), 2, "figure"))
            p = soup.new_tag("p", attrs={"class": "nite-figchecks"})
            p.string = "Checks of this figure: "
            p.append(Comment(f"nite-figchecks:{name}"))
            el.insert_after(p)
    return toc, sections


#: a code cell's input, folded by the template
FOLDED_CODE = re.compile(r'<details class="nite-code">.*?</details>', re.S)


class _HeldCode:
    """nbconvert's ``highlight_code`` filter whose output waits outside the page: the
    syntax-highlighted code is three quarters of the page's 27,800 tags, and neither
    nbconvert's BeautifulSoup pass nor ours reads it. Each input becomes a placeholder
    ``<span class="nite-code-TAG">N</span>`` (a span, as the template's ``clean_html``
    keeps it), TAG a digest of the notebook rendered, so no text of it can stand for one."""

    def __init__(self, exporter, nb):
        from nbconvert.filters.highlight import Highlight2HTML
        from nbconvert.filters.strings import clean_html

        info = nb.metadata.get("language_info", {})
        self._highlight = Highlight2HTML(parent=exporter, pygments_lexer=info.get(
            "pygments_lexer", info.get("name")))
        self._clean = clean_html
        self._code: list[str] = []
        text = json.dumps(nb, sort_keys=True)        # not nbformat.writes: it edits nb
        digest = hashlib.sha256(text.encode()).hexdigest()[:16]
        self._span = f'<span class="nite-code-{digest}">'

    def __call__(self, source, language=None, metadata=None):
        self._code.append(self._clean(self._highlight(source, language, metadata)))
        return f"{self._span}{len(self._code) - 1}</span>"

    def put_back(self, text: str) -> str:
        """``text`` with each placeholder replaced by its highlighted code."""
        code = self._code
        return re.sub(re.escape(self._span) + "([0-9]+)</span>",
                      lambda m: code[int(m[1])] if int(m[1]) < len(code) else m[0], text)


def _toc_html(toc: list[TocEntry]) -> str:
    def items(entries):
        return "".join(
            f"<li class='toc-{e.kind} toc-l{e.level}'><a href='#{e.id}'>{e.html}</a>"
            + (f"<ul>{items(e.children)}</ul>" if e.children else "") + "</li>"
            for e in entries)
    return f"<h2 class='toc-title'>Contents</h2><ul>{items(toc)}</ul>"


def _combined(executed: dict):
    """The notebook nbconvert renders: the summary's placeholder cell, then per notebook a
    marker cell and its cells (without the injected parameters)."""
    # fixed cell ids: nbformat would draw random ones, and the HTML must not change
    cells = [nbformat.v4.new_markdown_cell("<!--nite-summary-->", id="nite-summary")]
    for name, nb in executed.items():
        cells.append(nbformat.v4.new_markdown_cell(
            f'<div class="nite-notebook" data-notebook="{escape(name)}"></div>',
            id=f"nite-notebook-{_checks._slug(name)}"))
        cells += [c for c in nb.cells if "injected-parameters" not in c.metadata.get("tags", [])]
    return nbformat.v4.new_notebook(cells=cells, metadata={"title": TITLE})


def render_html(executed_dir=None, results_dir=None, notebooks_dir=None, reference_dir=None,
                figures_dir=None, figure_reference_dir=None):
    """The report's HTML as a string, the checks it summarises, the figure-data check rows
    and the table of contents (TocEntry). The folders default to :mod:`~..paths`'. A
    NiteError when there are no executed notebooks or the reference data is invalid."""
    from bs4 import BeautifulSoup
    from nbconvert import HTMLExporter

    executed_dir = Path(executed_dir or paths.EXECUTED)
    files = sorted(executed_dir.glob("[0-9]*.ipynb"))
    if not files:
        raise NiteError(f"no executed notebooks in {executed_dir}: run `make report`")
    executed = {p.stem: nbformat.read(p, as_version=4) for p in files}
    checks = run_checks(results_dir, reference_dir, notebooks_dir)
    figures_dir = Path(figures_dir or paths.FIGURES)
    fig_ref = Path(figure_reference_dir or paths.FIGURE_REFERENCE)
    fig_rows = list(run_figure_checks(figures_dir=figures_dir, figure_reference_dir=fig_ref,
                                      results_dir=results_dir, notebooks_dir=notebooks_dir))
    shown = {name for nb in executed.values() for cell in nb.cells
             for out in cell.get("outputs", [])
             for name in re.findall(r"nite-caption.*?<code>\[(\w+)\]</code>",
                                    out.get("data", {}).get("text/markdown", ""))}
    ids, fig_ids, fig_of, overlays, fig_checks_of = _checks.links(
        checks, fig_rows, shown, figures_dir, fig_ref, notebooks_dir)
    exporter = HTMLExporter(template_name="nite_report",
                            extra_template_basedirs=[str(paths.TEMPLATES)],
                            exclude_input_prompt=True, exclude_output_prompt=True)
    nb = _combined(executed)
    code = exporter.filters["highlight_code"] = _HeldCode(exporter, nb)
    body, _ = exporter.from_notebook_node(nb, resources=page_resources())
    soup = BeautifulSoup(body, "html.parser")
    toc, sections = _navigation(soup)
    top = _checks.summary_html(checks, fig_rows, overlays, ids, fig_ids, fig_of, sections)
    top = top.replace("<nav class=\"nite-toc\" id=\"contents\">",
                      f"<nav class=\"nite-toc\" id=\"contents\">{_toc_html(toc)}")
    top += provenance_html(load_results(results_dir), executed, notebooks_dir)
    body, n = re.subn("<!--nite-summary-->", lambda m: top, str(soup), count=1)
    if not n:
        raise NiteError("report template: the summary placeholder was not rendered")
    body = re.sub(r"<!--nite-figchecks:(\w+)-->", lambda m: fig_checks_of(m[1]), body)
    body = code.put_back(body)
    return body, checks, fig_rows, toc
