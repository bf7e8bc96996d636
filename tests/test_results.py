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


def _pixels(data: bytes) -> np.ndarray:
    import io

    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), dtype=float)


def _svg_size_pt(svg: str) -> tuple[float, float]:
    import re
    w, h = (float(re.search(rf'{k}="([0-9.]+)pt"', svg).group(1)) for k in ("width", "height"))
    return w, h


def test_the_png_drawn_once_is_savefigs_tight_png_up_to_the_crops_sub_pixel_position(tmp_path):
    """One draw at full size, cropped to the tight box rounded out to whole pixels, against
    savefig(bbox_inches="tight") (two draws, the box at its fractional position): at most
    two pixels more each way, and the same picture. Compared blurred over 5 x 5 pixels (a
    sub-pixel shift moves every thin line's anti-aliasing), on the pixels with ink, at the
    best whole-pixel alignment, they differ by 3.8 of 255 on average; with one curve
    missing by 11.6, with the crop 3 pixels off by 30, upside down by 45."""
    from scipy.ndimage import uniform_filter

    from nite.pipeline.results import PNG_DPI, _png_one_draw, _png_size
    fig = _figure()
    fig.suptitle(r"with mathtext: $\sigma_n$ = 0.04")   # the padding reaches past the top
    assert _png_one_draw(fig, tmp_path / "probe.png") is not None     # the one-draw path
    ours = save_figure(fig, "f1", tmp_path)[0].read_bytes()
    theirs = tmp_path / "tight.png"
    fig.savefig(theirs, format="png", dpi=PNG_DPI, bbox_inches="tight")
    (w, h), (tw, th) = _png_size(ours), _png_size(theirs.read_bytes())
    assert 0 <= w - tw <= 2 and 0 <= h - th <= 2
    a, b = (uniform_filter(_pixels(x).mean(axis=2), 5) for x in (ours, theirs.read_bytes()))

    def differ(dy, dx):
        aa = a[dy:dy + th, dx:dx + tw]
        ink = (aa < 250) | (b < 250)
        return np.abs(aa - b)[ink].mean()

    assert min(differ(dy, dx) for dy in range(h - th + 1) for dx in range(w - tw + 1)) < 6.0


def test_the_svg_shows_the_same_extent_as_the_png(tmp_path):
    from nite.pipeline.results import PNG_DPI, _png_size
    png, svg = save_figure(_figure(), "f1", tmp_path)[:2]
    w, h = _png_size(png.read_bytes())
    sw, sh = _svg_size_pt(svg.read_text())
    assert sw == pytest.approx(w / PNG_DPI * 72, abs=1e-3)
    assert sh == pytest.approx(h / PNG_DPI * 72, abs=1e-3)


def test_a_figure_drawn_beyond_its_canvas_is_saved_by_savefig_whole(tmp_path):
    """Text outside the figure: no crop of the canvas holds it, so savefig's own tight
    path saves it (the PNG is wider than the figure)."""
    from nite.pipeline.results import PNG_DPI, _png_one_draw, _png_size
    fig = _figure()
    fig.text(1.3, 0.5, "a note right of the figure")
    assert _png_one_draw(fig, tmp_path / "x.png") is None
    assert not (tmp_path / "x.png").exists()
    png = save_figure(fig, "wide", tmp_path)[0].read_bytes()
    assert _png_size(png)[0] > fig.get_figwidth() * 1.3 * PNG_DPI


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
    assert loaded["00_demo"]["runtime_s"] == prov["runtime_s"]   # older readers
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

    from nite.pipeline.results import PNG_DPI, _png_size, show_figure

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
    w, h = _png_size(png)
    assert kw["metadata"]["image/png"] == {"width": round(w * 100 / PNG_DPI),
                                           "height": round(h * 100 / PNG_DPI)}
    assert "[demo_fig]" in caption.data and "A figure" in caption.data
    assert r.figures == ["demo_fig"] and r.figure_seconds > 0
    assert not plt.fignum_exists(fig.number)                   # closed
    with pytest.raises(NiteError, match="not a PNG"):
        _png_size(b"GIF89a" + bytes(30))
