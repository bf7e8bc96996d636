"""The data behind every figure, and its drift check (``make check``, ``make accept``).

A number can stay put while the curve around it moves, and pixels are brittle across
FreeType versions; so :func:`figure_data` reads the data a matplotlib figure plots, and
``data/reference/figures/<name>.json`` locks each series with a tolerance that says what it
covers:

* ``curve`` — a deterministic computation (Theorem 1, h, Re H(jw), a noise-free or averaged
  simulation): bit-identical on a rerun, so a tight tolerance (rel 1e-6 of the series' scale);
* ``realization`` — one seeded noisy realization (tagged by :mod:`nite.plotting`): tight as
  well; only the same random stream reproduces it, and ``make accept`` re-locks it;
* ``ensemble`` — the mean of seeded runs, with its standard error (tagged by
  :func:`nite.plotting.add_ensemble`);
* ``monte_carlo`` — Monte Carlo points with 95 % error bars (:func:`nite.plotting.add_monte_carlo`
  or any error bar: a nite error bar is a 95 % interval).

The last two are compared within a band of :data:`K_STDERR` combined standard errors (ours
and the reference's), which a change of random stream stays inside (a per-point false
alarm below 1e-6) and a shift of the mean by a few standard errors leaves.

A tolerance that cannot fail in practice is refused when the references are loaded
(:func:`series_tolerance_problem`), as a ``ReferenceError`` naming the file, the series and
the fix: with the series' scale S = max|y| of the reference, ``rel <= 0.25``,
``abs + rel*S <= 0.25*S + 1e-9`` (:data:`TOL_FRACTION`, :data:`ABS_FLOOR`: the floor lets an
all-zero curve keep its 1e-12), ``k_stderr <= 10`` (:data:`K_STDERR_MAX`) and the band of the
reference's own standard errors ``k_stderr * max(stderr) <= 0.25*S + 1e-9``. Chosen from every
file in ``data/reference/figures/`` (140 series): the loosest tolerance is 1.001e-6 of S
(abs 1e-12, rel 1e-6), k_stderr is 5 and the largest stderr 0.0044 of S (fig10's Monte
Carlo), so a band of 0.022 S; a quarter of the curve's size still tells a curve from a
flat line, and a band of more than 10 standard errors no longer catches a shifted mean.

Series longer than :data:`MAX_POINTS` are decimated (every k-th sample, the last kept) when
the figure data is written, so the figure data and the references stay small.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import NiteError
from ..stats import Z95
from . import paths

__all__ = ["MAX_POINTS", "K_STDERR", "SERIES_KINDS", "FigureCheck", "figure_data",
           "tag_series", "series_tolerance_problem", "FIGURE_HOSTILE", "load_figure_data",
           "load_figure_reference", "lock_figure", "compare_figure", "run_figure_checks",
           "format_figure_table", "draw_overlay", "accept_figures", "selftest_figures"]

MAX_POINTS = 400
K_STDERR = 5.0
#: the largest k_stderr a reference may give
K_STDERR_MAX = 10.0
#: a series tolerance (and its stderr band) is at most this fraction of max|y| ...
TOL_FRACTION = 0.25
#: ... plus this (so an all-zero series can keep a tight absolute tolerance)
ABS_FLOOR = 1e-9
#: a stored standard error may be at most this multiple of the current run's at the same
#: point (the same run count: a default run's); a larger one only widens the band
STDERR_PLAUSIBLE = 2.0
SERIES_KINDS = ("curve", "realization", "ensemble", "monte_carlo")
TIGHT_REL = 1e-6
TIGHT_ABS = 1e-12
GRID_REL = 1e-9
_SIG = 10          # significant digits written (far below every tolerance)

TOLERANCES = {
    "curve": {"abs": TIGHT_ABS, "rel": TIGHT_REL,
              "why": "a deterministic computation, bit-identical on a rerun: rel 1e-6 of the "
                     "series' largest |y| leaves room only for floating-point reassociation "
                     "across library versions"},
    "realization": {"abs": TIGHT_ABS, "rel": TIGHT_REL,
                    "why": "one seeded realization, bit-identical on a rerun of the same random "
                           "stream (rel 1e-6 of its largest |y|); a new stream moves it, so "
                           "re-lock it with make accept"},
    "ensemble": {"k_stderr": K_STDERR, "abs": TIGHT_ABS, "rel": TIGHT_REL,
                 "why": "mean of seeded runs: within 5 combined standard errors (ours and "
                        "the reference's), which a new random stream stays inside and a "
                        "shift of the mean by several standard errors leaves"},
    "monte_carlo": {"k_stderr": K_STDERR, "abs": TIGHT_ABS, "rel": TIGHT_REL,
                    "why": "Monte Carlo points: within 5 combined standard errors (each the "
                           "95% half-width / 1.96), which a new random stream stays inside"},
}


# ---- extraction -------------------------------------------------------------------------

def tag_series(artist, kind: str, stderr=None):
    """Mark a matplotlib artist as a series of ``kind`` (one of :data:`SERIES_KINDS`), with
    the standard error of each point for ``ensemble``; :func:`figure_data` reads the tag.

    Raises
    ------
    NiteError
        ``kind`` is not one of :data:`SERIES_KINDS`.
    """
    if kind not in SERIES_KINDS:
        raise NiteError(f"series kind {kind!r} is not one of {', '.join(SERIES_KINDS)}")
    artist._nite_series = {"kind": kind,
                           "stderr": None if stderr is None else np.asarray(stderr, float)}
    return artist


def _num(v):
    v = float(v)
    if not math.isfinite(v):
        return None
    return float(f"{v:.{_SIG}g}")


def _floats(a) -> np.ndarray | None:
    try:
        a = np.ma.filled(np.ma.asarray(a, dtype=float), np.nan).ravel()
    except (TypeError, ValueError):
        return None
    return a


def _decimate(n: int):
    if n <= MAX_POINTS:
        return np.arange(n), None
    k = math.ceil(n / MAX_POINTS)
    idx = np.arange(0, n, k)
    if idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    return idx, {"from": n, "every": k, "how": "every k-th sample and the last"}


def _series(sid, label, axes_title, kind, x, y, stderr=None) -> dict | None:
    x, y = _floats(x), _floats(y)
    if x is None or y is None or len(x) != len(y) or len(y) == 0:
        return None
    idx, how = _decimate(len(y))
    out = {"id": sid, "label": label, "axes": axes_title, "kind": kind,
           "x": [_num(v) for v in x[idx]], "y": [_num(v) for v in y[idx]]}
    if stderr is not None:
        se = np.broadcast_to(np.asarray(stderr, float), y.shape)
        out["stderr"] = [_num(v) for v in se[idx]]
    if how:
        out["downsampled"] = how
    return out


def _label(artist):
    lab = artist.get_label()
    return None if not lab or lab.startswith("_") else lab


def _axes_title(ax) -> str:
    for loc in ("center", "left", "right"):
        t = ax.get_title(loc=loc)
        if t:
            return t
    return ""


def figure_title(fig) -> str:
    sup = getattr(fig, "_suptitle", None)
    if sup is not None and sup.get_text():
        return sup.get_text()
    for ax in fig.axes:
        if _axes_title(ax):
            return _axes_title(ax)
    return ""


def figure_data(fig, name: str = "", notebook: str | None = None, quick=None) -> dict:
    """The data a figure plots: ``{"figure": title, "name", "notebook", "quick",
    "series": [{"id", "label", "axes", "xlabel", "ylabel", "kind", "x", "y", ["stderr"]}]}``.

    Per axes (in order): error bars (``monte_carlo``, standard error = half-width / 1.96),
    then lines (``curve`` unless tagged by :func:`tag_series`), then scatter points. Lines
    that belong to an error bar are not repeated; filled bands are not series (the band of
    an ``ensemble`` is its ``stderr``). A series id is ``<axes>/<n>: <label>``.
    """
    from matplotlib.collections import PathCollection
    from matplotlib.container import ErrorbarContainer

    series = []
    for ai, ax in enumerate(fig.axes):
        title = _axes_title(ax)
        n = 0
        consumed = set()

        def add(kind, artist, x, y, stderr=None, label=None, ai=ai, title=title, ax=ax):
            nonlocal n
            lab = label if label is not None else _label(artist)
            s = _series(f"{ai}/{n}: {lab or kind}", lab, title, kind, x, y, stderr)
            if s is not None:
                s["xlabel"], s["ylabel"] = ax.get_xlabel(), ax.get_ylabel()
                series.append(s)
                n += 1

        for cont in ax.containers:
            if not isinstance(cont, ErrorbarContainer):
                continue
            data_line, caplines, barcols = cont.lines
            for art in (data_line, *caplines):
                if art is not None:
                    consumed.add(id(art))
            if data_line is None:
                continue
            x, y = data_line.get_xdata(), data_line.get_ydata()
            half = np.zeros(len(np.atleast_1d(y)))
            if cont.has_yerr and barcols:
                segs = barcols[-1].get_segments()
                if len(segs) == len(half):
                    half = np.array([abs(s[-1][1] - s[0][1]) / 2 for s in segs])
            add("monte_carlo", cont, x, y, half / Z95, label=cont.get_label()
                if cont.get_label() and not cont.get_label().startswith("_") else None)
        for line in ax.get_lines():
            if id(line) in consumed:
                continue
            tag = getattr(line, "_nite_series", None) or {"kind": "curve", "stderr": None}
            add(tag["kind"], line, line.get_xdata(), line.get_ydata(), tag["stderr"])
        for coll in ax.collections:
            if isinstance(coll, PathCollection) and id(coll) not in consumed:
                off = np.asarray(coll.get_offsets(), float).reshape(-1, 2)
                tag = getattr(coll, "_nite_series", None) or {"kind": "curve", "stderr": None}
                add(tag["kind"], coll, off[:, 0], off[:, 1], tag["stderr"])
    return {"figure": figure_title(fig), "name": name, "notebook": notebook, "quick": quick,
            "series": series}


def load_figure_data(figures_dir=None) -> dict[str, dict]:
    """Every ``<name>.json`` figure data file in ``figures_dir`` (default reports/figures)."""
    d = Path(figures_dir) if figures_dir else paths.FIGURES
    out = {}
    for p in sorted(d.glob("*.json")):
        try:
            data = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if isinstance(data, dict) and "series" in data:
            out[p.stem] = data
    return out


# ---- references -------------------------------------------------------------------------

def series_tolerance_problem(s: dict) -> str | None:
    """What is wrong with a reference series' tolerance (None if nothing): the bounds of the
    module docstring, against the series' scale max|y|."""
    spec = s["tolerance"]
    ry = _arr(s["y"])
    scale = float(np.nanmax(np.abs(ry))) if np.isfinite(ry).any() else 0.0
    cap = TOL_FRACTION * scale + ABS_FLOOR
    a, r = spec.get("abs", 0.0), spec.get("rel", 0.0)
    if r > TOL_FRACTION:
        return (f"tolerance rel {r:g} would accept almost any curve; fix: give rel <= "
                f"{TOL_FRACTION:g}")
    if a + r * scale > cap:
        return (f"tolerance abs + rel*max|y| = {a + r * scale:.3g} exceeds {cap:.3g} "
                f"({TOL_FRACTION:g} x max|y| = {scale:.3g}, + {ABS_FLOOR:g}) and would accept "
                f"almost any curve; fix: give a tolerance <= {cap:.3g}")
    if "k_stderr" in spec:
        k = spec["k_stderr"]
        if k > K_STDERR_MAX:
            return (f"k_stderr {k:g} is a band no shifted mean leaves; fix: give k_stderr <= "
                    f"{K_STDERR_MAX:g}")
        se = np.nan_to_num(_arr(s.get("stderr", [])))
        band = k * float(se.max()) if len(se) else 0.0
        if band > cap:
            return (f"the stderr band k_stderr x max(stderr) = {band:.3g} exceeds {cap:.3g} "
                    f"({TOL_FRACTION:g} x max|y| = {scale:.3g}, + {ABS_FLOOR:g}) and would "
                    f"accept almost any curve; fix: re-lock the series with make accept")
    return None


def _check_series_bounds(data: dict, path):
    from .reference import ReferenceError

    for i, s in enumerate(data["series"]):
        problem = series_tolerance_problem(s) or switching_problem(s)
        if problem:
            raise ReferenceError(f"{path}: series[{i}] ({str(s['id'])[:60]!r}): {problem}")


def load_figure_reference(figure_reference_dir=None, notebooks_dir=None) -> dict[str, dict]:
    """Every figure reference, validated against the schema (``$defs/figure_file``).

    Raises
    ------
    ReferenceError
        The folder is missing or empty, a file names no notebook, or a file fails the schema.
    """
    from .reference import ReferenceError, _notebook_names, read_reference_json, validate_reference

    d = Path(figure_reference_dir) if figure_reference_dir else paths.FIGURE_REFERENCE
    if not d.is_dir():
        raise ReferenceError(f"figure reference folder {d} does not exist; fix: lock the "
                             "figures with make accept (from a clean tree) and commit them")
    notebooks = _notebook_names(notebooks_dir)
    out = {}
    for p in sorted(d.glob("*.json")):
        data = read_reference_json(p)
        validate_reference(data, p, "figure_file")
        _check_series_bounds(data, p)
        if notebooks and data["notebook"] not in notebooks:
            raise ReferenceError(f"{p}: notebook is {data['notebook']!r}, which does not exist; "
                                 "fix: remove the file or name the notebook that draws it")
        out[p.stem] = data
    if not out:
        raise ReferenceError(f"figure reference folder {d} has no figure references; fix: "
                             "lock them with make accept")
    return out


def lock_figure(data: dict, source: str = "regression: nite's own figure data, locked by "
                                         "make accept") -> dict:
    """A figure reference from figure data: every series with the tolerance of its kind."""
    series = []
    for s in data["series"]:
        tol = dict(TOLERANCES[s["kind"]])
        if "k_stderr" in tol and "stderr" not in s:
            tol.pop("k_stderr")
        ref = {k: s[k] for k in ("id", "label", "axes", "kind", "x", "y", "stderr",
                                 "downsampled") if k in s}
        ref["tolerance"] = tol
        series.append(ref)
    return {"figure": data["figure"], "name": data["name"], "notebook": data["notebook"],
            "source": source, "series": series}


@dataclass
class FigureCheck:
    """One series of one figure against its reference; the fields of
    :class:`nite.pipeline.reference.Check` (``ours``, ``reference``, ``difference`` at the
    worst point) plus the figure, the series and the worst point."""

    notebook: str
    name: str            # "<figure>/<series id>"
    kind: str            # "figure:<series kind>"
    ours: object
    reference: str
    tolerance: str
    difference: float | None
    verdict: str
    source: str
    note: str = ""
    figure: str = ""
    series: str = ""
    worst_index: int | None = None
    worst_x: float | None = None
    points: int = 0
    #: the figure reference's lock stamp (date, commit, environment), if it has one
    locked: dict | None = None


def _arr(v):
    return np.array([np.nan if e is None else e for e in v], dtype=float)


def _tolerance(ref: dict, ours: dict) -> np.ndarray:
    """The tolerance at each point: abs + rel * max|y_ref|, plus for a band series k times
    the combined standard error sqrt(se_ours^2 + se_ref^2)."""
    spec = ref["tolerance"]
    ry = _arr(ref["y"])
    scale = np.nanmax(np.abs(ry)) if np.isfinite(ry).any() else 0.0
    tol = np.full(len(ry), spec.get("abs", 0.0) + spec.get("rel", 0.0) * scale)
    if "k_stderr" in spec:
        rse = np.nan_to_num(_arr(ref["stderr"]))
        ose = np.nan_to_num(_arr(ours["stderr"])) if len(ours.get("stderr", [])) == len(ry) \
            else rse
        tol = tol + spec["k_stderr"] * np.sqrt(rse ** 2 + ose ** 2)
    return tol


def _compare_series(ref: dict, ours: dict | None):
    """(ok, note, worst index, worst x, ours y, ref y, tolerance there, difference)."""
    if ours is None:
        return False, "series missing from the figure data", None, None, None, None, None, None
    ry, oy, rx, ox = _arr(ref["y"]), _arr(ours["y"]), _arr(ref["x"]), _arr(ours["x"])
    if len(ry) != len(oy) or len(rx) != len(ox):
        return (False, f"{len(oy)} points, the reference has {len(ry)}", None, None, None,
                None, None, None)
    xscale = np.nanmax(np.abs(rx)) if np.isfinite(rx).any() else 0.0
    xbad = ~((np.isnan(rx) & np.isnan(ox)) | (np.abs(ox - rx) <= GRID_REL * xscale + 1e-300))
    if xbad.any():
        i = int(np.argmax(xbad))
        return (False, f"x grid moved: x[{i}] = {ox[i]:.6g}, reference {rx[i]:.6g}", i,
                float(ox[i]), None, None, None, None)
    tol = _tolerance(ref, ours)
    both_nan = np.isnan(ry) & np.isnan(oy)
    diff = oy - ry
    excess = np.where(both_nan, -np.inf, np.where(np.isnan(diff), np.inf, np.abs(diff) - tol))
    i = int(np.argmax(excess / np.where(tol > 0, tol, 1.0)))
    ok = bool(excess[i] <= 0)
    return (ok, "", i, float(ox[i]), float(oy[i]), float(ry[i]), float(tol[i]),
            None if np.isnan(diff[i]) else float(diff[i]))


# ---- switching traces ---------------------------------------------------------------------

def same_environment(locked: dict | None, now: dict | None) -> tuple[bool, str]:
    """(True, why) when the results' environment fingerprint matches the one the figure was
    locked in on everything that can move a number
    (:func:`nite.environment.describe_difference` returns ""), else (False, why). Without
    both fingerprints, or without :mod:`nite.environment`, nothing shows that the
    environments match: (False, why)."""
    if not locked:
        return False, "the lock records no environment"
    if not now:
        return False, "the results record no environment"
    try:
        from ..environment import describe_difference
    except ImportError:
        return False, "nite.environment is not available to compare the environments"
    diff = describe_difference(locked, now)
    if diff:
        return False, f"environment differs from the lock: {diff}"
    return True, "environment matches the lock"


def _window_stats(x, y, window):
    x, y = _arr(x), _arr(y)
    w = (x >= window[0]) & (x <= window[1]) & np.isfinite(y)
    if not w.any():
        return None
    return float(np.mean(y[w])), float(np.min(y[w])), float(np.max(y[w])), int(w.sum())


def _compare_switching(ref: dict, ours: dict | None, base: dict, why: str) -> FigureCheck:
    """A ``switching`` series compared by what the figure claims: over the steady window,
    the mean of y within ``mean_abs`` of the reference's, and the envelope (min and max of
    y) each within ``band_abs`` of the reference's."""
    sw = ref["switching"]
    text = f"mean ±{sw['mean_abs']:g}, envelope ±{sw['band_abs']:g} over {sw['window']}"
    kind = dict(base, kind="figure:switching")
    if ours is None:
        return FigureCheck(**kind, ours=None, reference="", tolerance=text, difference=None,
                           verdict="missing", note="series missing from the figure data")
    r = _window_stats(ref["x"], ref["y"], sw["window"])
    o = _window_stats(ours["x"], ours["y"], sw["window"])
    if o is None:
        return FigureCheck(**kind, ours=None, reference="", tolerance=text, difference=None,
                           verdict="fail", note=f"no point in the window {sw['window']}")
    parts = [("mean", o[0] - r[0], sw["mean_abs"]), ("min", o[1] - r[1], sw["band_abs"]),
             ("max", o[2] - r[2], sw["band_abs"])]
    worst = max(parts, key=lambda t: abs(t[1]) / t[2])
    ok = all(abs(d) <= tol for _, d, tol in parts)
    shown = {"mean": (o[0], r[0]), "min": (o[1], r[1]), "max": (o[2], r[2])}[worst[0]]
    return FigureCheck(
        **kind, ours=shown[0], reference=f"{worst[0]} {shown[1]:.6g}",
        tolerance=f"{text} (envelope: {why})", difference=worst[1],
        verdict="pass" if ok else "fail",
        note=(f"steady-state mean {o[0]:.6g} (ref {r[0]:.6g}), envelope [{o[1]:.6g}, "
              f"{o[2]:.6g}] (ref [{r[1]:.6g}, {r[2]:.6g}]) over {o[3]} points"))


def switching_problem(s: dict) -> str | None:
    """What is wrong with a series' ``switching`` entry (None if nothing): a window inside
    the series' x range holding at least 2 points, and margins within the cap of
    :func:`series_tolerance_problem` (a quarter of the series' scale max|y|)."""
    sw = s.get("switching")
    if sw is None:
        return None
    lo, hi = sw["window"]
    if not lo < hi:
        return f"switching window {sw['window']} is empty; fix: give [start, end], start < end"
    stats = _window_stats(s["x"], s["y"], sw["window"])
    if stats is None or stats[3] < 2:
        return (f"switching window {sw['window']} holds fewer than 2 points of the series; "
                "fix: give a window inside its x range")
    ry = _arr(s["y"])
    scale = float(np.nanmax(np.abs(ry))) if np.isfinite(ry).any() else 0.0
    cap = TOL_FRACTION * scale + ABS_FLOOR
    for key in ("mean_abs", "band_abs"):
        if sw[key] > cap:
            return (f"switching {key} {sw[key]:.3g} exceeds {cap:.3g} ({TOL_FRACTION:g} x "
                    f"max|y| = {scale:.3g}, + {ABS_FLOOR:g}) and would accept almost any "
                    f"trace; fix: give {key} <= {cap:.3g}")
    return None


def stderr_problem(ref: dict, ours: dict | None, name: str = "") -> str | None:
    """What is wrong with the standard errors a band series' reference stores (None if
    nothing, or if there is nothing to compare them with): at no point more than
    :data:`STDERR_PLAUSIBLE` times the standard error this run computed from its own
    recorded runs for the same point (figure data carry it). Compared only for a run the
    reference applies to (the notebook's default parameters, its run count among them), so
    the run count is the lock's. An error bar inflated in the reference would widen the
    band ``k_stderr * sqrt(se_ours^2 + se_ref^2)`` without any change of the run. Below the
    series' own abs + rel*max|y| (where an ensemble is deterministic to rounding, its
    standard errors are rounding noise: 5e-10 against 7e-18) a stored error bar widens
    nothing the tolerance does not already allow, and is not compared."""
    if "k_stderr" not in ref["tolerance"] or ours is None or "stderr" not in ref:
        return None
    rse, ose = _arr(ref["stderr"]), _arr(ours.get("stderr", []))
    if len(ose) != len(rse):
        return None                  # the point-by-point comparison fails on the length
    ry = _arr(ref["y"])
    scale = float(np.nanmax(np.abs(ry))) if np.isfinite(ry).any() else 0.0
    spec = ref["tolerance"]
    floor = spec.get("abs", 0.0) + spec.get("rel", 0.0) * scale     # the series' own tolerance
    both = np.isfinite(rse) & np.isfinite(ose)
    over = both & (rse > STDERR_PLAUSIBLE * ose + floor)
    if not over.any():
        return None
    i = int(np.argmax(np.where(over, rse - STDERR_PLAUSIBLE * ose, -np.inf)))
    x = _arr(ref["x"])[i]
    times = f"{rse[i] / ose[i]:.3g} x this run's {ose[i]:.3g}" if ose[i] > 0 else \
        "while this run's is 0"
    where = f"data/reference/figures/{name}.json" if name else "the file"
    return (f"stored stderr {rse[i]:.3g} at x = {x:.6g} (point {i}) is {times} for the same "
            f"point and run count; a stored error bar may be at most {STDERR_PLAUSIBLE:g} x "
            "the run's own (from its recorded runs), a larger one only widens the band; fix: "
            f"restore it (git checkout -- {where}) or re-lock it with make accept")


def compare_figure(name: str, ref: dict, ours: dict | None, applicable: bool = True,
                   environment: dict | None = None, pointwise: bool = False,
                   check_stderr: bool = True) -> list[FigureCheck]:
    """One :class:`FigureCheck` per reference series (and one for each series the figure
    draws that the reference does not lock). A ``switching`` series is compared point by
    point only when ``environment`` (the results' fingerprint) matches the lock's
    (:func:`same_environment`) or ``pointwise`` is set (``make accept``: a re-lock locks
    every point); otherwise by its steady-state mean and envelope.

    Raises
    ------
    ReferenceError
        A band series' stored standard errors are implausible against this run's
        (:func:`stderr_problem`; ``check_stderr=False``, for ``make accept``, skips it).
    """
    from .reference import ReferenceError

    rows = []
    why_envelope = "forced" if pointwise else ""
    if not pointwise and any("switching" in s for s in ref["series"]):
        pointwise, why_envelope = same_environment((ref.get("locked") or {}).get(
            "environment"), environment)
    by_id = {s["id"]: s for s in (ours or {}).get("series", [])}
    for s in ref["series"]:
        base = dict(notebook=ref["notebook"], name=f"{name}/{s['id']}",
                    kind=f"figure:{s['kind']}", source=ref["source"], figure=name,
                    series=s["id"], points=len(s["y"]))
        tol_text = (f"{s['tolerance']['k_stderr']:g} stderr" if "k_stderr" in s["tolerance"]
                    else f"rel {s['tolerance'].get('rel', 0):.0e}")
        if ours is None or not applicable:
            rows.append(FigureCheck(**base, ours=None, reference="", tolerance=tol_text,
                                    difference=None, verdict="n/a" if ours is not None or
                                    not applicable else "missing",
                                    note="" if applicable else "run in quick mode or with "
                                    "non-default parameters"))
            continue
        problem = stderr_problem(s, by_id.get(s["id"]), name) if check_stderr else None
        if problem:
            raise ReferenceError(f"series[{ref['series'].index(s)}] ({str(s['id'])[:60]!r}): "
                                 f"{problem}")
        if "switching" in s and not pointwise:
            rows.append(_compare_switching(s, by_id.get(s["id"]), base, why_envelope))
            continue
        ok, note, i, wx, oy, ry, tol, diff = _compare_series(s, by_id.get(s["id"]))
        if "switching" in s:
            tol_text = f"{tol_text}; pointwise: {why_envelope}"
        rows.append(FigureCheck(
            **base, ours=oy, reference="" if ry is None else f"{ry:.6g}",
            tolerance=tol_text if tol is None else f"±{tol:.3g} ({tol_text})",
            difference=diff, verdict="pass" if ok else ("missing" if by_id.get(s["id"]) is None
                                                        else "fail"),
            note=note or (f"worst point x = {wx:.6g}" if wx is not None else ""),
            worst_index=i, worst_x=wx))
    if ours is not None and applicable:
        locked = {s["id"] for s in ref["series"]}
        for sid in by_id:
            if sid not in locked:
                rows.append(FigureCheck(
                    notebook=ref["notebook"], name=f"{name}/{sid}", kind="figure:new",
                    ours=None, reference="", tolerance="", difference=None, verdict="fail",
                    source=ref["source"], note="a series the reference does not lock: "
                    "re-lock with make accept", figure=name, series=sid))
    return rows


def run_figure_checks(figures_dir=None, figure_reference_dir=None, results_dir=None,
                      notebooks_dir=None) -> list[FigureCheck]:
    """Every locked figure's series against the figure data of the last run.

    A figure whose notebook ran in quick mode or with non-default parameters is n/a; a
    locked figure with no figure data is missing; figure data of a full default run with no
    reference fails (lock it with ``make accept``).

    Raises
    ------
    ReferenceError
        The figure references fail validation, or a stored error bar is implausible against
        this run's (:func:`stderr_problem`).
    """
    from .parameters import non_default_params
    from .results import load_results

    refs = load_figure_reference(figure_reference_dir, notebooks_dir)
    figs = load_figure_data(figures_dir)
    results = load_results(results_dir)
    rows = []

    def applicable(nb):
        rec = results.get(nb)
        if rec is None:
            return True          # no results: the figure data decides (missing or compared)
        return not rec["params"].get("quick") and not non_default_params(
            nb, rec["params"], notebooks_dir)

    from .reference import ReferenceError

    rdir = Path(figure_reference_dir) if figure_reference_dir else paths.FIGURE_REFERENCE
    for name, ref in refs.items():
        env = (results.get(ref["notebook"]) or {}).get("environment")
        try:
            compared = compare_figure(name, ref, figs.get(name), applicable(ref["notebook"]),
                                      env)
        except ReferenceError as exc:
            raise ReferenceError(f"{rdir / (name + '.json')}: {exc}") from None
        for r in compared:
            r.locked = ref.get("locked")
            rows.append(r)
    for name, data in figs.items():
        if name not in refs and data.get("notebook") and not data.get("quick") and \
                applicable(data["notebook"]):
            rows.append(FigureCheck(
                notebook=data["notebook"], name=name, kind="figure:new", ours=None,
                reference="", tolerance="", difference=None, verdict="fail",
                source="", note="figure data without a reference: lock it with make accept",
                figure=name))
    return rows


def format_figure_table(rows: list[FigureCheck]) -> str:
    """A plain-text table of curve checks: figure, series, points, worst x, ours, reference,
    tolerance, verdict."""
    head = ("figure", "series", "points", "worst x", "ours", "reference", "tolerance",
            "verdict")
    lines = []
    for r in rows:
        lines.append((r.figure, r.series[:48], str(r.points),
                      "" if r.worst_x is None else f"{r.worst_x:.6g}",
                      "" if r.ours is None else f"{r.ours:.6g}", r.reference,
                      r.tolerance, r.verdict.upper() if r.verdict in ("fail", "missing")
                      else r.verdict) + ((f"  {r.note}",) if r.verdict != "pass" and r.note
                                         else ("",)))
    widths = [max(len(str(x)) for x in col) for col in zip(head, *[ln[:8] for ln in lines],
                                                              strict=True)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), fmt.format(*("-" * w for w in widths))] +
                     [fmt.format(*ln[:8]) + ln[8] for ln in lines])


def draw_overlay(figure: str, figures_dir=None, figure_reference_dir=None, out_dir=None,
                 series=None, notebooks_dir=None) -> Path:
    """Draw the figure's data over its reference, one panel per axes that has a drifted
    series (or every axes when none drifted): the reference dashed with its tolerance band,
    ours solid, the worst point circled. Written to ``<figures_dir>/drift/<figure>.png``
    (the report embeds it); returns the path.

    Raises
    ------
    NiteError
        The figure has no reference or no figure data.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fdir = Path(figures_dir) if figures_dir else paths.FIGURES
    rdir = Path(figure_reference_dir) if figure_reference_dir else paths.FIGURE_REFERENCE
    ref = load_figure_reference(rdir, notebooks_dir).get(figure)
    ours = load_figure_data(fdir).get(figure)
    if ref is None or ours is None:
        raise NiteError(f"no reference or no figure data for {figure!r}; run make report")
    rows = compare_figure(figure, ref, ours)
    bad = {r.series for r in rows if r.verdict != "pass"} if series is None else set(series)
    chosen = [s for s in ref["series"] if s["id"] in bad] or ref["series"]
    axes_ids = sorted({int(s["id"].split("/")[0]) for s in chosen})
    by_id = {s["id"]: s for s in ours["series"]}
    fig, axs = plt.subplots(len(axes_ids), 1, figsize=(8, 2.8 * len(axes_ids)), squeeze=False)
    for ax, ai in zip(axs[:, 0], axes_ids, strict=True):
        for k, s in enumerate([s for s in chosen if int(s["id"].split("/")[0]) == ai]):
            c = f"C{k % 10}"
            rx, ry = _arr(s["x"]), _arr(s["y"])
            row = next(r for r in rows if r.series == s["id"])
            ax.plot(rx, ry, "--", color=c, lw=1, label=f"reference: {s['id']}")
            tol = row.tolerance
            o = by_id.get(s["id"])
            if o is not None and len(o["y"]) == len(s["y"]):
                ax.plot(_arr(o["x"]), _arr(o["y"]), "-", color=c, lw=0.8, alpha=0.8,
                        label=f"ours ({row.verdict})")
            if row.worst_index is not None and row.ours is not None:
                ax.plot([row.worst_x], [row.ours], "o", mfc="none", mec="r", ms=9,
                        label=f"worst: {row.ours:.4g} vs {row.reference} ({tol})")
        title = next((s.get("axes", "") for s in chosen if s["id"].startswith(f"{ai}/")), "")
        ax.set_title(f"{figure}, axes {ai}: {title}", fontsize=9, loc="left")
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"{ref['figure']} — ours against the locked reference", fontsize=10)
    fig.tight_layout()
    out = Path(out_dir) if out_dir else fdir / "drift"
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{figure}.png"
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, metadata={"Software": None})
    plt.close(fig)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(buf.getvalue())
    tmp.replace(path)
    return path


def _same_data(a: dict, b: dict | None) -> bool:
    return b is not None and all(a.get(k) == b.get(k) for k in ("x", "y", "stderr"))


def accept_figures(figures_dir=None, figure_reference_dir=None, results_dir=None,
                   notebooks_dir=None, state=None) -> tuple[list[str], int]:
    """Re-lock every figure of a full default run whose data moved beyond its tolerance.
    Returns (one line per series that moved: where, ours, the reference and the tolerance;
    or per new figure) and the number of series that changed within their tolerance, which
    are not re-locked: a figure none of whose series moved keeps its file as it was, and in a
    figure that is re-locked each series within tolerance keeps its old data, with the old
    figure's lock stamp beside it when its data differs from this run's. A series whose
    stored error bars are implausible against this run's (:func:`stderr_problem`) counts as
    moved and is re-locked from this run."""
    from .parameters import non_default_params
    from .reference import _lock_stamp, _write_json, validate_reference
    from .results import load_results

    d = Path(figure_reference_dir) if figure_reference_dir else paths.FIGURE_REFERENCE
    figs = load_figure_data(figures_dir)
    results = load_results(results_dir)
    d.mkdir(parents=True, exist_ok=True)
    changes, within = [], 0
    for name, data in figs.items():
        nb = data.get("notebook")
        rec = results.get(nb) if nb else None
        if not nb or data.get("quick") or rec is None or rec["params"].get("quick") or \
                non_default_params(nb, rec["params"], notebooks_dir):
            continue
        new = lock_figure(data)
        p = d / f"{name}.json"
        old = json.loads(p.read_text()) if p.exists() else None
        _keep_switching(new, old)
        if old is not None:
            by_id = {s["id"]: s for s in data["series"]}
            rows = compare_figure(name, old, data, pointwise=True, check_stderr=False)
            moved = [r for r in rows if r.verdict != "pass"]
            implausible = [(s["id"], stderr_problem(s, by_id.get(s["id"]), name))
                           for s in old["series"]]
            implausible = [(sid, why) for sid, why in implausible if why]
            moved_ids = {r.series for r in moved} | {sid for sid, _ in implausible}
            old_by_id = {s["id"]: s for s in old["series"]}
            kept = {s["id"] for s in new["series"] if s["id"] in old_by_id
                    and s["id"] not in moved_ids and not _same_data(s, old_by_id[s["id"]])}
            within += len(kept)
            if not moved_ids:
                continue
            for r in moved:
                where = f" at x = {r.worst_x:.6g}: {r.ours:.6g} (was {r.reference}, " \
                        f"tolerance {r.tolerance})" if r.ours is not None else f" ({r.note})"
                changes.append(f"figure {name}, {r.series}: moved{where}")
            for sid, why in implausible:
                if sid not in {r.series for r in moved}:
                    changes.append(f"figure {name}, {sid}: stored error bars implausible "
                                   f"({why.split('; fix')[0]}): re-locked from this run")
            for i, s in enumerate(new["series"]):
                if s["id"] in old_by_id and s["id"] not in moved_ids:
                    keep = dict(old_by_id[s["id"]])
                    if s["id"] in kept and old.get("locked") and "locked" not in keep:
                        keep["locked"] = old["locked"]
                    new["series"][i] = keep
        else:
            changes.append(f"figure {name}: new, {len(new['series'])} series locked")
        if state:       # the environment of the run whose figure data is locked
            new["locked"] = _lock_stamp(state, rec.get("environment"))
        validate_reference(json.loads(json.dumps(new)), p, "figure_file")
        _write_json(p, new)
    return changes, within


def _keep_switching(new: dict, old: dict | None) -> None:
    """A re-locked figure keeps the ``switching`` entries its old reference gave its series
    (they say how the series is compared, not what it was)."""
    marks = {s["id"]: s["switching"] for s in (old or {}).get("series", []) if "switching" in s}
    for s in new["series"]:
        if s["id"] in marks:
            s["switching"] = marks[s["id"]]


def _moved_point(s: dict, ref_series: dict, what: str) -> tuple[dict, int]:
    """A copy of figure-data series ``s`` and the point to move: the one nearest the middle
    where both it and the reference have a number."""
    n = len(s["y"])
    for i in sorted(range(n), key=lambda j: (abs(j - n // 2), j)):
        if s["y"][i] is not None and i < len(ref_series["y"]) and \
                ref_series["y"][i] is not None:
            return dict(s, y=list(s["y"])), i
    raise NiteError(f"selftest: {what} has no point with a number in both the figure data and "
                    "the reference, so its check cannot fail; fix: re-lock it with make accept")


def selftest_figures(figures_dir=None, figure_reference_dir=None, results_dir=None,
                     notebooks_dir=None) -> list[str]:
    """Move every curve check's series (in a copy of its figure data): a series compared
    point by point gets its middle point moved by 10 tolerances and must fail there; a
    switching series compared by its envelope gets its steady window shifted by twice its
    ``mean_abs`` and must fail. The check run is :func:`compare_figure`, what
    :func:`run_figure_checks` runs; the untouched data must pass first. Also: hostile
    tolerances are refused at load (:data:`FIGURE_HOSTILE`), and a Monte Carlo reference
    moved by 15 % with its error bars inflated to 0.04 x max|y| is refused at check time.
    Returns one line per case; the mutated series' lines end in "-> fail (as it must)".

    Raises
    ------
    NiteError
        A moved series passed, a series could not be moved, or the untouched data does not
        pass.
    """
    from .reference import ReferenceError
    from .results import load_results

    lines = selftest_figure_schema(figure_reference_dir, notebooks_dir)
    base = run_figure_checks(figures_dir, figure_reference_dir, results_dir, notebooks_dir)
    bad = [r for r in base if r.verdict != "pass"]
    if bad:
        raise NiteError(f"selftest needs passing figure data of the default parameters first "
                        f"({bad[0].name} is {bad[0].verdict}): run make report and make check")
    refs = load_figure_reference(figure_reference_dir, notebooks_dir)
    figs = load_figure_data(figures_dir)
    results = load_results(results_dir)
    envs = {fig: (results.get(refs[fig]["notebook"]) or {}).get("environment") for fig in refs}
    lines += _selftest_inflated_stderr(refs, figs, envs)
    for r in base:
        ref = refs[r.figure]
        ref_series = next(x for x in ref["series"] if x["id"] == r.series)
        data = dict(figs[r.figure], series=list(figs[r.figure]["series"]))
        k = next(j for j, x in enumerate(data["series"]) if x["id"] == r.series)
        if r.kind == "figure:switching":
            sw = ref_series["switching"]
            s = data["series"][k]
            data["series"][k] = dict(s, y=[y + 2 * sw["mean_abs"] if y is not None and
                                           sw["window"][0] <= x <= sw["window"][1] else y
                                           for x, y in zip(s["x"], s["y"], strict=True)])
            how, where = f"steady window shifted by {2 * sw['mean_abs']:g} (envelope)", None
        else:
            s, i = _moved_point(data["series"][k], ref_series, r.name)
            tol = float(_tolerance(ref_series, s)[i])
            s["y"][i] = s["y"][i] + 10 * max(tol, 1e-9)
            data["series"][k] = s
            how, where = f"point {i} moved by 10 tolerances", i
        try:
            hit = [x for x in compare_figure(r.figure, ref, data, environment=envs[r.figure])
                   if x.series == r.series]
        except ReferenceError as exc:
            raise NiteError(f"selftest: moving {r.name} raised instead of failing: {exc}") \
                from None
        if not hit or hit[0].verdict != "fail" or (where is not None and
                                                   hit[0].worst_index != where):
            raise NiteError(f"selftest: {r.name}: {how} did not fail the curve check; a check "
                            "that cannot fail is a defect")
        lines.append(f"figure {r.figure}, {r.series}: {how} -> fail (as it must)")
    return lines


def _selftest_inflated_stderr(refs, figs, envs) -> list[str]:
    """The attack of issue 17: a Monte Carlo reference moved by 15 % passed when its stored
    error bars were inflated to 0.04 x max|y|. Applied to the first monte_carlo series (else
    ensemble) that has figure data; it must be refused (a ReferenceError)."""
    from .reference import ReferenceError

    for kind in ("monte_carlo", "ensemble"):
        for fig, ref in refs.items():
            if fig not in figs:
                continue
            for j, s in enumerate(ref["series"]):
                if s["kind"] != kind or "k_stderr" not in s["tolerance"]:
                    continue
                big = 0.04 * float(np.nanmax(np.abs(_arr(s["y"]))))
                hostile = dict(s, y=[None if y is None else 1.15 * y for y in s["y"]],
                               stderr=[big] * len(s["y"]))
                spoiled = dict(ref, series=[*ref["series"][:j], hostile, *ref["series"][j + 1:]])
                try:
                    rows = compare_figure(fig, spoiled, figs[fig], environment=envs[fig])
                except ReferenceError as exc:
                    return [f"figure reference {fig} with {s['id']} moved by 15 % and its error "
                            f"bars inflated to 0.04 x max|y|: refused -- {exc}"]
                verdict = next(r.verdict for r in rows if r.series == s["id"])
                raise NiteError(f"selftest: {fig}, {s['id']} moved by 15 % with inflated error "
                                f"bars was not refused (verdict {verdict})")
    return []


#: hostile figure-reference tolerances the selftest feeds the loader (on the first series of
#: the first locked figure): each must be refused
FIGURE_HOSTILE = {
    "absurd abs": {"abs": 1e300},
    "absurd rel": {"rel": 1e300},
    "rel above the cap": {"rel": 0.3},
    "abs above a quarter of the curve": {"abs": "QUARTER"},
    "absurd k_stderr": {"k_stderr": 1e300},
    "k_stderr above the cap": {"k_stderr": 11.0},
    "absurd standard errors": {"k_stderr": 5.0, "stderr": 1e300},
}


def _hostile_series(s: dict, case: dict) -> dict:
    s = dict(s, tolerance=dict(s["tolerance"]))
    scale = float(np.nanmax(np.abs(_arr(s["y"])))) if np.isfinite(_arr(s["y"])).any() else 0.0
    for k, v in case.items():
        if k == "stderr":
            s["stderr"] = [v] * len(s["y"])
        elif v == "QUARTER":
            s["tolerance"][k] = 0.3 * scale + 1e-6
        else:
            s["tolerance"][k] = v
    return s


def selftest_figure_schema(figure_reference_dir=None, notebooks_dir=None) -> list[str]:
    """Feed every :data:`FIGURE_HOSTILE` tolerance (on the first series of the first figure
    reference, in a temporary copy) to :func:`load_figure_reference` and require a
    ``ReferenceError``; returns one line per case.

    Raises
    ------
    NiteError
        A hostile figure reference was accepted.
    """
    from .reference import expect_refused

    src = Path(figure_reference_dir) if figure_reference_dir else paths.FIGURE_REFERENCE
    refs = load_figure_reference(src, notebooks_dir)
    name = sorted(refs)[0]
    lines = []
    def spoil(d, case):
        data = json.loads((d / f"{name}.json").read_text())
        data["series"][0] = _hostile_series(data["series"][0], case)
        (d / f"{name}.json").write_text(json.dumps(data))

    for what, case in FIGURE_HOSTILE.items():
        lines.append("figure reference with " + expect_refused(
            src, "data/reference/figures", lambda d, case=case: spoil(d, case),
            lambda d: load_figure_reference(d, notebooks_dir), what))
    return lines
