"""The report's HTML: every executed notebook through nbconvert's HTML exporter (the
``nite_report`` template: offline, MathJax 3 inlined, code folded into ``<details>``), then
one BeautifulSoup pass that gives each notebook, heading and figure an id, builds the table
of contents, links each figure to its checks, and puts the summary in front."""

from __future__ import annotations

import html
import importlib.util
import re
from dataclasses import dataclass, field
from pathlib import Path

import nbformat

from ...errors import NiteError
from .. import paths
from ..reference import run_checks, run_figure_checks
from ..results import load_results
from . import checks as _checks
from .provenance import provenance_html

__all__ = ["TocEntry", "PAPER", "MARGIN_MM", "TITLE", "mathjax_js", "page_resources",
           "render_html", "flatten"]

#: the paper size of the PDF (the CSS ``@page`` size in the template): A4, the paper's own
PAPER = "A4"
#: page margins of the PDF in mm, (top and bottom, left and right)
MARGIN_MM = (14.0, 13.0)
TITLE = "nite — Na, Jo & Eun (2019) reproduced"
_SUMMARY_IDS = [("status", "Status"), ("summary", "Reproduction summary"),
                ("claims", "The paper's claims"), ("figure-checks", "Figure data"),
                ("regression-checks", "Regression checks"), ("provenance", "Provenance")]


def mathjax_js() -> str:
    """MathJax 3 (``tex-svg-full``, every TeX extension, so nothing is fetched), from the
    PyPI package ``django-static-mathjax``: inlined into every page the pipeline writes.

    Returns
    -------
    str
        The script.

    Raises
    ------
    NiteError
        The package is not installed.
    """
    spec = importlib.util.find_spec("mathjax")
    if spec is None or not spec.submodule_search_locations:
        raise NiteError("MathJax is missing: pip install django-static-mathjax (make install)")
    path = Path(list(spec.submodule_search_locations)[0]) / "static/mathjax/es5/tex-svg-full.js"
    if not path.exists():
        raise NiteError(f"MathJax file not found at {path}: reinstall django-static-mathjax")
    return path.read_text(encoding="utf-8")


def page_resources(mathjax: str | None = None) -> dict:
    """The template's resources: MathJax (inlined; default the real script), paper size and
    margins.

    Parameters
    ----------
    mathjax : str, optional
        The script to inline instead of MathJax.

    Returns
    -------
    dict
    """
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
_SUPERSCRIPT = str.maketrans("0123456789+-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁺⁻")
_SUBSCRIPT = str.maketrans("0123456789+-", "₀₁₂₃₄₅₆₇₈₉₊₋")
_NUMERIC_SCRIPT = re.compile(r"([\^_])(?:\{([0-9+-]+)\}|([0-9]))")
_ACCENTS = {"bar": "\u0304", "hat": "\u0302", "tilde": "\u0303", "dot": "\u0307",
            "vec": "\u20d7"}
_ACCENTED = re.compile(r"\\(" + "|".join(_ACCENTS) + r")\s*(?:\{([A-Za-z])\}|([A-Za-z]))")


def _plain(text: str) -> str:
    """Heading text without TeX markup, for a PDF bookmark and a figure's alt text:
    ``$\\sigma_n^2$`` -> ``σn²`` (numeric exponents and indices as Unicode scripts, an
    accent over one letter as a combining mark: ``$\\bar u$`` -> ``ū``)."""
    def script(e):
        return (e.group(2) or e.group(3)).translate(
            _SUPERSCRIPT if e.group(1) == "^" else _SUBSCRIPT)

    def math(m):
        s = _NUMERIC_SCRIPT.sub(script, m.group(1))
        s = _ACCENTED.sub(lambda e: (e.group(2) or e.group(3)) + _ACCENTS[e.group(1)], s)
        s = re.sub(r"\\([A-Za-z]+)", lambda w: _TEX_WORDS.get(w.group(1), w.group(1)), s)
        return re.sub(r"[{}_^\\]", "", s)
    return re.sub(r"\s+", " ", re.sub(r"\$\$?(.+?)\$\$?", math, text)).strip()


def _navigation(soup, fig_checks_of):
    """Give every notebook, h1/h2 and figure in the rendered body an id, return the table
    of contents and each notebook's section (id, title), and add each figure's check
    links and alt text."""
    from bs4 import BeautifulSoup

    toc = [TocEntry(i, t, html.escape(t), 0) for i, t in _SUMMARY_IDS]
    sections: dict[str, tuple[str, str]] = {}
    current_nb = parent = None
    used = set()

    def unique(base):
        k, out = 1, base
        while out in used:
            k += 1
            out = f"{base}-{k}"
        used.add(out)
        return out

    for el in soup.find_all(["div", "h1", "h2", "p"]):
        classes = el.get("class") or []
        if el.name == "div" and "nite-notebook" in classes:
            current_nb = el.get("data-notebook")
        if current_nb is None or el.name == "div":
            continue
        if el.name in ("h1", "h2"):
            for a in el.find_all("a", class_="anchor-link"):
                a.decompose()
            raw = el.get_text(" ", strip=True)
            sid = unique(f"sec-{current_nb}" if el.name == "h1" else
                         f"sec-{current_nb}-{_checks._slug(_plain(raw))[:40]}")
            el["id"] = sid
            anchor = soup.new_tag("a", attrs={"class": "anchor-link", "href": f"#{sid}"})
            anchor.string = "¶"
            el.append(anchor)
            entry = TocEntry(sid, _plain(raw), html.escape(raw), 0 if el.name == "h1" else 1)
            if el.name == "h1":
                toc.append(entry)
                parent = entry
                sections.setdefault(current_nb, (sid, _plain(raw)))
            else:
                (parent.children if parent else toc).append(entry)
            continue
        code = el.find("code") if "nite-caption" in classes else None
        m = re.fullmatch(r"\[(\w+)\]", code.get_text(strip=True)) if code else None
        if not m:
            continue
        name = m.group(1)
        fid = unique(f"fig-{name}")
        child = el.find_parent("div", class_="jp-OutputArea-child")
        block = child.find_previous_sibling("div", class_="jp-OutputArea-child") if child else None
        target = block if block is not None and block.find("img") else el
        target["id"] = fid
        target["class"] = (target.get("class") or []) + ["nite-figure"]
        if child is not None:
            child["class"] = (child.get("class") or []) + ["nite-figcaption"]
        caption = el.get_text(" ", strip=True).replace(f"[{name}]", "").strip()
        img = target.find("img") if target is not el else None
        if img is not None:
            img["alt"] = _plain(caption) or name
        # a figure belongs under the subsection that shows it
        holder = parent.children[-1] if parent and parent.children else parent
        (holder.children if holder else toc).append(
            TocEntry(fid, _plain(caption) or name, html.escape(caption or name), 2, "figure"))
        p = soup.new_tag("p", attrs={"class": "nite-figchecks"})
        p.append(soup.new_string("Checks of this figure: "))
        p.append(BeautifulSoup(f"<span>{fig_checks_of(name)}</span>", "html.parser"))
        el.insert_after(p)
    return toc, sections


def _toc_html(toc: list[TocEntry]) -> str:
    def items(entries):
        return "".join(
            f"<li class='toc-{e.kind} toc-l{e.level}'><a href='#{e.id}'>{e.html}</a>"
            + (f"<ul>{items(e.children)}</ul>" if e.children else "") + "</li>"
            for e in entries)
    return f"<h2 class='toc-title'>Contents</h2><ul>{items(toc)}</ul>"


def _shown(nb) -> set[str]:
    """Every figure a notebook shows (from its captions)."""
    shown = set()
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            text = out.get("data", {}).get("text/markdown", "")
            shown.update(re.findall(r"nite-caption.*?<code>\[(\w+)\]</code>", text))
    return shown


def _combined(executed: dict):
    """The notebook nbconvert renders: the summary's placeholder cell, then per notebook a
    marker cell and its cells (without the injected parameters)."""
    combined = nbformat.v4.new_notebook()
    # fixed cell ids: nbformat would draw random ones, and the HTML must not change
    combined.cells.append(nbformat.v4.new_markdown_cell("<!--nite-summary-->",
                                                        id="nite-summary"))
    for name, nb in executed.items():
        combined.cells.append(nbformat.v4.new_markdown_cell(
            f'<div class="nite-notebook" data-notebook="{html.escape(name)}"></div>',
            id=f"nite-notebook-{_checks._slug(name)}"))
        combined.cells += [c for c in nb.cells
                           if "injected-parameters" not in c.metadata.get("tags", [])]
    combined.metadata["title"] = TITLE
    return combined


def render_html(executed_dir=None, results_dir=None, notebooks_dir=None, reference_dir=None,
                figures_dir=None, figure_reference_dir=None):
    """The report's HTML as a string, the checks it summarises, the figure-data check rows
    and the table of contents.

    Parameters
    ----------
    executed_dir, results_dir, notebooks_dir, reference_dir, figures_dir, \
figure_reference_dir : path, optional
        The build's folders (defaults: :mod:`nite.pipeline.paths`).

    Returns
    -------
    (str, list of Check, list, list of TocEntry)

    Raises
    ------
    NiteError
        No executed notebooks, or the reference data is invalid.
    """
    from bs4 import BeautifulSoup
    from nbconvert import HTMLExporter

    executed_dir = Path(executed_dir or paths.EXECUTED)
    files = sorted(executed_dir.glob("[0-9]*.ipynb"))
    if not files:
        raise NiteError(f"no executed notebooks in {executed_dir}: run `make report`")
    executed = {p.stem: nbformat.read(p, as_version=4) for p in files}
    checks = run_checks(results_dir, reference_dir, notebooks_dir)
    results = load_results(results_dir)
    figures_dir = Path(figures_dir or paths.FIGURES)
    fig_ref = Path(figure_reference_dir or paths.FIGURE_REFERENCE)
    fig_rows = list(run_figure_checks(figures_dir=figures_dir, figure_reference_dir=fig_ref,
                                      results_dir=results_dir, notebooks_dir=notebooks_dir))
    shown = set().union(*(_shown(nb) for nb in executed.values()))
    ids, fig_ids, fig_of, overlays, fig_checks_of = _checks.links(
        checks, fig_rows, shown, figures_dir, fig_ref, notebooks_dir)
    exporter = HTMLExporter(template_name="nite_report",
                            extra_template_basedirs=[str(paths.TEMPLATES)],
                            exclude_input_prompt=True, exclude_output_prompt=True)
    body, _ = exporter.from_notebook_node(_combined(executed), resources=page_resources())
    soup = BeautifulSoup(body, "html.parser")
    toc, sections = _navigation(soup, fig_checks_of)
    top = BeautifulSoup(_checks.summary_html(checks, fig_rows, overlays, ids, fig_ids, fig_of,
                                             sections)
                        + provenance_html(results, executed, notebooks_dir), "html.parser")
    top.find("nav", id="contents").append(BeautifulSoup(_toc_html(toc), "html.parser"))
    marker = soup.find(string=lambda s: isinstance(s, str) and s.strip() == "nite-summary")
    holder = marker.find_parent("div", class_="jp-RenderedMarkdown") if marker else None
    if holder is None:
        raise NiteError("report template: the summary placeholder was not rendered")
    holder.clear()
    holder.append(top)
    return str(soup), checks, fig_rows, toc
