"""Saving what a notebook computes, so that no number is typed by hand (``reports/``).

:func:`start` (the set-up cell) sets the figure style and returns the notebook's
:class:`Results`, which saves ``results/<notebook>.json`` (values, parameters, figures, the
environment: the same bytes on a rerun) and ``<notebook>.provenance.json`` (runtime, date,
commit). :func:`show_figure` writes each figure as PNG, SVG and the data it plots as JSON
(:func:`figure_data`), which the figure-data checks of :mod:`nite.pipeline.reference`
compare (this module imports none of the checks).
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import math
import re
import subprocess
import time
from pathlib import Path

from ..errors import NiteError, importing, writing
from . import paths

with importing():       # a venv missing numpy: one line, "run make install"
    import numpy as np

__all__ = ["start", "Results", "save_figure", "show_figure", "git_state", "load_results",
           "record_lmi", "figure_data", "figure_title", "load_figure_data",
           "PROVENANCE_SUFFIX", "PNG_DPI", "MAX_POINTS"]

#: ``<notebook>.provenance.json`` beside ``<notebook>.json``
PROVENANCE_SUFFIX = ".provenance"
#: the resolution of every saved PNG (dots per inch)
PNG_DPI = 110
#: figure-data series longer than this are decimated (every k-th sample, the last kept)
MAX_POINTS = 400


def start(notebook: str, namespace: dict) -> Results:
    """The set-up of a section notebook, ``results = start(NOTEBOOK, globals())``: the figure
    style (:func:`nite.plotting.style`) and the :class:`Results` of its parameters."""
    from ..plotting import style

    style()
    return Results.for_notebook(notebook, namespace)


def git_state(root: Path = paths.ROOT) -> dict:
    """``{"commit": str, "dirty": bool}`` of the checkout; both None outside a git checkout."""
    def git(*args):
        return subprocess.run(["git", "-C", str(root), *args], check=True, text=True,
                              capture_output=True, timeout=10).stdout.strip()

    try:
        return {"commit": git("rev-parse", "HEAD"),
                "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def _plain(value):
    """``value`` as plain JSON: numpy to Python, NaN to null, infinities to "inf"/"-inf"."""
    if isinstance(value, (np.generic, np.ndarray)):
        value = value.tolist()           # a Python scalar for a numpy scalar or 0-d array
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _atomic_write(path: Path, record: dict):
    """``record`` as JSON into ``path`` by a temporary file: the old or the new, never a part."""
    with writing(path):
        paths.write_atomic(path, json.dumps(record, indent=2) + "\n")


class Results:
    """Named results of one notebook run: ``res.record("e_ss", -0.45, "Eq. 10")``, ``.save()``."""

    #: the Results now running: save_figure names its notebook and adds to its figures
    current: Results | None = None

    def __init__(self, notebook: str, params: dict, results_dir=None):
        self.notebook = notebook
        # the output folders are no parameter (a staging folder's would make reruns differ)
        self.params = {k: _plain(v) for k, v in params.items()
                       if k not in ("results_dir", "figures_dir")}
        self.dir = Path(results_dir) if results_dir else paths.RESULTS
        self.values: dict[str, dict] = {}
        self.figures: list[str] = []
        #: seconds spent saving and showing figures (:func:`show_figure`), for provenance
        self.figure_seconds = 0.0
        self._t0 = time.perf_counter()
        Results.current = self

    @classmethod
    def for_notebook(cls, notebook: str, namespace: dict) -> Results:
        """Results whose params are the ``parameters`` cell's names read from ``namespace``
        (the notebook's ``globals()``), saved to the ``results_dir`` it names."""
        from .parameters import parameter_names

        params = {k: namespace[k] for k in parameter_names(notebook) if k in namespace}
        return cls(notebook, params, results_dir=namespace.get("results_dir"))

    def record(self, name: str, value, description: str = "", unit: str = "", **extra):
        """Record one named result (``extra``: more plain fields of its entry) and return
        ``value``, so that a cell can record and use it in one line."""
        if not isinstance(name, str) or not name:
            raise NiteError("a result needs a non-empty name")
        self.values[name] = {"value": _plain(value), "description": description, "unit": unit,
                             **{k: _plain(v) for k, v in extra.items()}}
        return value

    def __getitem__(self, name):
        return self.values[name]["value"]

    def save(self) -> Path:
        """Write ``<notebook>.json`` (only what the run computed: the same bytes on a rerun)
        and ``<notebook>.provenance.json`` (runtime, date, commit), each atomically; return
        the first's path."""
        from .. import __version__, timing
        from ..environment import fingerprint

        path = self.dir / f"{self.notebook}.json"
        with writing(path):
            self.dir.mkdir(parents=True, exist_ok=True)
        _atomic_write(self.dir / f"{self.notebook}{PROVENANCE_SUFFIX}.json", {
            "notebook": self.notebook, "runtime_s": round(time.perf_counter() - self._t0, 3),
            "figures_s": round(self.figure_seconds, 3),
            # where the cells' time went: numba compiling, simulate's step loop, figures
            "within_cells": {**timing.totals(), "plotting": round(self.figure_seconds, 3)},
            "nite_version": __version__, **git_state(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S")})
        _atomic_write(path, {"notebook": self.notebook, "params": self.params,
                             "results": self.values, "figures": self.figures,
                             "environment": fingerprint()})
        return path


def record_lmi(results: Results, prefix: str, lmi):
    """Record an Assumption 1 test (:func:`nite.stability.assumption1`) by the numbers the
    references check, ``<prefix>lmi_margin`` and ``lmi_tol``, beside its verdict's label."""
    if (tol := getattr(lmi, "tol", None)) is None:
        import inspect

        from ..stability import assumption1

        tol = inspect.signature(assumption1).parameters["tol"].default
    results.record(f"{prefix}lmi_verdict", lmi.verdict, "strict / marginal / infeasible "
                   f"(from {prefix}lmi_margin against lmi_tol)")
    results.record(f"{prefix}lmi_margin", float(lmi.margin), "the LMI's optimal margin t "
                   "(Eq. 7 <= -t I), the number the verdict comes from")
    results.record("lmi_tol", float(tol), "the tolerance between the verdicts: strict t > tol, "
                   "marginal |t| <= tol")
    return lmi


def load_results(results_dir=None) -> dict[str, dict]:
    """Every results record of ``results_dir`` (default ``reports/results``) by notebook, with
    its ``provenance`` (``{}`` if missing); a file of another shape is a one-line error."""
    d = Path(results_dir) if results_dir else paths.RESULTS
    out = {}
    for p in sorted(d.glob("[!.]*.json")):          # not a temporary .<name>.tmp.json
        if p.stem.endswith(PROVENANCE_SUFFIX):
            continue
        fix = "delete it and rerun make report"
        try:
            rec = json.loads(paths.read_file(p).decode("utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise NiteError(f"{p}: not a results file ({type(exc).__name__}); {fix}") from None
        if not (isinstance(rec, dict) and rec.get("notebook") == p.stem
                and isinstance(rec.get("params"), dict) and isinstance(rec.get("results"), dict)
                and all(isinstance(v, dict) and "value" in v for v in rec["results"].values())):
            raise NiteError(f"{p}: not a results record of notebook {p.stem!r} (needs notebook, "
                            f"params and results with a value each); {fix}")
        prov = p.with_name(f"{p.stem}{PROVENANCE_SUFFIX}.json")
        rec["provenance"] = {}
        with contextlib.suppress(OSError, ValueError):     # a lost or corrupt one: no times
            rec["provenance"] = json.loads(paths.read_file(prov)) if prov.exists() else {}
        out[p.stem] = rec
    return out


def save_figure(fig, name: str, figures_dir=None) -> list[Path]:
    """Save ``fig`` as ``<name>.png``, ``.svg`` (tight; the same bytes on a rerun: no date or
    version, the name as the SVG's salt) and ``.json`` (:func:`figure_data`), moved into
    place once all three are written (a failed write leaves the old three)."""
    with importing():
        import matplotlib

    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", name):
        raise NiteError(f"figure name {str(name)[:80]!r} must be letters, digits, _ or - "
                        "(e.g. fig03)")
    d = Path(figures_dir) if figures_dir else paths.FIGURES
    current = Results.current
    data = figure_data(fig, name, notebook=current.notebook if current else None,
                       quick=bool(current.params.get("quick")) if current else None)
    out = png, svg, js = [d / f"{name}.png", d / f"{name}.svg", d / f"{name}.json"]
    tmps = {p: d / f".{name}.tmp{p.suffix}" for p in out}
    try:
        with writing(png):
            d.mkdir(parents=True, exist_ok=True)
            fig.savefig(tmps[png], format="png", dpi=PNG_DPI, bbox_inches="tight",
                        metadata={"Software": None})
        with writing(svg), matplotlib.rc_context({"svg.hashsalt": f"nite-{name}"}):
            fig.savefig(tmps[svg], format="svg", bbox_inches="tight",
                        metadata={"Date": None, "Creator": None})
        with writing(js):
            tmps[js].write_text(json.dumps(data, separators=(",", ":")) + "\n",
                                encoding="utf-8")
        for p in out:                    # all three written: now move them into place
            tmps[p].replace(p)
    finally:
        for tmp in tmps.values():
            tmp.unlink(missing_ok=True)
    if current is not None and name not in current.figures:
        current.figures.append(name)
    return out


def show_figure(fig, name: str, figures_dir=None, caption: str | None = None):
    """Save ``fig`` (:func:`save_figure`), show the PNG just written (the report's image is
    the file itself) at the inline backend's size (``fig.dpi`` pixels an inch), close
    ``fig``, and print the caption (default :func:`figure_title`) as searchable text."""
    with importing():
        import matplotlib.pyplot as plt
        from IPython.display import Markdown, display
        from PIL import Image

    t0 = time.perf_counter()
    png = save_figure(fig, name, figures_dir)[0].read_bytes()
    text = caption if caption is not None else figure_title(fig)
    scale = float(fig.dpi) / PNG_DPI
    width, height = (round(n * scale) for n in Image.open(io.BytesIO(png)).size)
    display({"image/png": base64.b64encode(png).decode("ascii"), "text/plain": repr(fig)},
            raw=True, metadata={"image/png": {"width": width, "height": height}})
    plt.close(fig)
    display(Markdown(f'<p class="nite-caption">{text} <code>[{name}]</code></p>'))
    if Results.current is not None:
        Results.current.figure_seconds += time.perf_counter() - t0


# ---- figure data ------------------------------------------------------------------------

def _num(v):
    """10 significant digits (far below every tolerance); None if not finite."""
    v = float(v)
    return float(f"{v:.10g}") if math.isfinite(v) else None


def _series(sid, label, ax, title, kind, x, y, stderr=None) -> dict | None:
    """One plotted series as figure data (None if it is not numbers of matching length)."""
    try:
        x, y = (np.ma.filled(np.ma.asarray(a, dtype=float), np.nan).ravel() for a in (x, y))
    except (TypeError, ValueError):
        return None
    if len(x) != len(y) or len(y) == 0:
        return None
    idx, how = np.arange(len(y)), None
    if len(y) > MAX_POINTS:                  # every k-th sample and the last
        k = math.ceil(len(y) / MAX_POINTS)
        idx = np.unique(np.append(np.arange(0, len(y), k), len(y) - 1))
        how = {"from": len(y), "every": k, "how": "every k-th sample and the last"}
    se = None if stderr is None else np.broadcast_to(np.asarray(stderr, float), y.shape)
    return {"id": sid, "label": label, "axes": title, "kind": kind,
            "x": [_num(v) for v in x[idx]], "y": [_num(v) for v in y[idx]],
            **({} if se is None else {"stderr": [_num(v) for v in se[idx]]}),
            **({"downsampled": how} if how else {}),
            "xlabel": ax.get_xlabel(), "ylabel": ax.get_ylabel()}


def _axes_title(ax) -> str:
    return next((t for loc in ("center", "left", "right") if (t := ax.get_title(loc=loc))), "")


def figure_title(fig) -> str:
    """A figure's suptitle, else its first axes title ("" if none)."""
    if (sup := getattr(fig, "_suptitle", None)) is not None and sup.get_text():
        return sup.get_text()
    return next((t for ax in fig.axes if (t := _axes_title(ax))), "")


def figure_data(fig, name: str = "", notebook: str | None = None, quick=None) -> dict:
    """The data a figure plots, for the figure-data checks: per axes, error bars
    (``monte_carlo``, standard error = half-width / 1.96), then lines (``curve`` unless
    tagged by :func:`nite.plotting.tag`; an error bar's not repeated), then scatter points;
    filled bands are no series; series longer than :data:`MAX_POINTS` are decimated."""
    from matplotlib.collections import PathCollection
    from matplotlib.container import ErrorbarContainer

    from ..stats import Z95

    series = []
    for ai, ax in enumerate(fig.axes):
        plotted, consumed = [], set()        # (kind, artist, x, y, stderr) in order
        for cont in (c for c in ax.containers if isinstance(c, ErrorbarContainer)):
            data_line, caplines, barcols = cont.lines
            consumed |= {id(a) for a in (data_line, *caplines) if a is not None}
            if data_line is None:
                continue
            y = data_line.get_ydata()
            half = np.zeros(len(np.atleast_1d(y)))
            if cont.has_yerr and barcols and len(segs := barcols[-1].get_segments()) == len(half):
                half = np.array([abs(s[-1][1] - s[0][1]) / 2 for s in segs])
            plotted.append(("monte_carlo", cont, data_line.get_xdata(), y, half / Z95))
        lines = [(a, a.get_xdata(), a.get_ydata()) for a in ax.get_lines()]
        points = [(c, *np.asarray(c.get_offsets(), float).reshape(-1, 2).T)
                  for c in ax.collections if isinstance(c, PathCollection)]
        for art, x, y in lines + points:
            if id(art) not in consumed:
                tag = getattr(art, "_nite_series", None) or {"kind": "curve", "stderr": None}
                plotted.append((tag["kind"], art, x, y, tag["stderr"]))
        title, found = _axes_title(ax), []
        for kind, artist, x, y, stderr in plotted:
            lab = artist.get_label()
            lab = None if not lab or lab.startswith("_") else lab
            s = _series(f"{ai}/{len(found)}: {lab or kind}", lab, ax, title, kind, x, y, stderr)
            found += [s] if s is not None else []
        series += found
    return {"figure": figure_title(fig), "name": name, "notebook": notebook, "quick": quick,
            "series": series}


def load_figure_data(figures_dir=None) -> dict[str, dict]:
    """Every figure data file (``<name>.json``, :func:`save_figure`) of ``figures_dir``
    (default ``reports/figures``) by figure name; a file that is not figure data is left out."""
    d = Path(figures_dir) if figures_dir else paths.FIGURES
    out = {}
    for p in sorted(d.glob("[!.]*.json")):          # not a temporary .<name>.tmp.json
        with contextlib.suppress(OSError, json.JSONDecodeError):
            if isinstance(data := json.loads(paths.read_file(p)), dict) and "series" in data:
                out[p.stem] = data
    return out
