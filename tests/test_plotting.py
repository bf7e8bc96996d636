"""nite.plotting: the mathtext parses shared by every renderer of the process
(share_mathtext_parses) give the files matplotlib's own parser gives, byte for byte, are
reused across figures and files, and follow the rcParams a parse reads; the series tags."""

import functools
import hashlib
import io

import matplotlib
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.mathtext import MathTextParser

from nite import plotting


def _files(title=r"$\sigma_n$ = 0.04, $\hat d$ and $|u| \leq \bar u$") -> tuple[str, str]:
    """A figure with mathtext in its title, labels and legend, as PNG and SVG digests."""
    fig = Figure(figsize=(5, 3.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot(np.linspace(0, 1, 50), np.linspace(0, 1, 50) ** 2, label=r"$e_\infty(t)$")
    ax.set_xlabel(r"time $t$ [s]")
    ax.set_ylabel(r"$\mathrm{sat}(u)$")
    ax.legend()
    fig.suptitle(title)
    out = []
    for fmt in ("png", "svg"):
        buf = io.BytesIO()
        with matplotlib.rc_context({"svg.hashsalt": "t"}):
            fig.savefig(buf, format=fmt, dpi=110, bbox_inches="tight",
                        metadata={"Date": None} if fmt == "svg" else {"Software": None})
        out.append(hashlib.sha256(buf.getvalue()).hexdigest())
    return tuple(out)


@pytest.fixture()
def shared():
    """The shared cache installed; ``original`` is matplotlib's own method."""
    assert plotting.share_mathtext_parses() is True
    method = MathTextParser.__dict__["_parse_cached"]
    assert method._nite_shared is True
    return method


def test_shared_parses_give_matplotlibs_files_byte_for_byte(shared, monkeypatch):
    with_shared = _files()
    monkeypatch.setattr(MathTextParser, "_parse_cached", shared._nite_original)
    assert _files() == with_shared


def test_a_parse_is_reused_by_the_next_figure_and_file(shared):
    _files()
    before = shared.cache_info()
    _files()                       # new canvases and renderers: the same formulas
    after = shared.cache_info()
    assert after.misses == before.misses
    assert after.hits > before.hits


def test_a_parse_follows_the_rcparams_it_reads(shared, monkeypatch):
    """mathtext.default decides the font of a plain letter: with it changed, the shared
    cache gives what matplotlib's own parser gives under that setting, not the old parse."""
    title = r"$x y$ and $\sigma$"
    with matplotlib.rc_context({"mathtext.default": "it"}):
        italic = _files(title)
    with matplotlib.rc_context({"mathtext.default": "rm"}):
        upright = _files(title)
        monkeypatch.setattr(MathTextParser, "_parse_cached", shared._nite_original)
        assert _files(title) == upright
    assert upright != italic


def test_an_unknown_parser_is_left_as_it_is(monkeypatch):
    """A matplotlib whose parse method has another signature is not patched."""
    @functools.lru_cache(50)
    def other(self, text, size):
        return None

    monkeypatch.setattr(MathTextParser, "_parse_cached", other)
    assert plotting.share_mathtext_parses() is False
    assert MathTextParser.__dict__["_parse_cached"] is other


def test_share_is_idempotent(shared):
    assert plotting.share_mathtext_parses() is True
    assert MathTextParser.__dict__["_parse_cached"] is shared


def test_tag_refuses_an_unknown_kind():
    fig = Figure()
    (line,) = fig.subplots().plot([0, 1], [0, 1])
    assert plotting.tag(line, "ensemble", stderr=[0.1, 0.2])._nite_series["kind"] == "ensemble"
    with pytest.raises(ValueError, match="series kind 'spline'"):
        plotting.tag(line, "spline")


def test_an_unhashable_rcparam_value_still_draws(shared, monkeypatch):
    """rcParams keep a colour as given, so text.color may be a numpy array: matplotlib
    draws the figure, and so must the shared cache (its key once raised TypeError)."""
    with matplotlib.rc_context({"text.color": np.array([0.8, 0.1, 0.1])}):
        assert isinstance(matplotlib.rcParams["text.color"], np.ndarray)
        with_shared = _files()
        monkeypatch.setattr(MathTextParser, "_parse_cached", shared._nite_original)
        assert _files() == with_shared


def test_a_font_added_after_a_parse_is_used_by_the_next_figure(shared, monkeypatch,
                                                                tmp_path):
    """fontManager.addfont clears matplotlib's font lookups, so a new figure finds the
    new font; the shared cache must not give the parse made before it was there."""
    fontTools = pytest.importorskip("fontTools.ttLib")
    from matplotlib import font_manager

    family = f"Nite Test {tmp_path.name}"   # a family no other test adds
    font = fontTools.TTFont(font_manager.findfont("DejaVu Serif"))
    for rec in font["name"].names:
        if rec.nameID in (1, 4, 16):
            rec.string = family
        elif rec.nameID == 6:
            rec.string = family.replace(" ", "")
    path = tmp_path / "nitetest.ttf"
    font.save(path)
    title = r"$x + y$ and $\mathrm{sat}(u)$"
    rc = {"mathtext.fontset": "custom", "mathtext.rm": family,
          "mathtext.it": f"{family}:italic"}
    monkeypatch.setattr(font_manager.fontManager, "ttflist",
                        list(font_manager.fontManager.ttflist))   # undone after the test
    with matplotlib.rc_context(rc):
        missing = _files(title)               # the family is not there: a fallback font
        font_manager.fontManager.addfont(path)
        with_shared = _files(title)
        monkeypatch.setattr(MathTextParser, "_parse_cached", shared._nite_original)
        assert _files(title) == with_shared
    font_manager.fontManager._findfont_cached.cache_clear()
    assert with_shared != missing


def test_a_canvas_redrawn_after_an_rcparam_change_draws_as_a_new_figure(shared):
    """The documented difference from matplotlib: its reused renderer keeps the old parse;
    the shared cache parses under the new mathtext.default, as a fresh figure does."""
    def png(fig):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
        return buf.getvalue()

    def figure():
        fig = Figure(figsize=(3, 1), dpi=100)
        FigureCanvasAgg(fig)
        fig.suptitle(r"$x y$")
        return fig

    drawn = figure()
    italic = png(drawn)
    with matplotlib.rc_context({"mathtext.default": "rm"}):
        redrawn, fresh = png(drawn), png(figure())
    assert redrawn == fresh != italic
