"""Figure-data checks: every series a figure plots against its locked reference.

A number can stay put while the curve around it moves, and pixels are brittle across
FreeType versions, so the checks compare the data a figure plots (written beside it by
:func:`nite.pipeline.results.save_figure`). Each reference series says what its tolerance
covers: ``curve`` and ``realization`` are bit-identical on a rerun (rel 1e-6 of the series'
max|y|); ``ensemble`` and ``monte_carlo`` pass within :data:`~.data.K_STDERR` combined
standard errors (ours and the reference's), which a new random stream stays inside and a
shifted mean leaves. A stored standard error may be at most :data:`STDERR_PLAUSIBLE` times
this run's at the same point (an inflated error bar would widen the band). A ``switching``
series (a Hall-sensor trace) is compared point by point in the lock's environment, and
elsewhere by its steady-state mean and envelope.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import NiteError
from .. import paths
from ..parameters import non_default_params
from ..results import load_figure_data, load_results
from .data import ReferenceError, arr, load_figure_reference, series_scale, window_stats
from .numbers import Check, text_table

__all__ = ["FigureCheck", "compare_figure", "run_figure_checks", "format_figure_table",
           "draw_overlay", "same_environment", "stderr_problem", "series_tolerance"]

#: a stored standard error may be at most this multiple of the current run's at that point
STDERR_PLAUSIBLE = 2.0
#: how far an x grid point may move (relative to max|x|)
GRID_REL = 1e-9


@dataclass
class FigureCheck(Check):
    """One series of one figure against its reference: a :class:`~.numbers.Check`
    (``ours``, ``reference``, ``difference`` at the worst point) plus where."""

    figure: str = ""
    series: str = ""
    worst_index: int | None = None
    worst_x: float | None = None
    points: int = 0


def series_tolerance(ref: dict, ours: dict) -> np.ndarray:
    """The tolerance at each point: abs + rel * max|y_ref|, plus for a band series
    k_stderr x sqrt(se_ours^2 + se_ref^2).

    Parameters
    ----------
    ref, ours : dict
        The reference series and this run's.

    Returns
    -------
    numpy.ndarray
    """
    spec = ref["tolerance"]
    n = len(ref["y"])
    tol = np.full(n, spec.get("abs", 0.0) + spec.get("rel", 0.0) * series_scale(ref))
    if "k_stderr" in spec:
        rse = np.nan_to_num(arr(ref["stderr"]))
        ose = np.nan_to_num(arr(ours["stderr"])) if len(ours.get("stderr", [])) == n else rse
        tol = tol + spec["k_stderr"] * np.sqrt(rse ** 2 + ose ** 2)
    return tol


def _compare_series(ref: dict, ours: dict | None):
    """(ok, note, worst index, worst x, ours y, ref y, tolerance there, difference)."""
    if ours is None:
        return False, "series missing from the figure data", None, None, None, None, None, None
    ry, oy, rx, ox = arr(ref["y"]), arr(ours["y"]), arr(ref["x"]), arr(ours["x"])
    if len(ry) != len(oy) or len(rx) != len(ox):
        return (False, f"{len(oy)} points, the reference has {len(ry)}", None, None, None,
                None, None, None)
    xscale = np.nanmax(np.abs(rx)) if np.isfinite(rx).any() else 0.0
    xbad = ~((np.isnan(rx) & np.isnan(ox)) | (np.abs(ox - rx) <= GRID_REL * xscale + 1e-300))
    if xbad.any():
        i = int(np.argmax(xbad))
        return (False, f"x grid moved: x[{i}] = {ox[i]:.6g}, reference {rx[i]:.6g}", i,
                float(ox[i]), None, None, None, None)
    tol = series_tolerance(ref, ours)
    diff = oy - ry
    excess = np.where(np.isnan(ry) & np.isnan(oy), -np.inf,
                      np.where(np.isnan(diff), np.inf, np.abs(diff) - tol))
    i = int(np.argmax(excess / np.where(tol > 0, tol, 1.0)))
    return (bool(excess[i] <= 0), "", i, float(ox[i]), float(oy[i]), float(ry[i]),
            float(tol[i]), None if np.isnan(diff[i]) else float(diff[i]))


def same_environment(locked: dict | None, now: dict | None) -> tuple[bool, str]:
    """Whether the results' environment matches the lock's on everything that can move a
    number (:func:`nite.environment.describe_difference` is empty).

    Parameters
    ----------
    locked, now : dict or None
        The lock's and the results' environment fingerprints.

    Returns
    -------
    (bool, str)
        The answer and why.
    """
    if not locked:
        return False, "the lock records no environment"
    if not now:
        return False, "the results record no environment"
    from ...environment import describe_difference

    diff = describe_difference(locked, now)
    return (False, f"environment differs from the lock: {diff}") if diff else \
        (True, "environment matches the lock")


def _compare_switching(ref: dict, ours: dict | None, base: dict, why: str) -> FigureCheck:
    """Over the steady window: the mean of y within ``mean_abs`` of the reference's, the
    envelope (min, max) each within ``band_abs``."""
    sw = ref["switching"]
    text = f"mean ±{sw['mean_abs']:g}, envelope ±{sw['band_abs']:g} over {sw['window']}"
    base = dict(base, kind="figure:switching", tolerance=text)
    if ours is None:
        return FigureCheck(**base, ours=None, reference="", difference=None,
                           verdict="missing", note="series missing from the figure data")
    r = window_stats(ref["x"], ref["y"], sw["window"])
    o = window_stats(ours["x"], ours["y"], sw["window"])
    if o is None:
        return FigureCheck(**base, ours=None, reference="", difference=None,
                           verdict="fail", note=f"no point in the window {sw['window']}")
    parts = [("mean", 0, sw["mean_abs"]), ("min", 1, sw["band_abs"]),
             ("max", 2, sw["band_abs"])]
    what, k, _ = max(parts, key=lambda t: abs(o[t[1]] - r[t[1]]) / t[2])
    ok = all(abs(o[j] - r[j]) <= tol for _, j, tol in parts)
    return FigureCheck(
        **dict(base, tolerance=f"{text} (envelope: {why})"), ours=o[k],
        reference=f"{what} {r[k]:.6g}", difference=o[k] - r[k],
        verdict="pass" if ok else "fail",
        note=(f"steady-state mean {o[0]:.6g} (ref {r[0]:.6g}), envelope [{o[1]:.6g}, "
              f"{o[2]:.6g}] (ref [{r[1]:.6g}, {r[2]:.6g}]) over {o[3]} points"))


def stderr_problem(ref: dict, ours: dict | None, name: str = "") -> str | None:
    """What is wrong with the standard errors a band series' reference stores (None if
    nothing, or nothing to compare with): at no point more than :data:`STDERR_PLAUSIBLE`
    times this run's standard error plus the series' own abs + rel*max|y| (below which a
    stored error bar widens nothing the tolerance does not allow).

    Parameters
    ----------
    ref : dict
        The reference series.
    ours : dict or None
        This run's series (of a run the reference applies to: the same run count).
    name : str
        The figure's name, for the fix.

    Returns
    -------
    str or None
    """
    if "k_stderr" not in ref["tolerance"] or ours is None or "stderr" not in ref:
        return None
    rse, ose = arr(ref["stderr"]), arr(ours.get("stderr", []))
    if len(ose) != len(rse):
        return None                  # the point-by-point comparison fails on the length
    spec = ref["tolerance"]
    floor = spec.get("abs", 0.0) + spec.get("rel", 0.0) * series_scale(ref)
    over = np.isfinite(rse) & np.isfinite(ose) & (rse > STDERR_PLAUSIBLE * ose + floor)
    if not over.any():
        return None
    i = int(np.argmax(np.where(over, rse - STDERR_PLAUSIBLE * ose, -np.inf)))
    times = f"{rse[i] / ose[i]:.3g} x this run's {ose[i]:.3g}" if ose[i] > 0 else \
        "while this run's is 0"
    where = f"data/reference/figures/{name}.json" if name else "the file"
    return (f"stored stderr {rse[i]:.3g} at x = {arr(ref['x'])[i]:.6g} (point {i}) is {times} "
            f"for the same point and run count; a stored error bar may be at most "
            f"{STDERR_PLAUSIBLE:g} x the run's own (from its recorded runs), a larger one only "
            f"widens the band; fix: restore it (git checkout -- {where}) or re-lock it with "
            "make accept")


def compare_figure(name: str, ref: dict, ours: dict | None, applicable: bool = True,
                   environment: dict | None = None, pointwise: bool = False,
                   check_stderr: bool = True) -> list[FigureCheck]:
    """One :class:`FigureCheck` per reference series, and a failing one per series the
    figure draws that the reference does not lock.

    Parameters
    ----------
    name : str
        The figure's name.
    ref : dict
        Its reference.
    ours : dict or None
        Its figure data (None: missing).
    applicable : bool
        False for a run in quick mode or with non-default parameters (rows "n/a").
    environment : dict, optional
        The results' fingerprint: a ``switching`` series is compared point by point only
        when it matches the lock's (:func:`same_environment`), else by its envelope.
    pointwise : bool
        Compare every series point by point (``make accept`` re-locks every point).
    check_stderr : bool
        Refuse implausible stored standard errors (``make accept`` skips it).

    Returns
    -------
    list of FigureCheck

    Raises
    ------
    ReferenceError
        A band series' stored standard errors are implausible (:func:`stderr_problem`).
    """
    rows = []
    why_envelope = "forced" if pointwise else ""
    if not pointwise and any("switching" in s for s in ref["series"]):
        pointwise, why_envelope = same_environment((ref.get("locked") or {}).get(
            "environment"), environment)
    by_id = {s["id"]: s for s in (ours or {}).get("series", [])}
    for i, s in enumerate(ref["series"]):
        base = dict(notebook=ref["notebook"], name=f"{name}/{s['id']}",
                    kind=f"figure:{s['kind']}", source=ref["source"], figure=name,
                    series=s["id"], points=len(s["y"]))
        tol_text = (f"{s['tolerance']['k_stderr']:g} stderr" if "k_stderr" in s["tolerance"]
                    else f"rel {s['tolerance'].get('rel', 0):.0e}")
        mine = by_id.get(s["id"])
        if ours is None or not applicable:
            rows.append(FigureCheck(**base, ours=None, reference="", tolerance=tol_text,
                                    difference=None, verdict="n/a" if ours is not None or
                                    not applicable else "missing",
                                    note="" if applicable else "run in quick mode or with "
                                    "non-default parameters"))
            continue
        problem = stderr_problem(s, mine, name) if check_stderr else None
        if problem:
            raise ReferenceError(f"series[{i}] ({str(s['id'])[:60]!r}): {problem}")
        if "switching" in s and not pointwise:
            rows.append(_compare_switching(s, mine, base, why_envelope))
            continue
        ok, note, wi, wx, oy, ry, tol, diff = _compare_series(s, mine)
        if "switching" in s:
            tol_text = f"{tol_text}; pointwise: {why_envelope}"
        rows.append(FigureCheck(
            **base, ours=oy, reference="" if ry is None else f"{ry:.6g}",
            tolerance=tol_text if tol is None else f"±{tol:.3g} ({tol_text})",
            difference=diff,
            verdict="pass" if ok else ("missing" if mine is None else "fail"),
            note=note or (f"worst point x = {wx:.6g}" if wx is not None else ""),
            worst_index=wi, worst_x=wx))
    if ours is not None and applicable:
        locked = {s["id"] for s in ref["series"]}
        rows += [FigureCheck(notebook=ref["notebook"], name=f"{name}/{sid}", kind="figure:new",
                             ours=None, reference="", tolerance="", difference=None,
                             verdict="fail", source=ref["source"], figure=name, series=sid,
                             note="a series the reference does not lock: re-lock with make "
                                  "accept")
                 for sid in by_id if sid not in locked]
    return rows


def run_figure_checks(figures_dir=None, figure_reference_dir=None, results_dir=None,
                      notebooks_dir=None) -> list[FigureCheck]:
    """Every locked figure's series against the figure data of the last run.

    A figure whose notebook ran in quick mode or with non-default parameters is n/a; a
    locked figure without figure data is missing; figure data of a full default run
    without a reference fails (lock it with ``make accept``).

    Parameters
    ----------
    figures_dir, figure_reference_dir, results_dir, notebooks_dir : path, optional
        Default ``reports/figures``, ``data/reference/figures``, ``reports/results``,
        ``notebooks``.

    Returns
    -------
    list of FigureCheck

    Raises
    ------
    ReferenceError
        The figure references fail validation, or a stored error bar is implausible.
    """
    refs = load_figure_reference(figure_reference_dir, notebooks_dir)
    figs = load_figure_data(figures_dir)
    results = load_results(results_dir)

    def applicable(nb):
        rec = results.get(nb)
        return rec is None or (not rec["params"].get("quick") and not non_default_params(
            nb, rec["params"], notebooks_dir))

    rdir = Path(figure_reference_dir) if figure_reference_dir else paths.FIGURE_REFERENCE
    rows = []
    for name, ref in refs.items():
        env = (results.get(ref["notebook"]) or {}).get("environment")
        try:
            compared = compare_figure(name, ref, figs.get(name), applicable(ref["notebook"]),
                                      env)
        except ReferenceError as exc:
            raise ReferenceError(f"{rdir / (name + '.json')}: {exc}") from None
        for r in compared:
            r.locked = ref.get("locked")
        rows += compared
    rows += [FigureCheck(notebook=data["notebook"], name=name, kind="figure:new", ours=None,
                         reference="", tolerance="", difference=None, verdict="fail",
                         source="", figure=name,
                         note="figure data without a reference: lock it with make accept")
             for name, data in figs.items() if name not in refs and data.get("notebook")
             and not data.get("quick") and applicable(data["notebook"])]
    return rows


def format_figure_table(rows: list[FigureCheck]) -> str:
    """A plain-text table of curve checks (a failing row's note after it).

    Parameters
    ----------
    rows : list of FigureCheck

    Returns
    -------
    str
    """
    head = ("figure", "series", "points", "worst x", "ours", "reference", "tolerance",
            "verdict")
    lines = [(r.figure, r.series[:48], str(r.points),
              "" if r.worst_x is None else f"{r.worst_x:.6g}",
              "" if r.ours is None else f"{r.ours:.6g}", r.reference, r.tolerance,
              r.verdict.upper() if r.verdict in ("fail", "missing") else r.verdict)
             for r in rows]
    table = text_table(head, lines).split("\n")
    notes = [f"  {r.note}" if r.verdict != "pass" and r.note else "" for r in rows]
    return "\n".join(table[:2] + [t + n for t, n in zip(table[2:], notes, strict=True)])


def draw_overlay(figure: str, figures_dir=None, figure_reference_dir=None, out_dir=None,
                 series=None, notebooks_dir=None) -> Path:
    """Draw a figure's data over its reference: one panel per axes with a drifted series
    (every axes when none drifted), the reference dashed, ours solid, the worst point
    circled; written to ``<figures_dir>/drift/<figure>.png`` (the report embeds it).

    Parameters
    ----------
    figure : str
        The figure's name.
    figures_dir, figure_reference_dir, notebooks_dir : path, optional
        As :func:`run_figure_checks`.
    out_dir : path, optional
        Default ``<figures_dir>/drift``.
    series : iterable of str, optional
        The series ids to draw (default: those that do not pass).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    NiteError
        The figure has no reference or no figure data.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fdir = Path(figures_dir) if figures_dir else paths.FIGURES
    ref = load_figure_reference(figure_reference_dir, notebooks_dir).get(figure)
    ours = load_figure_data(fdir).get(figure)
    if ref is None or ours is None:
        raise NiteError(f"no reference or no figure data for {figure!r}; run make report")
    rows = {r.series: r for r in compare_figure(figure, ref, ours)}
    bad = {k for k, r in rows.items() if r.verdict != "pass"} if series is None else set(series)
    chosen = [s for s in ref["series"] if s["id"] in bad] or ref["series"]
    axes_ids = sorted({int(s["id"].split("/")[0]) for s in chosen})
    by_id = {s["id"]: s for s in ours["series"]}
    fig, axs = plt.subplots(len(axes_ids), 1, figsize=(8, 2.8 * len(axes_ids)), squeeze=False)
    for ax, ai in zip(axs[:, 0], axes_ids, strict=True):
        mine = [s for s in chosen if int(s["id"].split("/")[0]) == ai]
        for k, s in enumerate(mine):
            c, row, o = f"C{k % 10}", rows[s["id"]], by_id.get(s["id"])
            ax.plot(arr(s["x"]), arr(s["y"]), "--", color=c, lw=1, label=f"reference: {s['id']}")
            if o is not None and len(o["y"]) == len(s["y"]):
                ax.plot(arr(o["x"]), arr(o["y"]), "-", color=c, lw=0.8, alpha=0.8,
                        label=f"ours ({row.verdict})")
            if row.worst_index is not None and row.ours is not None:
                ax.plot([row.worst_x], [row.ours], "o", mfc="none", mec="r", ms=9,
                        label=f"worst: {row.ours:.4g} vs {row.reference} ({row.tolerance})")
        ax.set_title(f"{figure}, axes {ai}: {mine[0].get('axes', '')}", fontsize=9, loc="left")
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
