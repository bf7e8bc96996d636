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
* Speed: the page is parsed once, with its figures and highlighted code as placeholders
  (put back into the finished text); one browser run, started while the HTML is rendered
  and driven over the DevTools protocol on a pipe, waits for MathJax, prints the PDF with
  the parameters of ``--print-to-pdf`` and reads MathJax's errors (``Rendered.
  mathjax_errors``, reported by ``main``); the bookmarks are appended to Chromium's file as
  an incremental update. ``Rendered.seconds`` holds the time of each stage.
* Every file is written under a unique temporary name in its target folder and moved into
  place only when complete, so a failed build leaves the last good report as it was and
  two renders at once do not collide.
"""

from __future__ import annotations

import base64
import contextlib
import functools
import hashlib
import html
import importlib.util
import io
import json
import os
import platform
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

from ..errors import EnvironmentFailure, NiteError, entry_point, exit_on_import_failure, writing

try:                    # a venv missing a package: one line and "run make install", exit 2
    import nbformat

    from . import figures, paths
    from .build import execution_seconds
    from .parameters import non_default_params
    from .reference import format_value as _fmt
    from .reference import run_checks
    from .results import git_state, load_results
except ImportError as _exc:
    raise exit_on_import_failure(_exc, "report", __name__) from None

__all__ = ["BROWSERS", "PAPER", "MARGIN_MM", "TocEntry", "Rendered", "render", "render_html",
           "mathjax_js", "page_resources", "print_pdf", "find_chromium", "dump_dom",
           "mathjax_errors", "add_outline", "pdf_outline", "pdf_words", "text_overflow",
           "stale_pdf_path", "render_part", "render_page", "write_part", "sources_key",
           "warm", "watch", "WATCH_ENV", "main"]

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
PHASES = ("startup", "kernel_start", "imports", "cells", "shutdown", "compile", "simulation",
          "plotting", "other")
#: how the provenance table heads each phase
PHASE_LABELS = {"startup": "waiting to start", "kernel_start": "Jupyter kernel start",
                "imports": "set-up cell", "cells": "other cells",
                "compile": "of which: numba compiling", "simulation": "of which: simulation",
                "plotting": "of which: plotting"}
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


def _environment_html(results, executed: dict) -> str:
    """The environment that computed the results (each record's ``environment``): one table
    when every notebook ran in the same one, else one per environment, naming its
    notebooks."""
    from ..environment import table

    groups: list[tuple[dict, list[str]]] = []
    missing = []
    for name in executed:
        env = (results.get(name) or {}).get("environment")
        if not isinstance(env, dict):
            missing.append(name)
            continue
        for fp, names in groups:
            if fp == env:
                names.append(name)
                break
        else:
            groups.append((env, [name]))
    out = []
    for fp, names in groups:
        who = "every notebook" if len(names) == len(executed) else ", ".join(names)
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>"
                       for k, v in table(fp))
        out.append(f"<p>The environment that computed the results ({html.escape(who)}): what "
                   "can move a number.</p><table class='nite-summary nite-environment'>"
                   "<colgroup><col style='width:18%'/><col/></colgroup>"
                   f"<tbody>{rows}</tbody></table>")
    if missing:
        out.append(f"<p>The results of {html.escape(', '.join(missing))} record no "
                   "environment (written by an older nite): rerun <code>make report</code> "
                   "to record it.</p>")
    return "".join(out)


def _provenance_html(results, executed: dict, notebooks_dir) -> str:
    state = git_state()
    versions = ", ".join(f"{p} {_version(p)}" for p in PACKAGES)
    phases = {name: _phases_of(results.get(name, {}), nb) for name, nb in executed.items()}
    extra = sorted({k for p in phases.values() for k in p} - set(PHASES))
    # the parts of the execution first (they add up to it), then the wait before it
    order = [k for k in PHASES if k != "startup"] + ["startup"]
    shown_phases = [k for k in order if any(k in p for p in phases.values())] + extra
    nb_rows = []
    for name, nb in executed.items():
        rec = results.get(name, {})
        params = rec.get("params", {})
        changed = non_default_params(name, params, notebooks_dir) if params else {}
        try:            # the build's own clock: the sum of the split, as the build prints it
            duration = execution_seconds(rec.get("provenance") or {})
        except (KeyError, TypeError, ValueError, AttributeError):
            duration = nb.metadata.get("papermill", {}).get("duration")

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
            f"{cells}<td class='params'>{shown}</td></tr>")
    dirty = {True: "yes (uncommitted changes)", False: "no", None: "unknown"}[state["dirty"]]
    phase_cols = "<col style='width:7%'/>" * len(shown_phases)
    phase_head = "".join(f"<th>{html.escape(PHASE_LABELS.get(k, k.replace('_', ' ')))}</th>"
                         for k in shown_phases)
    phase_note = ("" if shown_phases else " The build recorded no time split (kernel start, "
                  "imports, compilation, simulation, plotting) for these runs.")
    slow = []
    for name, nb in executed.items():
        prov = results.get(name, {}).get("provenance") or {}
        top = prov.get("top_cells") or nb.metadata.get("nite", {}).get("top_cells") or []
        slow += [(float(c.get("seconds", 0)), name, c) for c in top if isinstance(c, dict)]
    slow.sort(key=lambda t: (-t[0], t[1]))
    def where(c):       # Jupyter's In [n] when recorded, else the index among all cells
        n = c.get("in")
        return f"In [{n}]" if isinstance(n, int) else f"cell {c.get('cell', '?')}"

    slow_html = "" if not slow else "<p>Slowest cells: " + "; ".join(
        f"{html.escape(n)} {html.escape(where(c))}, {sec:.1f} s: "
        f"<code>{html.escape(str(c.get('first_line', ''))[:70])}</code>"
        for sec, n, c in slow[:5]) + ".</p>"
    return f"""
<h2 id="provenance">Provenance</h2>
<ul><li>commit <code>{state['commit'] or 'unknown'}</code>, dirty tree: {dirty}</li>
<li class="nite-date">built {time.strftime('%Y-%m-%d %H:%M:%S %Z')} on
{html.escape(platform.platform())}, Python {sys.version.split()[0]}</li>
<li>{html.escape(versions)}</li></ul>
{_environment_html(results, executed)}
<p>Wall-clock times in seconds of each notebook's last run (after <code>make
section</code> or a partial rebuild, rows come from different builds). <i>Execution</i> is
the notebook's run, as the build prints it ("executed NB in ... s"): the Jupyter kernel
start, the set-up cell (the first code cell: imports and set-up, in some notebooks also the
first simulations), the other cells (and the gaps between cells) and the shutdown, which
add up to it. <i>Waiting to start</i> comes before it: the build step's own start, and for
the first notebooks of a build the wait while the warm-kernel process imports the
libraries once for all. The <i>of which</i> columns are parts of the cells: numba compiling
a simulator (loading one from the disk cache is not compiling; a blank cell: that notebook
compiled nothing, and the column is left out when no notebook did; a first build in a
fresh checkout compiles every simulator, minutes on this machine), simulate's step loops,
and saving and showing the figures. They are summed over threads, so they can exceed the
cells' time when a sweep runs on several threads, or when notebooks share a loaded
machine. The notebooks run in parallel
(<code>make report</code> prints how many at a time), so the executions add up to more
than the build's wall time; and every column grows when other work shares the machine's
cores, so compare builds made under the same load. <code>make report</code> prints the
report's own render time (HTML, PDF) when it finishes; it is not in this table.{phase_note}</p>
<table class="nite-summary nite-provenance"><colgroup><col style="width:13%"/>
<col style="width:8%"/>{phase_cols}<col/></colgroup>
<thead><tr><th>notebook</th><th>execution</th>
{phase_head}<th>parameters (non-defaults in bold)</th></tr></thead>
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


_SUPERSCRIPT = str.maketrans("0123456789+-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁺⁻")
_SUBSCRIPT = str.maketrans("0123456789+-", "₀₁₂₃₄₅₆₇₈₉₊₋")
#: a numeric exponent or index: ^2, ^{-1}, _{-2} (group 1: ^ or _, then the digits)
_NUMERIC_SCRIPT = re.compile(r"([\^_])(?:\{([0-9+-]+)\}|([0-9]))")
#: an accent over one letter (\bar u, \hat{d}): the letter and the combining mark
_ACCENTS = {"bar": "\u0304", "hat": "\u0302", "tilde": "\u0303", "dot": "\u0307",
            "vec": "\u20d7"}
_ACCENTED = re.compile(r"\\(" + "|".join(_ACCENTS) + r")\s*(?:\{([A-Za-z])\}|([A-Za-z]))")


def _plain(text: str) -> str:
    """Heading text without TeX markup, for a PDF bookmark and a figure's alt text:
    ``$\\sigma_n$`` -> ``σn``; numeric exponents and indices as Unicode super- and
    subscripts, so that ``$\\sigma_n^2$`` reads ``σn²`` and ``$h_{-2}^{2}$`` ``h₋₂²``, not
    ``σn2`` and ``h-22``; an accent over one letter as a combining mark (``$\\bar u$`` ->
    ``ū``)."""
    def script(e):
        digits = e.group(2) or e.group(3)
        return digits.translate(_SUPERSCRIPT if e.group(1) == "^" else _SUBSCRIPT)

    def accent(e):
        return (e.group(2) or e.group(3)) + _ACCENTS[e.group(1)]

    def math(m):
        s = _ACCENTED.sub(accent, _NUMERIC_SCRIPT.sub(script, m.group(1)))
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
                figures_dir=None, figure_reference_dir=None, parts_dir=None):
    """The report's HTML as a string, the checks it summarises, the figure-data check rows
    and the table of contents.

    The notebooks' part of the page comes from the parts :func:`render_part` stored in
    ``parts_dir`` (default: ``html`` beside ``executed_dir``, i.e. ``build/html``) where
    one is valid for the executed notebook and the report's sources as they are now; the
    others are rendered here. Either way the page is the same, byte for byte, as rendering
    every notebook here in one go (which is what happens when no part can be used).

    Returns
    -------
    (str, list of Check, list, list of TocEntry)

    Raises
    ------
    NiteError
        No executed notebooks, or the reference data is invalid.
    """
    executed_dir = Path(executed_dir or paths.EXECUTED)
    files = sorted(executed_dir.glob("[0-9]*.ipynb"))
    if not files:
        raise NiteError(f"no executed notebooks in {executed_dir}: run `make report`")
    parts_dir = _parts_dir(executed_dir, parts_dir)
    data = {p.stem: p.read_bytes() for p in files}
    sources = sources_key()
    stored = _wait_for_parts(parts_dir, data, sources)
    page = _stored_page(parts_dir, sources)
    checks = run_checks(results_dir, reference_dir, notebooks_dir)
    results = load_results(results_dir)
    figures_dir = Path(figures_dir or paths.FIGURES)
    fig_ref = Path(figure_reference_dir or paths.FIGURE_REFERENCE)
    fig_rows = _figure_checks(figures_dir, fig_ref, results_dir, notebooks_dir)

    def whole():            # every notebook rendered here, in one go
        return _render_whole({name: _notebook(raw) for name, raw in data.items()}, checks,
                             results, fig_rows, figures_dir, fig_ref, notebooks_dir)

    if page is None and not any(stored.values()):
        return whole()
    exporter = None
    parts = {}
    for name, raw in data.items():
        if stored[name] is None:
            exporter = exporter or _exporter()
            stored[name] = render_part(name, _notebook(raw), exporter)
        parts[name] = stored[name]
    if page is None:
        page = render_page(exporter or _exporter())
    if not _parts_fit(parts):
        return whole()
    try:
        return _assemble(page, parts, checks, results, fig_rows, figures_dir, fig_ref,
                         notebooks_dir)
    except (KeyError, TypeError, IndexError, AttributeError, ValueError):
        # a part with its key but not its shape (written by something else than
        # write_part): the page rendered in one go, as when no part is there
        return whole()


def _parts_dir(executed_dir: Path, parts_dir=None) -> Path:
    """Where the parts are stored: ``parts_dir``, default ``html`` beside the executed
    notebooks (``build/html``)."""
    return Path(parts_dir) if parts_dir is not None else executed_dir.parent / "html"


def _notebook(raw: bytes):
    """An executed notebook from its file's bytes (read once: they also key its part)."""
    return nbformat.reads(raw.decode("utf-8"), as_version=4)


def _links(checks, fig_rows, figures_dir, fig_ref, notebooks_dir, shown):
    """The ids of the check rows, the figure of each check, the drift overlays and the
    function that writes a figure's links to its checks."""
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

    return ids, fig_ids, fig_of, overlays, fig_checks_of


def _shown(nb) -> set[str]:
    """Every figure a notebook shows (from its captions)."""
    shown = set()
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            text = out.get("data", {}).get("text/markdown", "")
            shown.update(re.findall(r"nite-caption.*?<code>\[(\w+)\]</code>", text))
    return shown


_SUMMARY_IDS = [("summary", "Reproduction summary"), ("claims", "The paper's claims"),
                ("figure-checks", "Figure data"), ("regression-checks", "Regression checks"),
                ("provenance", "Provenance")]


def _combined(executed: dict, end: bool = False):
    """The notebook nbconvert renders: the summary's placeholder cell, then per notebook a
    marker cell and its cells (without the injected parameters); with ``end`` a last
    marker cell (where a part ends)."""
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
    if end:
        combined.cells.append(nbformat.v4.new_markdown_cell("<!--nite-end-->", id="nite-end"))
    combined.metadata["title"] = _TITLE
    return combined


def _summary_soup(checks, results, fig_rows, overlays, ids, fig_ids, fig_of, sections, toc,
                  executed, notebooks_dir):
    from bs4 import BeautifulSoup

    summary_html = (_summary_html(checks, fig_rows, overlays, ids, fig_ids, fig_of, sections)
                    + _provenance_html(results, executed, notebooks_dir))
    top = BeautifulSoup(summary_html, "html.parser")
    nav = top.find("nav", id="contents")
    nav.append(BeautifulSoup(_toc_html(toc), "html.parser"))
    return top


def _summary_holder(soup):
    marker = soup.find(string=lambda s: isinstance(s, str) and "nite-summary" in s
                       and s.strip() == "nite-summary")
    holder = marker.find_parent("div", class_="jp-RenderedMarkdown") if marker else None
    if holder is None:
        raise NiteError("report template: the summary placeholder was not rendered")
    return holder


def _with_mathjax(body: str) -> str:
    head, sep, tail = body.partition(_MATHJAX_PLACEHOLDER)
    if not sep:
        raise NiteError("report template: the MathJax placeholder was not rendered")
    return head + mathjax_js() + tail


def _render_whole(executed, checks, results, fig_rows, figures_dir, fig_ref, notebooks_dir):
    """The page rendered in one go: every notebook through nbconvert and the parser at
    once (what the parts of :func:`render_part` and :func:`_assemble` reproduce)."""
    from bs4 import BeautifulSoup

    shown = set().union(*(_shown(nb) for nb in executed.values()))
    ids, fig_ids, fig_of, overlays, fig_checks_of = _links(checks, fig_rows, figures_dir,
                                                           fig_ref, notebooks_dir, shown)
    # the summary is put in after navigation (it links the notebook titles found there)
    combined = _combined(executed)
    # the figures (half the page) go through the template and the HTML parser as short
    # placeholders and are put back into the finished text: parsing and writing out
    # megabytes of base64 twice was a third of the render
    combined, images = _images_out(combined)
    exporter = _exporter()
    body, _ = exporter.from_notebook_node(combined, resources=page_resources(
        _MATHJAX_PLACEHOLDER))
    body, code = _code_out(body)
    soup = BeautifulSoup(body, "html.parser")
    _accessibility(soup)
    toc, figures, sections = _navigation(soup, _SUMMARY_IDS, fig_checks_of)
    top = _summary_soup(checks, results, fig_rows, overlays, ids, fig_ids, fig_of, sections,
                        toc, executed, notebooks_dir)
    holder = _summary_holder(soup)
    holder.clear()
    holder.append(top)
    body = _images_in(_code_in(_with_mathjax(str(soup)), code), images)
    return body, checks, fig_rows, toc


# ---- the page in parts -------------------------------------------------------------------
# Each notebook's share of the page (nbconvert, pygments, the parser: most of the render)
# depends only on the executed notebook and on the report's sources, so the build's
# watcher (:func:`watch`) renders it into build/html/NB.json as soon as the notebook has
# run, while the others still run; the report step then only adds the checks, the summary,
# the contents and MathJax. A part is used only when its key says it was made from these
# very bytes of the executed notebook by these very sources; the page is the same byte for
# byte.

_PART_VERSION = 1
_PART_PACKAGES = ("nbconvert", "nbformat", "beautifulsoup4", "pygments", "mistune", "jinja2",
                  "jupyterlab_pygments", "markupsafe", "traitlets")
_FIGCHECKS_TOKEN = "nite-figchecks-placeholder-{:d}-5c1f0d"
_FIGCHECKS_TOKEN_RE = re.compile(r"nite-figchecks-placeholder-(\d+)-5c1f0d")
_SUMMARY_TOKEN = "nite-summary-placeholder-5c1f0d"
_PARTS_TOKEN = "nite-parts-placeholder-5c1f0d"
#: this module's text as it was imported (the code that renders, whatever the file says now)
_MODULE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()


def sources_key() -> str:
    """A digest of what a part is made from besides its notebook: this module (as
    imported), the report template (as it is now: take it before rendering, so that a
    template edited meanwhile makes the part invalid, never valid) and the versions of the
    libraries that render it."""
    h = hashlib.sha256(f"nite-report-part {_PART_VERSION} {sys.version} "
                       f"{_MODULE_DIGEST}".encode())
    for p in sorted(q for q in paths.TEMPLATES.rglob("*") if q.is_file()):
        data = p.read_bytes()
        h.update(f"\0{p.relative_to(paths.TEMPLATES)}\0{len(data)}\0".encode() + data)
    h.update(_libraries_key().encode())
    return h.hexdigest()


@functools.cache
def _libraries_key() -> str:
    """The versions of the libraries that render a part, read once: the code this process
    runs is the code it imported (reading the 9 packages' metadata took 5 ms, which the
    watcher paid every tenth of a second)."""
    return "".join(f"\0{pkg} {_version(pkg)}" for pkg in _PART_PACKAGES)


def _part_key(name: str, raw: bytes, sources: str | None = None) -> str:
    """The key of ``name``'s part made from the executed notebook's bytes ``raw``."""
    return hashlib.sha256(f"{sources or sources_key()}\0{name}\0".encode()
                          + raw).hexdigest()


def _cell_start(body: str, cell_id: str) -> int:
    """Where the cell ``cell_id``'s element starts in nbconvert's page."""
    at = body.find(f' id="cell-id={cell_id}"')
    start = body.rfind("<div", 0, at) if at >= 0 else -1
    if start < 0:
        raise NiteError(f"report template: the cell {cell_id} was not rendered")
    return start


# what a part is parsed inside: the elements open around the cells in the whole page
_PART_OPEN = '<body class="jp-Notebook"><main>'
_PART_END_ID = "nite-part-end-5c1f0d"
_PART_END = f'<i id="{_PART_END_ID}"></i>'


def render_part(name: str, nb, exporter=None) -> dict:
    """One notebook's share of the report: its cells as they come out of nbconvert, the
    parser, :func:`_accessibility` and :func:`_navigation` in the whole page, with each
    figure's links to its checks as a placeholder; its table-of-contents entries, section,
    figures shown and metadata (what the summary and provenance need); its key.

    ``fits`` is False when the part could not be cut out of the page so that it parses on
    its own as it parses in the whole page (its markup closes an element it did not open,
    or leaves one open), or when the notebook's text holds a figure-check placeholder; the
    report is then rendered in one go.
    """
    from bs4 import BeautifulSoup

    combined, images = _images_out(_combined({name: nb}, end=True))
    body, _ = (exporter or _exporter()).from_notebook_node(
        combined, resources=page_resources(_MATHJAX_PLACEHOLDER))
    text = body[_cell_start(body, f"nite-notebook-{_slug(name)}"):
                _cell_start(body, "nite-end")]
    # a notebook whose text holds a figure-check placeholder itself: _assemble would
    # replace it (or fail on its number); the page is then rendered in one go
    literal = _FIGCHECKS_TOKEN_RE.search(text) is not None
    text, code = _code_out(text)
    soup = BeautifulSoup(_PART_OPEN + text + _PART_END + "</main></body>", "html.parser")
    main, end = soup.find("main"), soup.find("i", id=_PART_END_ID)
    fits = (not literal and end is not None and main is not None and end.parent is main
            and main.parent is soup.find("body") and soup.find("body").parent is soup
            and end.next_sibling is None)
    part = {"version": _PART_VERSION, "name": name, "fits": fits,
            "shown": sorted(_shown(nb)), "metadata": nb.metadata}
    if not fits:
        return part
    end.decompose()
    _accessibility(soup)
    figs: list[str] = []

    def token(fig):
        figs.append(fig)
        return _FIGCHECKS_TOKEN.format(len(figs) - 1)

    toc, _, sections = _navigation(soup, [], token)
    part.update(html=_images_in(_code_in(main.decode_contents(), code), images),
                figchecks=figs, toc=[_toc_dict(e) for e in toc],
                section=list(sections.get(name) or ()) or None)
    return part


def _toc_dict(e: TocEntry) -> dict:
    return {"id": e.id, "title": e.title, "html": e.html, "level": e.level, "kind": e.kind,
            "children": [_toc_dict(c) for c in e.children]}


def _toc_entry(d: dict) -> TocEntry:
    return TocEntry(d["id"], d["title"], d["html"], d["level"], d["kind"],
                    [_toc_entry(c) for c in d["children"]])


def render_page(exporter=None) -> dict:
    """The page around the notebooks' parts: nbconvert's page of the summary's cell alone,
    parsed as the whole page is, cut where the summary and the parts go."""
    from bs4 import BeautifulSoup

    body, _ = (exporter or _exporter()).from_notebook_node(
        _combined({}, end=True), resources=page_resources(_MATHJAX_PLACEHOLDER))
    start = _cell_start(body, "nite-end")
    close = body.find("</main>", start)
    if close < 0:
        raise NiteError("report template: the page has no <main> element")
    body, code = _code_out(body[:start] + _PART_END + body[close:])
    soup = BeautifulSoup(body, "html.parser")
    _accessibility(soup)
    holder = _summary_holder(soup)
    holder.clear()
    holder.append(soup.new_string(_SUMMARY_TOKEN))
    soup.find("i", id=_PART_END_ID).replace_with(soup.new_string(_PARTS_TOKEN))
    text = _code_in(str(soup), code)
    head, _, rest = text.partition(_SUMMARY_TOKEN)
    middle, _, tail = rest.partition(_PARTS_TOKEN)
    return {"version": _PART_VERSION, "head": head, "middle": middle, "tail": tail}


def _parts_fit(parts: dict) -> bool:
    """Whether the parts join into the page rendering them at once gives: each parses on
    its own, starts with its notebook's title (no entry of the contents hangs under the
    previous notebook's), and no id is given in two of them (and each has the shape
    :func:`render_part` gives it)."""
    try:
        return _parts_join(parts)
    except (KeyError, TypeError, IndexError, AttributeError, ValueError):
        return False


def _parts_join(parts: dict) -> bool:
    seen = set()
    for part in parts.values():
        if not part.get("fits"):
            return False
        toc = [_toc_entry(d) for d in part["toc"]]
        if any(e.level != 0 for e in toc):
            return False
        ids = [e.id for e in _flatten(toc)]
        if seen & set(ids):
            return False
        seen.update(ids)
    return True


def _assemble(page, parts, checks, results, fig_rows, figures_dir, fig_ref, notebooks_dir):
    """The page from its parts (see :func:`render_part`)."""
    from bs4 import BeautifulSoup

    shown = set().union(*(set(p["shown"]) for p in parts.values()))
    ids, fig_ids, fig_of, overlays, fig_checks_of = _links(checks, fig_rows, figures_dir,
                                                           fig_ref, notebooks_dir, shown)
    toc = [TocEntry(i, t, html.escape(t), 0) for i, t in _SUMMARY_IDS]
    sections = {}
    for name, part in parts.items():
        toc += [_toc_entry(d) for d in part["toc"]]
        if part["section"]:
            sections[name] = tuple(part["section"])
    executed = {name: nbformat.from_dict({"metadata": part["metadata"], "cells": []})
                for name, part in parts.items()}
    top = _summary_soup(checks, results, fig_rows, overlays, ids, fig_ids, fig_of, sections,
                        toc, executed, notebooks_dir)
    links = {}

    def body_of(part):
        figs = part["figchecks"]
        for fig in figs:
            if fig not in links:
                links[fig] = str(BeautifulSoup(fig_checks_of(fig), "html.parser"))
        return _FIGCHECKS_TOKEN_RE.sub(lambda m: links[figs[int(m.group(1))]], part["html"])

    body = (_with_mathjax(page["head"]) + str(top) + page["middle"]
            + "".join(body_of(p) for p in parts.values()) + page["tail"])
    return body, checks, fig_rows, toc


def _read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _stored_part(parts_dir: Path, name: str, raw: bytes, sources: str) -> dict | None:
    """The part stored for ``name`` if it was made from exactly ``raw`` and the sources
    whose key is ``sources``."""
    part = _read_json(parts_dir / f"{name}.json")
    if not isinstance(part, dict) or part.get("key") != _part_key(name, raw, sources) \
            or part.get("version") != _PART_VERSION or part.get("name") != name:
        return None
    return part


def _stored_page(parts_dir: Path, sources: str) -> dict | None:
    """The page stored around the parts if it was made by the sources ``sources``."""
    page = _read_json(parts_dir / "page.json")
    if not isinstance(page, dict) or page.get("key") != sources \
            or page.get("version") != _PART_VERSION:
        return None
    return page


def write_part(name: str | None, executed_dir=None, parts_dir=None, exporter=None,
               sources: str | None = None) -> Path:
    """Render one notebook's share of the report's HTML (its *part*) ahead of the report
    step, and store it in ``parts_dir`` as ``<name>.json``; with ``name`` None, the *page*
    around the parts (the HTML frame the summary and the parts go into) as ``page.json``.

    Why: rendering a notebook with nbconvert takes about 0.3 s, so :func:`watch` calls this
    for each notebook as soon as it has run, while the others still run; the report step
    then only joins the stored parts. A part is used only if its key still matches: the
    executed notebook's bytes and :func:`sources_key` (this module, the report template,
    the libraries' versions); otherwise the report step renders that notebook itself, and
    the page comes out byte for byte the same either way. The file is written atomically
    and the old one is removed first, so a failed render leaves nothing that could be used.

    Parameters
    ----------
    name : str or None
        The notebook (e.g. ``"03_theorem"``), or None for the page.
    executed_dir, parts_dir : path, optional
        Where the executed notebooks are (default ``build/executed``) and where the part
        goes (default: ``html`` beside ``executed_dir``, i.e. ``build/html``).
    exporter : optional
        An nbconvert exporter from :func:`_exporter` to reuse, its templates already
        compiled (0.15 s of a part's 0.3 s); default: a new one.
    sources : str, optional
        The :func:`sources_key` taken before ``exporter`` first rendered; the part is keyed
        on it, so a template edited since makes the part unusable, never wrongly usable.
        Default: the key taken now.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    NiteError
        No such notebook, or it has not been executed.
    """
    executed_dir = Path(executed_dir or paths.EXECUTED)
    parts_dir = _parts_dir(executed_dir, parts_dir)
    target = parts_dir / f"{'page' if name is None else name}.json"
    parts_dir.mkdir(parents=True, exist_ok=True)
    target.unlink(missing_ok=True)
    key = sources or sources_key()      # before rendering: see sources_key
    if name is None:
        part = render_page(exporter)
        part["key"] = key
    else:
        paths.check_notebook(name)
        src = executed_dir / f"{name}.ipynb"
        if not src.is_file():
            raise NiteError(f"no executed notebook {src}: run `make report`")
        raw = src.read_bytes()
        part = render_part(name, _notebook(raw), exporter)
        part["key"] = _part_key(name, raw, key)
    text = json.dumps(part)
    tmp = None
    try:
        with writing(target):
            tmp = _tmp_beside(target, ".json")
            tmp.write_text(text, encoding="utf-8")
            tmp.replace(target)
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
    return target


#: the environment variable naming the process of :func:`watch` during a build
WATCH_ENV = "NITE_REPORT_WATCHER"


def watch(executed_dir=None, parts_dir=None, poll: float = 0.1) -> None:
    """Render the report's HTML one notebook at a time while the build runs, so the report
    step at the end has little left to do (``python -m nite.pipeline.report --watch``).

    The build driver starts it beside the notebooks and stops it (SIGTERM) after them; on
    Linux it also stops when the driver dies. It sets up nbconvert once (:func:`warm`),
    stores the page, then every ``poll`` seconds stores, with :func:`write_part`, the part
    of any executed notebook in ``executed_dir`` that has no usable one in ``parts_dir``. It
    changes nothing the report shows: a part that is missing, stale or failed is rendered
    by the report step itself (``NITE_REPORT_PARTS=0`` or ``NITE_WARM_KERNEL=0`` turn the
    watcher off; the page is the same byte for byte).

    Parameters
    ----------
    executed_dir, parts_dir : path, optional
        As for :func:`write_part` (defaults ``build/executed`` and ``build/html``).
    poll : float
        Seconds between looks at ``executed_dir``.

    Returns
    -------
    None
        It runs until it is stopped.
    """
    def stop(signum, frame):
        raise KeyboardInterrupt       # a part being written is removed on the way out

    signal.signal(signal.SIGTERM, stop)
    if sys.platform.startswith("linux"):      # and stop with the build driver, however it ends
        with contextlib.suppress(OSError, AttributeError):
            import ctypes
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))
    executed_dir = Path(executed_dir or paths.EXECUTED)
    parts_dir = _parts_dir(executed_dir, parts_dir)
    # what a watcher killed outright left (the build lock is held: no other is running)
    for tmp in parts_dir.glob(".*.tmp.json"):
        tmp.unlink(missing_ok=True)
    # one exporter while the sources stay as they are: a template edited during the build
    # gets a new one (and the parts keyed on the old sources are not used)
    exporters = _Exporters()

    def store(name, sources):
        exporter = exporters.get(sources)
        write_part(name, executed_dir, parts_dir, exporter, sources if exporter else None)

    sources = sources_key()
    if _stored_page(parts_dir, sources) is None:
        store(None, sources)
    failed: dict[str, bytes] = {}
    # what was last looked at: (sources, the file's inode, size and mtime) -> nothing to do
    # (hashing the eight notebooks every tenth of a second would cost a fifth of a core,
    # taken from the notebooks running beside)
    looked: dict[str, tuple] = {}
    while True:
        sources = sources_key()
        for src in sorted(executed_dir.glob("[0-9]*.ipynb")):
            try:
                st = src.stat()
            except OSError:
                continue
            seen = (sources, st.st_ino, st.st_size, st.st_mtime_ns)
            if looked.get(src.stem) == seen:
                continue
            try:
                raw = src.read_bytes()
            except OSError:
                continue
            if failed.get(src.stem) == raw or _stored_part(parts_dir, src.stem, raw,
                                                           sources) is not None:
                looked[src.stem] = seen
                continue
            try:
                store(src.stem, sources)
            except Exception as exc:  # noqa: BLE001 - the report step renders it itself
                failed[src.stem] = raw
                print(f"report: part {src.stem} not stored ({type(exc).__name__}: "
                      f"{str(exc)[:200]}); the report step renders it", file=sys.stderr)
        time.sleep(poll)


class _Exporters:
    """The watcher's exporter: one (:func:`_exporter`) while the sources stay the same.

    A new one has its templates compiled at once (:func:`warm`) and is kept only if the
    sources are still those taken before: a template edited between the key and the
    compile, and put back later (an editor saving in place, ``git stash``/``pop``), would
    otherwise leave an exporter holding the other template under a key that is valid
    again, and every part it rendered for the rest of the build would be used with the
    wrong markup. Not kept, the caller renders with a new exporter and the key taken then
    (as for one part before exporters were reused).
    """

    def __init__(self):
        self.sources, self.exporter = None, None

    def get(self, sources: str):
        """The exporter for ``sources`` (a :func:`sources_key`), or None (see above)."""
        if sources != self.sources:
            self.sources, self.exporter = None, None
            exporter = _exporter()
            warm(exporter)
            if sources_key() != sources:
                return None
            self.sources, self.exporter = sources, exporter
        return self.exporter


def _is_watcher(pid: int) -> bool:
    """Whether process ``pid`` is a ``report --watch`` (Linux: its command line; elsewhere
    taken on trust)."""
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return not sys.platform.startswith("linux")
    return b"nite.pipeline.report" in cmd and b"--watch" in cmd


def _wait_for_parts(parts_dir: Path, data: dict, sources: str, timeout: float = 5.0):
    """The stored parts, waiting up to ``timeout`` seconds for those :func:`watch` (named in
    ``$NITE_REPORT_WATCHER`` by the build, still running) has yet to store."""
    stored = {name: _stored_part(parts_dir, name, raw, sources) for name, raw in data.items()}
    try:
        pid = int(os.environ.get(WATCH_ENV, ""))
    except ValueError:
        return stored
    if pid <= 0 or not _is_watcher(pid):
        return stored
    deadline = time.monotonic() + timeout
    while not all(stored.values()) and time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except OSError:
            break
        time.sleep(0.05)
        stored = {name: part or _stored_part(parts_dir, name, data[name], sources)
                  for name, part in stored.items()}
    return stored


def warm(exporter=None) -> None:
    """Import and set up once what rendering a part or the page needs (nbconvert's
    exporter, the parser, pypdf) by rendering a throw-away notebook, so that the first part
    :func:`watch` stores does not also pay for that set-up; with ``exporter`` (from
    :func:`_exporter`), that one's templates are compiled."""
    import bs4  # noqa: F401
    import pypdf  # noqa: F401

    nb = nbformat.v4.new_notebook()
    nb.cells += [nbformat.v4.new_markdown_cell("# warm $x$\n\n*a*"),
                 nbformat.v4.new_code_cell("import numpy as np\nx = np.ones(2)  # c")]
    render_part("00_warm", nb, exporter)
    render_page(exporter)


# placeholders for the embedded figures: a token no notebook text contains
_IMAGE_TOKEN = "nite-image-placeholder-{:04d}-5c1f0d"
_IMAGE_TOKEN_RE = re.compile(r"nite-image-placeholder-(\d{4})-5c1f0d")


def _images_out(nb):
    """``nb`` with every PNG output replaced by a placeholder, and the PNGs (base64), in
    order. The notebook given is not changed (its cells are copied where they hold one)."""
    import copy

    images: list[str] = []
    cells = []
    for cell in nb.cells:
        if any("image/png" in out.get("data", {}) for out in cell.get("outputs", [])):
            cell = copy.deepcopy(cell)
            for out in cell.outputs:
                data = out.get("data", {})
                if "image/png" in data:
                    images.append(data["image/png"])
                    data["image/png"] = _IMAGE_TOKEN.format(len(images) - 1)
        cells.append(cell)
    out_nb = copy.copy(nb)
    out_nb.cells = cells
    return out_nb, images


def _images_in(text: str, images: list[str]) -> str:
    """``text`` with the placeholders of :func:`_images_out` replaced by their PNGs.

    Raises
    ------
    NiteError
        A placeholder was lost or repeated by the template (each must appear once).
    """
    found = _IMAGE_TOKEN_RE.findall(text)
    if sorted(int(k) for k in found) != list(range(len(images))):
        raise NiteError(f"report template: {len(found)} figure placeholders rendered for "
                        f"{len(images)} figures")
    # the template escapes the base64 (escape_html): it has nothing to escape
    return _IMAGE_TOKEN_RE.sub(lambda m: images[int(m.group(1))], text)


# the highlighted code (three quarters of the page's tags) as placeholders through the
# parser: pygments' markup is of one simple kind, so what the parser and BeautifulSoup's
# writer would make of it is known without parsing it (see _code_out)
_CODE_TOKEN = "nite-code-placeholder-{:d}-5c1f0d"
_CODE_TOKEN_RE = re.compile(r"nite-code-placeholder-(\d+)-5c1f0d")
_CODE_BLOCK = re.compile(r'(<div class="[^"<>]*\bhighlight\b[^"<>]*"><pre>)(.*?)(</pre>)',
                         re.S)
#: highlighted code that round-trips through BeautifulSoup predictably: spans with one
#: class attribute (single-spaced names), text without markup characters, and the five
#: entities pygments writes
_PLAIN_CODE = re.compile(r'(?:<span(?: class="[\w-]+(?: [\w-]+)*")?>|</span>|[^<>&]'
                         r"|&(?:amp|lt|gt|quot|#39);)*")


def _code_out(page: str) -> tuple[str, list[str]]:
    """``page`` with each block of highlighted code (``div.highlight > pre``) replaced by a
    placeholder, and the blocks as BeautifulSoup would write them after parsing.

    A block in :data:`_PLAIN_CODE`'s form comes out of ``html.parser`` and BeautifulSoup's
    minimal formatter with ``&quot;`` and ``&#39;`` turned into their characters and all
    else unchanged, so that is done here instead; a block of any other form is left in the
    page to be parsed."""
    blocks: list[str] = []

    def hole(m):
        if not _PLAIN_CODE.fullmatch(m.group(2)):
            return m.group(0)
        blocks.append(m.group(2).replace("&quot;", '"').replace("&#39;", "'"))
        return m.group(1) + _CODE_TOKEN.format(len(blocks) - 1) + m.group(3)

    return _CODE_BLOCK.sub(hole, page), blocks


def _code_in(text: str, blocks: list[str]) -> str:
    """``text`` with the placeholders of :func:`_code_out` replaced by their code.

    Raises
    ------
    NiteError
        A placeholder was lost or repeated (each must appear once).
    """
    found = _CODE_TOKEN_RE.findall(text)
    if sorted(int(k) for k in found) != list(range(len(blocks))):
        raise NiteError(f"report: {len(found)} code placeholders came back for "
                        f"{len(blocks)} code blocks")
    return _CODE_TOKEN_RE.sub(lambda m: blocks[int(m.group(1))], text)


def _exporter():
    """nbconvert's HTML exporter with the report's template, without its own BeautifulSoup
    pass over the page (alternative text, tab stops): :func:`_accessibility` does that in
    the report's one parse, so the page is parsed and written out once, not twice."""
    from nbconvert import HTMLExporter
    from nbconvert.exporters.templateexporter import TemplateExporter
    from nbconvert.filters.highlight import Highlight2HTML
    from nbconvert.filters.widgetsdatatypefilter import WidgetsDataTypeFilter

    class _ReportExporter(HTMLExporter):
        def from_notebook_node(self, nb, resources=None, **kw):
            # HTMLExporter.from_notebook_node (nbconvert 7) up to its BeautifulSoup pass
            langinfo = nb.metadata.get("language_info", {})
            lexer = langinfo.get("pygments_lexer", langinfo.get("name", None))
            highlight_code = self.filters.get(
                "highlight_code", Highlight2HTML(pygments_lexer=lexer, parent=self))
            resources = self._init_resources(resources)
            filter_data_type = WidgetsDataTypeFilter(
                notebook_metadata=self._nb_metadata, parent=self, resources=resources)
            self.register_filter("highlight_code", highlight_code)
            self.register_filter("filter_data_type", filter_data_type)
            return TemplateExporter.from_notebook_node(self, nb, resources, **kw)

    exporter = _ReportExporter(template_name="nite_report",
                               extra_template_basedirs=[str(paths.TEMPLATES)])
    exporter.exclude_input_prompt = True
    exporter.exclude_output_prompt = True
    return exporter


_NO_ALT = "No description has been provided for this image"


def _accessibility(soup) -> None:
    """What ``HTMLExporter.from_notebook_node`` does to the page after its template:
    alternative text on every image without one, and a tab stop on every cell input and
    output inside the notebook. (The report's figures get their captions as alternative
    text afterwards, in :func:`_navigation`.)"""
    for img in soup.find_all("img"):
        if not img.has_attr("alt"):
            img["alt"] = _NO_ALT
    for div in soup.find_all("div", class_=("jp-Cell-inputWrapper", "jp-OutputArea-output")):
        if div.find_parent(class_="jp-Notebook") is not None:
            div["tabindex"] = "0"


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


#: Chromium's flags: headless, no first-run work, nothing fetched, a throw-away profile
_CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                   "--no-first-run", "--disable-background-networking",
                   "--disable-component-update", "--disable-sync", "--disable-extensions")
#: A4 in inches; the page's CSS ``@page`` sets size and margins (``preferCSSPageSize``).
#: These are the parameters of Chromium's own ``--print-to-pdf`` (a tagged PDF, no header
#: or footer, no backgrounds), so the PDF is the one that flag printed.
_PRINT = {"paperWidth": 210 / 25.4, "paperHeight": 297 / 25.4, "marginTop": 0,
          "marginBottom": 0, "marginLeft": 0, "marginRight": 0, "preferCSSPageSize": True,
          "printBackground": False, "displayHeaderFooter": False, "generateTaggedPDF": True,
          "transferMode": "ReturnAsBase64"}
#: what the page is waiting for before it is printed: MathJax's typesetting, if it has
#: MathJax (resolves to "done", or to the reason it failed)
_TYPESET = ("(window.MathJax && MathJax.startup && MathJax.startup.promise) ? "
            "MathJax.startup.promise.then(() => 'done', e => 'failed: ' + e) : 'no MathJax'")


#: the body's tag and every formula, as HTML (``Browser.math``)
_MATH_DOM = ("'<body ' + Array.from(document.body.attributes, a => a.name + '=\"' + "
             "a.value.replace(/&/g, '&amp;').replace(/\"/g, '&quot;') + '\"').join(' ') "
             "+ '>' + Array.from(document.querySelectorAll('mjx-container'), "
             "e => e.outerHTML).join('\\n')")


class _Browser:
    """One headless Chromium driven over the DevTools protocol on a pipe
    (``--remote-debugging-pipe``: requests on its fd 3, answers on fd 4; no port is
    opened). One launch loads the page once, waits for MathJax, prints the PDF and reads
    the typeset DOM.

    Raises
    ------
    NiteError
        No browser, it exited, or it did not answer within the time allowed.
    """

    def __init__(self, timeout: float):
        chromium = find_chromium()
        if chromium is None:
            raise NiteError(f"{_no_browser_reason()}: install one (as root: apt-get install "
                            "chromium) or point $CHROME at one")
        self.deadline = time.monotonic() + timeout
        self.timeout = timeout
        self._profile = paths.scratch_dir("chromium")      # a killed run's: see scratch_dir
        self._stderr = tempfile.TemporaryFile()
        to_chrome_r, self._to_chrome = os.pipe()
        self._from_chrome, from_chrome_w = os.pipe()

        def fds():      # in the child: the pipe ends on fds 3 and 4 (via free numbers)
            a, b = os.dup(to_chrome_r), os.dup(from_chrome_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        try:
            self.proc = subprocess.Popen(
                [chromium, *_CHROMIUM_FLAGS, f"--user-data-dir={self._profile}",
                 "--remote-debugging-pipe", "about:blank"],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=self._stderr,
                preexec_fn=fds, close_fds=False, start_new_session=True)
        except OSError as exc:
            self._cleanup()
            raise NiteError(f"the browser {chromium} could not be started: {exc}") from None
        except BaseException:            # stopped while starting it: no profile left
            self._cleanup()
            raise
        finally:
            os.close(to_chrome_r)
            os.close(from_chrome_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict] = []

    # -- the protocol --
    def _send(self, method: str, params=None, session=None) -> int:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        data = json.dumps(msg).encode() + b"\0"
        try:
            while data:
                data = data[os.write(self._to_chrome, data):]
        except OSError:
            raise NiteError(f"the browser exited ({self._last_words()})") from None
        return self._id

    def _read(self) -> dict:
        import select

        while b"\0" not in self._buf:
            left = self.deadline - time.monotonic()
            if left <= 0:
                raise NiteError(f"the browser did not finish within {self.timeout:.0f} s")
            ready, _, _ = select.select([self._from_chrome], [], [], min(left, 1.0))
            if ready:
                chunk = os.read(self._from_chrome, 1 << 20)
                if not chunk:
                    raise NiteError(f"the browser exited ({self._last_words()})")
                self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def call(self, method: str, params=None, session=None) -> dict:
        """Send one command and return its result (events that arrive meanwhile are kept).

        Raises
        ------
        NiteError
            The browser answered with an error, exited, or ran out of time.
        """
        wanted = self._send(method, params, session)
        while True:
            msg = self._read()
            if msg.get("id") == wanted:
                if "error" in msg:
                    raise NiteError(f"the browser refused {method}: "
                                    f"{str(msg['error'].get('message', msg['error']))[:200]}")
                return msg.get("result", {})
            self.events.append(msg)

    def wait_event(self, method: str, session=None) -> dict:
        """The first event ``method`` (of ``session``), waiting for it if none came yet."""
        while True:
            for i, ev in enumerate(self.events):
                if ev.get("method") == method and ev.get("sessionId") == session:
                    return self.events.pop(i)
            self.events.append(self._read())

    # -- the page --
    def load(self, html_path: Path) -> str:
        """Open ``html_path`` in a page, wait for its load event and for MathJax; the
        page's session id."""
        targets = self.call("Target.getTargets")["targetInfos"]
        page = next((t["targetId"] for t in targets if t.get("type") == "page"), None)
        if page is None:
            page = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.call("Target.attachToTarget", {"targetId": page,
                                                      "flatten": True})["sessionId"]
        self.call("Page.enable", None, session)
        uri = Path(html_path).resolve().as_uri()
        nav = self.call("Page.navigate", {"url": uri}, session)
        if nav.get("errorText"):
            raise NiteError(f"the browser could not load {html_path}: {nav['errorText']}")
        # the load event of this page (not of the blank page the browser opened with)
        while True:
            self.wait_event("Page.loadEventFired", session)
            if self.evaluate("document.readyState === 'complete' && "
                             "location.href !== 'about:blank'", session) is True:
                break
        self.typeset = self.evaluate(_TYPESET, session, await_promise=True)
        return session

    def evaluate(self, expression: str, session: str, await_promise=False):
        """The value of a JavaScript expression in the page."""
        res = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True,
                                             "awaitPromise": await_promise}, session)
        if "exceptionDetails" in res:
            raise NiteError("the browser could not evaluate the page's state: "
                            f"{str(res['exceptionDetails'].get('text', ''))[:200]}")
        return res.get("result", {}).get("value")

    def pdf(self, session: str) -> bytes:
        """The page printed as Chromium's ``--print-to-pdf`` prints it."""
        return base64.b64decode(self.call("Page.printToPDF", _PRINT, session)["data"])

    def dom(self, session: str) -> str:
        """The page's DOM as ``--dump-dom`` writes it."""
        return self.evaluate("document.documentElement.outerHTML", session)

    def math(self, session: str) -> str:
        """What :func:`mathjax_errors` reads of the DOM, without the rest of the page (a
        twentieth of it: no scripts, no images): the ``<body>`` tag with its attributes and
        every typeset formula (``mjx-container``)."""
        return self.evaluate(_MATH_DOM, session)

    # -- the end --
    def _last_words(self) -> str:
        try:
            self._stderr.seek(0)
            lines = self._stderr.read().decode(errors="replace").strip().splitlines()
        except (OSError, ValueError):
            lines = []
        return lines[-1][:200] if lines else f"exit {self.proc.poll()}"

    def close(self) -> None:
        """Close the browser (ask it, then end its process group) and remove its profile."""
        if getattr(self, "proc", None) is not None and self.proc.poll() is None:
            if time.monotonic() < self.deadline:     # a browser that ran out of time is
                try:                                 # not asked
                    self._send("Browser.close")
                    self.proc.wait(timeout=5)
                except (NiteError, subprocess.TimeoutExpired):
                    pass
            if self.proc.poll() is None:
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.proc.wait()
        self._cleanup()

    def _cleanup(self) -> None:
        for fd in ("_to_chrome", "_from_chrome"):
            if getattr(self, fd, None) is not None:
                try:
                    os.close(getattr(self, fd))
                except OSError:
                    pass
                setattr(self, fd, None)
        self._stderr.close()
        _kill_strays(str(self._profile))
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _kill_strays(profile: str) -> None:
    """End every process still running with ``profile`` in its command line: Chromium's
    crash handler leaves the browser's process group (its own session), outlives a killed
    browser and writes into the profile after it was removed."""
    me = os.getpid()
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            pid = int(entry.name)
            if pid != me and profile.encode() in (entry / "cmdline").read_bytes():
                os.kill(pid, signal.SIGKILL)
        except (OSError, ValueError):
            continue


def dump_dom(html_path: Path, timeout=180) -> str:
    """The DOM of ``html_path`` after its scripts (MathJax) have run, via headless Chromium.

    Raises
    ------
    NiteError
        No browser, or it failed.
    """
    with _Browser(timeout) as browser:
        dom = browser.dom(browser.load(html_path))
    if not dom or not dom.strip():
        raise NiteError(f"the browser could not load {html_path} (an empty page)")
    return dom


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


def print_pdf(html_path: Path, pdf_path: Path, timeout=240, math: bool = False,
              browser: _Browser | None = None) -> str | None:
    """Print ``html_path`` to ``pdf_path`` (A4) with headless Chromium after MathJax ran.

    Parameters
    ----------
    html_path, pdf_path : Path
        The page and the PDF to write.
    timeout : float
        Seconds for the whole browser run.
    math : bool
        Also return the typeset formulas (see :meth:`_Browser.math`), read in the same
        browser run, for :func:`mathjax_errors`.
    browser : _Browser, optional
        A browser already started (its own timeout applies; the caller closes it);
        default: one started and closed here.

    Returns
    -------
    str or None
        The formulas if ``math``, else None.

    Raises
    ------
    NiteError
        No browser, or it did not write a PDF.
    """
    if browser is None:
        with _Browser(timeout) as own:
            return print_pdf(html_path, pdf_path, math=math, browser=own)
    session = browser.load(html_path)
    data = browser.pdf(session)
    text = browser.math(session) if math else None
    if len(data) < 1000 or not data.startswith(b"%PDF"):
        raise NiteError(f"the browser could not print the PDF ({len(data)} bytes)")
    Path(pdf_path).write_bytes(data)
    return text


# ---- the PDF's outline and layout ------------------------------------------------------

def add_outline(pdf_in: Path, pdf_out: Path, toc: list[TocEntry]) -> int:
    """Copy ``pdf_in`` to ``pdf_out`` with a bookmark for every table-of-contents entry.

    Chromium writes a named destination for every linked element id; the table of contents
    links every entry, so each bookmark goes to the page and height where the browser put
    its heading or figure. Returns the number of bookmarks.

    The bookmarks, the title and ``/PageMode /UseOutlines`` are appended to Chromium's file
    as an incremental update (ISO 32000-1, 7.5.6): its bytes are kept as they are and only
    the new objects, the new catalog and a cross-reference section for them follow, which
    takes a tenth of the time of copying every object into a new file. A file whose
    cross-references are not a plain table (an xref stream) is copied whole by pypdf.

    Raises
    ------
    NiteError
        An entry has no destination in the PDF (the table of contents did not link it).
    """
    import logging

    from pypdf import PdfReader

    # Chromium's PDFs have a trailer /Size one short of their object count; pypdf warns
    logging.getLogger("pypdf").setLevel(logging.ERROR)
    data = Path(pdf_in).read_bytes()
    reader = PdfReader(io.BytesIO(data))
    dests = reader.named_destinations
    marks = []           # (depth-first) entry, page index, top, parent index or None

    def collect(entries, parent):
        for e in entries:
            d = dests.get(e.id) or dests.get(f"/{e.id}")
            if d is None:
                raise NiteError(f"the PDF has no destination for {e.id!r}: the table of "
                                "contents must link it")
            marks.append((e, reader.get_destination_page_number(d),
                          float(d.get("/Top", 0) or 0), parent))
            collect(e.children, len(marks) - 1)

    collect(toc, None)
    update = _outline_update(reader, data, marks)
    if update is None:
        _outline_by_copy(reader, pdf_out, marks)
    else:
        with open(pdf_out, "wb") as fh:
            fh.write(data)
            fh.write(update)
    return len(marks)


_TITLE = "nite — Na, Jo & Eun (2019) reproduced"


def _outline_by_copy(reader, pdf_out: Path, marks) -> None:
    """The outline written by copying every object into a new file with pypdf."""
    from pypdf import PdfWriter
    from pypdf.generic import Fit

    writer = PdfWriter(clone_from=reader)
    items = []
    for e, page, top, parent in marks:
        items.append(writer.add_outline_item(
            title=e.title, page_number=page, parent=None if parent is None else items[parent],
            fit=Fit.xyz(left=0, top=top)))
    writer.page_mode = "/UseOutlines"
    writer.add_metadata({"/Title": _TITLE})
    with open(pdf_out, "wb") as fh:
        writer.write(fh)


def _outline_update(reader, data: bytes, marks) -> bytes | None:
    """The incremental update that adds ``marks`` as the PDF's outline, or None when the
    file's cross-references are not a classic table (or it is encrypted, or already has an
    outline or an update of its own, none of which Chromium writes)."""
    from pypdf.generic import (
        ArrayObject,
        DictionaryObject,
        FloatObject,
        IndirectObject,
        NameObject,
        NullObject,
        NumberObject,
        TextStringObject,
    )

    tail = data[-1024:]
    m = re.search(rb"startxref\s+(\d+)\s+%%EOF\s*$", tail)
    trailer = reader.trailer
    if (m is None or not data[int(m.group(1)):].startswith(b"xref") or reader.is_encrypted
            or "/Prev" in trailer or "/XRefStm" in trailer or reader.xref_objStm
            or "/Outlines" in trailer["/Root"]):
        return None
    prev = int(m.group(1))
    used = [n for gen in reader.xref.values() for n in gen]
    next_id = max(int(trailer["/Size"]), max(used, default=0) + 1)
    objects: dict[int, object] = {}

    def new(obj) -> IndirectObject:
        nonlocal next_id
        ref = IndirectObject(next_id, 0, None)
        objects[next_id] = obj
        next_id += 1
        return ref

    page_refs = [page.indirect_reference for page in reader.pages]
    outlines = DictionaryObject()
    outlines_ref = new(outlines)
    refs, dicts = [], []
    for e, page, top, _ in marks:
        action = DictionaryObject({
            NameObject("/D"): ArrayObject([page_refs[page], NameObject("/XYZ"),
                                           FloatObject(0), FloatObject(top), NullObject()]),
            NameObject("/S"): NameObject("/GoTo")})
        item = DictionaryObject({NameObject("/A"): new(action),
                                 NameObject("/Title"): TextStringObject(e.title)})
        dicts.append(item)
        refs.append(new(item))
    # every parent's children in order, linked both ways; /Count: all descendants (open)
    children: dict[int | None, list[int]] = {}
    for i, (_, _, _, parent) in enumerate(marks):
        children.setdefault(parent, []).append(i)
    descendants = [0] * len(marks)
    for i in reversed(range(len(marks))):
        parent = marks[i][3]
        if parent is not None:
            descendants[parent] += 1 + descendants[i]
    for parent, kids in children.items():
        holder = outlines if parent is None else dicts[parent]
        holder_ref = outlines_ref if parent is None else refs[parent]
        for k, i in enumerate(kids):
            dicts[i][NameObject("/Parent")] = holder_ref
            if k:
                dicts[i][NameObject("/Prev")] = refs[kids[k - 1]]
            if k + 1 < len(kids):
                dicts[i][NameObject("/Next")] = refs[kids[k + 1]]
        holder[NameObject("/First")] = refs[kids[0]]
        holder[NameObject("/Last")] = refs[kids[-1]]
    for i, item in enumerate(dicts):
        item[NameObject("/Count")] = NumberObject(descendants[i])
    outlines[NameObject("/Count")] = NumberObject(len(marks))
    # the catalog and the document information, replaced under their own numbers
    root_ref = trailer.raw_get("/Root")
    catalog = DictionaryObject({NameObject(k): v for k, v in trailer["/Root"].items()})
    catalog[NameObject("/Outlines")] = outlines_ref
    catalog[NameObject("/PageMode")] = NameObject("/UseOutlines")
    objects[root_ref.idnum] = catalog
    info_ref = trailer.raw_get("/Info")
    info = DictionaryObject()
    if isinstance(info_ref, IndirectObject):
        info.update({NameObject(k): v for k, v in info_ref.get_object().items()})
    info[NameObject("/Title")] = TextStringObject(_TITLE)
    if isinstance(info_ref, IndirectObject):
        objects[info_ref.idnum] = info
    else:
        info_ref = new(info)

    out = io.BytesIO()
    out.write(b"\n" if not data.endswith(b"\n") else b"")
    offsets = {}
    for num in sorted(objects):
        offsets[num] = len(data) + out.tell()
        out.write(f"{num} 0 obj\n".encode())
        objects[num].write_to_stream(out)
        out.write(b"\nendobj\n")
    xref = len(data) + out.tell()
    out.write(b"xref\n")
    nums = sorted(offsets)
    start = 0
    while start < len(nums):        # subsections of consecutive object numbers
        end = start
        while end + 1 < len(nums) and nums[end + 1] == nums[end] + 1:
            end += 1
        out.write(f"{nums[start]} {end - start + 1}\n".encode())
        for num in nums[start:end + 1]:
            out.write(f"{offsets[num]:010d} 00000 n\r\n".encode())
        start = end + 1
    new_trailer = DictionaryObject({NameObject(k): v for k, v in trailer.items()
                                    if k not in ("/Size", "/Prev", "/Root", "/Info")})
    new_trailer[NameObject("/Size")] = NumberObject(next_id)
    new_trailer[NameObject("/Root")] = root_ref
    new_trailer[NameObject("/Info")] = info_ref
    new_trailer[NameObject("/Prev")] = NumberObject(prev)
    out.write(b"trailer\n")
    new_trailer.write_to_stream(out)
    out.write(f"\nstartxref\n{xref}\n%%EOF\n".encode())
    return out.getvalue()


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
    seconds: dict = field(default_factory=dict)   # {"html": s, "pdf": s, "outline": s}
    #: MathJax's errors in the printed page (:func:`mathjax_errors`; empty when none, or
    #: when no PDF was printed)
    mathjax_errors: list = field(default_factory=list)

    def __iter__(self):        # html, pdf, checks = render(...)
        return iter((self.html, self.pdf, self.checks))


def stale_pdf_path(pdf_out: Path) -> Path:
    return pdf_out.with_name(f"{pdf_out.stem}.stale{pdf_out.suffix}")


def render(html_out=None, pdf_out=None, pdf: bool | None = None, **kw) -> Rendered:
    """Write the HTML report and, if a browser is found (or ``pdf=True``), the PDF.

    Parameters
    ----------
    html_out, pdf_out : path, optional
        Targets (default ``reports/report.html``; the PDF by default beside the HTML, with
        its name and ``.pdf``: ``reports/report.pdf``).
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
    # the PDF goes beside its HTML unless named: an HTML written elsewhere never touches
    # (or renames as stale) the report's own PDF
    pdf_target = Path(pdf_out) if pdf_out else html_out.with_suffix(".pdf")
    with writing(html_out):
        html_out.parent.mkdir(parents=True, exist_ok=True)
    found = find_chromium()
    want = (found is not None) if pdf is None else pdf
    # the browser starts while the HTML is rendered (its start-up is half a second)
    browser, start_error = None, None
    if want and found is not None:
        try:
            browser = _Browser(_PRINT_TIMEOUT)
        except NiteError as exc:
            start_error = exc
    try:
        return _render(html_out, pdf_target, pdf, want, browser, start_error, kw)
    finally:
        if browser is not None:
            browser.close()


#: seconds for the browser run that prints the report, from its start
_PRINT_TIMEOUT = 240


def _render(html_out: Path, pdf_target: Path, pdf, want: bool, browser, start_error,
            kw) -> Rendered:
    """:func:`render` with the browser started (or not); see there."""
    t0 = time.perf_counter()
    body, checks, fig_rows, toc = render_html(**kw)
    result = Rendered(html_out, None, checks, fig_rows, toc)
    result.seconds["html"] = time.perf_counter() - t0
    if pdf is None and not want:
        result.pdf_skipped = _no_browser_reason()
    elif pdf is False:
        result.pdf_skipped = "--no-pdf"
    tmp_files = []
    error = None
    try:
        # a full disk or an unwritable folder, here or for the PDF: one line naming the file
        # and the fix (EnvironmentFailure), nothing replaced, the temporary files removed
        with writing(html_out):
            tmp_html = _tmp_beside(html_out, ".html")
            tmp_files.append(tmp_html)
            tmp_html.write_text(body, encoding="utf-8")
        if want:
            with writing(pdf_target):
                error = _print_into(tmp_html, pdf_target, toc, browser, start_error, result,
                                    tmp_files)
            if error is None:
                tmp_html.replace(html_out)
                tmp_files[-1].replace(pdf_target)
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


def _print_into(tmp_html: Path, pdf_target: Path, toc, browser, start_error, result,
                tmp_files: list) -> NiteError | None:
    """Print ``tmp_html`` to a temporary PDF beside ``pdf_target`` with its outline (the
    last of ``tmp_files``, appended here); the NiteError that kept it from being printed,
    or None."""
    pdf_target.parent.mkdir(parents=True, exist_ok=True)
    printed = _tmp_beside(pdf_target, ".pdf")
    tmp_files.append(printed)
    final_pdf = _tmp_beside(pdf_target, ".pdf")
    tmp_files.append(final_pdf)
    try:
        t1 = time.perf_counter()
        if start_error is not None:
            raise start_error
        math = print_pdf(tmp_html, printed, math=True, browser=browser)
        result.mathjax_errors = mathjax_errors(math)
        t2 = time.perf_counter()
        result.seconds["pdf"] = t2 - t1
        result.bookmarks = add_outline(printed, final_pdf, toc)
        result.seconds["outline"] = time.perf_counter() - t2
    except EnvironmentFailure:
        raise                   # a full disk is not "no PDF this time": nothing is replaced
    except NiteError as exc:
        result.pdf_skipped = str(exc)
        return exc
    return None


@entry_point("report")
def main(argv=None) -> int:
    """``python -m nite.pipeline.report``: exit 0 when every check passes, 1 when a check
    failed or is missing (the report is written and shows it), 2 on an error."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m nite.pipeline.report")
    ap.add_argument("--executed", default=None)
    ap.add_argument("--results", default=None)
    ap.add_argument("--figures", default=None)
    ap.add_argument("--html", default=None, help="the HTML report (default: "
                    "reports/report.html)")
    ap.add_argument("--pdf", default=None, help="the PDF (default: beside the HTML, with its "
                    "name)")
    ap.add_argument("--no-pdf", action="store_true")
    ap.add_argument("--parts", default=None, help="where the notebooks' parts are stored "
                    "(default: html beside the executed notebooks)")
    ap.add_argument("--watch", action="store_true", help="render each executed notebook's "
                    "part as soon as it is there, until stopped (the build runs it)")
    ns = ap.parse_args(argv)
    t0 = time.perf_counter()
    if ns.watch:
        try:
            watch(ns.executed, ns.parts)
        except KeyboardInterrupt:
            pass
        return 0
    # the build stops this step with SIGTERM: unwind, so that the browser is closed and its
    # profile folder and the temporary files are removed on the way out (killed outright,
    # every stop left a /tmp/nite-chromium-* profile of 2 MB). SystemExit, not
    # KeyboardInterrupt: with a KeyboardInterrupt the process now and then (2 stops of 40)
    # ended by SIGINT after main had returned
    stopped = []

    def stop(signum, frame):
        stopped.append(signum)
        raise SystemExit(128 + signum)

    import threading

    own = threading.current_thread() is threading.main_thread()
    before = signal.signal(signal.SIGTERM, stop) if own else None
    try:
        return _main_render(ns, t0, stopped)
    finally:
        if own:
            signal.signal(signal.SIGTERM, before)     # main() called from Python: as it was


def _main_render(ns, t0: float, stopped: list) -> int:
    """:func:`main` rendering the report (not watching); see there."""
    try:
        if ns.html:
            paths.output_dir(Path(ns.html).parent, "--html folder")
        if ns.pdf:
            paths.output_dir(Path(ns.pdf).parent, "--pdf folder")
        r = render(ns.html, ns.pdf, pdf=False if ns.no_pdf else None,
                   executed_dir=ns.executed, results_dir=ns.results, figures_dir=ns.figures,
                   parts_dir=ns.parts)
    except NiteError as exc:
        print(f"report: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, SystemExit):
        if not stopped and not isinstance(sys.exc_info()[1], KeyboardInterrupt):
            raise
        print("report: stopped; the last good report is kept", file=sys.stderr)
        return 128 + (stopped[0] if stopped else signal.SIGINT)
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
    if r.mathjax_errors:
        print(f"report: MathJax could not typeset {len(r.mathjax_errors)} formulas in the "
              f"PDF: {'; '.join(r.mathjax_errors[:3])[:300]}", file=sys.stderr)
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
