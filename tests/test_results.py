import json

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from nite.errors import NiteError  # noqa: E402
from nite.pipeline.results import Results, load_results, save_figure  # noqa: E402


def _figure():
    fig, ax = plt.subplots()
    x = np.linspace(0, 1, 50)
    ax.plot(x, np.sin(x), label="sin")
    ax.errorbar([0.2, 0.5], [0.1, 0.3], yerr=[0.01, 0.02], fmt="o", label="mc")
    ax.set_title("A figure")
    return fig


def test_saving_the_same_figure_twice_writes_the_same_bytes(tmp_path):
    fig = _figure()
    first = {p.name: p.read_bytes() for p in save_figure(fig, "f1", tmp_path / "a")}
    second = {p.name: p.read_bytes() for p in save_figure(fig, "f1", tmp_path / "b")}
    assert sorted(first) == ["f1.json", "f1.png", "f1.svg"]
    assert first == second                               # PNG, SVG and data, byte for byte
    svg = first["f1.svg"].decode()
    assert "<dc:date>" not in svg and "Matplotlib v" not in svg
    assert b"Software" not in first["f1.png"]
    assert not list((tmp_path / "a").glob(".*"))          # no temporary files left


def test_a_second_figure_with_the_same_content_differs_only_by_its_salt(tmp_path):
    plt.close("all")
    a = save_figure(_figure(), "one", tmp_path)[1].read_bytes()
    b = save_figure(_figure(), "one", tmp_path / "again")[1].read_bytes()
    assert a == b                                         # a fresh figure, same bytes


def _svg_size_pt(svg: str) -> tuple[float, float]:
    import re
    w, h = (float(re.search(rf'{k}="([0-9.]+)pt"', svg).group(1)) for k in ("width", "height"))
    return w, h


def test_the_png_is_savefigs_own_tight_png(tmp_path):
    """No PNG code of our own: the file is matplotlib's savefig(bbox_inches="tight")."""
    from nite.pipeline.results import PNG_DPI
    fig = _figure()
    fig.suptitle(r"with mathtext: $\sigma_n$ = 0.04")
    fig.text(1.3, 0.5, "a note right of the figure")     # drawn beyond the canvas: kept
    ours = save_figure(fig, "f1", tmp_path)[0].read_bytes()
    theirs = tmp_path / "tight.png"
    fig.savefig(theirs, format="png", dpi=PNG_DPI, bbox_inches="tight",
                metadata={"Software": None})
    assert ours == theirs.read_bytes()


def test_the_svg_shows_the_same_extent_as_the_png(tmp_path):
    from PIL import Image

    from nite.pipeline.results import PNG_DPI
    png, svg = save_figure(_figure(), "f1", tmp_path)[:2]
    w, h = Image.open(png).size
    sw, sh = _svg_size_pt(svg.read_text())
    one_pixel = 72 / PNG_DPI                    # the PNG's box is rounded to whole pixels
    assert sw == pytest.approx(w / PNG_DPI * 72, abs=one_pixel)
    assert sh == pytest.approx(h / PNG_DPI * 72, abs=one_pixel)


def test_start_sets_the_style_and_reads_the_parameters(tmp_path, monkeypatch):
    """The notebooks' one set-up call: the figure style, then Results.for_notebook."""
    from nite.pipeline import parameters, results

    monkeypatch.setattr(parameters, "parameter_names",
                        lambda nb: ["sigma", "quick", "results_dir"])
    with matplotlib.rc_context({"savefig.dpi": 72}):
        r = results.start("00_demo", {"sigma": 0.05, "quick": True, "other": 1,
                                      "results_dir": str(tmp_path)})
        assert matplotlib.rcParams["savefig.dpi"] == 110
    assert r.notebook == "00_demo" and r.params == {"sigma": 0.05, "quick": True}
    assert r.dir == tmp_path


@pytest.mark.parametrize("name", ["../x", "a/b", "", "x" * 65, "f;rm"])
def test_figure_names_are_plain_file_names(tmp_path, name):
    with pytest.raises(NiteError, match="letters, digits"):
        save_figure(_figure(), name, tmp_path)


def test_results_carry_no_wall_clock_and_provenance_is_beside_them(tmp_path):
    r = Results("00_demo", params={"sigma": np.float64(0.04), "ds": np.arange(2),
                                   "results_dir": str(tmp_path), "figures_dir": "x"},
                results_dir=tmp_path)
    r.record("e", np.float64(-0.45), "an error")
    r.record("inf", float("inf"))
    save_figure(_figure(), "demo_fig", tmp_path / "figs")
    first = r.save().read_bytes()
    rec = json.loads(first)
    assert set(rec) == {"notebook", "params", "results", "figures", "environment"}
    from nite.environment import fingerprint
    assert rec["environment"] == fingerprint()            # what computed the numbers
    assert rec["params"] == {"sigma": 0.04, "ds": [0, 1]} and rec["figures"] == ["demo_fig"]
    assert rec["results"]["inf"]["value"] == "inf"
    assert r.save().read_bytes() == first                 # a rerun: the same bytes
    prov = json.loads((tmp_path / "00_demo.provenance.json").read_text())
    assert prov["runtime_s"] >= 0 and "date" in prov and "commit" in prov
    # the cells' split: this process's simulate and numba totals, and the figures' time
    from nite import timing
    split = prov["within_cells"]
    assert split["plotting"] == prov["figures_s"]
    assert split.get("simulation", 0.0) <= timing.totals().get("simulation", 0.0)
    loaded = load_results(tmp_path)
    assert list(loaded) == ["00_demo"]                    # the provenance is no notebook
    assert loaded["00_demo"]["provenance"] == prov
    (tmp_path / "00_demo.provenance.json").unlink()
    assert load_results(tmp_path)["00_demo"]["provenance"] == {}
    fig = json.loads((tmp_path / "figs" / "demo_fig.json").read_text())
    assert fig["notebook"] == "00_demo"


@pytest.mark.parametrize("text", ["{}", "[]", "garbage", '{"notebook": "00_demo", "params": {}, '
                                  '"results": {"x": 3}}'])
def test_a_malformed_results_file_is_one_line_not_a_traceback(tmp_path, text):
    """The results side is validated like the reference side (hostile test: {} gave a
    KeyError traceback in make check)."""
    from nite.errors import NiteError
    from nite.pipeline.results import load_results

    (tmp_path / "00_demo.json").write_text(text)
    with pytest.raises(NiteError, match="00_demo.json: not a results") as info:
        load_results(tmp_path)
    assert "\n" not in str(info.value)


def test_show_figure_shows_the_png_file_it_wrote_at_the_inline_size(tmp_path, monkeypatch):
    """The notebook shows the saved PNG itself (the figure is drawn for the PNG and the SVG,
    not a third time for the notebook), sized as the inline backend sizes it: fig.dpi
    pixels an inch where the file has PNG_DPI."""
    import base64

    import IPython.display
    from PIL import Image

    from nite.pipeline.results import PNG_DPI, show_figure

    shown = []
    monkeypatch.setattr(IPython.display, "display", lambda obj, **kw: shown.append((obj, kw)))
    fig = _figure()
    fig.set_dpi(100)
    r = Results("00_demo", params={}, results_dir=tmp_path)
    show_figure(fig, "demo_fig", tmp_path / "figs")
    (data, kw), (caption, _) = shown
    png = (tmp_path / "figs" / "demo_fig.png").read_bytes()
    assert kw["raw"] is True and base64.b64decode(data["image/png"]) == png
    assert data["text/plain"].startswith("<Figure size 640x480")
    w, h = Image.open(tmp_path / "figs" / "demo_fig.png").size
    assert kw["metadata"]["image/png"] == {"width": round(w * 100 / PNG_DPI),
                                           "height": round(h * 100 / PNG_DPI)}
    assert "[demo_fig]" in caption.data and "A figure" in caption.data
    assert r.figures == ["demo_fig"] and r.figure_seconds > 0
    assert not plt.fignum_exists(fig.number)                   # closed


def test_results_imports_none_of_the_checks():
    """Saving never depends on checking (counting imports inside functions too)."""
    import ast

    from nite.pipeline import results

    tree = ast.parse(open(results.__file__, encoding="utf-8").read())
    names = {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not {m for m in names if "reference" in m or "figures" in m or "report" in m}


def test_load_figure_data_skips_a_killed_save_s_temporary_file(tmp_path):
    """``.<name>.tmp.json`` is save_figure's unfinished write, not a figure of its own."""
    from nite.pipeline.results import load_figure_data

    data = {"series": []}
    (tmp_path / "fig02.json").write_text(json.dumps(data))
    (tmp_path / ".fig02.tmp.json").write_text(json.dumps(data))
    assert list(load_figure_data(tmp_path)) == ["fig02"]
