"""The report's checks: the tables of number and figure-data checks, the links between
checks and figures, the status banner and the verdict line the render step ends with."""

from __future__ import annotations

import base64
import html
import re
from collections import Counter
from pathlib import Path

from ..reference import draw_overlay, verdict_exit_code
from ..reference import format_value as _fmt

__all__ = ["FAILING", "READER_KINDS", "verdict", "verdict_line", "exit_code", "links",
           "summary_html", "figure_check_html"]

VERDICT_CLASS = {"pass": "v-pass", "fail": "v-fail", "missing": "v-missing", "n/a": "v-na",
                 "not reproduced": "v-not-reproduced"}
FAILING = ("fail", "missing")
#: the kinds that say whether the paper holds (the others say whether anything moved)
READER_KINDS = ("paper", "claim", "theory")


def _get(row, name, default=None):
    return row.get(name, default) if isinstance(row, dict) else getattr(row, name, default)


def _v(row) -> str:
    return str(_get(row, "verdict", "?"))


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "x"


def _counts(verdicts) -> str:
    counts = Counter(verdicts)
    order = ("pass", "fail", "missing", "not reproduced", "n/a")
    return ", ".join(f"{counts[k]} {k}" for k in order if k in counts) or "none"


def _verdict(v: str) -> str:
    return f"<span class='{VERDICT_CLASS.get(v, '')}'>{html.escape(v)}</span>"


def exit_code(rows) -> int:
    """1 when any check failed or is missing, or when there are none; else 0."""
    return verdict_exit_code(rows)


# ---- the verdict ---------------------------------------------------------------------

def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def verdict(checks, fig_rows, link=None) -> tuple[str, str]:
    """The build's verdict in one line, and its status.

    Parameters
    ----------
    checks : list of Check
        The number checks.
    fig_rows : list
        The figure-data check rows (one per figure series).
    link : callable, optional
        ``link(notebook, row)`` -> HTML naming ``notebook`` with a link to ``row`` (its first
        failing row of that kind); default: plain text, no links.

    Returns
    -------
    (str, str)
        ``("pass" | "fail" | "missing", line)``: *fail* when a check failed, *missing* when
        none failed but some have no result. With ``link`` the line is HTML.
    """
    esc = html.escape if link else str
    name = link or (lambda nb, row: nb)
    reader = [c for c in checks if c.kind in READER_KINDS]
    paper, drift, missing = {}, {}, {}     # notebook -> (first row, Counter)
    for c in checks:
        book = {"fail": paper if c.kind in READER_KINDS else drift,
                "missing": missing}.get(c.verdict)
        if book is not None:
            unit = c.kind if book is paper else ("number" if book is drift else "check")
            book.setdefault(c.notebook, (c, Counter()))[1][unit] += 1
    for r in fig_rows:
        book = {"fail": drift, "missing": missing}.get(_v(r))
        if book is not None:
            nb = str(_get(r, "notebook", ""))
            book.setdefault(nb, (r, Counter()))[1]["curve" if book is drift else "check"] += 1

    def each(book, order):
        return ", ".join(
            f"{name(nb, row)} ({', '.join(_plural(n[k], k) for k in order if n[k])})"
            for nb, (row, n) in sorted(book.items()))

    parts = []
    if paper:
        parts.append("PAPER CHECKS FAIL in " + each(paper, READER_KINDS))
    if drift:
        parts.append("regression drift in " + each(drift, ("number", "curve")))
    if missing:
        parts.append("results missing in " + each(missing, ("check",)))
    if not checks and not fig_rows:
        return "fail", esc("no checks were run: a report that checks nothing fails")
    if not paper:
        how = _counts(c.verdict for c in reader)
        if all(c.verdict == "pass" for c in reader):
            parts.append(f"all {len(reader)} paper, claim and theory checks pass")
        else:
            parts.append(f"no paper, claim or theory check fails ({how})")
    if not (paper or drift or missing):
        reg = [c for c in checks if c.kind not in READER_KINDS]
        parts.append(f"no regression drift ({_plural(len(reg), 'number')}: "
                     f"{_counts(c.verdict for c in reg)}; {_plural(len(fig_rows), 'curve')}: "
                     f"{_counts(_v(r) for r in fig_rows)})")
    status = "fail" if paper or drift else "missing" if missing else "pass"
    return status, "; ".join(parts)


def verdict_line(checks, fig_rows) -> str:
    """The render step's last line: :func:`verdict` in plain text, ``report:`` first."""
    return f"report: {verdict(checks, fig_rows)[1]}"


def _banner(checks, fig_rows, ids, fig_ids) -> str:
    def link(nb, row):
        target = ids.get(id(row)) or fig_ids.get(id(row))
        return f"<a href='#{target}'>{html.escape(nb)}</a>" if target else html.escape(nb)

    status, line = verdict(checks, fig_rows, link)
    word = {"pass": "Every check passes", "fail": "Checks fail",
            "missing": "Results are missing"}[status]
    return (f"<div class='nite-banner nite-banner-{status}' id='status' role='status'>"
            f"<b>{word}:</b> {line}.</div>")


# ---- the tables --------------------------------------------------------------------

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


_CHECK_HEAD = ("<thead><tr><th>result</th><th>kind</th><th>ours</th><th>reference</th>"
               "<th>tolerance</th><th>difference</th><th>verdict</th></tr></thead>")


def _table(head: str, rows) -> str:
    return f"<table class='nite-summary'>{head}<tbody>{''.join(rows)}</tbody></table>"


def _check_rows(checks, ids, fig_of, sections) -> list[str]:
    rows, last_nb = [], None
    for c in checks:
        if c.notebook != last_nb:
            last_nb = c.notebook
            target = sections.get(c.notebook)
            title = html.escape(c.notebook)
            if target:
                title = f"<a href='#{target[0]}'>{html.escape(target[1])}</a>"
            rows.append(f"<tr class='nb'><td colspan='7'>{title}</td></tr>")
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
    return rows


def figure_check_html(fig_rows, fig_ids, overlays) -> str:
    """One line per figure (series passed of total), then every series that did not pass
    with its worst point, then the drifted figures drawn against their references."""
    if not fig_rows:
        return "<p>No figure-data checks in this build (no figure is locked).</p>"
    by_fig: dict[str, list] = {}
    for r in fig_rows:
        by_fig.setdefault(str(_get(r, "figure", "")), []).append(r)
    lines = []
    for name, rows in by_fig.items():
        verdicts = [_v(r) for r in rows]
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
    out = [_table("<thead><tr><th>figure</th><th>notebook</th><th>series kinds</th>"
                  "<th>series passed</th><th>verdict</th></tr></thead>", lines)]
    rows = []
    for r in (r for r in fig_rows if _v(r) not in ("pass", "n/a")):
        name, diff = str(_get(r, "figure", "")), _get(r, "difference")
        rows.append(
            f"<tr class='check' id='{fig_ids[id(r)]}'><td class='name'>"
            f"<a href='#fig-{html.escape(name)}'>{html.escape(name)}</a></td>"
            f"<td>{html.escape(str(_get(r, 'series', '')))}</td>"
            f"<td class='num'>{html.escape(_fmt(_get(r, 'worst_x', '')))}</td>"
            f"<td class='num'>{html.escape(_fmt(_get(r, 'ours', '')))}</td>"
            f"<td class='num'>{html.escape(str(_get(r, 'reference', '')))}</td>"
            f"<td class='num'>{html.escape(str(_get(r, 'tolerance', '')))}</td>"
            f"<td class='num'>{'' if diff is None else f'{diff:+.3g}'}</td>"
            f"<td>{_verdict(_v(r))}</td></tr>")
        src = " ".join(str(x) for x in (_get(r, "source", ""), _get(r, "note", "")) if x)
        if src:
            rows.append(f"<tr class='src'><td colspan='8'>{html.escape(src)}</td></tr>")
    if rows:
        out.append("<p>Series that did not pass, at their worst point:</p>" + _table(
            "<thead><tr><th>figure</th><th>series</th><th>worst x</th><th>ours</th>"
            "<th>reference</th><th>tolerance</th><th>difference</th><th>verdict</th>"
            "</tr></thead>", rows))
    for name, png in overlays:
        out.append(f"<div class='nite-overlay' id='overlay-{html.escape(name)}'><img alt='"
                   f"{html.escape(name)}: ours against the locked reference' "
                   f"src='data:image/png;base64,{png}'/><p class='nite-overlay-caption'>"
                   f"{html.escape(name)} drifted: ours (solid) against the locked reference "
                   "(dashed), the worst point circled</p></div>")
    return "".join(out)


def links(checks, fig_rows, shown, figures_dir, fig_ref, notebooks_dir):
    """The ids of the check rows, the figure of each check, the drift overlays (a drifted
    figure drawn against its reference, base64 PNG) and the function that writes a
    figure's links to its checks."""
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
    overlays = []       # a new figure has no reference to draw over
    for name in dict.fromkeys(str(_get(r, "figure", "")) for r in fig_rows
                              if _v(r) in FAILING and _get(r, "kind") != "figure:new"):
        png = draw_overlay(name, figures_dir=figures_dir, figure_reference_dir=fig_ref,
                           notebooks_dir=notebooks_dir)
        overlays.append((name, base64.b64encode(Path(png).read_bytes()).decode("ascii")))

    def fig_checks_of(name):
        parts = []
        mine = [c for c in checks if fig_of.get(id(c)) == name]
        parts += [f"<a href='#{ids[id(c)]}'>{html.escape(c.name)} ({c.kind}): "
                  f"{_verdict(c.verdict)}</a>" for c in mine if c.kind in READER_KINDS]
        reg = [c for c in mine if c.kind not in READER_KINDS]
        if reg:
            parts.append(f"<a href='#{ids[id(reg[0])]}'>{len(reg)} regression: "
                         f"{_counts(c.verdict for c in reg)}</a>")
        frs = [r for r in fig_rows if str(_get(r, "figure", "")) == name]
        if frs:
            bad = [r for r in frs if _v(r) not in ("pass", "n/a")]
            target = fig_ids[id(bad[0])] if bad else f"figcheck-{_slug(name)}"
            parts.append(f"<a href='#{target}'>figure data, {len(frs)} series: "
                         f"{_counts(_v(r) for r in frs)}</a>")
            if any(n == name for n, _ in overlays):
                parts.append(f"<a href='#overlay-{name}'>drift drawn against the reference</a>")
        return "; ".join(parts) if parts else "none (no number or curve is locked for it)"

    return ids, fig_ids, fig_of, overlays, fig_checks_of


def summary_html(checks, fig_rows, overlays, ids, fig_ids, fig_of, sections) -> str:
    """The report's opening: title, status banner, table of contents (empty, filled by
    the caller) and the summary of every check."""
    reader = [c for c in checks if c.kind in READER_KINDS]
    regression = [c for c in checks if c.kind not in READER_KINDS]
    reg_bad = any(c.verdict in FAILING for c in regression)
    return f"""
<h1 class="nite-title" id="top">Na, Jo &amp; Eun (2019), reproduced with nite</h1>
{_banner(checks, fig_rows, ids, fig_ids)}
<p>G. Na, N. H. Jo, Y. Eun, <i>Performance degradation due to measurement noise in control
systems with disturbance observers and saturating actuators</i>, J. Franklin Inst. 356 (2019)
3922–3947. Every figure below was regenerated and every number checked by
<code>make report</code>; sections follow the paper.</p>
<nav class="nite-toc" id="contents"></nav>
<h2 id="summary">Reproduction summary</h2>
<p><b>The paper's claims</b> ({len(reader)} checks): {_counts(c.verdict for c in reader)}.
<b>Figure data</b> ({len(fig_rows)} checks): {_counts(_v(r) for r in fig_rows)}.
<b>Regression</b> ({len(regression)} checks): {_counts(c.verdict for c in regression)}.</p>
<p><i>paper</i>: a number the paper states; <i>claim</i>: a statement of the paper written
as an inequality; <i>theory</i>: nite's own prediction against nite's simulation. These say
whether the paper holds. <i>Regression</i> rows and figure data are this project's own
locked computations (seeded runs, bit-identical on a rerun; a relative tolerance of 1e-6
leaves room only for floating-point reassociation across library versions): they say
whether anything moved, not whether the paper holds.
<i>not reproduced</i> is a documented deviation (its reason is under the row);
<i>n/a</i> marks checks of a notebook run with non-default parameters (or in quick mode).
Each row links to its figure, and each figure back to its checks.</p>
<h3 id="claims">The paper's claims and their verdicts</h3>
{_table(_CHECK_HEAD, _check_rows(reader, ids, fig_of, sections))}
<h3 id="figure-checks">Figure data against the locked curves</h3>
{figure_check_html(fig_rows, fig_ids, overlays)}
<h3 id="regression-checks">Regression checks</h3>
<details class="nite-regression" id="regression"{' open' if reg_bad else ''}><summary>
{len(regression)} regression checks: {_counts(c.verdict for c in regression)}</summary>
{_table(_CHECK_HEAD, _check_rows(regression, ids, fig_of, sections))}</details>
"""
