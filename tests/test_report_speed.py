"""The report's faster render (nite.pipeline.report) gives the report the slower one gave:
one HTML parse instead of two, figures as placeholders through the parser, one browser run
over the DevTools pipe, bookmarks as an incremental update. No timings are asserted here:
each shortcut is checked against the long way round on the same input."""

import base64
import os
import shutil
import zlib

import nbformat
import pytest

from nite.pipeline import paths, report

HAS_BROWSER = report.find_chromium() is not None
needs_browser = pytest.mark.skipif(not HAS_BROWSER, reason="no browser (chromium, "
                                   "chromium-browser, google-chrome or $CHROME)")


def _png(width=3, height=2) -> str:
    """A small valid PNG (grey ramp), base64, as a notebook stores it."""
    import struct

    def chunk(kind, data):
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    rows = b"".join(b"\x00" + bytes((17 * (x + y)) % 256 for x in range(width))
                    for y in range(height))
    raw = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0,
                                                             0, 0, 0))
           + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))
    return base64.b64encode(raw).decode("ascii") + "\n"


def _notebook():
    """Markdown with TeX, code, a text output, two figures (one captioned), an HTML image
    without alternative text: what the report's notebooks hold."""
    nb = nbformat.v4.new_notebook()
    nb.metadata["language_info"] = {"name": "python", "pygments_lexer": "ipython3"}
    nb.cells.append(nbformat.v4.new_markdown_cell("# Title\n\nSome $\\sigma_n$ & <b>bold</b>.",
                                                  id="md1"))
    code = nbformat.v4.new_code_cell("x = {'a': 1}  # a 'quoted' <comment> & more\nx",
                                     id="code1")
    code.outputs = [nbformat.v4.new_output("execute_result", {"text/plain": "{'a': 1}"},
                                           execution_count=1),
                    nbformat.v4.new_output("display_data", {"image/png": _png(),
                                                            "text/plain": "<Figure>"}),
                    nbformat.v4.new_output("display_data", {"text/markdown": (
                        "<p class='nite-caption'><code>[fig01]</code> Fig. 1 — one</p>")}),
                    nbformat.v4.new_output("display_data", {"image/png": _png(4, 3),
                                                            "text/plain": "<Figure>"}),
                    nbformat.v4.new_output("display_data", {"text/html": (
                        "<img src='data:image/png;base64,AAAA'/>")})]
    nb.cells.append(code)
    return nb


def _stock_html(nb) -> str:
    """The page as nbconvert's own HTMLExporter writes it (its BeautifulSoup pass included)."""
    from nbconvert import HTMLExporter

    exporter = HTMLExporter(template_name="nite_report",
                            extra_template_basedirs=[str(paths.TEMPLATES)])
    exporter.exclude_input_prompt = True
    exporter.exclude_output_prompt = True
    body, _ = exporter.from_notebook_node(nb, resources=report.page_resources("/*mj*/"))
    return body


def test_one_parse_with_placeholders_writes_what_nbconvert_writes():
    """The report's exporter, its one parse with the figures as placeholders and its own
    alternative-text and tab-stop pass give nbconvert's page byte for byte."""
    from bs4 import BeautifulSoup

    nb = _notebook()
    expected = _stock_html(nb)
    assert "No description has been provided" in expected        # the pass had work to do
    assert 'tabindex="0"' in expected

    stripped, images = report._images_out(nb)
    assert len(images) == 2 and images[0] == nb.cells[1].outputs[1].data["image/png"]
    # the notebook given is not changed
    assert nb.cells[1].outputs[1].data["image/png"] == _png()
    body, _ = report._exporter().from_notebook_node(
        stripped, resources=report.page_resources("/*mj*/"))
    assert _png().strip() not in body                           # the parser sees no base64
    soup = BeautifulSoup(body, "html.parser")
    report._accessibility(soup)
    assert report._images_in(str(soup), images) == expected


def test_a_lost_placeholder_is_an_error():
    stripped, images = report._images_out(_notebook())
    text = report._IMAGE_TOKEN.format(0)
    with pytest.raises(report.NiteError, match="1 figure placeholders rendered for 2"):
        report._images_in(text, images)
    with pytest.raises(report.NiteError, match="3 figure placeholders"):
        report._images_in(text + report._IMAGE_TOKEN.format(1) + text, images)


def _page_with_sections(tmp_path, n=6):
    """A page of ``n`` linked sections over several A4 pages, with a figure each."""
    toc, body, links = [], [], []
    for i in range(n):
        sid, fid = f"sec-{i}", f"fig-{i}"
        links += [f"<a href='#{sid}'>s{i}</a>", f"<a href='#{fid}'>f{i}</a>"]
        body.append(f"<h1 id='{sid}' style='break-before: page'>Section {i} — σ</h1>"
                    + "<p>text</p>" * 30 + f"<div id='{fid}'><img alt='f' src='data:image/"
                    f"png;base64,{_png().strip()}' width='300'/></div>")
        toc.append(report.TocEntry(sid, f"Section {i} — σ", f"Section {i}", 0, children=[
            report.TocEntry(fid, f"Fig. {i}", f"Fig. {i}", 2, "figure")]))
    page = tmp_path / "p.html"
    page.write_text("<html><head><title>t</title><style>@page { size: A4; margin: 14mm 13mm }"
                    "</style></head><body><nav>" + "".join(links) + "</nav>" + "".join(body)
                    + "</body></html>", encoding="utf-8")
    return page, toc


@needs_browser
def test_incremental_bookmarks_equal_pypdfs_copy(tmp_path, monkeypatch):
    """The bookmarks appended as an incremental update are those of pypdf's whole copy:
    same titles, pages, heights, nesting, document title and page mode; the printed pages
    are kept byte for byte."""
    from pypdf import PdfReader

    page, toc = _page_with_sections(tmp_path)
    printed = tmp_path / "printed.pdf"
    report.print_pdf(page, printed)
    fast, slow = tmp_path / "fast.pdf", tmp_path / "slow.pdf"
    assert report.add_outline(printed, fast, toc) == 12
    assert fast.read_bytes().startswith(printed.read_bytes())      # an update, appended
    monkeypatch.setattr(report, "_outline_update", lambda *a: None)  # the copying route
    assert report.add_outline(printed, slow, toc) == 12
    assert not slow.read_bytes().startswith(printed.read_bytes())
    outline = report.pdf_outline(fast)
    assert outline == report.pdf_outline(slow)
    assert [t for _, t, _, _ in outline] == [e.title for e in report._flatten(toc)]
    assert [d for d, _, _, _ in outline] == [0, 1] * 6
    pages = [p for _, _, p, _ in outline]
    assert pages == sorted(pages) and len(set(pages[::2])) == 6   # a page break each
    for path in (fast, slow):
        reader = PdfReader(str(path), strict=True)
        assert len(reader.pages) == len(PdfReader(str(printed)).pages) > 6
        assert reader.metadata.title == "nite — Na, Jo & Eun (2019) reproduced"
        assert reader.page_mode == "/UseOutlines"
    if shutil.which("pdftotext"):          # poppler reads the updated file too
        assert report.pdf_words(fast) == report.pdf_words(printed)


@needs_browser
def test_an_entry_without_destination_is_an_error(tmp_path):
    page, toc = _page_with_sections(tmp_path, 2)
    report.print_pdf(page, tmp_path / "p.pdf")
    toc.append(report.TocEntry("not-linked", "x", "x", 0))
    with pytest.raises(report.NiteError, match="no destination for 'not-linked'"):
        report.add_outline(tmp_path / "p.pdf", tmp_path / "o.pdf", toc)


@needs_browser
def test_formulas_read_with_the_print_find_what_the_whole_dom_finds(tmp_path):
    """The MathJax errors read in the printing run (the formulas only) are those of the
    whole typeset DOM; a broken formula is found, a good one is not."""
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_markdown_cell("good $\\sigma_n^2$ and $$\\int_0^1 x\\,dx$$",
                                              id="a"),
                nbformat.v4.new_markdown_cell("broken $x^^2$", id="b")]
    page = tmp_path / "m.html"
    page.write_text(_stock_html(nb).replace("/*mj*/", report.mathjax_js()), encoding="utf-8")
    math = report.print_pdf(page, tmp_path / "m.pdf", math=True)
    assert math.startswith("<body ") and math.count("<mjx-container") == 3
    errors = report.mathjax_errors(math)
    assert len(errors) == 1 and "superscript" in errors[0].lower()
    assert errors == report.mathjax_errors(report.dump_dom(page))
    assert report.mathjax_errors(math.replace('data-mathjax="done"', "")) == errors + [
        "MathJax did not finish typesetting"]


def test_a_browser_that_exits_at_once_is_an_error(tmp_path, monkeypatch):
    """A ``$CHROME`` that starts and exits gives one line saying so, not a hang."""
    exe = tmp_path / "fake-chrome"
    exe.write_text("#!/bin/sh\necho 'fake: cannot start' >&2\nexit 3\n")
    exe.chmod(0o755)
    monkeypatch.setenv("CHROME", str(exe))
    (tmp_path / "p.html").write_text("<p>x</p>")
    with pytest.raises(report.NiteError, match="the browser exited .*fake: cannot start"):
        report.print_pdf(tmp_path / "p.html", tmp_path / "p.pdf")
    assert not (tmp_path / "p.pdf").exists()


def test_a_browser_that_never_answers_times_out(tmp_path, monkeypatch):
    """A ``$CHROME`` that keeps the pipe open and never answers is stopped at the timeout,
    with its process group."""
    exe = tmp_path / "mute-chrome"
    exe.write_text("#!/bin/sh\nexec sleep 300\n")
    exe.chmod(0o755)
    monkeypatch.setenv("CHROME", str(exe))
    (tmp_path / "p.html").write_text("<p>x</p>")
    started = []

    class Recorded(report._Browser):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            started.append(self)

    monkeypatch.setattr(report, "_Browser", Recorded)
    with pytest.raises(report.NiteError, match="did not finish within 1 s"):
        report.print_pdf(tmp_path / "p.html", tmp_path / "p.pdf", timeout=1)
    (browser,) = started
    assert browser.proc.poll() is not None                  # ended, and waited for
    assert not os.path.exists(browser._profile.name)        # its profile removed
    assert not (tmp_path / "p.pdf").exists()


@needs_browser
def test_render_reports_mathjax_errors_of_the_printed_page(quick_build, tmp_path):
    r = report.render(tmp_path / "r.html", tmp_path / "r.pdf",
                      executed_dir=quick_build / "executed", results_dir=quick_build / "results",
                      figures_dir=quick_build / "figures")
    assert r.pdf is not None and r.mathjax_errors == []
    assert set(r.seconds) == {"html", "pdf", "outline"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.html", "r.pdf"]


def test_code_placeholders_give_what_the_parser_gives():
    """Highlighted code kept out of the parser comes back as BeautifulSoup writes it after
    parsing; a block of another form (here with a link inside) is parsed as before."""
    from bs4 import BeautifulSoup

    plain = ('<span></span><span class="n">x</span> <span class="o">=</span> <span class="s2">'
             '&quot;a &amp; b&quot;</span> <span class="c1"># &lt;b&gt; &#39;q&#39; σ→∞</span>'
             '\n<span class="k kc">if</span>  x&gt;1:\n')
    other = '<span class="n">y</span><a href="#x">&quot;link&quot;</a>'
    page = ("<html><body><div class='jp-Notebook'>"
            f'<div class=" highlight hl-ipython3"><pre>{plain}</pre></div>'
            f'<div class="highlight hl-python"><pre>{other}</pre></div>'
            f'<div class=" highlight hl-ipython3"><pre>{plain}</pre></div>'
            "</div></body></html>")
    stripped, blocks = report._code_out(page)
    assert len(blocks) == 2 and "&quot;link&quot;" in stripped    # only the plain ones
    assert 'class="s2"' not in stripped
    expected = str(BeautifulSoup(page, "html.parser"))
    assert report._code_in(str(BeautifulSoup(stripped, "html.parser")), blocks) == expected
    with pytest.raises(report.NiteError, match="1 code placeholders came back for 2"):
        report._code_in(report._CODE_TOKEN.format(1), blocks)
