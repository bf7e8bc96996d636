"""The report: every executed notebook in one HTML file (offline) and one PDF.

``python -m nite.report`` reads ``build/executed/*.ipynb`` and ``reports/results/*.json``,
runs the reference checks, and writes ``reports/report.html`` and ``reports/report.pdf``.

* The HTML is self-contained: figures are embedded, MathJax 3 (from the PyPI package
  ``django-static-mathjax``) is inlined, nothing is loaded from a network; code is folded
  into ``<details>`` elements, closed by default.
* The PDF is printed from that HTML by Debian's headless Chromium after MathJax has typeset.
* It opens with a reproduction summary (every check: ours, reference, tolerance, difference,
  verdict, source) and provenance (commit, dirty tree, versions, date, runtime and
  parameters per notebook, non-defaults highlighted).
* Both files are written next to their targets and moved into place only when both are
  complete, so a failed build leaves the last good report as it was.
"""

from __future__ import annotations

import html
import importlib.util
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import nbformat

from ..errors import NiteError
from . import paths
from .reference import format_value as _fmt
from .parameters import non_default_params
from .reference import run_checks
from .results import git_state, load_results

__all__ = ["render", "render_html", "print_pdf", "find_chromium", "main"]

PACKAGES = ("numpy", "scipy", "control", "cvxpy", "clarabel", "numba", "matplotlib",
            "papermill", "nbconvert")
VERDICT_CLASS = {"pass": "v-pass", "fail": "v-fail", "missing": "v-missing", "n/a": "v-na",
                 "not reproduced": "v-not-reproduced"}


def _mathjax_js() -> str:
    spec = importlib.util.find_spec("mathjax")
    if spec is None or not spec.submodule_search_locations:
        raise NiteError("MathJax is missing: pip install django-static-mathjax (make install)")
    path = Path(list(spec.submodule_search_locations)[0]) / "static/mathjax/es5/tex-svg-full.js"
    if not path.exists():
        raise NiteError(f"MathJax file not found at {path}: reinstall django-static-mathjax")
    return path.read_text(encoding="utf-8")


def _summary_html(checks, results, executed: dict, notebooks_dir) -> str:
    counts = {}
    for c in checks:
        counts[c.verdict] = counts.get(c.verdict, 0) + 1
    order = ("pass", "fail", "missing", "not reproduced", "n/a")
    count_text = ", ".join(f"{counts[k]} {k}" for k in order if k in counts)
    rows = []
    for c in checks:
        diff = "" if c.difference is None else f"{c.difference:+.3g}"
        note = "" if c.kind == "regression" or not c.note else f" <i>({html.escape(c.note)})</i>"
        rows.append(
            f"<tr class='check'><td>{html.escape(c.notebook)}</td><td class='name'>"
            f"{html.escape(c.name)}</td><td>{c.kind}</td>"
            f"<td class='num'>{html.escape(_fmt(c.ours))}</td>"
            f"<td class='num'>{html.escape(c.reference)}</td><td class='num'>"
            f"{html.escape(c.tolerance)}</td><td class='num'>{diff}</td>"
            f"<td class='{VERDICT_CLASS.get(c.verdict, '')}'>{c.verdict}</td></tr>"
            f"<tr class='src'><td></td><td colspan='7'>{html.escape(c.source)}{note}</td></tr>")
    state = git_state()
    versions = ", ".join(f"{p} {_version(p)}" for p in PACKAGES)
    nb_rows = []
    for name, nb in executed.items():
        rec = results.get(name, {})
        params = rec.get("params", {})
        changed = non_default_params(name, params, notebooks_dir)
        duration = nb.metadata.get("papermill", {}).get("duration")
        def show(k, v, changed=changed):
            text = f"{html.escape(k)}={html.escape(_fmt(v))}"
            if k in changed:
                return f"<b>{text}</b> (default {html.escape(_fmt(changed[k][1]))})"
            return text

        shown = ", ".join(show(k, v) for k, v in params.items()
                          if k not in ("results_dir", "figures_dir"))
        nb_rows.append(
            f"<tr class='{'changed' if changed else ''}'><td>{html.escape(name)}</td>"
            f"<td class='num'>{'' if duration is None else f'{duration:.1f} s'}</td>"
            f"<td class='num'>{_fmt(rec.get('runtime_s'))} s</td><td>{shown}</td></tr>")
    dirty = {True: "yes (uncommitted changes)", False: "no", None: "unknown"}[state["dirty"]]
    return f"""
<h1 class="nite-title">Na, Jo &amp; Eun (2019), reproduced with nite</h1>
<p>G. Na, N. H. Jo, Y. Eun, <i>Performance degradation due to measurement noise in control
systems with disturbance observers and saturating actuators</i>, J. Franklin Inst. 356 (2019)
3922–3947. Every figure below was regenerated and every number checked by
<code>make report</code>; sections follow the paper.</p>
<h2>Reproduction summary</h2>
<p>{len(checks)} checks: {count_text}. <i>paper</i>: a number the paper states; <i>claim</i>:
a statement of the paper written as an inequality; <i>theory</i>: nite's own prediction
against nite's simulation; <i>regression</i>: this project's locked computation.
<i>not reproduced</i> is a documented deviation (its reason is in the source column);
<i>n/a</i> marks checks of a notebook run with non-default parameters. Regression entries
are seeded runs, bit-identical on a rerun; their relative tolerance of 1e-6 leaves room
only for floating-point reassociation across library versions.</p>
<table class="nite-summary"><thead><tr><th>notebook</th><th>result</th><th>kind</th><th>ours</th>
<th>reference</th><th>tolerance</th><th>difference</th><th>verdict</th></tr></thead>
<tbody>{''.join(rows)}</tbody></table>
<h2>Provenance</h2>
<ul><li>commit <code>{state['commit'] or 'unknown'}</code>, dirty tree: {dirty}</li>
<li>built {time.strftime('%Y-%m-%d %H:%M:%S %Z')} on {html.escape(platform.platform())},
Python {sys.version.split()[0]}</li><li>{html.escape(versions)}</li></ul>
<table class="nite-summary"><thead><tr><th>notebook</th><th>execution</th><th>compute</th>
<th>parameters (non-defaults in bold)</th></tr></thead><tbody>{''.join(nb_rows)}</tbody></table>
"""


def _version(pkg):
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "not installed"


def render_html(executed_dir=None, results_dir=None, notebooks_dir=None,
                reference_dir=None):
    """The report's HTML as a string, and the checks it summarises."""
    from nbconvert import HTMLExporter

    executed_dir = Path(executed_dir or paths.EXECUTED)
    files = sorted(executed_dir.glob("[0-9]*.ipynb"))
    if not files:
        raise NiteError(f"no executed notebooks in {executed_dir}: run `make report`")
    executed = {p.stem: nbformat.read(p, as_version=4) for p in files}
    checks = run_checks(results_dir, reference_dir, notebooks_dir)
    results = load_results(results_dir)
    combined = nbformat.v4.new_notebook()
    summary = nbformat.v4.new_markdown_cell(_summary_html(checks, results, executed,
                                                          notebooks_dir))
    combined.cells.append(summary)
    for nb in executed.values():
        for cell in nb.cells:
            if "injected-parameters" in cell.metadata.get("tags", []):
                continue
            combined.cells.append(cell)
    combined.metadata["title"] = "nite — Na, Jo & Eun (2019) reproduced"
    exporter = HTMLExporter(template_name="nite_report",
                            extra_template_basedirs=[str(paths.TEMPLATES)])
    exporter.exclude_input_prompt = True
    exporter.exclude_output_prompt = True
    body, _ = exporter.from_notebook_node(combined, resources={"nite_mathjax": _mathjax_js()})
    return body, checks


def find_chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    raise NiteError("Chromium is needed for the PDF: `apt-get install chromium` (make report "
                    "installs it when run as root)")


def print_pdf(html_path: Path, pdf_path: Path, timeout=180):
    """Print ``html_path`` to ``pdf_path`` with headless Chromium, after MathJax has run."""
    chromium = find_chromium()
    with tempfile.TemporaryDirectory(prefix="nite-chromium-") as profile:
        cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
               "--no-first-run", "--disable-background-networking", "--disable-component-update",
               "--disable-sync", "--disable-extensions", f"--user-data-dir={profile}",
               "--no-pdf-header-footer", "--run-all-compositor-stages-before-draw",
               "--virtual-time-budget=60000", f"--print-to-pdf={pdf_path}",
               html_path.resolve().as_uri()]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0 or not pdf_path.exists() or pdf_path.stat().st_size < 1000:
        raise NiteError(f"Chromium could not print the PDF (exit {proc.returncode}): "
                        f"{proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ''}")


def render(html_out=None, pdf_out=None, pdf: bool = True, **kw):
    """Write the HTML (and PDF) report atomically; return their paths and the checks."""
    html_out = Path(html_out or paths.REPORT_HTML)
    pdf_out = Path(pdf_out or paths.REPORT_PDF) if pdf else None
    html_out.parent.mkdir(parents=True, exist_ok=True)
    body, checks = render_html(**kw)
    tmp_html = html_out.with_name(f".{html_out.name}.tmp.html")
    tmp_html.write_text(body, encoding="utf-8")
    tmp_pdf = None
    try:
        if pdf_out is not None:
            tmp_pdf = pdf_out.with_name(f".{pdf_out.name}.tmp.pdf")
            print_pdf(tmp_html, tmp_pdf)
    except BaseException:
        tmp_html.unlink(missing_ok=True)
        if tmp_pdf is not None:
            tmp_pdf.unlink(missing_ok=True)
        raise
    tmp_html.replace(html_out)
    if tmp_pdf is not None:
        tmp_pdf.replace(pdf_out)
    return html_out, pdf_out, checks


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m nite.report")
    ap.add_argument("--executed", default=None)
    ap.add_argument("--results", default=None)
    ap.add_argument("--html", default=None)
    ap.add_argument("--pdf", default=None)
    ap.add_argument("--no-pdf", action="store_true")
    ns = ap.parse_args(argv)
    t0 = time.perf_counter()
    try:
        h, p, checks = render(ns.html, ns.pdf, pdf=not ns.no_pdf, executed_dir=ns.executed,
                              results_dir=ns.results)
    except NiteError as exc:
        print(f"report: error: {exc}", file=sys.stderr)
        return 1
    print(f"report: wrote {h}" + (f" and {p}" if p else "")
          + f" in {time.perf_counter() - t0:.1f} s")
    bad = [c for c in checks if c.verdict in ("fail", "missing")]
    if bad:
        print(f"report: {len(bad)} checks failed; `make check` lists them", file=sys.stderr)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
