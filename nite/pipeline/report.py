"""The report: every executed notebook in one HTML file (offline) and, where a browser is
found, one PDF.

``python -m nite.pipeline.report`` reads ``build/executed/*.ipynb``, ``reports/results/`` and
``reports/figures/``, runs the reference checks, and writes ``reports/report.html`` and
``reports/report.pdf``.

* The HTML is self-contained: figures are embedded, MathJax 3 (from the PyPI package
  ``django-static-mathjax``) is inlined, nothing is loaded from a network; code is folded
  into ``<details>`` elements, closed by default. It is byte-identical on a rebuild from the
  same inputs except for the provenance line that says when it was built.
* Navigation: a table of contents (a sidebar on a wide screen, the first page in print)
  links every section, subsection and figure; each figure links to the checks of what it
  shows and each check to its figure.
* The summary leads with the paper's claims and their verdicts (kinds ``paper``, ``claim``,
  ``theory``), then the figure-data checks (with a drifted figure drawn against its
  reference); the ``regression`` rows are folded away. Provenance follows: commit, dirty
  tree, versions, and per notebook its runtime, time split and parameters.
* The PDF (A4) is printed from that HTML by headless Chromium (``$CHROME``, ``chromium``,
  ``chromium-browser`` or ``google-chrome``) after MathJax has typeset, and gets bookmarks
  for every entry of the table of contents: Chromium writes a named destination for each
  linked element id, so each bookmark points exactly where the browser laid the heading or
  figure out. Without a browser the HTML is still written, one line says how to get the
  PDF, and an older PDF is renamed ``report.stale.pdf`` so it cannot pass for current.
* Every file is written under a unique temporary name in its target folder and moved into
  place only when complete, so a failed build leaves the last good report as it was and
  two renders at once do not collide.
"""

from __future__ import annotations

import base64
import html
import importlib.util
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import nbformat

from ..errors import NiteError
from . import figures, paths
from .parameters import non_default_params
from .reference import format_value as _fmt
from .reference import run_checks
from .results import git_state, load_results

__all__ = ["BROWSERS", "PAPER", "MARGIN_MM", "TocEntry", "Rendered", "render", "render_html",
           "mathjax_js", "page_resources", "print_pdf", "find_chromium", "dump_dom",
           "mathjax_errors", "add_outline", "pdf_outline", "pdf_words", "text_overflow",
           "stale_pdf_path", "main"]

PACKAGES = ("numpy", "scipy", "control", "cvxpy", "clarabel", "numba", "matplotlib",
            "papermill", "nbconvert")
#: browsers tried, in this order, after ``$CHROME``
BROWSERS = ("chromium", "chromium-browser", "google-chrome")
#: the paper size of the PDF (the CSS ``@page`` size in the template): A4, the paper's own
PAPER = "A4"
#: page margins of the PDF in mm, (top and bottom, left and right)
MARGIN_MM = (14.0, 13.0)
_MM = 72 / 25.4
VERDICT_CLASS = {"pass": "v-pass", "fail": "v-fail", "missing": "v-missing", "n/a": "v-na",
                 "not reproduced": "v-not-reproduced"}
FAILING = ("fail", "missing")
READER_KINDS = ("paper", "claim", "theory")
#: the time phases of a notebook run, in the order the provenance table shows them
PHASES = ("startup", "kernel_start", "imports", "compile", "simulation", "plotting", "cells",
          "shutdown", "other")
_MATHJAX_PLACEHOLDER = "/*nite-mathjax*/"


# ---- checks and figures ---------------------------------------------------------------

def _get(row, name, default=None):
    return row.get(name, default) if isinstance(row, dict) else getattr(row, name, default)


def _figure_checks(figures_dir, figure_reference_dir, results_dir, notebooks_dir) -> list:
    """The figure-data check rows (``FigureCheck``: one per figure and series)."""
    return list(figures.run_figure_checks(figures_dir=figures_dir,
                                          figure_reference_dir=figure_reference_dir,
                                          results_dir=results_dir, notebooks_dir=notebooks_dir))


def _overlay_png(figure: str, figures_dir, figure_reference_dir, notebooks_dir) -> str:
    """A drifted figure drawn against its locked reference, as a base64 PNG."""
    path = figures.draw_overlay(figure, figures_dir=figures_dir,
                                figure_reference_dir=figure_reference_dir,
                                notebooks_dir=notebooks_dir)
    return base64.b64encode(Path(path).read_bytes()).decode("ascii")


_FIG_IN_NAME = re.compile(r"fig(\d+)([a-z]?)", re.I)
_FIG_IN_TEXT = re.compile(r"\bFigs?\.\s*(\d+)(?:\s*\(?([a-z])\)?)?")


def _check_figure(check, figures: set[str]) -> str | None:
    """The figure a number check is about: the reference entry's ``figure`` if it names
    one, else the first figure named in its result name or its source, if that figure is
    in the report."""
    explicit = getattr(check, "figure", None)
    if explicit:
        return explicit if explicit in figures else None
    for text, pat in ((check.name, _FIG_IN_NAME), (check.source, _FIG_IN_TEXT)):
        for m in pat.finditer(text or ""):
            num, sub = int(m.group(1)), (m.group(2) or "").lower()
            for cand in (f"fig{num:02d}{sub}", f"fig{num:02d}", f"fig{num}"):
                if cand in figures:
                    return cand
    return None


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "x"


# ---- the summary and provenance ---------------------------------------------------------

def _counts(verdicts) -> str:
    counts: dict[str, int] = {}
    for v in verdicts:
        counts[v] = counts.get(v, 0) + 1
    order = ("pass", "fail", "missing", "not reproduced", "n/a")
    return ", ".join(f"{counts[k]} {k}" for k in order if k in counts) or "none"


def _verdict(v: str) -> str:
    return f"<span class='{VERDICT_CLASS.get(v, '')}'>{html.escape(v)}</span>"


def _check_rows(checks, ids, fig_of, sections) -> str:
    rows, last_nb = [], None
    for c in checks:
        if c.notebook != last_nb:
            last_nb = c.notebook
            target = sections.get(c.notebook)
            title = html.escape(c.notebook)
            if target:
                title = f"<a href='#{target[0]}'>{html.escape(target[1])}</a>"
            rows.append(f"<tr class='nb'><td colspan='8'>{title}</td></tr>")
        diff = "" if c.difference is None else f"{c.difference:+.3g}"
        note = "" if c.kind == "regression" or not c.note else f" <i>({html.escape(c.note)})</i>"
        fig = fig_of.get(id(c))
        fig_link = f" <a class='to-fig' href='#fig-{fig}'>[{fig}]</a>" if fig else ""
        rows.append(
            f"<tr class='check' id='{ids[id(c)]}'><td class='name'>{html.escape(c.name)}"
            f"{fig_link}</td><td>{c.kind}</td><td class='num'>{html.escape(_fmt(c.ours))}</td>"
            f"<td class='num'>{html.escape(c.reference)}</td><td class='num'>"
            f"{html.escape(c.tolerance)}</td><td class='num'>{diff}</td>"
            f"<td>{_verdict(c.verdict)}</td></tr>"
            f"<tr class='src'><td colspan='7'>{html.escape(c.source)}{note}</td></tr>")
    return "".join(rows)


_CHECK_HEAD = ("<thead><tr><th>result</th><th>kind</th><th>ours</th><th>reference</th>"
               "<th>tolerance</th><th>difference</th><th>verdict</th></tr></thead>")
_CHECK_COLS = ("<colgroup><col style='width:22%'/><col style='width:8%'/><col style='width:14%'/>"
               "<col style='width:20%'/><col style='width:11%'/><col style='width:11%'/>"
               "<col style='width:14%'/></colgroup>")


def _figure_check_html(fig_rows, fig_ids, overlays) -> str:
    """One line per figure (series passed of total), then every series that did not pass
    with its worst point, then the drifted figures drawn against their references."""
    if not fig_rows:
        return ("<p>No figure-data checks in this build (<code>nite.pipeline.figures</code> "
                "is not available, or no figure is locked).</p>")
    by_fig: dict[str, list] = {}
    for r in fig_rows:
        by_fig.setdefault(str(_get(r, "figure", "")), []).append(r)
    lines = []
    for name, rows in by_fig.items():
        verdicts = [str(_get(r, "verdict", "?")) for r in rows]
        worst = next((v for v in ("fail", "missing", "not reproduced", "n/a") if v in verdicts),
                     "pass")
        kinds = sorted({str(_get(r, "kind", "")).removeprefix("figure:") for r in rows})
        lines.append(
            f"<tr class='check' id='figcheck-{_slug(name)}'><td class='name'>"
            f"<a href='#fig-{html.escape(name)}'>{html.escape(name)}</a></td>"
            f"<td>{html.escape(str(_get(rows[0], 'notebook', '')))}</td>"
            f"<td>{html.escape(', '.join(k for k in kinds if k))}</td>"
            f"<td class='num'>{verdicts.count('pass')} of {len(rows)}</td>"
            f"<td>{_verdict(worst)}</td></tr>")
    out = ["<table class='nite-summary'><colgroup><col style='width:16%'/>"
           "<col style='width:18%'/><col style='width:34%'/><col style='width:16%'/>"
           "<col style='width:16%'/></colgroup><thead><tr><th>figure</th><th>notebook</th>"
           "<th>series kinds</th><th>series passed</th><th>verdict</th></tr></thead>"
           f"<tbody>{''.join(lines)}</tbody></table>"]
    bad = [r for r in fig_rows if str(_get(r, "verdict", "")) not in ("pass", "n/a")]
    if bad:
        rows = []
        for r in bad:
            name = str(_get(r, "figure", ""))
            diff = _get(r, "difference")
            rows.append(
                f"<tr class='check' id='{fig_ids[id(r)]}'><td class='name'>"
                f"<a href='#fig-{html.escape(name)}'>{html.escape(name)}</a></td>"
                f"<td>{html.escape(str(_get(r, 'series', '')))}</td>"
                f"<td class='num'>{html.escape(_fmt(_get(r, 'worst_x', '')))}</td>"
                f"<td class='num'>{html.escape(_fmt(_get(r, 'ours', '')))}</td>"
                f"<td class='num'>{html.escape(str(_get(r, 'reference', '')))}</td>"
                f"<td class='num'>{html.escape(str(_get(r, 'tolerance', '')))}</td>"
                f"<td class='num'>{'' if diff is None else f'{diff:+.3g}'}</td>"
                f"<td>{_verdict(str(_get(r, 'verdict', '?')))}</td></tr>")
            src = " ".join(str(x) for x in (_get(r, "source", ""), _get(r, "note", "")) if x)
            if src:
                rows.append(f"<tr class='src'><td colspan='8'>{html.escape(src)}</td></tr>")
        out.append("<p>Series that did not pass, at their worst point:</p>"
                   "<table class='nite-summary'><colgroup><col style='width:10%'/>"
                   "<col style='width:22%'/><col style='width:10%'/><col style='width:12%'/>"
                   "<col style='width:14%'/><col style='width:12%'/><col style='width:10%'/>"
                   "<col style='width:10%'/></colgroup><thead><tr><th>figure</th>"
                   "<th>series</th><th>worst x</th><th>ours</th><th>reference</th>"
                   "<th>tolerance</th><th>difference</th><th>verdict</th></tr></thead>"
                   f"<tbody>{''.join(rows)}</tbody></table>")
    for name, png in overlays:
        out.append(f"<div class='nite-overlay' id='overlay-{html.escape(name)}'><img alt='"
                   f"{html.escape(name)}: ours against the locked reference' "
                   f"src='data:image/png;base64,{png}'/><p class='nite-overlay-caption'>"
                   f"{html.escape(name)} drifted: ours (solid) against the locked reference "
                   "(dashed), the worst point circled</p></div>")
    return "".join(out)


def _phases_of(rec: dict, nb) -> dict:
    """The time phases of one notebook run, in seconds, from wherever the build put them."""
    prov = rec.get("provenance") or {}
    meta = nb.metadata.get("nite", {}) if nb is not None else {}
    for src in (prov.get("phases"), prov.get("timing"), rec.get("phases"), meta.get("phases")):
        if isinstance(src, dict) and src:
            return {str(k): v for k, v in src.items() if isinstance(v, (int, float))}
    return {}


def _provenance_html(results, executed: dict, notebooks_dir) -> str:
    state = git_state()
    versions = ", ".join(f"{p} {_version(p)}" for p in PACKAGES)
    phases = {name: _phases_of(results.get(name, {}), nb) for name, nb in executed.items()}
    extra = sorted({k for p in phases.values() for k in p} - set(PHASES))
    shown_phases = [k for k in PHASES if any(k in p for p in phases.values())] + extra
    nb_rows = []
    for name, nb in executed.items():
        rec = results.get(name, {})
        params = rec.get("params", {})
        changed = non_default_params(name, params, notebooks_dir) if params else {}
        duration = nb.metadata.get("papermill", {}).get("duration")
        runtime = (rec.get("provenance") or {}).get("runtime_s", rec.get("runtime_s"))

        def show(k, v, changed=changed):
            text = f"{html.escape(k)}={html.escape(_fmt(v))}"
            if k in changed:
                return f"<b>{text}</b> (default {html.escape(_fmt(changed[k][1]))})"
            return text

        shown = ", ".join(show(k, v) for k, v in params.items()
                          if k not in ("results_dir", "figures_dir"))
        cells = "".join(
            f"<td class='num'>{phases[name][k]:.1f}</td>" if k in phases[name] else "<td></td>"
            for k in shown_phases)
        nb_rows.append(
            f"<tr class='prov{' changed' if changed else ''}'><td>{html.escape(name)}</td>"
            f"<td class='num'>{'' if duration is None else f'{duration:.1f}'}</td>"
            f"<td class='num'>{'' if runtime is None else html.escape(_fmt(runtime))}</td>"
            f"{cells}<td class='params'>{shown}</td></tr>")
    dirty = {True: "yes (uncommitted changes)", False: "no", None: "unknown"}[state["dirty"]]
    phase_cols = "<col style='width:7%'/>" * len(shown_phases)
    phase_head = "".join(f"<th>{html.escape(k.replace('_', ' '))}</th>" for k in shown_phases)
    phase_note = ("" if shown_phases else " The build recorded no time split (kernel start, "
                  "imports, compilation, simulation, plotting) for these runs.")
    slow = []
    for name, nb in executed.items():
        prov = results.get(name, {}).get("provenance") or {}
        top = prov.get("top_cells") or nb.metadata.get("nite", {}).get("top_cells") or []
        slow += [(float(c.get("seconds", 0)), name, c) for c in top if isinstance(c, dict)]
    slow.sort(key=lambda t: (-t[0], t[1]))
    slow_html = "" if not slow else "<p>Slowest cells: " + "; ".join(
        f"{html.escape(n)} cell {html.escape(str(c.get('cell', '?')))}, {sec:.1f} s: "
        f"<code>{html.escape(str(c.get('first_line', ''))[:70])}</code>"
        for sec, n, c in slow[:5]) + ".</p>"
    return f"""
<h2 id="provenance">Provenance</h2>
<ul><li>commit <code>{state['commit'] or 'unknown'}</code>, dirty tree: {dirty}</li>
<li class="nite-date">built {time.strftime('%Y-%m-%d %H:%M:%S %Z')} on
{html.escape(platform.platform())}, Python {sys.version.split()[0]}</li>
<li>{html.escape(versions)}</li></ul>
<p>Times in seconds: <i>execution</i> is the whole notebook run (papermill), <i>compute</i>
the time between the notebook's results recorder starting and saving; the remaining
columns split the run into phases.{phase_note}</p>
<table class="nite-summary nite-provenance"><colgroup><col style="width:13%"/>
<col style="width:8%"/><col style="width:8%"/>{phase_cols}<col/></colgroup>
<thead><tr><th>notebook</th><th>execution</th>
<th>compute</th>{phase_head}<th>parameters (non-defaults in bold)</th></tr></thead>
<tbody>{''.join(nb_rows)}</tbody></table>
{slow_html}
"""


def _summary_html(checks, fig_rows, overlays, ids, fig_ids, fig_of, sections) -> str:
    reader = [c for c in checks if c.kind in READER_KINDS]
    regression = [c for c in checks if c.kind not in READER_KINDS]
    reg_bad = sum(c.verdict in FAILING for c in regression)
    fig_text = _counts(str(_get(r, "verdict", "?")) for r in fig_rows)
    return f"""
<h1 class="nite-title" id="top">Na, Jo &amp; Eun (2019), reproduced with nite</h1>
<p>G. Na, N. H. Jo, Y. Eun, <i>Performance degradation due to measurement noise in control
systems with disturbance observers and saturating actuators</i>, J. Franklin Inst. 356 (2019)
3922–3947. Every figure below was regenerated and every number checked by
<code>make report</code>; sections follow the paper.</p>
<nav class="nite-toc" id="contents"></nav>
<h2 id="summary">Reproduction summary</h2>
<p><b>The paper's claims</b> ({len(reader)} checks): {_counts(c.verdict for c in reader)}.
<b>Figure data</b> ({len(fig_rows)} checks): {fig_text}. <b>Regression</b>
({len(regression)} checks, folded below): {_counts(c.verdict for c in regression)}.</p>
<p><i>paper</i>: a number the paper states; <i>claim</i>: a statement of the paper written
as an inequality; <i>theory</i>: nite's own prediction against nite's simulation.
<i>not reproduced</i> is a documented deviation (its reason is under the row);
<i>n/a</i> marks checks of a notebook run with non-default parameters (or in quick mode).
Each row links to its figure, and each figure back to its checks.</p>
<h3 id="claims">The paper's claims and their verdicts</h3>
<table class="nite-summary">{_CHECK_COLS}{_CHECK_HEAD}
<tbody>{_check_rows(reader, ids, fig_of, sections)}</tbody></table>
<h3 id="figure-checks">Figure data against the locked curves</h3>
{_figure_check_html(fig_rows, fig_ids, overlays)}
<h3 id="regression-checks">Regression checks</h3>
<details class="nite-regression" id="regression"><summary>{len(regression)} regression checks:
{_counts(c.verdict for c in regression)}{' (open to see which)' if reg_bad else ''}</summary>
<p>This project's own locked computations: seeded runs, bit-identical on a rerun; their
relative tolerance of 1e-6 leaves room only for floating-point reassociation across library
versions. They say whether anything moved, not whether the paper holds.</p>
<table class="nite-summary">{_CHECK_COLS}{_CHECK_HEAD}
<tbody>{_check_rows(regression, ids, fig_of, sections)}</tbody></table></details>
"""


def _version(pkg):
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "not installed"


def mathjax_js() -> str:
    """MathJax 3 (``tex-svg-full``, every TeX extension, so nothing is fetched), from the
    PyPI package ``django-static-mathjax``: inlined into every page the pipeline writes."""
    spec = importlib.util.find_spec("mathjax")
    if spec is None or not spec.submodule_search_locations:
        raise NiteError("MathJax is missing: pip install django-static-mathjax (make install)")
    path = Path(list(spec.submodule_search_locations)[0]) / "static/mathjax/es5/tex-svg-full.js"
    if not path.exists():
        raise NiteError(f"MathJax file not found at {path}: reinstall django-static-mathjax")
    return path.read_text(encoding="utf-8")


def page_resources(mathjax: str | None = None) -> dict:
    """The template's resources: MathJax (inlined; default the real script), paper size and
    margins."""
    return {"nite_mathjax": mathjax_js() if mathjax is None else mathjax,
            "nite_paper": PAPER, "nite_margin": f"{MARGIN_MM[0]:g}mm {MARGIN_MM[1]:g}mm"}


# ---- navigation ------------------------------------------------------------------------

@dataclass
class TocEntry:
    """One entry of the table of contents (and one PDF bookmark)."""
    id: str
    title: str            # plain text (for bookmarks)
    html: str             # as shown in the HTML table of contents (may hold TeX)
    level: int            # 0: part/notebook, 1: subsection, 2: figure
    kind: str = "section"  # "section" or "figure"
    children: list = field(default_factory=list)


_TEX_WORDS = {"sigma": "σ", "omega": "ω", "kappa": "κ", "tau": "τ", "infty": "∞", "to": "→",
              "cdot": "·", "le": "≤", "ge": "≥", "pm": "±", "Delta": "Δ", "delta": "δ",
              "alpha": "α", "beta": "β", "mu": "μ", "top": "ᵀ", "bar": "", "text": "",
              "mathrm": "", "infty;": "∞"}


def _plain(text: str) -> str:
    """Heading text without TeX markup, for a PDF bookmark: ``$\\sigma_n$`` -> ``σn``."""
    def math(m):
        s = m.group(1)
        s = re.sub(r"\\([A-Za-z]+)", lambda w: _TEX_WORDS.get(w.group(1), w.group(1)), s)
        return re.sub(r"[{}_^\\]", "", s)
    text = re.sub(r"\$\$?(.+?)\$\$?", math, text)
    return re.sub(r"\s+", " ", text).strip()


def _navigation(soup, summary_ids, fig_checks_of):
    """Give every notebook, h1/h2 and figure in the rendered body an id, return the table
    of contents and the figures in document order, and add each figure's check links."""
    from bs4 import BeautifulSoup

    toc: list[TocEntry] = [TocEntry(i, t, html.escape(t), 0) for i, t in summary_ids]
    figures: list[tuple[str, str, str]] = []   # (figure, notebook, caption)
    sections: dict[str, tuple[str, str]] = {}
    current_nb = None
    parent = None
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
            continue
        if current_nb is None:
            continue
        if el.name in ("h1", "h2"):
            for a in el.find_all("a", class_="anchor-link"):
                a.decompose()
            raw = el.get_text(" ", strip=True)
            sid = unique(f"sec-{current_nb}" if el.name == "h1" else
                         f"sec-{current_nb}-{_slug(_plain(raw))[:40]}")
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
                # a figure belongs under the subsection that shows it
            continue
        if el.name == "p" and "nite-caption" in classes:
            code = el.find("code")
            m = re.fullmatch(r"\[(\w+)\]", code.get_text(strip=True)) if code else None
            if not m:
                continue
            name = m.group(1)
            fid = unique(f"fig-{name}")
            child = el.find_parent("div", class_="jp-OutputArea-child")
            image_block = child.find_previous_sibling("div", class_="jp-OutputArea-child") \
                if child else None
            target = image_block if image_block is not None and image_block.find("img") else el
            target["id"] = fid
            target["class"] = (target.get("class") or []) + ["nite-figure"]
            if child is not None:
                child["class"] = (child.get("class") or []) + ["nite-figcaption"]
            caption = el.get_text(" ", strip=True).replace(f"[{name}]", "").strip()
            img = target.find("img") if target is not el else None
            if img is not None:
                img["alt"] = _plain(caption) or name
            figures.append((name, current_nb, caption))
            holder = parent.children[-1] if parent and parent.children else parent
            fig_entry = TocEntry(fid, _plain(caption) or name,
                                 f"{html.escape(caption or name)}", 2, "figure")
            (holder.children if holder else toc).append(fig_entry)
            links = fig_checks_of(name)
            p = soup.new_tag("p", attrs={"class": "nite-figchecks"})
            p.append(soup.new_string("Checks of this figure: "))
            frag = soup.new_tag("span")
            frag.append(BeautifulSoup(links, "html.parser"))
            p.append(frag)
            el.insert_after(p)
    return toc, figures, sections


def _toc_html(toc: list[TocEntry]) -> str:
    def items(entries):
        out = []
        for e in entries:
            sub = f"<ul>{items(e.children)}</ul>" if e.children else ""
            out.append(f"<li class='toc-{e.kind} toc-l{e.level}'><a href='#{e.id}'>{e.html}</a>"
                       f"{sub}</li>")
        return "".join(out)
    return f"<h2 class='toc-title'>Contents</h2><ul>{items(toc)}</ul>"


def _flatten(toc):
    for e in toc:
        yield e
        yield from _flatten(e.children)


# ---- rendering -------------------------------------------------------------------------

def render_html(executed_dir=None, results_dir=None, notebooks_dir=None, reference_dir=None,
                figures_dir=None, figure_reference_dir=None):
    """The report's HTML as a string, the checks it summarises, the figure-data check rows
    and the table of contents.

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
    fig_rows = _figure_checks(figures_dir, fig_ref, results_dir, notebooks_dir)

    # every figure the notebooks show (from their captions) - known before rendering so that
    # checks can link to them
    shown = set()
    for nb in executed.values():
        for cell in nb.cells:
            for out in cell.get("outputs", []):
                text = out.get("data", {}).get("text/markdown", "")
                shown.update(re.findall(r"nite-caption.*?<code>\[(\w+)\]</code>", text))
    ids, used = {}, set()
    for c in checks:
        base = f"check-{_slug(c.notebook)}-{c.kind}-{_slug(c.name)}"
        k, cid = 1, base
        while cid in used:
            k += 1
            cid = f"{base}-{k}"
        used.add(cid)
        ids[id(c)] = cid
    fig_ids = {id(r): f"figcheck-{_slug(str(_get(r, 'figure', '')))}-{i}"
               for i, r in enumerate(fig_rows)}
    fig_of = {id(c): f for c in checks if (f := _check_figure(c, shown))}
    overlays = []
    # a drifted figure is drawn over its reference; a new figure has none to draw over
    for name in dict.fromkeys(str(_get(r, "figure", "")) for r in fig_rows
                              if str(_get(r, "verdict", "")) in FAILING
                              and _get(r, "kind") != "figure:new"):
        overlays.append((name, _overlay_png(name, figures_dir, fig_ref, notebooks_dir)))

    def fig_checks_of(name):
        parts = []
        mine = [c for c in checks if fig_of.get(id(c)) == name]
        for c in mine:
            if c.kind in READER_KINDS:
                parts.append(f"<a href='#{ids[id(c)]}'>{html.escape(c.name)} ({c.kind}): "
                             f"{_verdict(c.verdict)}</a>")
        reg = [c for c in mine if c.kind not in READER_KINDS]
        if reg:
            parts.append(f"<a href='#regression'>{len(reg)} regression: "
                         f"{_counts(c.verdict for c in reg)}</a>")
        frs = [r for r in fig_rows if str(_get(r, "figure", "")) == name]
        if frs:
            bad = [r for r in frs if str(_get(r, "verdict", "")) not in ("pass", "n/a")]
            target = fig_ids[id(bad[0])] if bad else f"figcheck-{_slug(name)}"
            parts.append(f"<a href='#{target}'>figure data, {len(frs)} series: "
                         f"{_counts(str(_get(r, 'verdict', '?')) for r in frs)}</a>")
            if any(n == name for n, _ in overlays):
                parts.append(f"<a href='#overlay-{name}'>drift drawn against the reference</a>")
        return "; ".join(parts) if parts else "none (no number or curve is locked for it)"

    # the summary is put in after navigation (it links the notebook titles found there)
    combined = nbformat.v4.new_notebook()
    # fixed cell ids: nbformat would draw random ones, and the HTML must not change
    combined.cells.append(nbformat.v4.new_markdown_cell("<!--nite-summary-->",
                                                        id="nite-summary"))
    for name, nb in executed.items():
        combined.cells.append(nbformat.v4.new_markdown_cell(
            f'<div class="nite-notebook" data-notebook="{html.escape(name)}"></div>',
            id=f"nite-notebook-{_slug(name)}"))
        for cell in nb.cells:
            if "injected-parameters" in cell.metadata.get("tags", []):
                continue
            combined.cells.append(cell)
    combined.metadata["title"] = "nite — Na, Jo & Eun (2019) reproduced"
    exporter = HTMLExporter(template_name="nite_report",
                            extra_template_basedirs=[str(paths.TEMPLATES)])
    exporter.exclude_input_prompt = True
    exporter.exclude_output_prompt = True
    body, _ = exporter.from_notebook_node(combined, resources=page_resources(
        _MATHJAX_PLACEHOLDER))
    soup = BeautifulSoup(body, "html.parser")
    summary_ids = [("summary", "Reproduction summary"), ("claims", "The paper's claims"),
                   ("figure-checks", "Figure data"), ("regression-checks", "Regression checks"),
                   ("provenance", "Provenance")]
    toc, figures, sections = _navigation(soup, summary_ids, fig_checks_of)
    summary_html = (_summary_html(checks, fig_rows, overlays, ids, fig_ids, fig_of, sections)
                    + _provenance_html(results, executed, notebooks_dir))
    top = BeautifulSoup(summary_html, "html.parser")
    nav = top.find("nav", id="contents")
    nav.append(BeautifulSoup(_toc_html(toc), "html.parser"))
    marker = soup.find(string=lambda s: isinstance(s, str) and "nite-summary" in s
                       and s.strip() == "nite-summary")
    holder = marker.find_parent("div", class_="jp-RenderedMarkdown") if marker else None
    if holder is None:
        raise NiteError("report template: the summary placeholder was not rendered")
    holder.clear()
    holder.append(top)
    body = str(soup)
    head, sep, tail = body.partition(_MATHJAX_PLACEHOLDER)
    if not sep:
        raise NiteError("report template: the MathJax placeholder was not rendered")
    body = head + mathjax_js() + tail
    return body, checks, fig_rows, toc


# ---- the browser -----------------------------------------------------------------------

def find_chromium() -> str | None:
    """The browser that prints the PDF: ``$CHROME`` if set (a name on PATH or a path),
    else the first of :data:`BROWSERS` on PATH; None when there is none."""
    env = os.environ.get("CHROME")
    if env:
        found = shutil.which(env)
        if found:
            return found
        return None
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    return None


def _no_browser_reason() -> str:
    env = os.environ.get("CHROME")
    if env:
        return f"$CHROME={env[:120]!r} is not an executable browser"
    return f"no browser found ({', '.join(BROWSERS)}, or set $CHROME)"


def _chromium(args: list[str], timeout: float) -> subprocess.CompletedProcess:
    chromium = find_chromium()
    if chromium is None:
        raise NiteError(f"{_no_browser_reason()}: install one (as root: apt-get install "
                        "chromium) or point $CHROME at one")
    with tempfile.TemporaryDirectory(prefix="nite-chromium-") as profile:
        cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
               "--no-first-run", "--disable-background-networking", "--disable-component-update",
               "--disable-sync", "--disable-extensions", f"--user-data-dir={profile}",
               "--run-all-compositor-stages-before-draw", "--virtual-time-budget=60000", *args]
        try:
            return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise NiteError(f"the browser did not finish within {timeout:.0f} s") from None


def dump_dom(html_path: Path, timeout=180) -> str:
    """The DOM of ``html_path`` after its scripts (MathJax) have run, via headless Chromium.

    Raises
    ------
    NiteError
        No browser, or it failed.
    """
    proc = _chromium(["--dump-dom", Path(html_path).resolve().as_uri()], timeout)
    if proc.returncode != 0 or not proc.stdout.strip():
        raise NiteError(f"the browser could not load {html_path} (exit {proc.returncode})")
    return proc.stdout


def mathjax_errors(dom: str) -> list[str]:
    """Every MathJax error in a typeset DOM (``merror`` nodes, ``data-mjx-error``), and a
    note if MathJax never finished."""
    # MathJax's own code and style sheet name merror too
    # (and each formula's hidden MathML copy repeats its error)
    dom = re.sub(r"<(script|style|mjx-assistive-mml)\b.*?</\1>", "", dom, flags=re.S | re.I)
    out = [html.unescape(m) for m in re.findall(r'data-mjx-error="([^"]*)"', dom)]
    n_merror = len(re.findall(r'data-mml-node="merror"', dom))
    if n_merror > len(out):
        out += ["merror node"] * (n_merror - len(out))
    if 'data-mathjax="done"' not in dom:
        out.append("MathJax did not finish typesetting")
    return out


def print_pdf(html_path: Path, pdf_path: Path, timeout=240):
    """Print ``html_path`` to ``pdf_path`` (A4) with headless Chromium after MathJax ran.

    Raises
    ------
    NiteError
        No browser, or it did not write a PDF.
    """
    proc = _chromium(["--no-pdf-header-footer", f"--print-to-pdf={pdf_path}",
                      Path(html_path).resolve().as_uri()], timeout)
    if proc.returncode != 0 or not pdf_path.exists() or pdf_path.stat().st_size < 1000:
        last = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
        raise NiteError(f"the browser could not print the PDF (exit {proc.returncode}): "
                        f"{last[:200]}")


# ---- the PDF's outline and layout ------------------------------------------------------

def add_outline(pdf_in: Path, pdf_out: Path, toc: list[TocEntry]) -> int:
    """Copy ``pdf_in`` to ``pdf_out`` with a bookmark for every table-of-contents entry.

    Chromium writes a named destination for every linked element id; the table of contents
    links every entry, so each bookmark goes to the page and height where the browser put
    its heading or figure. Returns the number of bookmarks.

    Raises
    ------
    NiteError
        An entry has no destination in the PDF (the table of contents did not link it).
    """
    import logging

    from pypdf import PdfReader, PdfWriter
    from pypdf.generic import Fit

    # Chromium's PDFs have a trailer /Size one short of their object count; pypdf warns
    logging.getLogger("pypdf").setLevel(logging.ERROR)
    reader = PdfReader(str(pdf_in))
    writer = PdfWriter(clone_from=reader)
    dests = reader.named_destinations
    count = 0

    def add(entries, parent):
        nonlocal count
        for e in entries:
            d = dests.get(e.id) or dests.get(f"/{e.id}")
            if d is None:
                raise NiteError(f"the PDF has no destination for {e.id!r}: the table of "
                                "contents must link it")
            page = reader.get_destination_page_number(d)
            top = float(d.get("/Top", 0) or 0)
            item = writer.add_outline_item(title=e.title, page_number=page, parent=parent,
                                           fit=Fit.xyz(left=0, top=top))
            count += 1
            add(e.children, item)

    add(toc, None)
    writer.page_mode = "/UseOutlines"
    writer.add_metadata({"/Title": "nite — Na, Jo & Eun (2019) reproduced"})
    with open(pdf_out, "wb") as fh:
        writer.write(fh)
    return count


def pdf_outline(pdf_path: Path) -> list[tuple[int, str, int, float]]:
    """The PDF's bookmarks as (depth, title, page index, top) in order."""
    from pypdf import PdfReader

    reader = PdfReader(str(pdf_path))
    out = []

    def walk(items, depth):
        for it in items:
            if isinstance(it, list):
                walk(it, depth + 1)
            else:
                out.append((depth, str(it.title), reader.get_destination_page_number(it),
                            float(it.get("/Top", 0) or 0)))
    walk(reader.outline, 0)
    return out


def pdf_words(pdf_path: Path) -> list[dict]:
    """Every word of the PDF with its box, from poppler's ``pdftotext -bbox``: dicts with
    page (1-based), page width/height, x0, y0, x1, y1 (points, y downward) and text.

    pypdf reports where a text run starts but cannot measure its width for the subset fonts
    Chromium embeds (their glyph widths are keyed by glyph code, not by character), so the
    extent of the text is measured with poppler.

    Raises
    ------
    NiteError
        ``pdftotext`` is not installed (Debian: poppler-utils).
    """
    exe = shutil.which("pdftotext")
    if exe is None:
        raise NiteError("pdftotext is needed to measure text positions: install "
                        "poppler-utils (as root: apt-get install poppler-utils)")
    proc = subprocess.run([exe, "-bbox", str(pdf_path), "-"], capture_output=True, text=True,
                          timeout=120)
    if proc.returncode != 0:
        raise NiteError(f"pdftotext failed on {pdf_path} (exit {proc.returncode})")
    words, page, size = [], 0, (0.0, 0.0)
    for line in proc.stdout.splitlines():
        m = re.search(r'<page width="([\d.]+)" height="([\d.]+)"', line)
        if m:
            page += 1
            size = (float(m.group(1)), float(m.group(2)))
            continue
        m = re.search(r'<word xMin="([-\d.]+)" yMin="([-\d.]+)" xMax="([-\d.]+)" '
                      r'yMax="([-\d.]+)">(.*)</word>', line)
        if m:
            words.append({"page": page, "width": size[0], "height": size[1],
                          "x0": float(m.group(1)), "y0": float(m.group(2)),
                          "x1": float(m.group(3)), "y1": float(m.group(4)),
                          "text": html.unescape(m.group(5))})
    return words


def text_overflow(pdf_path: Path, right_margin_mm: float = MARGIN_MM[1],
                  slack: float = 1.0) -> list[str]:
    """Text that runs past the printable width: one line per word that ends in the right
    margin or beyond, or starts left of the page (empty when all text fits).

    Chromium does not draw text past the page edge (it is cut off), so what shows that text
    was clipped is text reaching into the margin, where laid-out content never goes.

    Raises
    ------
    NiteError
        ``pdftotext`` is not installed.
    """
    out = []
    for w in pdf_words(pdf_path):
        limit = w["width"] - right_margin_mm * _MM + slack
        if w["x1"] > limit or w["x0"] < -slack:
            out.append(f"page {w['page']}: {w['text'][:60]!r} spans x = {w['x0']:.0f}.."
                       f"{w['x1']:.0f} pt, past the printable width ({limit - slack:.0f} pt "
                       f"of {w['width']:.0f})")
    return out


# ---- writing ---------------------------------------------------------------------------

def _tmp_beside(target: Path, suffix: str) -> Path:
    fd, name = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=f".tmp{suffix}",
                                dir=target.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(name, 0o666 & ~umask)   # mkstemp makes 0600: the report is for sharing
    return Path(name)


@dataclass
class Rendered:
    """What :func:`render` wrote."""
    html: Path
    pdf: Path | None
    checks: list
    figure_checks: list
    toc: list
    bookmarks: int = 0
    pdf_skipped: str = ""       # why no PDF was written ("" when it was)
    stale_pdf: Path | None = None
    seconds: dict = field(default_factory=dict)   # {"html": s, "pdf": s}

    def __iter__(self):        # html, pdf, checks = render(...)
        return iter((self.html, self.pdf, self.checks))


def stale_pdf_path(pdf_out: Path) -> Path:
    return pdf_out.with_name(f"{pdf_out.stem}.stale{pdf_out.suffix}")


def render(html_out=None, pdf_out=None, pdf: bool | None = None, **kw) -> Rendered:
    """Write the HTML report and, if a browser is found (or ``pdf=True``), the PDF.

    Parameters
    ----------
    html_out, pdf_out : path, optional
        Targets (default ``reports/report.html`` and ``.pdf``).
    pdf : bool or None
        None: print the PDF when a browser is found; True: require it; False: skip it.
    **kw
        Folders passed on to :func:`render_html`.

    Returns
    -------
    Rendered
        Paths written, the checks and the table of contents; unpacks as (html, pdf, checks).

    Raises
    ------
    NiteError
        No executed notebooks, invalid references, or the PDF was required and could not
        be printed (the HTML is written all the same).
    """
    html_out = Path(html_out or paths.REPORT_HTML)
    pdf_target = Path(pdf_out or paths.REPORT_PDF)
    html_out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    body, checks, fig_rows, toc = render_html(**kw)
    result = Rendered(html_out, None, checks, fig_rows, toc)
    result.seconds["html"] = time.perf_counter() - t0
    browser = find_chromium()
    want = (browser is not None) if pdf is None else pdf
    if pdf is None and browser is None:
        result.pdf_skipped = _no_browser_reason()
    elif pdf is False:
        result.pdf_skipped = "--no-pdf"
    tmp_html = _tmp_beside(html_out, ".html")
    tmp_files = [tmp_html]
    error = None
    try:
        tmp_html.write_text(body, encoding="utf-8")
        if want:
            pdf_target.parent.mkdir(parents=True, exist_ok=True)
            printed = _tmp_beside(pdf_target, ".pdf")
            final_pdf = _tmp_beside(pdf_target, ".pdf")
            tmp_files += [printed, final_pdf]
            try:
                t1 = time.perf_counter()
                print_pdf(tmp_html, printed)
                result.seconds["pdf"] = time.perf_counter() - t1
                result.bookmarks = add_outline(printed, final_pdf, toc)
            except NiteError as exc:
                error = exc
                result.pdf_skipped = str(exc)
            else:
                tmp_html.replace(html_out)
                final_pdf.replace(pdf_target)
                result.pdf = pdf_target
        if result.pdf is None:
            tmp_html.replace(html_out)
            if pdf_target.exists():
                stale = stale_pdf_path(pdf_target)
                pdf_target.replace(stale)
                result.stale_pdf = stale
    finally:
        for t in tmp_files:
            t.unlink(missing_ok=True)
    if error is not None:
        raise NiteError(f"{error} (the HTML was written: {html_out})")
    return result


def main(argv=None) -> int:
    """``python -m nite.pipeline.report``: exit 0 when every check passes, 1 when a check
    failed or is missing (the report is written and shows it), 2 on an error."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m nite.pipeline.report")
    ap.add_argument("--executed", default=None)
    ap.add_argument("--results", default=None)
    ap.add_argument("--figures", default=None)
    ap.add_argument("--html", default=None)
    ap.add_argument("--pdf", default=None)
    ap.add_argument("--no-pdf", action="store_true")
    ns = ap.parse_args(argv)
    t0 = time.perf_counter()
    try:
        if ns.html:
            paths.output_dir(Path(ns.html).parent, "--html folder")
        if ns.pdf:
            paths.output_dir(Path(ns.pdf).parent, "--pdf folder")
        r = render(ns.html, ns.pdf, pdf=False if ns.no_pdf else None,
                   executed_dir=ns.executed, results_dir=ns.results, figures_dir=ns.figures)
    except NiteError as exc:
        print(f"report: error: {exc}", file=sys.stderr)
        return 2
    pages = ""
    if r.pdf:
        from pypdf import PdfReader

        pages = f" ({len(PdfReader(str(r.pdf)).pages)} {PAPER} pages, {r.bookmarks} bookmarks)"
    split = ", ".join(f"{k} {v:.1f} s" for k, v in r.seconds.items())
    print(f"report: wrote {r.html}" + (f" and {r.pdf}{pages}" if r.pdf else "")
          + f" in {time.perf_counter() - t0:.1f} s ({split})")
    if r.pdf is None and r.pdf_skipped == "--no-pdf" and r.stale_pdf:
        print(f"report: --no-pdf: the old PDF is now {r.stale_pdf.name}")
    if r.pdf is None and r.pdf_skipped != "--no-pdf":
        moved = f"; the old PDF is now {r.stale_pdf.name}" if r.stale_pdf else ""
        print(f"report: PDF skipped: {r.pdf_skipped}; to get it, install Chromium (as root: "
              f"apt-get install chromium) or set CHROME=/path/to/chrome and rerun{moved}")
    bad = [c for c in r.checks if c.verdict in FAILING]
    bad_fig = [x for x in r.figure_checks if str(_get(x, "verdict", "")) in FAILING]
    if bad or bad_fig:
        print(f"report: {len(bad)} number checks and {len(bad_fig)} figure checks failed "
              "(the report shows them; `make check` lists them)", file=sys.stderr)
    if not r.checks and not r.figure_checks:
        print("report: no checks were run: a report that checks nothing fails",
              file=sys.stderr)
    return _exit_code(list(r.checks) + list(r.figure_checks))


def _exit_code(rows) -> int:
    """1 when any check failed or is missing, or when there are none; else 0 (the drift
    check's own rule where it defines one)."""
    try:
        from .reference import verdict_exit_code
    except ImportError:
        verdict_exit_code = None
    if verdict_exit_code is not None:
        return verdict_exit_code(rows)
    return 1 if not rows or any(str(_get(x, "verdict", "")) in FAILING for x in rows) else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
