"""The report in parts (nite.pipeline.report.render_part/_assemble): the page assembled from
stored parts is the page rendered at once, byte for byte; a part is used only for the very
executed notebook and sources it was made from; a part that cannot stand alone is not used."""

import json
import shutil
import time

import nbformat
import pytest

from nite.pipeline import report


@pytest.fixture()
def build(quick_build, tmp_path, monkeypatch):
    """A copy of the quick build's executed notebooks (parts are stored beside them) with
    its results and figures, and a fixed clock (the provenance line says when)."""
    shutil.copytree(quick_build / "executed", tmp_path / "executed")
    monkeypatch.setattr(time, "strftime", lambda fmt, *a: "2026-01-01 00:00:00 UTC")
    dirs = dict(executed_dir=tmp_path / "executed", results_dir=quick_build / "results",
                figures_dir=quick_build / "figures")
    return tmp_path, dirs


def _store_all(tmp_path):
    names = sorted(p.stem for p in (tmp_path / "executed").glob("[0-9]*.ipynb"))
    for name in names:
        report.write_part(name, tmp_path / "executed", tmp_path / "html")
    report.write_part(None, tmp_path / "executed", tmp_path / "html")
    return names


def test_assembled_page_is_the_page_rendered_at_once(build):
    tmp_path, dirs = build
    whole, checks, fig_rows, toc = report.render_html(**dirs, parts_dir=tmp_path / "none")
    assert not (tmp_path / "none").exists()
    names = _store_all(tmp_path)
    assert len(names) >= 8
    assembled, checks2, fig_rows2, toc2 = report.render_html(**dirs)
    assert assembled == whole
    assert [e.id for e in report._flatten(toc2)] == [e.id for e in report._flatten(toc)]
    assert len(checks2) == len(checks) and len(fig_rows2) == len(fig_rows)


def test_a_part_is_used_only_for_its_notebook_and_sources(build, monkeypatch):
    tmp_path, dirs = build
    names = _store_all(tmp_path)
    whole, *_ = report.render_html(**dirs, parts_dir=tmp_path / "none")
    part = tmp_path / "html" / f"{names[0]}.json"
    text = part.read_text()
    # a marked part with a valid key is used (so the parts are really what is assembled)
    marked = text.replace('class=\\"nite-notebook\\"', 'class=\\"nite-notebook\\" data-x=\\"1\\"',
                          1)
    assert marked != text
    part.write_text(marked)
    assert 'data-x="1"' in report.render_html(**dirs)[0]
    # the executed notebook changed by one byte: its part is not used
    nb_file = tmp_path / "executed" / f"{names[0]}.ipynb"
    nb_file.write_bytes(nb_file.read_bytes() + b"\n")
    assert report.render_html(**dirs)[0] == whole
    # the sources changed (the template, the module): no part is used
    nb_file.write_bytes(nb_file.read_bytes()[:-1])
    monkeypatch.setattr(report, "_MODULE_DIGEST", "0" * 64)
    assert report.render_html(**dirs)[0] == whole


def test_a_part_whose_markup_leaves_its_place_is_not_used(tmp_path):
    nb = nbformat.v4.new_notebook()
    nb.cells += [nbformat.v4.new_markdown_cell("# A title", id="a"),
                 nbformat.v4.new_markdown_cell("text </main> more", id="b")]
    assert report.render_part("01_x", nb)["fits"] is False
    nb.cells[1].source = "<div>left open"
    assert report.render_part("01_x", nb)["fits"] is False
    nb.cells[1].source = "<div>closed</div> $x$"
    part = report.render_part("01_x", nb)
    assert part["fits"] is True and report._parts_fit({"01_x": part})
    assert [e["id"] for e in part["toc"]] == ["sec-01_x"]
    # a part that starts below its title would hang under the previous notebook's: not used
    nb.cells.insert(0, nbformat.v4.new_markdown_cell("## before the title", id="c"))
    assert not report._parts_fit({"01_x": report.render_part("01_x", nb)})


def test_the_watcher_stores_each_notebook_as_it_appears_and_stops_clean(build):
    """``report --watch`` (what the build runs beside the notebooks): the page, then the
    part of a notebook put into the folder while it runs, each valid for those bytes;
    SIGTERM ends it with exit 0 and no temporary file left."""
    import os
    import signal
    import subprocess
    import sys

    tmp_path, _ = build
    later = tmp_path / "later"
    later.mkdir()
    first, *rest = sorted((tmp_path / "executed").glob("[0-9]*.ipynb"))
    for p in rest:
        p.rename(later / p.name)
    html = tmp_path / "html"
    proc = subprocess.Popen([sys.executable, "-m", "nite.pipeline.report", "--watch",
                             "--executed", str(tmp_path / "executed"), "--parts", str(html)],
                            env={**os.environ, "PYTHONHASHSEED": "0"})
    try:
        def stored(p):
            deadline = time.monotonic() + 120           # a bound, not a timing assertion
            while time.monotonic() < deadline and proc.poll() is None:
                part = report._stored_part(html, p.stem, p.read_bytes(), report.sources_key())
                if part is not None:
                    return part
                time.sleep(0.1)
            return None

        assert stored(first) is not None
        assert report._stored_page(html, report.sources_key()) is not None
        nxt = later / rest[0].name
        nxt.rename(tmp_path / "executed" / nxt.name)           # a notebook that finished
        assert stored(tmp_path / "executed" / nxt.name) is not None
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(60)
    assert code == 0
    assert not list(html.glob(".*"))


def test_a_notebook_quoting_a_figure_check_placeholder_is_not_cut_into_a_part():
    """Its text would be taken for the placeholder when the parts are joined (replaced by a
    figure's check links, or an IndexError for a number past the part's figures)."""
    def part_of(text):
        nb = nbformat.v4.new_notebook()
        nb.cells += [nbformat.v4.new_markdown_cell("# A title", id="t"),
                     nbformat.v4.new_markdown_cell(text, id="x")]
        return report.render_part("01_x", nb)
    assert part_of("plain words")["fits"] is True
    assert part_of("quoted nite-figchecks-placeholder-7-5c1f0d here")["fits"] is False


def test_only_the_builds_watcher_is_waited_for(build, monkeypatch):
    """The report step waits for missing parts only while the process the build named
    (NITE_REPORT_WATCHER) is a live watcher: not for any live pid (init, itself), and the
    user's switch NITE_REPORT_PARTS plays no part in it."""
    import os

    from nite.pipeline import build as build_mod
    assert build_mod._WATCH_ENV == report.WATCH_ENV
    tmp_path, _ = build
    data = {p.stem: p.read_bytes() for p in (tmp_path / "executed").glob("[0-9]*.ipynb")}
    for pid in ("1", str(os.getpid())):
        monkeypatch.setenv(report.WATCH_ENV, pid)
        monkeypatch.setattr(time, "sleep", lambda s: pytest.fail("waited for a non-watcher"))
        stored = report._wait_for_parts(tmp_path / "html", data, report.sources_key())
        assert not any(stored.values())


def test_a_part_with_its_key_but_not_its_shape_falls_back_to_the_whole_page(build):
    tmp_path, dirs = build
    whole = report.render_html(**dirs, parts_dir=tmp_path / "none")[0]
    _store_all(tmp_path)
    victim = sorted((tmp_path / "html").glob("0*.json"))[0]
    good = json.loads(victim.read_text())
    for field in ("figchecks", "toc", "html", "section"):
        part = {k: v for k, v in good.items() if k != field}   # keyed as valid, shaped wrong
        victim.write_text(json.dumps(part))
        assert report.render_html(**dirs)[0] == whole, field


def test_parts_from_one_reused_exporter_are_those_of_fresh_exporters(build, monkeypatch):
    """The watcher renders every part with one exporter (templates compiled once): each
    part, in any order, is byte for byte the part a fresh exporter renders; a part rendered
    under sources that have changed since is keyed on the old ones and not used."""
    tmp_path, _ = build
    names = _store_all(tmp_path)                      # a fresh exporter for each
    sources, exporter = report.sources_key(), report._exporter()
    report.warm(exporter)
    shared = tmp_path / "shared"
    for name in [None, *reversed(names)]:
        report.write_part(name, tmp_path / "executed", shared, exporter, sources)
    fresh = sorted(p.name for p in (tmp_path / "html").glob("*.json"))
    assert fresh == sorted(p.name for p in shared.glob("*.json")) and len(fresh) == len(names) + 1
    for name in fresh:
        assert (shared / name).read_bytes() == (tmp_path / "html" / name).read_bytes(), name
    # the sources change (a template or this module edited): what the old exporter renders
    # under the key taken before is never valid for the new sources
    monkeypatch.setattr(report, "_MODULE_DIGEST", "0" * 64)
    report.write_part(names[0], tmp_path / "executed", shared, exporter, sources)
    raw = (tmp_path / "executed" / f"{names[0]}.ipynb").read_bytes()
    assert report._stored_part(shared, names[0], raw, sources) is not None
    assert report._stored_part(shared, names[0], raw, report.sources_key()) is None


_EDIT_DURING_COMPILE = r'''
import sys, time
from pathlib import Path
from nite.pipeline import paths, report
paths.TEMPLATES = Path(sys.argv[1])
tpl = paths.TEMPLATES / "nite_report" / "index.html.j2"
orig = tpl.read_bytes()
real_exporter, real_write = report._exporter, report.write_part

def exporter():      # the template is edited just after the watcher took its key ...
    tpl.write_bytes(orig.replace(b"<summary>code</summary>", b"<summary>EDITED</summary>"))
    report._exporter = real_exporter
    return real_exporter()

def write_part(*a, **k):  # ... and put back before the first part is rendered
    tpl.write_bytes(orig)
    return real_write(*a, **k)

def sleep(s):
    raise KeyboardInterrupt

report._exporter, report.write_part, time.sleep = exporter, write_part, sleep
try:
    report.watch(sys.argv[2], sys.argv[3])
except KeyboardInterrupt:
    pass
'''


def test_a_template_edited_and_put_back_while_the_exporter_compiles_is_not_kept(
        build, monkeypatch):
    """The watcher's exporter compiled a template edited after the key was taken; the edit
    is undone before the parts are rendered, so the key is valid again: no part stored
    under it holds the edited template's markup (the exporter was not kept)."""
    import subprocess
    import sys

    tmp_path, _ = build
    templates = tmp_path / "templates"
    shutil.copytree(report.paths.TEMPLATES, templates)
    parts = tmp_path / "parts"
    proc = subprocess.run([sys.executable, "-c", _EDIT_DURING_COMPILE, str(templates),
                           str(tmp_path / "executed"), str(parts)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    monkeypatch.setattr(report.paths, "TEMPLATES", templates)
    sources = report.sources_key()
    assert b"<summary>code</summary>" in (templates / "nite_report/index.html.j2").read_bytes()
    valid = 0
    for nb in sorted((tmp_path / "executed").glob("[0-9]*.ipynb")):
        part = report._stored_part(parts, nb.stem, nb.read_bytes(), sources)
        if part is not None:
            valid += 1
            assert "EDITED" not in json.dumps(part), nb.stem
    assert valid >= 8 and report._stored_page(parts, sources) is not None
