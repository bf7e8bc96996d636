"""The report's checks: the tables of number and figure-data checks, the links between
checks and figures, the status banner and the verdict line the report step ends with."""

from __future__ import annotations

import base64
import re
from collections import Counter
from html import escape
from pathlib import Path

from .. import paths
from ..reference import FAILING, draw_overlay, format_value
from ..reference import verdict_exit_code as exit_code

__all__ = ["READER_KINDS", "verdict", "verdict_line", "exit_code", "links", "summary_html",
           "figure_check_html"]

#: the kinds that say whether the paper holds (the others say whether anything moved)
READER_KINDS = ("paper", "claim", "theory")
_ORDER = ("pass", "fail", "missing", "not reproduced", "n/a")


def template(name: str):
    """The Jinja template ``name`` of the report's parts (``templates/nite_report/``)."""
    import jinja2

    return jinja2.Environment(loader=jinja2.FileSystemLoader(paths.TEMPLATES / "nite_report"),
                              keep_trailing_newline=True).get_template(name)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "x"


def _unique(base: str, used: set) -> str:
    """``base``, or ``base-2``, ``base-3``, ... : the first not in ``used`` (then in it)."""
    k, out = 1, base
    while out in used:
        k += 1
        out = f"{base}-{k}"
    used.add(out)
    return out


def _counts(verdicts) -> str:
    counts = Counter(verdicts)
    return ", ".join(f"{counts[k]} {k}" for k in _ORDER if k in counts) or "none"


def _verdict(v: str) -> str:
    return f"<span class='v-{_slug(v.replace('/', ''))}'>{escape(v)}</span>"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def verdict(checks, fig_rows, link=None) -> tuple[str, str]:
    """The build's verdict in one line and its status, ``"pass"``, ``"fail"`` (a check
    failed) or ``"missing"`` (none failed, some have no result). ``link(notebook, row)``, if
    given, names a notebook with a link to ``row``, its first failing row of that kind, and
    the line is HTML."""
    esc = escape if link else str
    name = link or (lambda nb, row: nb)
    reader = [c for c in checks if c.kind in READER_KINDS]
    paper, drift, missing = {}, {}, {}     # notebook -> (first row, Counter of units)
    for c in [*checks, *fig_rows]:
        curve = c.kind.startswith("figure:")
        book, unit = {"fail": (drift, "curve" if curve else "number"),
                      "missing": (missing, "check")}.get(c.verdict, (None, ""))
        if book is drift and c.kind in READER_KINDS:
            book, unit = paper, c.kind
        if book is not None:
            book.setdefault(c.notebook, (c, Counter()))[1][unit] += 1

    def each(book, order):
        return ", ".join(
            f"{name(nb, row)} ({', '.join(_plural(n[k], k) for k in order if n[k])})"
            for nb, (row, n) in sorted(book.items()))

    if not checks and not fig_rows:
        return "fail", esc("no checks were run: a report that checks nothing fails")
    parts = []
    if paper:
        parts.append("PAPER CHECKS FAIL in " + each(paper, READER_KINDS))
    if drift:
        parts.append("regression drift in " + each(drift, ("number", "curve")))
    if missing:
        parts.append("results missing in " + each(missing, ("check",)))
    if not paper and all(c.verdict == "pass" for c in reader):
        parts.append(f"all {len(reader)} paper, claim and theory checks pass")
    elif not paper:
        how = _counts(c.verdict for c in reader)
        parts.append(f"no paper, claim or theory check fails ({how})")
    if not (paper or drift or missing):
        reg = [c for c in checks if c.kind not in READER_KINDS]
        parts.append(f"no regression drift ({_plural(len(reg), 'number')}: "
                     f"{_counts(c.verdict for c in reg)}; {_plural(len(fig_rows), 'curve')}: "
                     f"{_counts(r.verdict for r in fig_rows)})")
    return "fail" if paper or drift else "missing" if missing else "pass", "; ".join(parts)


def verdict_line(checks, fig_rows) -> str:
    """The report step's last line: :func:`verdict` in plain text, ``report:`` first."""
    return f"report: {verdict(checks, fig_rows)[1]}"


def _banner(checks, fig_rows, ids, fig_ids) -> str:
    def link(nb, row):
        target = ids.get(id(row)) or fig_ids.get(id(row))
        return f"<a href='#{target}'>{escape(nb)}</a>" if target else escape(nb)

    status, line = verdict(checks, fig_rows, link)
    word = {"pass": "Every check passes", "fail": "Checks fail",
            "missing": "Results are missing"}[status]
    return (f"<div class='nite-banner nite-banner-{status}' id='status' role='status'>"
            f"<b>{word}:</b> {line}.</div>")


_FIG_IN_NAME = re.compile(r"fig(\d+)([a-z]?)", re.I)
_FIG_IN_TEXT = re.compile(r"\bFigs?\.\s*(\d+)(?:\s*\(?([a-z])\)?)?")


def _check_figure(check, figures: set[str]) -> str | None:
    """The figure a number check is about: its reference entry's ``figure``, else the first
    figure in the report named in its result name or its source."""
    if getattr(check, "figure", None):
        return check.figure if check.figure in figures else None
    for text, pat in ((check.name, _FIG_IN_NAME), (check.source, _FIG_IN_TEXT)):
        for m in pat.finditer(text or ""):
            num, sub = int(m.group(1)), (m.group(2) or "").lower()
            for cand in (f"fig{num:02d}{sub}", f"fig{num:02d}", f"fig{num}"):
                if cand in figures:
                    return cand
    return None


def _table(head, rows) -> str:
    head = "".join(f"<th>{h}</th>" for h in head)
    return (f"<table class='nite-summary'><thead><tr>{head}</tr></thead>"
            f"<tbody>{''.join(rows)}</tbody></table>")


def _row(rid, name, *cells, num=(), src="", span=7) -> str:
    """A check row: ``name`` (HTML), ``cells`` (text; those at the positions ``num`` are
    numbers), the verdict last; then the row of its source, if any."""
    *cells, v = cells
    tds = "".join(("<td class='num'>" if i in num else "<td>") + f"{escape(str(c))}</td>"
                  for i, c in enumerate(cells))
    out = (f"<tr class='check' id='{rid}'><td class='name'>{name}</td>{tds}"
           f"<td>{_verdict(v)}</td></tr>")
    return out + (f"<tr class='src'><td colspan='{span}'>{src}</td></tr>" if src else "")


_CHECK_HEAD = ("result", "kind", "ours", "reference", "tolerance", "difference", "verdict")


def _check_rows(checks, ids, fig_of, sections) -> list[str]:
    rows, last_nb = [], None
    for c in checks:
        if c.notebook != last_nb:
            last_nb = c.notebook
            sid, title = sections.get(c.notebook, (None, c.notebook))
            title = f"<a href='#{sid}'>{escape(title)}</a>" if sid else escape(title)
            rows.append(f"<tr class='nb'><td colspan='7'>{title}</td></tr>")
        note = "" if c.kind == "regression" or not c.note else f" <i>({escape(c.note)})</i>"
        fig = fig_of.get(id(c))
        fig = f" <a class='to-fig' href='#fig-{fig}'>[{fig}]</a>" if fig else ""
        rows.append(_row(ids[id(c)], escape(c.name) + fig, c.kind, format_value(c.ours),
                         c.reference, c.tolerance,
                         "" if c.difference is None else f"{c.difference:+.3g}", c.verdict,
                         num=(1, 2, 3, 4), src=escape(c.source) + note))
    return rows


def figure_check_html(fig_rows, fig_ids, overlays) -> str:
    """One line per figure (series passed of total), then every series that did not pass
    with its worst point, then the drifted figures drawn against their references."""
    if not fig_rows:
        return "<p>No figure-data checks in this build (no figure is locked).</p>"
    by_fig: dict[str, list] = {}
    for r in fig_rows:
        by_fig.setdefault(r.figure, []).append(r)
    lines = []
    for name, rows in by_fig.items():
        verdicts = [r.verdict for r in rows]
        worst = next((v for v in _ORDER[1:] if v in verdicts), "pass")
        kinds = sorted({r.kind.removeprefix("figure:") for r in rows} - {""})
        lines.append(_row(f"figcheck-{_slug(name)}", f"<a href='#fig-{escape(name)}'>"
                          f"{escape(name)}</a>", rows[0].notebook, ", ".join(kinds),
                          f"{verdicts.count('pass')} of {len(rows)}", worst, num=(2,)))
    out = [_table(("figure", "notebook", "series kinds", "series passed", "verdict"), lines)]
    rows = [_row(fig_ids[id(r)], f"<a href='#fig-{escape(r.figure)}'>{escape(r.figure)}</a>",
                 r.series, format_value(r.worst_x), format_value(r.ours), r.reference,
                 r.tolerance, "" if r.difference is None else f"{r.difference:+.3g}", r.verdict,
                 num=(1, 2, 3, 4, 5), span=8,
                 src=escape(" ".join(str(x) for x in (r.source, r.note) if x)))
            for r in fig_rows if r.verdict not in ("pass", "n/a")]
    if rows:
        out.append("<p>Series that did not pass, at their worst point:</p>" + _table(
            ("figure", "series", "worst x", "ours", "reference", "tolerance", "difference",
             "verdict"), rows))
    out += [f"<div class='nite-overlay' id='overlay-{escape(name)}'><img alt='{escape(name)}: "
            f"ours against the locked reference' src='data:image/png;base64,{png}'/><p "
            f"class='nite-overlay-caption'>{escape(name)} drifted: ours (solid) against the "
            "locked reference (dashed), the worst point circled</p></div>"
            for name, png in overlays]
    return "".join(out)


def links(checks, fig_rows, shown, figures_dir, fig_ref, notebooks_dir):
    """The ids of the check rows, the figure of each check, the drift overlays (a drifted
    figure drawn against its reference, base64 PNG) and the function that writes a
    figure's links to its checks."""
    used: set = set()
    ids = {id(c): _unique(f"check-{_slug(c.notebook)}-{c.kind}-{_slug(c.name)}", used)
           for c in checks}
    fig_ids = {id(r): f"figcheck-{_slug(r.figure)}-{i}" for i, r in enumerate(fig_rows)}
    fig_of = {id(c): f for c in checks if (f := _check_figure(c, shown))}
    overlays = []       # a new figure has no reference to draw over
    for name in dict.fromkeys(r.figure for r in fig_rows
                              if r.verdict in FAILING and r.kind != "figure:new"):
        png = draw_overlay(name, figures_dir=figures_dir, figure_reference_dir=fig_ref,
                           notebooks_dir=notebooks_dir)
        overlays.append((name, base64.b64encode(Path(png).read_bytes()).decode("ascii")))

    def fig_checks_of(name):
        mine = [c for c in checks if fig_of.get(id(c)) == name]
        parts = [f"<a href='#{ids[id(c)]}'>{escape(c.name)} ({c.kind}): "
                 f"{_verdict(c.verdict)}</a>" for c in mine if c.kind in READER_KINDS]
        reg = [c for c in mine if c.kind not in READER_KINDS]
        if reg:
            parts.append(f"<a href='#{ids[id(reg[0])]}'>{len(reg)} regression: "
                         f"{_counts(c.verdict for c in reg)}</a>")
        frs = [r for r in fig_rows if r.figure == name]
        bad = [r for r in frs if r.verdict not in ("pass", "n/a")]
        if frs:
            target = fig_ids[id(bad[0])] if bad else f"figcheck-{_slug(name)}"
            parts.append(f"<a href='#{target}'>figure data, {len(frs)} series: "
                         f"{_counts(r.verdict for r in frs)}</a>")
        if any(n == name for n, _ in overlays):
            parts.append(f"<a href='#overlay-{name}'>drift drawn against the reference</a>")
        return "; ".join(parts) or "none (no number or curve is locked for it)"

    return ids, fig_ids, fig_of, overlays, fig_checks_of


def summary_html(checks, fig_rows, overlays, ids, fig_ids, fig_of, sections) -> str:
    """The report's opening (``summary.html.j2``): title, status banner, table of contents
    (empty, filled by the caller) and the summary of every check."""
    reader = [c for c in checks if c.kind in READER_KINDS]
    regression = [c for c in checks if c.kind not in READER_KINDS]
    return template("summary.html.j2").render(
        banner=_banner(checks, fig_rows, ids, fig_ids), n_reader=len(reader),
        reader=_counts(c.verdict for c in reader), n_figures=len(fig_rows),
        figures=_counts(r.verdict for r in fig_rows), n_regression=len(regression),
        regression=_counts(c.verdict for c in regression),
        claims_table=_table(_CHECK_HEAD, _check_rows(reader, ids, fig_of, sections)),
        figure_checks=figure_check_html(fig_rows, fig_ids, overlays),
        fold=" open" if any(c.verdict in FAILING for c in regression) else "",
        regression_table=_table(_CHECK_HEAD, _check_rows(regression, ids, fig_of, sections)))
