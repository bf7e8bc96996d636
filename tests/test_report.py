"""The report (nite.pipeline.report) rendered from the shared quick build: navigation,
summary, banner, PDF bookmarks and layout, exit code, atomic and concurrent writes, the
no-browser route. Every test here needs the quick build (every notebook executed) or a
browser is marked slow; the logic is tested fast here and in test_report_verdict.py."""

import html
import re
import shutil
import threading

import pdf_layout
import pytest

from nite.pipeline import report
from nite.pipeline.reference import Check
from nite.pipeline.report import checks, provenance
from nite.pipeline.report import html as report_html

slow = pytest.mark.slow

HAS_BROWSER = report.find_chromium() is not None
needs_browser = pytest.mark.skipif(not HAS_BROWSER, reason="no browser (chromium, "
                                   "chromium-browser, google-chrome or $CHROME): the PDF "
                                   "and MathJax checks need one")
needs_pdftotext = pytest.mark.skipif(shutil.which("pdftotext") is None, reason="pdftotext "
                                     "(poppler-utils) not installed: pypdf cannot measure the "
                                     "widths of Chromium's subset fonts")


def _dirs(build):
    return dict(executed_dir=build / "executed", results_dir=build / "results",
                figures_dir=build / "figures")


@pytest.fixture(scope="module")
def rendered(quick_build, tmp_path_factory):
    """The report of the quick build: HTML always, the PDF where a browser exists."""
    out = tmp_path_factory.mktemp("report")
    from bs4 import BeautifulSoup

    r = report.render(out / "r.html", out / "r.pdf", **_dirs(quick_build))
    # the summary is not written through BeautifulSoup: its attributes quoted as the rest
    return r, str(BeautifulSoup(r.html.read_text(encoding="utf-8"), "html.parser"))


def _pdf_outline(pdf_path):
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


def _ids(text):
    return set(re.findall(r'\sid="([^"]+)"', text)) | set(re.findall(r"\sid='([^']+)'", text))


@slow
def test_report_has_every_figure_and_the_summary(rendered, quick_build):
    r, text = rendered
    assert "Reproduction summary" in text and 'class="nite-summary"' in text
    assert "Provenance" in text
    external = re.findall(
        r'<(?:script|link|img|iframe)[^>]+(?:src|href)=["\']?(?:https?:)?//', text)
    assert not external, f"the report loads external resources: {external[:3]}"   # offline
    assert "MathJax" in text and not re.findall(r"<script[^>]*\ssrc=", text)   # inlined
    figs = sorted(p.stem for p in (quick_build / "figures").glob("*.png"))
    assert len(figs) >= 20
    for f in figs:
        assert f"[{f}]" in text, f"caption of {f} missing from the HTML"
    assert text.count("<img") >= len(figs)
    assert "n/a" in text                                   # quick mode = non-default params


@slow
def test_table_of_contents_links_every_section_and_figure(rendered, quick_build):
    r, text = rendered
    nav = text[text.index('<nav class="nite-toc"'):text.index("</nav>")]
    links = re.findall(r"href=['\"]#([^'\"]+)['\"]", nav)
    ids = _ids(text)
    assert set(links) <= ids, f"contents links to nothing: {sorted(set(links) - ids)[:5]}"
    # every figure shown, every notebook title (h1) and subsection (h2) is in the contents
    for f in (p.stem for p in (quick_build / "figures").glob("*.png")):
        assert f"fig-{f}" in links, f"{f} is not in the contents"
    body = text[text.index("</nav>"):]
    headings = re.findall(r'<h([12]) id="(sec-[^"]+)"', body)
    assert len([h for h in headings if h[0] == "1"]) == len(list(
        (quick_build / "executed").glob("[0-9]*.ipynb")))
    for _, hid in headings:
        assert hid in links, f"heading {hid} is not in the contents"
    assert len(links) == len({e.id for e in report_html.flatten(r.toc)})
    # no link anywhere in the report points at a missing id
    dangling = {h for h in re.findall(r"href=['\"]#([^'\"]+)['\"]", text)} - ids
    assert not dangling, f"links to missing anchors: {sorted(dangling)[:5]}"


@slow
def test_summary_opens_with_the_banner_and_claims_and_folds_regression(rendered):
    r, text = rendered
    banner = text[text.index('id="status"') - 60:]
    banner = banner[:banner.index("</div>")]
    status, _ = checks.verdict(r.checks, r.figure_checks)
    assert f"nite-banner-{status}" in banner
    assert text.index('id="status"') < text.index('id="summary"')
    claims = text[text.index('id="claims"'):text.index('id="figure-checks"')]
    folded = text[text.index('<details class="nite-regression"'):]
    folded = folded[:folded.index("</details>")]
    n_reader = sum(c.kind in ("paper", "claim", "theory") for c in r.checks)
    n_reg = sum(c.kind == "regression" for c in r.checks)
    assert n_reader > 0 and n_reg > 0
    row = re.compile(r"<tr class=[\"']check[\"']")
    assert len(row.findall(claims)) == n_reader
    assert "<td>regression</td>" not in claims
    assert len(row.findall(folded)) == n_reg
    assert text.index('id="claims"') < text.index('class="nite-regression"')
    assert "open to see which" not in text


@slow
def test_figures_link_to_their_checks_and_back(rendered):
    r, text = rendered
    # every figure has a checks line under its caption
    n_fig = len(re.findall(r'class="nite-caption"', text))
    assert text.count('class="nite-figchecks"') == n_fig
    # Fig. 9's paper number links from the figure to its row, and the row back to the figure
    row = "check-03_theorem-paper-e_ss_d0.4_s0.04"
    figline = text[text.index('id="fig-fig09"'):]
    figline = figline[figline.index("nite-figchecks"):][:2000]
    assert f"#{row}" in figline
    tr = text[text.index(f'id="{row}"'):][:400]
    assert 'href="#fig-fig09"' in tr


def test_figure_of_a_check_is_inferred_from_its_name_or_source():
    figs = {"fig09", "fig13", "fig15"}
    c = Check("03", "mc_max_dev_fig9", "theory", 0.0, "", "", None, "pass", "nite")
    assert checks._check_figure(c, figs) == "fig09"
    c = Check("05", "q3_error_7V", "claim", 0.0, "", "", None, "pass",
              "Na, Jo & Eun (2019), p. 3937, Fig. 15(a): 'NITE is almost eliminated'")
    assert checks._check_figure(c, figs) == "fig15"
    c = Check("03", "kappa_per_sigma", "paper", 0.0, "", "", None, "pass", "Eq. (4)")
    assert checks._check_figure(c, figs) is None


def test_highlighted_code_waits_outside_the_page_and_comes_back_whatever_it_says():
    """Through the report's own exporter: the folded code comes back highlighted inside its
    <details>, and a placeholder a notebook prints (another digest, or ours out of range)
    stays as printed."""
    import nbformat
    from nbconvert import HTMLExporter

    from nite.pipeline import paths

    cells = [nbformat.v4.new_code_cell('x = "</details>"'),
             nbformat.v4.new_markdown_cell('<span class="nite-code-0123456789abcdef">0</span>')]
    nb = nbformat.v4.new_notebook(cells=cells)
    exporter = HTMLExporter(template_name="nite_report",
                            extra_template_basedirs=[str(paths.TEMPLATES)])
    held = exporter.filters["highlight_code"] = report_html._HeldCode(exporter, nb)
    body, _ = exporter.from_notebook_node(nb, resources=report_html.page_resources(""))
    assert held._span in body and "&lt;/details&gt;" not in body
    forged = f"{held._span}1</span>"
    page = held.put_back(body.replace("</body>", f"{forged}</body>"))
    assert held._span not in page.replace(forged, "")
    code = report_html.FOLDED_CODE.search(page)[0]
    assert "highlight" in code and "&lt;/details&gt;" in code and '<span class="s2">' in code
    assert '<span class="nite-code-0123456789abcdef">0</span>' in page and forged in page
    # the tag is the notebook's digest: another notebook's text cannot know it
    other = nbformat.v4.new_notebook(cells=cells[:1])
    assert report_html._HeldCode(exporter, other)._span != held._span


def test_the_printed_copy_is_marked_drops_the_code_and_opens_every_row():
    from nite.pipeline.report.step import _for_print

    page = ('<!DOCTYPE html>\n<html lang="en"><head><script>// <html class="x"> in a comment'
            '</script></head><body><details class="nite-code"><pre>x</pre></details>'
            "<details><summary>rows</summary>r</details></body></html>")
    printed = _for_print(page)
    assert printed.count('<html class="nite-print" lang="en">') == 1
    assert "nite-code" not in printed and "<details open>" in printed
    assert printed.index("nite-mathjax") < printed.index("</body>")


def _tiny_pdf(path, dests):
    import pikepdf

    pdf = pikepdf.new()
    pdf.add_blank_page()
    pdf.Root.Dests = pikepdf.Dictionary({f"/{k}": v(pdf) for k, v in dests.items()})
    pdf.save(path)
    return path


def test_bookmarks_go_to_their_destinations_and_a_damaged_pdf_is_one_line(tmp_path):
    import pikepdf

    from nite.errors import NiteError
    from nite.pipeline.report import pdf as report_pdf

    entry = report_html.TocEntry("sec-a", "A", "A", 0)
    good = _tiny_pdf(tmp_path / "good.pdf", {"sec-a": lambda p: pikepdf.Array(
        [p.pages[0].obj, pikepdf.Name.XYZ, 0, 700, 0])})
    assert report_pdf.add_outline(good, tmp_path / "out.pdf", [entry]) == (1, 1)
    with pikepdf.open(tmp_path / "out.pdf") as out, out.open_outline() as outline:
        (item,) = outline.root
        assert item.title == "A" and out.Root.PageMode == pikepdf.Name.UseOutlines
    assert report_pdf._title_errors(good.read_bytes()) == ["MathJax did not finish typesetting"]
    # a destination that is no place on a page, a missing one, a truncated file
    odd = _tiny_pdf(tmp_path / "odd.pdf", {"sec-a": lambda p: pikepdf.Array(
        [0, pikepdf.Name.XYZ, 0, 700, 0])})
    with pytest.raises(NiteError, match="destination for 'sec-a' is not a place on a page"):
        report_pdf.add_outline(odd, tmp_path / "out2.pdf", [entry])
    with pytest.raises(NiteError, match="no destination for 'sec-b'"):
        report_pdf.add_outline(good, tmp_path / "out3.pdf",
                               [report_html.TocEntry("sec-b", "B", "B", 0)])
    cut = tmp_path / "cut.pdf"
    cut.write_bytes(good.read_bytes()[:-60])
    for call in (lambda: report_pdf.add_outline(cut, tmp_path / "out4.pdf", [entry]),
                 lambda: report_pdf._title_errors(cut.read_bytes())):
        with pytest.raises(NiteError, match=r"^the browser's PDF cannot be read \(.*\): print"):
            call()


def test_plain_text_of_a_title_keeps_numeric_exponents_and_indices():
    # a figure's alt text and PDF bookmark: sigma_n^2 used to read "σn2", h_{-2}^{2} "h-22"
    assert report_html._plain(r"Fig. 2, $\sigma_n^2 = 0$") == "Fig. 2, σn² = 0"
    assert (report_html._plain(r"Q = 1/(0.1s+1)$^3$, $\sigma_n$ = 0.04")
            == "Q = 1/(0.1s+1)³, σn = 0.04")
    assert report_html._plain(r"$h_{-2}^{2}$ against sat$_{-2}^{2}$") == "h₋₂² against sat₋₂²"
    assert report_html._plain(r"$x^{-1}$, $A^\top$, $\sigma_{n,1}$") == "x⁻¹, Aᵀ, σn,1"
    assert report_html._plain("no math: x^2_1") == "no math: x^2_1"
    # an accent over one letter stays on it (Fig. 6's alt text read "h₋₂²( u;κ)")
    assert report_html._plain(r"$h_{-2}^{2}(\bar u;\kappa)$") == "h₋₂²(u\u0304;κ)"
    assert report_html._plain(r"$\bar e_{ss}$, $\hat{d}$, $\bar{xy}$") == "e\u0304ss, d\u0302, xy"


@slow
def test_html_is_deterministic_apart_from_the_date(quick_build):
    a, *_ = report.render_html(**_dirs(quick_build))
    b, *_ = report.render_html(**_dirs(quick_build))
    date = re.compile(r"built \d{4}-\d\d-\d\d \d\d:\d\d:\d\d")
    assert date.search(a)
    assert date.sub("", a) == date.sub("", b)


@slow
def test_exit_code_follows_the_checks(quick_build, tmp_path, monkeypatch, capsys):
    real = report_html.run_checks

    def one_failing(*a, **k):
        rows = real(*a, **k)
        rows[0].verdict = "fail"
        return rows

    args = ["--executed", str(quick_build / "executed"), "--results",
            str(quick_build / "results"), "--figures", str(quick_build / "figures"),
            "--html", str(tmp_path / "r.html"), "--pdf", str(tmp_path / "r.pdf"), "--no-pdf"]
    # (--pdf too: with --no-pdf the PDF named is marked stale, and without --pdf that was
    # the checkout's own reports/report.pdf)
    monkeypatch.setenv("NITE_EXTRA_OUTPUT", str(tmp_path))
    import signal
    before = signal.getsignal(signal.SIGTERM)
    assert report.main(args) == 0
    assert signal.getsignal(signal.SIGTERM) is before     # its stop handler is not left
    assert not (tmp_path / "r.pdf").exists() and not (tmp_path / "r.stale.pdf").exists()
    assert capsys.readouterr().out.splitlines()[-1].startswith("report: ")
    monkeypatch.setattr(report_html, "run_checks", one_failing)
    (tmp_path / "r.html").unlink()
    assert report.main(args) == 1                     # a failed check fails the build ...
    assert (tmp_path / "r.html").exists()             # ... and the report still shows it
    last = capsys.readouterr().err.splitlines()[-1]
    assert last.startswith("report: ") and re.search(r" in \d\d_\w+ \(1 \w+\)", last), last


@slow
def test_without_a_browser_html_is_written_and_old_pdf_marked_stale(quick_build, tmp_path,
                                                                    monkeypatch, capsys):
    monkeypatch.setenv("CHROME", str(tmp_path / "no-such-browser"))
    monkeypatch.setenv("NITE_EXTRA_OUTPUT", str(tmp_path))
    assert report.find_chromium() is None
    old = tmp_path / "r.pdf"
    old.write_bytes(b"%PDF-1.4 an old report")
    rc = report.main(["--executed", str(quick_build / "executed"), "--results",
                      str(quick_build / "results"), "--figures", str(quick_build / "figures"),
                      "--html", str(tmp_path / "r.html"), "--pdf", str(old)])
    out = capsys.readouterr().out
    assert rc == 0
    assert (tmp_path / "r.html").exists()
    assert not old.exists() and (tmp_path / "r.stale.pdf").read_bytes().startswith(b"%PDF")
    skipped = [line for line in out.splitlines() if "PDF skipped" in line]
    assert len(skipped) == 1 and "CHROME" in skipped[0] and "r.stale.pdf" in skipped[0]
    with pytest.raises(report.NiteError, match="HTML was written"):
        report.render(tmp_path / "s.html", tmp_path / "s.pdf", pdf=True, **_dirs(quick_build))
    assert (tmp_path / "s.html").exists()
    assert sorted(p.name for p in tmp_path.iterdir() if ".tmp" in p.name) == []


@slow
def test_an_html_written_elsewhere_leaves_the_reports_pdf_alone(quick_build, tmp_path,
                                                                monkeypatch):
    """``--html elsewhere`` without ``--pdf``: the PDF's place is beside that HTML, so an old
    PDF there is marked stale and the report's own PDF is neither renamed nor replaced."""
    from nite.pipeline import paths

    reports, elsewhere = tmp_path / "reports", tmp_path / "elsewhere"
    reports.mkdir()
    elsewhere.mkdir()
    monkeypatch.setattr(paths, "REPORT_HTML", reports / "report.html")
    monkeypatch.setattr(paths, "REPORT_PDF", reports / "report.pdf")
    (reports / "report.pdf").write_bytes(b"%PDF-1.4 the current report")
    (elsewhere / "r.pdf").write_bytes(b"%PDF-1.4 an old copy")
    monkeypatch.setenv("NITE_EXTRA_OUTPUT", str(tmp_path))
    assert report.main(["--executed", str(quick_build / "executed"), "--results",
                        str(quick_build / "results"), "--figures", str(quick_build / "figures"),
                        "--html", str(elsewhere / "r.html"), "--no-pdf"]) == 0
    assert sorted(p.name for p in reports.iterdir()) == ["report.pdf"]
    assert (reports / "report.pdf").read_bytes() == b"%PDF-1.4 the current report"
    assert sorted(p.name for p in elsewhere.iterdir()) == ["r.html", "r.stale.pdf"]


@slow
def test_two_renders_at_once_do_not_collide(quick_build, tmp_path):
    errors = []

    def go():
        try:
            report.render(tmp_path / "r.html", tmp_path / "r.pdf", pdf=False,
                          **_dirs(quick_build))
        except Exception as exc:  # noqa: BLE001 - collected and asserted below
            errors.append(exc)

    threads = [threading.Thread(target=go) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert "Reproduction summary" in (tmp_path / "r.html").read_text(encoding="utf-8")
    assert [p.name for p in tmp_path.iterdir()] == ["r.html"]      # no temporary debris


# ---- the PDF ----------------------------------------------------------------------------

@slow
@needs_browser
def test_pdf_has_bookmarks_for_every_section_and_figure(rendered):
    from pypdf import PdfReader

    r, _ = rendered
    assert r.pdf is not None and r.pdf.exists()
    reader = PdfReader(str(r.pdf))
    outline = _pdf_outline(r.pdf)
    entries = list(report_html.flatten(r.toc))
    assert r.bookmarks == len(entries) == len(outline)
    assert [t for _, t, _, _ in outline] == [e.title for e in entries]
    assert sum(e.kind == "figure" for e in entries) >= 20
    # bookmarks go forward through the document, each on the page its heading is printed on
    pages = [p for _, _, p, _ in outline]
    assert pages == sorted(pages)
    text = {}
    for _, title, page, _ in outline:
        if title.startswith("Fig. 9 —"):
            text = reader.pages[page].extract_text()
            assert "Fig. 9" in text
    assert text, "no bookmark for Fig. 9"
    width, height = (float(x) for x in reader.pages[0].mediabox[2:])
    assert (round(width), round(height)) == (595, 842)                      # A4 in points
    pdf_text = " ".join(page.extract_text() for page in reader.pages)
    for caption in ("Fig. 2", "Fig. 3", "Fig. 9", "Fig. 13", "Fig. 22", "Reproduction summary"):
        assert caption in pdf_text


@slow
@needs_browser
@needs_pdftotext
def test_pdf_text_stays_inside_the_page(rendered):
    r, _ = rendered
    assert pdf_layout.pdf_words(r.pdf), "no words measured"
    assert pdf_layout.text_overflow(r.pdf) == []


@slow
@needs_browser
@needs_pdftotext
def test_overflow_check_finds_clipped_text(tmp_path):
    """The check itself can fail: a line too long for the page is reported."""
    page = tmp_path / "long.html"
    top, side = report.MARGIN_MM
    page.write_text(f"<html><head><style>@page {{ size: {report.PAPER}; margin: {top}mm "
                    f"{side}mm }}</style></head><body><p>fits</p><table><tr><td style="
                    "'white-space:nowrap'>" + "clipped cell text " * 60 + "</td></tr></table>"
                    "</body></html>")
    report.print_pdf(page, tmp_path / "long.pdf")
    found = pdf_layout.text_overflow(tmp_path / "long.pdf")
    assert found, "a table cell cut off at the right edge was not found"
    assert not any("'fits'" in f for f in found)


@slow
@needs_browser
@needs_pdftotext
def test_pdf_pages_are_filled_and_headings_stay_with_their_content(rendered):
    r, _ = rendered
    words = pdf_layout.pdf_words(r.pdf)
    outline = _pdf_outline(r.pdf)
    height = words[0]["height"]
    n_pages = max(w["page"] for w in words)
    bottom = {}
    for w in words:
        bottom[w["page"]] = max(bottom.get(w["page"], 0.0), w["y1"])
    # A page may end early (less than half full) only where the next page opens with a
    # heading: a notebook's forced page break, or a heading kept together with the text and
    # figure that follow it. A figure alone that did not fit must not leave a page empty.
    entries = list(report_html.flatten(r.toc))
    top_margin = report.MARGIN_MM[0] * 72 / 25.4
    opens_with_heading = {p + 1 for e, (_, _, p, top) in zip(entries, outline, strict=True)
                          if e.kind == "section" and top > height - top_margin - 40}
    empty = [p for p in range(1, n_pages) if bottom.get(p, 0.0) < 0.5 * height
             and p + 1 not in opens_with_heading]
    assert not empty, f"pages left mostly empty by a figure that did not fit: {empty}"
    # no heading is printed in the bottom sixth of a page, away from what follows it
    low = [(e.title, p + 1) for e, (_, _, p, top) in zip(entries, outline, strict=True)
           if e.kind == "section" and top < height / 6]
    assert not low, f"headings stranded at the foot of a page: {low}"


@slow
@needs_browser
@needs_pdftotext
def test_pdf_prints_every_row_and_breaks_no_header_inside_a_word(rendered, quick_build):
    """Issue 19.2: table headers keep their words whole, notebook names and kinds are not
    split, every regression row is on paper (the fold is opened for print), the banner says
    the verdict, and no page holds a lone line."""
    import subprocess

    r, _ = rendered
    text = subprocess.run(["pdftotext", "-layout", str(r.pdf), "-"], capture_output=True,
                          text=True, check=True).stdout
    words = {w["text"] for w in pdf_layout.pdf_words(r.pdf)}
    # the provenance header: from "notebook execution" to the first notebook's row
    lines = text.splitlines()
    at = next(i for i, ln in enumerate(lines) if re.match(r"\s*notebook\s+execution\b", ln))
    head = []
    for ln in lines[at:]:
        if re.match(r"\s*\d\d_", ln):
            break
        head += ln.split()
    labels = {"notebook", "execution", *provenance.PARAMS_HEAD.split()} | {
        w for k in provenance.PHASES
        for w in provenance.PHASE_LABELS.get(k, k.replace("_", " ")).split()}
    assert set(head) <= labels, f"a header broke inside a word: {set(head) - labels}"
    for line in lines:
        if re.match(r"\s*result\s+kind\s", line):
            assert line.split() == ["result", "kind", "ours", "reference", "tolerance",
                                    "difference", "verdict"], line
    for nb in (p.stem for p in (quick_build / "executed").glob("[0-9]*.ipynb")):
        assert nb in words, f"{nb} is split across lines in the PDF"
    assert "regressio" not in words and "open to see which" not in text
    for c in r.checks:
        assert c.name in words or c.name in text, f"row {c.name} is not in the PDF"
    _, line = checks.verdict(r.checks, r.figure_checks)
    assert " ".join(line.split()[:4]) in " ".join(text.split())
    assert pdf_layout.short_pages(pdf_layout.pdf_words(r.pdf)) == []


@slow
@needs_browser
@needs_pdftotext
def test_short_page_check_finds_a_lone_line(tmp_path):
    """The check itself can fail: a page holding one line is reported."""
    page = tmp_path / "lone.html"
    page.write_text("<html><body><p>first page</p><p>one more line</p><p>and a third</p>"
                    "<p style='break-before: page'>the sweep on a cluster.</p></body></html>")
    report.print_pdf(page, tmp_path / "lone.pdf")
    found = pdf_layout.short_pages(pdf_layout.pdf_words(tmp_path / "lone.pdf"))
    assert len(found) == 1 and found[0].startswith("page 2: 1 line") and "sweep" in found[0]


@slow
@needs_browser
def test_report_has_no_mathjax_errors(rendered):
    r, _ = rendered
    dom = pdf_layout.dump_dom(r.html)
    assert "mjx-container" in dom
    assert pdf_layout.mathjax_errors(dom) == []


def test_figure_checks_are_listed_per_figure_with_failing_series_in_full():
    from nite.pipeline import reference as figures
    row = dict(notebook="03_theorem", reference="-0.45", tolerance="±0.001", verdict="pass",
               source="regression", note="", ours=-0.45, difference=0.0, worst_index=3,
               worst_x=0.4, points=200)
    ok = figures.FigureCheck(name="fig09/0", kind="figure:curve", figure="fig09",
                             series="0/3: sigma 0.01", **row)
    bad = figures.FigureCheck(name="fig09/1", kind="figure:curve", figure="fig09",
                              series="1/3: sigma 0.04", **dict(row, verdict="fail", ours=-0.5,
                                                               difference=-0.05))
    ids = {id(ok): "figcheck-fig09-0", id(bad): "figcheck-fig09-1"}
    text = checks.figure_check_html([ok, bad], ids, [("fig09", "AAAA")])
    assert "id='figcheck-fig09'" in text and "1 of 2" in text        # one line per figure
    assert "id='figcheck-fig09-1'" in text and "0/3" not in text      # failing series only
    assert "href='#fig-fig09'" in text and "id='overlay-fig09'" in text
    assert checks.exit_code([ok]) == 0 and checks.exit_code([ok, bad]) == 1
    assert checks.exit_code([]) == 1                                 # nothing checked fails


def test_provenance_shows_the_time_split_and_slowest_cells():
    import nbformat

    nb = nbformat.v4.new_notebook()
    rec = {"params": {}, "provenance": {
        "runtime_s": 3.0, "total": 11.5,
        "phases": {"startup": 1.25, "kernel_start": 0.5, "imports": 2.0, "cells": 7.5,
                   "shutdown": 0.25},
        "top_cells": [{"cell": 6, "in": 4, "seconds": 6.5,
                       "first_line": "dd = np.linspace(-1, 1)"},
                      {"cell": 3, "seconds": 2.0, "first_line": "style()"}]}}
    text = provenance.provenance_html({"06_unstable": rec}, {"06_unstable": nb}, None)
    heads = re.findall(r"<th>([^<]+)</th>", text)
    assert heads[1:7] == ["execution", "kernel start", "set\u2011up cell", "other cells",
                          "shutdown", "wait"]
    row = re.findall(r"<td class='num'>([^<]*)</td>", text)
    # execution is the build's total less the wait, and its parts add up to it
    assert row[:5] == ["10.2", "0.5", "2.0", "7.5", "0.2"] and float(row[0]) == pytest.approx(
        sum(float(x) for x in row[1:5]), abs=0.06)
    assert row[5] in ("1.2", "1.3")
    assert "06_unstable In [4], 6.5 s" in text and "06_unstable cell 3, 2.0 s" in text


def test_provenance_shows_the_environment_that_computed_the_results():
    import nbformat

    from nite.environment import fingerprint

    fp = fingerprint()
    other = {**fp, "packages": {**fp["packages"], "numpy": "2.0.0"}}
    nb = nbformat.v4.new_notebook()
    results = {"01_a": {"params": {}, "environment": fp}, "02_b": {"params": {}},
               "03_c": {"params": {}, "environment": fp}}
    text = provenance.provenance_html(results, {k: nb for k in results}, None)
    assert text.count("nite-environment") == 1 and "(01_a, 03_c)" in text
    assert f"<td>packages</td><td>numpy {fp['packages']['numpy']}, scipy " in text
    assert f"<td>CPU</td><td>{html.escape(fp['cpu']['model'])}</td>" in text
    assert "<td>numpy SIMD</td><td>baseline " in text and "<td>BLAS (core type)</td>" in text
    assert f"<td>numba target CPU</td><td>{fp['numba']['cpu_name']}" in text
    assert "The results of 02_b record no environment" in text
    results = {"01_a": {"params": {}, "environment": fp},
               "03_c": {"params": {}, "environment": other}}
    text = provenance.provenance_html(results, {k: nb for k in results}, None)
    assert text.count("nite-environment") == 2 and "(01_a)" in text and "(03_c)" in text
    assert "numpy 2.0.0, scipy" in text and "record no environment" not in text
    results = {"01_a": {"params": {}, "environment": fp}}
    text = provenance.provenance_html(results, {"01_a": nb}, None)
    assert "(every notebook)" in text


@slow
def test_the_report_is_readable_by_others(rendered):
    """Written through a temporary file and renamed, it keeps the umask's permissions
    (mkstemp's 0600 made it unreadable on a shared folder or web server)."""
    import os
    import stat

    r, _ = rendered
    umask = os.umask(0)
    os.umask(umask)
    for p in (r.html, r.pdf):
        if p is not None:
            assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask


@slow
@needs_browser
def test_a_report_stopped_by_sigterm_leaves_no_browser_profile_or_files(quick_build,
                                                                        tmp_path):
    """The build stops the report step with SIGTERM: its browser's profile (a folder in
    the temporary directory) and its temporary files are removed on the way out, and the
    browser does not outlive it."""
    import os
    import signal
    import subprocess
    import sys
    import time

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp), NITE_EXTRA_OUTPUT=str(out))
    proc = subprocess.Popen(
        [sys.executable, "-m", "nite.pipeline.report", "--executed",
         str(quick_build / "executed"), "--results", str(quick_build / "results"),
         "--figures", str(quick_build / "figures"),
         "--html", str(out / "r.html"), "--pdf", str(out / "r.pdf")], env=env,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not list(tmp.glob("nite-chromium-*")) and proc.poll() is None:
        assert time.monotonic() < deadline, "the browser never started"
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()
    time.sleep(0.3)                             # the browser is starting or rendering
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert list(tmp.glob("nite-chromium-*")) == []
    assert sorted(p.name for p in out.iterdir()) == []
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert str(tmp) not in ps                   # no browser with that profile is left


@slow
@needs_browser
def test_the_print_reports_mathjax_errors_of_the_printed_page(tmp_path):
    """The one browser run that prints the PDF also says what MathJax could not typeset
    (through the page's title); a page whose formulas all typeset reports none."""
    import nbformat
    from nbconvert import HTMLExporter

    from nite.pipeline import paths
    from nite.pipeline.report.step import _for_print

    exporter = HTMLExporter(template_name="nite_report",
                            extra_template_basedirs=[str(paths.TEMPLATES)])
    found = []
    for text in ("fine $\\sigma_n^2$ and $$e_{ss}$$", "broken $x^1^2$, fine $y$"):
        nb = nbformat.v4.new_notebook()
        nb.cells.append(nbformat.v4.new_markdown_cell(text))
        body, _ = exporter.from_notebook_node(nb, resources=report.page_resources())
        page = tmp_path / "p.html"
        page.write_text(_for_print(body), encoding="utf-8")
        found.append(report.print_pdf(page, tmp_path / "p.pdf", math=True))
    assert found[0] == []
    assert len(found[1]) == 1 and "exponent" in found[1][0].lower(), found[1]
