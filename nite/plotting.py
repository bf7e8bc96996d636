"""Figures in the paper's layout: output with reference, control u, saturated control v.

Plotting only; every number plotted comes from :mod:`nite.simulation` or :mod:`nite.theory`.
Each helper tags what it draws (a seeded realization, an ensemble mean with its standard
error, Monte Carlo points), so the figure data that the report's drift check compares
(:mod:`nite.pipeline.figures`) knows which tolerance each series needs.
"""

from __future__ import annotations

import functools
import inspect

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from .stats import Z95

__all__ = ["response_panels", "add_ensemble", "add_monte_carlo", "style", "tag",
           "share_mathtext_parses"]


def tag(artist, kind: str, stderr=None):
    """Mark ``artist`` as a series of ``kind`` ("curve", "realization", "ensemble",
    "monte_carlo") with the standard error of each point (for "ensemble"): the tag is a
    plain attribute read by :func:`nite.pipeline.figures.figure_data` (not an SVG id, so
    two tagged artists never share one)."""
    if kind not in ("curve", "realization", "ensemble", "monte_carlo"):
        raise ValueError(f"series kind {kind!r} is not curve, realization, ensemble or "
                         "monte_carlo")
    artist._nite_series = {"kind": kind,
                           "stderr": None if stderr is None else np.asarray(stderr, float)}
    return artist


def style():
    """Set the plain, print-friendly figure style every notebook uses (call it once, in the
    set-up cell).

    It updates the process's global ``plt.rcParams`` (dpi, grid, no top and right spines,
    font sizes, no legend frame, SVG text kept as text); any rcParam you set after it wins,
    for every later figure of the kernel (e.g. ``plt.rcParams["mathtext.fontset"] = "cm"``).
    It also turns on :func:`share_mathtext_parses`, a speed-up only: figures with ``$...$``
    in their text are drawn faster, and exactly as without it.

    Returns
    -------
    None
    """
    share_mathtext_parses()
    plt.rcParams.update({
        "figure.dpi": 100, "savefig.dpi": 110, "axes.grid": True, "grid.alpha": 0.3,
        "axes.spines.top": False, "axes.spines.right": False, "font.size": 10,
        "legend.fontsize": 9, "legend.frameon": False, "svg.fonttype": "none",
    })


#: the rcParams a mathtext parse reads (fonts, the math font set and its defaults, hinting)
_MATHTEXT_RC = ("mathtext.", "font.", "text.")


@functools.cache
def _mathtext_rc_names() -> tuple[str, ...]:
    return tuple(k for k in sorted(matplotlib.rcParams) if k.startswith(_MATHTEXT_RC))


#: a value with no exact hashable form
_NO_KEY = object()


def _hashable(v):
    """A value as a key: a list or tuple item by item, an array by its dtype, shape and
    bytes; ``_NO_KEY`` for a value that has no exact hashable form."""
    if isinstance(v, (list, tuple)):
        items = tuple(_hashable(x) for x in v)
        return _NO_KEY if any(x is _NO_KEY for x in items) else items
    if isinstance(v, np.ndarray):
        return ("ndarray", v.dtype.str, v.shape, v.tobytes())
    try:
        hash(v)
    except TypeError:
        return _NO_KEY
    return v


def _mathtext_rc() -> tuple | None:
    """The values of those rcParams, hashable (a list becomes a tuple, an array its
    bytes), and what the font manager knows (``addfont`` adds a font that a lookup made
    before it could not find); None when a value cannot be a key (the parse is then not
    shared). rcParams keep a value as given, so ``text.color`` may be a numpy array."""
    from matplotlib import font_manager

    get = dict.__getitem__            # the stored value, as rcParams[k] returns it
    rc = matplotlib.rcParams
    fm = font_manager.fontManager
    key = tuple(tuple(v) if isinstance(v := get(rc, k), list) else v
                for k in _mathtext_rc_names()) + (
        id(fm), id(fm.ttflist), len(fm.ttflist), id(fm.afmlist), len(fm.afmlist))
    try:
        hash(key)
    except TypeError:
        key = _hashable(key)
        if key is _NO_KEY:
            return None
    return key


def share_mathtext_parses(maxsize: int = 1024) -> bool:
    """Parse each ``$...$`` formula once per process instead of once per figure and file: a
    speed-up of figure drawing only (idempotent; :func:`style` calls it).

    Why: matplotlib caches a parse (``MathTextParser._parse_cached``, a pyparsing run of
    about 4 ms a formula) per parser, and every renderer makes its own parser: an Agg
    canvas one per size and dpi, an SVG ``savefig`` one per call. So each figure, and each
    of its two files (PNG and SVG), parsed its formulas again: in notebook 07, 100 parses
    of 8 formulas, 0.4 s of its 4 s (32 parses with the shared cache).

    How: this replaces that private method, for the whole process, by one shared cache
    keyed on what matplotlib keys it on (output kind, formula, dpi, a copy of the font
    properties, antialiasing, hinting) plus the rcParams a parse reads (``mathtext.*``,
    ``font.*``, ``text.*``, which matplotlib's own cache does not key on: changing, say,
    ``mathtext.fontset`` between figures gives the new font, not a stale parse) and the
    fonts the font manager knows (a font added by ``addfont`` is used). A value that cannot
    be part of a key (an unhashable rcParam) parses without the cache. The cached result
    is the one the parser returned, so a figure is byte for byte what a fresh figure is
    without it. One case differs on purpose: a canvas drawn, then drawn again at the same
    size and dpi after a mathtext rcParam changed, reuses its renderer, whose own cache
    gives matplotlib's old parse; here it is parsed under the new setting, as a new figure
    would be. When matplotlib's parser lacks that method or its signature, nothing is
    replaced and matplotlib works as usual.

    Parameters
    ----------
    maxsize : int
        Parses kept (least recently used first out); matplotlib keeps 50.

    Returns
    -------
    bool
        Whether the cache is in place (False when this matplotlib's parser does not have
        the method that this replaces, or it takes other arguments first).
    """
    from matplotlib.mathtext import MathTextParser

    current = MathTextParser.__dict__.get("_parse_cached")
    if getattr(current, "_nite_shared", False):
        return True
    parse = getattr(current, "__wrapped__", None)
    # (self, s, dpi, prop, antialiased, load_glyph_flags) since matplotlib 3.9, (self, s,
    # dpi, prop) before: what follows prop is part of matplotlib's key, and so of this one
    if parse is None or list(inspect.signature(parse).parameters)[:4] != [
            "self", "s", "dpi", "prop"] or not hasattr(MathTextParser("agg"), "_output_type"):
        return False

    parsers = {"vector": MathTextParser("path"), "raster": MathTextParser("agg")}

    @functools.lru_cache(maxsize=maxsize)
    def cached(output, args, rc):
        return parse(parsers[output], *args)

    def _parse_cached(self, *args):
        if (rc := _mathtext_rc()) is None:
            return parse(parsers[self._output_type], *args)
        return cached(self._output_type, args, rc)

    _parse_cached._nite_shared = True
    _parse_cached._nite_original = current
    _parse_cached.cache_info = cached.cache_info
    MathTextParser._parse_cached = _parse_cached
    return True


def response_panels(res, title: str, output: int = 0, run: int = 0, u_lim=None,
                    y_label="y", unit="", show_mean: bool = True, figsize=(9, 6.2)):
    """Three stacked panels as in the paper's Figs. 2-4, 11-18: (a) y and r, (b) u, (c) v.

    ``res`` is a :class:`~nite.simulation.SimulationResult`; panel (a) shows realization
    ``run`` and, for a batch, the mean over all runs with a +-2 standard-error band.
    """
    fig, axes = plt.subplots(3, 1, figsize=figsize, sharex=True,
                             gridspec_kw={"height_ratios": [1.6, 1, 1]})
    t = res.t
    ax = axes[0]
    suffix = f" [{unit}]" if unit else ""
    noisy = "curve" if res.averaged or not np.any(np.asarray(res.sigma) > 0) else "realization"
    if res.y.shape[0]:
        tag(ax.plot(t, res.y[run, output], lw=0.6, color="0.55",
                    label="y, one realization" if res.runs > 1 else "y")[0], noisy)
    if show_mean and res.runs > 1:
        add_ensemble(ax, res, output)
    ax.plot(t, res.r[output], "k--", lw=1, label="r")
    ax.set_ylabel(y_label + suffix)
    ax.legend(loc="lower right", ncol=3)
    ax.set_title("(a) output and reference", fontsize=9, loc="left")
    c = min(output, res.u.shape[1] - 1)
    if res.u.shape[0]:
        tag(axes[1].plot(t, res.u[run, c], lw=0.5, color="C0")[0], noisy)
        tag(axes[2].plot(t, res.v[run, c], lw=0.5, color="C3")[0], noisy)
    axes[1].set_ylabel("u")
    if u_lim is not None:
        axes[1].set_ylim(*u_lim)
    axes[1].set_title("(b) control signal", fontsize=9, loc="left")
    axes[2].set_ylabel("v = sat(u)")
    axes[2].set_title("(c) saturated control signal", fontsize=9, loc="left")
    axes[2].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return fig


def add_ensemble(ax, res, output=0, color="C1", label=None):
    """The mean of y over all runs with a band of +-2 standard errors of that mean."""
    m = res.y_mean[output]
    se = res.y_std[output] / np.sqrt(max(res.runs, 1))
    tag(ax.plot(res.t, m, color=color, lw=1.2, label=label or f"mean of {res.runs} runs")[0],
        "ensemble", se)
    ax.fill_between(res.t, m - 2 * se, m + 2 * se, color=color, alpha=0.3, lw=0)


def add_monte_carlo(ax, outs, x: str, channel: int = 0, color="k", label=None):
    """Monte Carlo points of a sweep (:func:`nite.sweep.monte_carlo_point` outputs) as
    error bars (mean and 95% interval) at their ``x`` value ("d" or "sigma")."""
    xs = [o[x] for o in outs]
    ms = [o["mean_error"][channel] for o in outs]
    cis = [o["ci95"][channel] for o in outs]
    cont = ax.errorbar(xs, ms, yerr=cis, fmt="o", ms=3.5, color=color, capsize=2, lw=1,
                       label=label, zorder=5)
    tag(cont, "monte_carlo", np.asarray(cis, float) / Z95)
    return cont
