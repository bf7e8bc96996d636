"""Recorded results: what each executed notebook writes to ``reports/results/``.

Notebooks never type numbers into prose or files by hand: they call :meth:`Results.record`
and :meth:`Results.save`, which write

* ``<notebook>.json``: the named values, the parameters the notebook ran with, the
  figures it saved and the environment that computed them (``"environment"``:
  :func:`nite.environment.fingerprint`: Python, the versions of the packages that can move
  a number, the CPU, numpy's SIMD targets, numba's target CPU, the BLAS core type). It
  holds nothing that changes from run to run (no time, date or commit), so a rerun of the
  same code in the same environment writes the same bytes;
* ``<notebook>.provenance.json``: the runtime, date, commit, dirty flag and nite version of
  that run. :func:`load_results` attaches it as ``rec["provenance"]`` (and, for older
  readers, as the top-level keys ``runtime_s``, ``date``, ``commit``, ``dirty``,
  ``nite_version``).

:func:`save_figure` writes each figure as PNG and SVG (byte-identical on a rerun: fixed SVG
hash salt, no date, no software version) and the data it plots as ``<name>.json``
(:mod:`nite.pipeline.figures`).
"""

from __future__ import annotations

import contextlib
import json
import math
import subprocess
import time
from pathlib import Path

from ..errors import NiteError, importing, writing
from . import paths

with importing():       # a venv missing numpy: one line, "run make install"
    import numpy as np

__all__ = ["Results", "save_figure", "show_figure", "git_state", "load_results", "record_lmi",
           "PROVENANCE_SUFFIX", "PNG_DPI"]

#: ``<notebook>.provenance.json`` beside ``<notebook>.json``
PROVENANCE_SUFFIX = ".provenance"
PROVENANCE_KEYS = ("runtime_s", "date", "commit", "dirty", "nite_version")
#: the resolution of every saved PNG (dots per inch)
PNG_DPI = 110

#: the Results of the notebook now running (set by Results.__init__), so that save_figure
#: can name the notebook a figure belongs to and the results can list their figures
_current: list = []


def git_state(root: Path = paths.ROOT) -> dict:
    """The commit and whether the tree was dirty (``None`` outside a git checkout)."""
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], check=True,
                                capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = bool(subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                     "--untracked-files=no"], check=True, capture_output=True,
                                    text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": dirty}


def _plain(value):
    if isinstance(value, (np.generic, np.ndarray)):
        value = np.asarray(value)
        value = value.item() if value.ndim == 0 else value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


class Results:
    """Named results of one notebook run.

    >>> res = Results("03_theorem", params={"sigma": 0.04})
    >>> res.record("e_ss_d0.4_s0.04", -0.4506, "steady-state error, Eq. (10)")
    >>> res.save()            # doctest: +SKIP
    """

    def __init__(self, notebook: str, params: dict, results_dir=None):
        self.notebook = notebook
        # where the outputs go is no parameter of the result (and a staging folder's name
        # would make reruns differ): keep the science parameters and quick
        self.params = {k: _plain(v) for k, v in params.items()
                       if k not in ("results_dir", "figures_dir")}
        self.dir = Path(results_dir) if results_dir else paths.RESULTS
        self.values: dict[str, dict] = {}
        self.figures: list[str] = []
        #: seconds spent saving and showing figures (:func:`show_figure`), for provenance
        self.figure_seconds = 0.0
        self._t0 = time.perf_counter()
        _current[:] = [self]

    @classmethod
    def for_notebook(cls, notebook: str, namespace: dict) -> Results:
        """Results whose params are the notebook's ``parameters`` cell names, read from
        ``namespace`` (pass ``globals()``), with the folders it names."""
        from .parameters import notebook_defaults

        names = notebook_defaults(notebook)
        params = {k: namespace[k] for k in names if k in namespace}
        return cls(notebook, params, results_dir=namespace.get("results_dir"))

    def record(self, name: str, value, description: str = "", unit: str = "", **extra):
        """Record one named result (a number, a bool, or a short list)."""
        if not isinstance(name, str) or not name:
            raise NiteError("a result needs a non-empty name")
        self.values[name] = {"value": _plain(value), "description": description, "unit": unit,
                             **{k: _plain(v) for k, v in extra.items()}}
        return value

    def __getitem__(self, name):
        return self.values[name]["value"]

    def save(self) -> Path:
        """Write ``<notebook>.json`` (only what the run computed: byte-identical on a rerun)
        and ``<notebook>.provenance.json`` (runtime, date, commit), each atomically; return
        the path of the first."""
        from .. import __version__

        with writing(self.dir / f"{self.notebook}.json"):
            self.dir.mkdir(parents=True, exist_ok=True)
        from ..environment import fingerprint

        out = {"notebook": self.notebook, "params": self.params, "results": self.values,
               "figures": self.figures, "environment": fingerprint()}
        from .. import timing

        prov = {"notebook": self.notebook,
                "runtime_s": round(time.perf_counter() - self._t0, 3),
                "figures_s": round(self.figure_seconds, 3),
                # where the cells' time went: numba compiling, simulate's step loop, figures
                "within_cells": {**timing.totals(), "plotting": round(self.figure_seconds, 3)},
                "nite_version": __version__, **git_state(),
                "date": time.strftime("%Y-%m-%d %H:%M:%S")}
        path = self.dir / f"{self.notebook}.json"
        _atomic_write(self.dir / f"{self.notebook}{PROVENANCE_SUFFIX}.json",
                      json.dumps(prov, indent=2) + "\n")
        _atomic_write(path, json.dumps(out, indent=2) + "\n")
        return path


def record_lmi(results: Results, prefix: str, lmi):
    """Record an Assumption 1 test (:func:`nite.stability.assumption1`) by the numbers its
    verdict comes from: ``<prefix>lmi_margin``, the solver's optimal margin t (Eq. 7 <= -t I),
    and ``lmi_tol``, the tolerance that separates "strict" (t > tol), "marginal" (|t| <=
    tol) and "infeasible". A margin near a threshold can change verdict with a solver
    release; the references check the margin, within the solver's tolerance, not the label
    (which is recorded too, for the reader, as ``<prefix>lmi_verdict``). Returns ``lmi``."""
    import inspect

    tol = getattr(lmi, "tol", None)
    if tol is None:
        from ..stability import assumption1

        tol = inspect.signature(assumption1).parameters["tol"].default
    results.record(f"{prefix}lmi_verdict", lmi.verdict, "strict / marginal / infeasible "
                   f"(from {prefix}lmi_margin against lmi_tol)")
    results.record(f"{prefix}lmi_margin", float(lmi.margin), "the LMI's optimal margin t "
                   "(Eq. 7 <= -t I), the number the verdict comes from")
    results.record("lmi_tol", float(tol), "the tolerance between the verdicts: strict t > tol, "
                   "marginal |t| <= tol")
    return lmi


def _atomic_write(path: Path, text: str):
    """``text`` into ``path`` through a temporary file beside it: ``path`` is the old file or
    the new one, never a part. A write that fails (a full disk, an unwritable folder: one
    line naming ``path`` and the fix) leaves the old file as it was and no temporary file."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with writing(path):
            tmp.write_text(text, encoding="utf-8")
            tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def _read_record(p: Path) -> dict:
    """One results file, checked for the shape :meth:`Results.save` writes; anything else
    (a truncated, hand-edited or foreign file) is one line naming the file and the fix."""
    fix = "delete it and rerun make report"
    try:
        rec = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise NiteError(f"{p}: not a results file ({type(exc).__name__}); {fix}") from None
    if not (isinstance(rec, dict) and rec.get("notebook") == p.stem
            and isinstance(rec.get("params"), dict) and isinstance(rec.get("results"), dict)
            and all(isinstance(v, dict) and "value" in v for v in rec["results"].values())):
        raise NiteError(f"{p}: not a results record of notebook {p.stem!r} (needs notebook, "
                        f"params and results with a value each); {fix}")
    return rec


def load_results(results_dir=None) -> dict[str, dict]:
    """All recorded results, by notebook name, each with its ``provenance`` record (``{}``
    when the provenance file is missing) also spread at the top level for older readers."""
    d = Path(results_dir) if results_dir else paths.RESULTS
    out = {}
    for p in sorted(d.glob("*.json")):
        if p.stem.endswith(PROVENANCE_SUFFIX):
            continue
        rec = _read_record(p)
        prov_path = p.with_name(f"{p.stem}{PROVENANCE_SUFFIX}.json")
        prov = json.loads(prov_path.read_text()) if prov_path.exists() else \
            {k: rec[k] for k in PROVENANCE_KEYS if k in rec}
        for k in PROVENANCE_KEYS:
            rec.setdefault(k, prov.get(k))
        rec["provenance"] = prov
        out[p.stem] = rec
    return out


def save_figure(fig, name: str, figures_dir=None) -> list[Path]:
    """Save ``fig`` as ``<figures_dir>/<name>.png``, ``.svg`` and the data it plots as
    ``.json`` (e.g. name = "fig03"); return the three paths.

    The PNG is drawn once and cropped to the tight box (:func:`_png_one_draw`); the SVG
    shows the same box. The files are byte-identical on a rerun of the same code: the SVG's
    hash salt is the figure's name and it carries no date; neither file names the
    matplotlib version. Each is written to a temporary name and the three are moved into
    place once all are written: a write that fails (a full disk, an unwritable folder: one
    line naming the file and the fix) leaves the old three as they were and no temporary
    file.

    Raises
    ------
    NiteError
        ``name`` is not a plain file name (letters, digits, ``_``, ``-``); or (an
        :class:`~nite.errors.EnvironmentFailure`) no space is left or the folder is not
        writable.
    """
    import re

    with importing():
        import matplotlib

        from .figures import figure_data

    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", name):
        raise NiteError(f"figure name {str(name)[:80]!r} must be letters, digits, _ or - "
                        "(e.g. fig03)")
    d = Path(figures_dir) if figures_dir else paths.FIGURES
    with writing(d / f"{name}.png"):
        d.mkdir(parents=True, exist_ok=True)
    current = _current[0] if _current else None
    data = figure_data(fig, name, notebook=current.notebook if current else None,
                       quick=bool(current.params.get("quick")) if current else None)
    out = []
    png, svg = d / f"{name}.png", d / f"{name}.svg"
    js = d / f"{name}.json"
    tmps = {png: d / f".{name}.tmp.png", svg: d / f".{name}.tmp.svg",
            js: d / f".{name}.tmp.json"}
    try:
        with writing(png):
            bbox = _png_one_draw(fig, tmps[png])
            if bbox is None:                 # see _png_one_draw: savefig's own two draws
                fig.savefig(tmps[png], format="png", dpi=PNG_DPI, bbox_inches="tight",
                            metadata={"Software": None})
                bbox = "tight"
        with writing(svg), matplotlib.rc_context({"svg.hashsalt": f"nite-{name}"}), \
                _no_placeholder(fig):
            fig.savefig(tmps[svg], format="svg", bbox_inches=bbox,
                        metadata={"Date": None, "Creator": None})
        with writing(js):
            tmps[js].write_text(json.dumps(data, separators=(",", ":")) + "\n",
                                encoding="utf-8")
        for p, tmp in tmps.items():      # all three written: now move them into place
            tmp.replace(p)
            out.append(p)
    finally:
        for tmp in tmps.values():
            tmp.unlink(missing_ok=True)
    if current is not None and name not in current.figures:
        current.figures.append(name)
    return out


def _png_one_draw(fig, path: Path):
    """Write ``fig`` as a tight PNG at :data:`PNG_DPI` from one draw; return the box drawn,
    in inches (for the SVG), or None when this cannot be done (the caller then saves as
    usual).

    ``savefig(bbox_inches="tight")`` draws a figure twice: once with drawing disabled, to
    lay it out and measure the tight box, and once into a canvas of that box's size. Here
    the figure is drawn once, at full size; the tight box is measured on that same draw,
    padded by ``savefig.pad_inches`` and rounded out to whole pixels, and the PNG is those
    pixels (where the padding reaches past the canvas: the figure's background, as
    ``savefig`` fills it). The same figure, but not byte for byte ``savefig``'s PNG: this
    crops the one full-size draw at whole pixels, where ``savefig`` draws again shifted by
    the box's fractional offset, so anti-aliased edges differ by a sub-pixel shift (reruns
    are byte-identical). About a fifth less CPU for the two files (Fig. 3's panels: 0.77
    -> 0.60 s). The SVG is then cropped to the same box, so both files show the same
    extent.

    Returns None (nothing written) unless the canvas is Agg's, no layout engine runs (the
    place-holder ``tight_layout()`` leaves does nothing), ``savefig``'s colours are the
    figure's own (``"auto"``, not transparent, an opaque background) and everything drawn
    lies within the canvas: otherwise ``savefig``'s own path is the faithful one.
    """
    import matplotlib
    import matplotlib.colors
    import matplotlib.image
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.layout_engine import PlaceHolderLayoutEngine
    from matplotlib.transforms import Bbox

    rc = matplotlib.rcParams
    face = matplotlib.colors.to_rgba(fig.patch.get_facecolor())
    if (not isinstance(fig.canvas, FigureCanvasAgg) or rc["savefig.transparent"]
            or rc["savefig.facecolor"] != "auto" or rc["savefig.edgecolor"] != "auto"
            or not isinstance(fig.get_layout_engine(), (type(None), PlaceHolderLayoutEngine))
            or face[3] != 1.0):
        return None
    dpi = fig.dpi
    fig.set_dpi(PNG_DPI)
    try:
        fig.canvas.draw()
        tight = fig.get_tightbbox(fig.canvas.get_renderer())
        canvas = np.asarray(fig.canvas.buffer_rgba())
    finally:
        fig.set_dpi(dpi)
    rows, cols = canvas.shape[:2]

    def pixels(box):            # (x0, y0, x1, y1), rounded out, y up from the bottom
        return (math.floor(box.x0 * PNG_DPI), math.floor(box.y0 * PNG_DPI),
                math.ceil(box.x1 * PNG_DPI), math.ceil(box.y1 * PNG_DPI))

    ux0, uy0, ux1, uy1 = pixels(tight)
    if ux0 < 0 or uy0 < 0 or ux1 > cols or uy1 > rows or ux1 <= ux0 or uy1 <= uy0:
        return None                                  # drawn beyond the canvas
    x0, y0, x1, y1 = pixels(tight.padded(rc["savefig.pad_inches"]))
    # the background: a canvas corner outside everything drawn, checked against the colour
    corner = next(((r, c) for r, c in ((0, 0), (0, cols - 1), (rows - 1, 0),
                                       (rows - 1, cols - 1))
                   if not (ux0 <= c < ux1 and uy0 <= rows - 1 - r < uy1)), None)
    if corner is None or tuple(canvas[corner]) != tuple(round(255 * v) for v in face):
        return None
    out = np.empty((y1 - y0, x1 - x0, 4), dtype=np.uint8)
    out[...] = canvas[corner]
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, cols), min(y1, rows)
    out[y1 - cy1:y1 - cy0, cx0 - x0:cx1 - x0] = canvas[rows - cy1:rows - cy0, cx0:cx1]
    matplotlib.image.imsave(path, out, format="png", dpi=PNG_DPI, metadata={"Software": None})
    return Bbox([[x0 / PNG_DPI, y0 / PNG_DPI], [x1 / PNG_DPI, y1 / PNG_DPI]])


@contextlib.contextmanager
def _no_placeholder(fig):
    """Without the place-holder layout engine ``fig.tight_layout()`` leaves behind: with
    any engine set, ``savefig`` lays the figure out again in a draw of its own before
    drawing it, and this one lays out nothing."""
    from matplotlib.layout_engine import PlaceHolderLayoutEngine

    engine = fig.get_layout_engine()
    if not isinstance(engine, PlaceHolderLayoutEngine):
        yield
        return
    fig.set_layout_engine("none")
    try:
        yield
    finally:
        fig.set_layout_engine(engine)


def _caption_of(fig) -> str:
    sup = getattr(fig, "_suptitle", None)
    if sup is not None and sup.get_text():
        return sup.get_text()
    for ax in fig.axes:
        if ax.get_title():
            return ax.get_title()
    return ""


def show_figure(fig, name: str, figures_dir=None, caption: str | None = None):
    """Save ``fig`` (PNG and SVG), show it in the notebook, and print its caption as text.

    The notebook shows the PNG file just written (at :data:`PNG_DPI`), sized in the page as
    the inline backend would size the figure (``fig.dpi`` pixels an inch): a figure is drawn
    twice (PNG, SVG), not three times, and the image in the notebook, and so in the report,
    is the figure file itself. The caption is a Markdown line under the figure, so the
    report's HTML and PDF carry it as text (a title drawn inside a PNG is not searchable).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure; it is closed afterwards.
    name : str
        Its file name without extension (letters, digits, ``_``, ``-``).
    figures_dir : path, optional
        Where the files go (default ``reports/figures``).
    caption : str, optional
        The caption (default: the figure's suptitle, else its first axes title).

    Raises
    ------
    NiteError
        ``name`` is not a plain file name.
    """
    import base64

    with importing():
        import matplotlib.pyplot as plt
        from IPython.display import Markdown, display

    t0 = time.perf_counter()
    png = save_figure(fig, name, figures_dir)[0].read_bytes()
    text = caption if caption is not None else _caption_of(fig)
    width, height = _png_size(png)
    scale = float(fig.dpi) / PNG_DPI
    display({"image/png": base64.b64encode(png).decode("ascii"), "text/plain": repr(fig)},
            raw=True, metadata={"image/png": {"width": round(width * scale),
                                              "height": round(height * scale)}})
    plt.close(fig)
    display(Markdown(f'<p class="nite-caption">{text} <code>[{name}]</code></p>'))
    if _current:
        _current[0].figure_seconds += time.perf_counter() - t0


def _png_size(png: bytes) -> tuple[int, int]:
    """Width and height in pixels of a PNG (its IHDR chunk)."""
    if png[:8] != b"\x89PNG\r\n\x1a\n" or png[12:16] != b"IHDR":
        raise NiteError("not a PNG file (no IHDR chunk); delete it and rerun make report")
    return int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
