"""The maths of every notebook renders: no doubled backslashes in markdown math (they render
as plain words, "sigma_n"), and, where a browser exists, MathJax typesets every markdown
cell of every notebook (section notebooks and labs) without an error."""

import re

import nbformat
import pdf_layout
import pytest

from nite.pipeline import paths, report

NOTEBOOKS = sorted(p for p in paths.NOTEBOOKS.glob("**/*.ipynb")
                   if ".ipynb_checkpoints" not in p.parts)
_FENCE = re.compile(r"```.*?```|~~~.*?~~~", re.S)
_CODE = re.compile(r"`[^`\n]*`")
_MATH = re.compile(r"\$\$(.+?)\$\$|(?<![\\$])\$(?!\$)(.+?)(?<![\\$])\$", re.S)
#: two backslashes before a letter: "\\sigma" (a TeX row break "\\" is followed by a space,
#: a newline or "[")
_DOUBLED = re.compile(r"\\\\[A-Za-z]")


def math_spans(markdown: str) -> list[str]:
    """The TeX inside ``$…$`` and ``$$…$$`` of a markdown text, code excluded."""
    text = _CODE.sub("", _FENCE.sub("", markdown))
    return [a or b for a, b in _MATH.findall(text)]


def doubled_backslashes(markdown: str) -> list[str]:
    return [s for s in math_spans(markdown) if _DOUBLED.search(s)]


def test_detector_finds_doubled_backslashes_and_allows_row_breaks():
    assert doubled_backslashes(r"noise $\\sigma_n$ here") == [r"\\sigma_n"]
    assert doubled_backslashes(r"$$a \\to b$$") == [r"a \\to b"]
    assert doubled_backslashes(r"$\sigma_n$ and $\omega_n\to\infty$") == []
    assert doubled_backslashes(r"$$\begin{bmatrix} a & b\\ c & d\end{bmatrix}$$") == []
    assert doubled_backslashes("code `$\\\\sigma$` is not math") == []
    assert math_spans(r"costs \$5 and $x$") == ["x"]


def test_notebooks_are_found():
    names = {p.stem for p in NOTEBOOKS}
    assert {"02_averaging", "03_theorem", "07_mimo"} <= names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: str(p.relative_to(paths.NOTEBOOKS)))
def test_no_doubled_backslash_in_markdown_math(path):
    nb = nbformat.read(path, as_version=4)
    bad = [(i, span[:60]) for i, cell in enumerate(nb.cells) if cell.cell_type == "markdown"
           for span in doubled_backslashes(cell.source)]
    assert not bad, (f"{path.name}: doubled backslashes in markdown math render as plain "
                     f"words; write one backslash: {bad[:3]}")


CANARY = r"$x^1^2$"   # a double exponent: MathJax must report it


@pytest.mark.slow     # a headless browser
@pytest.mark.skipif(report.find_chromium() is None, reason="no browser (chromium, "
                    "chromium-browser, google-chrome or $CHROME) to typeset with MathJax")
def test_mathjax_typesets_every_markdown_cell(tmp_path):
    """All markdown cells of all notebooks in one page with the report's template and
    inlined MathJax, typeset by headless Chromium; a deliberately broken formula in its own
    cell shows that an error would be seen."""
    from nbconvert import HTMLExporter

    page = nbformat.v4.new_notebook()
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        page.cells += [nbformat.v4.new_markdown_cell(c.source) for c in nb.cells
                       if c.cell_type == "markdown"]
    n_math = sum(len(math_spans(c.source)) for c in page.cells)
    assert n_math > 50
    page.cells.append(nbformat.v4.new_markdown_cell(f"canary {CANARY}"))
    exporter = HTMLExporter(template_name="nite_report",
                            extra_template_basedirs=[str(paths.TEMPLATES)])
    body, _ = exporter.from_notebook_node(page, resources=report.page_resources())
    html_path = tmp_path / "math.html"
    html_path.write_text(body, encoding="utf-8")
    dom = pdf_layout.dump_dom(html_path)
    errors = pdf_layout.mathjax_errors(dom)
    assert dom.count("<mjx-container") >= n_math
    # the page a reader opens keeps the hidden MathML screen readers read
    assert dom.count("<mjx-assistive-mml") == dom.count("<mjx-container")
    assert len(errors) == 1 and "exponent" in errors[0].lower(), (
        f"MathJax errors in the notebooks' markdown (only the canary may fail): {errors[:5]}")


@pytest.mark.slow     # a headless browser
@pytest.mark.skipif(report.find_chromium() is None, reason="no browser (chromium, "
                    "chromium-browser, google-chrome or $CHROME) to typeset with MathJax")
def test_the_printed_copy_is_typeset_without_hidden_mathml(tmp_path):
    """The copy Chromium prints (``_for_print``) typesets every formula but builds no
    hidden MathML, which a PDF does not keep."""
    from nbconvert import HTMLExporter

    from nite.pipeline.report.step import _for_print

    page = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell(
        r"$\sigma_n$, $\kappa = \sigma_n/\bar u$ and $$h(\bar u;\kappa)$$")])
    exporter = HTMLExporter(template_name="nite_report",
                            extra_template_basedirs=[str(paths.TEMPLATES)])
    body, _ = exporter.from_notebook_node(page, resources=report.page_resources())
    html_path = tmp_path / "print.html"
    html_path.write_text(_for_print(body), encoding="utf-8")
    dom = pdf_layout.dump_dom(html_path)
    assert dom.count("<mjx-container") == 3 and "<mjx-assistive-mml" not in dom
    assert pdf_layout.mathjax_errors(dom) == []
