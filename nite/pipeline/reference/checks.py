"""The checks: each recorded number and each plotted series against its reference.

A number check's ``kind`` is ``paper`` (a number the paper states, where: ``source``),
``claim`` (a statement of the paper as an inequality), ``theory`` (nite's prediction against
its simulation) or ``regression`` (our own locked number, re-locked by ``make accept``). It
compares with ``value`` (within abs + rel·|value|, or a measured ``sensitivity``),
``equals``, ``less_than``/``greater_than`` (a number or another result's name) or
``abs_below``; ``"expect": "fail"`` with a ``why`` is a claim not reproduced (a pass is
drift). Results of non-default parameters or of the other mode (quick/full) are "n/a".

Figures are checked by the data they plot (pixels are brittle across FreeType versions):
``curve`` and ``realization`` series to rel 1e-6 of max|y| (bit-identical on a rerun),
``ensemble`` and ``monte_carlo`` within :data:`~.data.K_STDERR` combined standard errors,
which a new random stream stays inside and a shifted mean leaves; a stored standard error
may be at most :data:`STDERR_PLAUSIBLE` x this run's. A ``switching`` series (a Hall-sensor
trace) is compared point by point in the lock's environment, elsewhere by its steady-state
mean and envelope.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import NiteError
from .. import paths
from ..parameters import non_default_params
from ..results import load_figure_data, load_results
from .data import (
    FAILING,
    ReferenceError,
    arr,
    format_value,
    is_number,
    load_figure_reference,
    load_reference,
    series_scale,
    tolerance_problem,
    value_tolerance,
    window_stats,
)

__all__ = ["Check", "FigureCheck", "run_checks", "check_rows", "environment_notes",
           "verdict_exit_code", "format_table", "compare_figure", "run_figure_checks",
           "format_figure_table", "draw_overlay"]

STDERR_PLAUSIBLE = 2.0      # a stored standard error is at most this x the run's own
GRID_REL = 1e-9             # how far an x grid point may move, relative to max|x|


@dataclass
class Check:
    """One row of the check table (verdict: pass, fail, n/a, missing, not reproduced;
    ``locked``: the entry's lock stamp)."""

    notebook: str
    name: str
    kind: str
    ours: object = None
    reference: str = ""
    tolerance: str = ""
    difference: float | None = None
    verdict: str = "fail"
    source: str = ""
    note: str = ""
    locked: dict | None = None


def as_number(x):
    """A recorded value, with ``"inf"``/``"-inf"`` (how results store them) as floats."""
    return float(x) if isinstance(x, str) and x in ("inf", "-inf") else x


def _real(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _compare(c: dict, values: dict):
    """(passed, reference text, tolerance text, difference) of check ``c``."""
    ours = as_number(values[c["name"]]["value"])
    if "equals" in c:
        return ours == c["equals"], format_value(c["equals"]), "exact", None
    if not _real(ours):
        return False, "a number", "", None
    key = next(k for k in ("value", "abs_below", "less_than", "greater_than") if k in c)
    ref, text = c[key], format_value(c[key])
    if isinstance(ref, str):                      # another recorded result (KeyError if none)
        text, ref = f"{ref} = {format_value(values[ref]['value'])}", as_number(
            values[ref]["value"])
        if key == "value" and (problem := tolerance_problem(c, ref if is_number(ref) else None)):
            raise ReferenceError(f"checks entry {c['name']!r} (against {text}): {problem}")
    if not _real(ref):
        return False, text, "", None
    if key == "value":
        tol, tol_text = value_tolerance(c, ref)
        return abs(ours - ref) <= tol, text, tol_text, ours - ref
    if key == "abs_below":
        return abs(ours) < ref, f"|x| < {text}", "bound", abs(ours)
    if key == "less_than":
        return ours < ref, f"< {text}", "bound", ours - ref
    return ours > ref, f"> {text}", "bound", ours - ref


def default_run(rec: dict | None, nb: str, notebooks_dir=None, quick: bool = False) -> bool:
    """Whether results record ``rec`` of ``nb`` ran the default parameters in the mode
    ``quick`` (the only results the checks apply to)."""
    return rec is not None and not non_default_params(nb, rec["params"], notebooks_dir) \
        and bool(rec["params"].get("quick")) == quick


def run_checks(results_dir=None, reference_dir=None, notebooks_dir=None) -> list[Check]:
    """Compare every recorded result with its reference (defaults ``reports/results``,
    ``data/reference``): a file with ``"mode": "quick"`` applies to quick runs, any other
    to full runs with the default parameters."""
    refs = load_reference(reference_dir, notebooks_dir)
    rows = check_rows(refs, load_results(results_dir), notebooks_dir, reference_dir)
    if not rows:       # the schema already refuses a file without checks: kept as a guard
        raise ReferenceError(f"no checks loaded from {reference_dir or paths.REFERENCE}; fix: "
                             "a drift check that checks nothing cannot pass")
    return rows


def check_rows(refs: dict, results: dict, notebooks_dir=None, reference_dir=None
               ) -> list[Check]:
    """:func:`run_checks` on references loaded and results read (the selftest's mutated)."""
    rows = []
    for nb, ref in refs.items():
        rec = results.get(nb)
        changed = rec is not None and not default_run(rec, nb, notebooks_dir,
                                                      ref.get("mode") == "quick")
        for c in ref["checks"]:
            fails = c.get("expect") == "fail"        # failing is expected, passing is news
            row = Check(nb, c["name"], c["kind"], verdict="n/a", source=c["source"],
                        note=f"not reproduced: {c['why']}" if fails else c.get("note", ""),
                        locked=c.get("locked"))
            rows.append(row)
            if rec is None or c["name"] not in rec["results"]:
                row.verdict = "n/a" if changed else "missing"
                continue
            try:
                ok, row.reference, row.tolerance, row.difference = _compare(c, rec["results"])
            except ReferenceError as exc:
                where = Path(reference_dir or paths.REFERENCE) / f"{nb}.json"
                raise ReferenceError(f"{where}: {exc}") from None
            except KeyError as exc:
                ok, row.reference = False, f"missing result {exc}"
            row.ours = rec["results"][c["name"]]["value"]
            if not changed:
                row.verdict = ("fail" if ok else "not reproduced") if fails else \
                    ("pass" if ok else "fail")
            if not changed and fails and ok:
                row.note = "expected to fail (documented non-reproduction) but passed: " \
                           "review the entry"
    return rows


def environment_notes(rows, results_dir=None) -> list[str]:
    """For each notebook with a failing check, one line on how its results' environment
    differs from its lock's (the newest stamp among its failing checks that records one,
    else among all its checks), so a platform difference tells itself from a code change."""
    from ...environment import describe_difference

    bad = sorted({r.notebook for r in rows if r.verdict in FAILING})
    try:
        results = load_results(results_dir) if bad else {}
    except NiteError:
        results = {}
    out = []
    for nb in bad:
        stamps = [(r.verdict in FAILING, str(r.locked.get("date", "")), r.locked["environment"])
                  for r in rows if r.notebook == nb and isinstance(r.locked, dict)
                  and isinstance(r.locked.get("environment"), dict)]
        locked = max(stamps, key=lambda t: t[:2])[2] if stamps else None
        now = (results.get(nb) or {}).get("environment")
        if locked is None:
            note = "the lock records no environment; re-lock with make accept to record one"
        elif nb not in results:
            note = "no results recorded, so no environment to compare; run make report"
        elif not isinstance(now, dict):
            note = "its results record no environment (an older nite); rerun make report"
        elif diff := describe_difference(locked, now):
            note = f"environment differs from the lock's: {diff}"
        else:
            note = "same environment as the lock in everything that can move a number, so " \
                   "the drift is no platform difference (look at the code)"
        out.append(f"{nb}: {note}")
    return out


def verdict_exit_code(checks) -> int:
    """The exit status for these rows: 1 if any failed or is missing, or there are none (a
    check of nothing is no pass), else 0."""
    checks = list(checks)
    return 1 if not checks or any(r.verdict in FAILING for r in checks) else 0


def _table(head, lines) -> str:
    """Columns padded to their widest cell, a rule under the head."""
    widths = [max(len(str(x)) for x in col) for col in zip(head, *lines, strict=True)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), fmt.format(*("-" * w for w in widths))] +
                     [fmt.format(*map(str, line)) for line in lines])


def _shown(verdict: str) -> str:
    return verdict.upper() if verdict in FAILING else verdict


def format_table(rows: list[Check]) -> str:
    """A plain-text table of number checks for the terminal."""
    return _table(("notebook", "result", "kind", "ours", "reference", "tolerance", "diff",
                   "verdict"),
                  [(r.notebook, r.name, r.kind, format_value(r.ours), r.reference, r.tolerance,
                    "" if r.difference is None or r.difference != r.difference
                    else f"{r.difference:+.3g}", _shown(r.verdict)) for r in rows])


# ---- figure data ------------------------------------------------------------------------

@dataclass
class FigureCheck(Check):
    """One series of a figure against its reference (``ours`` etc. at the worst point)."""

    figure: str = ""
    series: str = ""
    worst_index: int | None = None
    worst_x: float | None = None
    points: int = 0


def series_tolerance(ref: dict, ours: dict) -> np.ndarray:
    """The tolerance at each point: abs + rel*max|y_ref| (+ k_stderr x the combined stderr)."""
    spec, n = ref["tolerance"], len(ref["y"])
    tol = np.full(n, spec.get("abs", 0.0) + spec.get("rel", 0.0) * series_scale(ref))
    if "k_stderr" in spec:
        rse = np.nan_to_num(arr(ref["stderr"]))
        ose = np.nan_to_num(arr(ours["stderr"])) if len(ours.get("stderr", [])) == n else rse
        tol = tol + spec["k_stderr"] * np.sqrt(rse ** 2 + ose ** 2)
    return tol


def _pointwise(s: dict, mine: dict, row: FigureCheck):
    """Fill ``row`` (verdict "fail") from series ``mine`` against ``s``, point by point."""
    ry, oy, rx, ox = arr(s["y"]), arr(mine["y"]), arr(s["x"]), arr(mine["x"])
    if len(ry) != len(oy) or len(rx) != len(ox):
        row.note = f"{len(oy)} points, the reference has {len(ry)}"
        return
    xscale = np.nanmax(np.abs(rx)) if np.isfinite(rx).any() else 0.0
    xbad = ~((np.isnan(rx) & np.isnan(ox)) | (np.abs(ox - rx) <= GRID_REL * xscale + 1e-300))
    if xbad.any():
        i = row.worst_index = int(np.argmax(xbad))
        row.worst_x, row.note = float(ox[i]), f"x grid moved: x[{i}] = {ox[i]:.6g}, " \
                                              f"reference {rx[i]:.6g}"
        return
    tol, diff = series_tolerance(s, mine), oy - ry
    excess = np.where(np.isnan(ry) & np.isnan(oy), -np.inf,
                      np.where(np.isnan(diff), np.inf, np.abs(diff) - tol))
    i = row.worst_index = int(np.argmax(excess / np.where(tol > 0, tol, 1.0)))
    row.verdict = "pass" if excess[i] <= 0 else "fail"
    row.ours, row.reference, row.worst_x = float(oy[i]), f"{ry[i]:.6g}", float(ox[i])
    row.tolerance = f"±{tol[i]:.3g} ({row.tolerance})"
    row.difference = None if np.isnan(diff[i]) else float(diff[i])
    row.note = f"worst point x = {ox[i]:.6g}"


def _envelope(s: dict, mine: dict, row: FigureCheck, why: str):
    """Fill ``row``: steady-window mean within ``mean_abs``, min and max within ``band_abs``."""
    sw = s["switching"]
    row.kind = "figure:switching"
    row.tolerance = f"mean ±{sw['mean_abs']:g}, envelope ±{sw['band_abs']:g} over {sw['window']}"
    r = window_stats(s["x"], s["y"], sw["window"])
    o = window_stats(mine["x"], mine["y"], sw["window"])
    if o is None:
        row.note = f"no point in the window {sw['window']}"
        return
    parts = [("mean", 0, sw["mean_abs"]), ("min", 1, sw["band_abs"]),
             ("max", 2, sw["band_abs"])]
    what, k, _ = max(parts, key=lambda t: abs(o[t[1]] - r[t[1]]) / t[2])
    row.verdict = "pass" if all(abs(o[j] - r[j]) <= tol for _, j, tol in parts) else "fail"
    row.tolerance += f" (envelope: {why})"
    row.ours, row.reference, row.difference = o[k], f"{what} {r[k]:.6g}", o[k] - r[k]
    row.note = (f"steady-state mean {o[0]:.6g} (ref {r[0]:.6g}), envelope [{o[1]:.6g}, "
                f"{o[2]:.6g}] (ref [{r[1]:.6g}, {r[2]:.6g}]) over {o[3]} points")


def same_environment(locked: dict | None, now: dict | None) -> tuple[bool, str]:
    """Whether the results' environment matches the lock's where it can move a number."""
    if not locked:
        return False, "the lock records no environment"
    if not now:
        return False, "the results record no environment"
    from ...environment import describe_difference

    diff = describe_difference(locked, now)
    return (not diff, f"environment differs from the lock: {diff}" if diff else
            "environment matches the lock")


def stderr_problem(ref: dict, ours: dict | None, name: str = "") -> str | None:
    """What is wrong with the standard errors series ``ref`` of figure ``name`` stores: more
    than :data:`STDERR_PLAUSIBLE` x this run's (``ours``) plus its own abs + rel*max|y|."""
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
    return (f"stored stderr {rse[i]:.3g} at x = {arr(ref['x'])[i]:.6g} (point {i}) is {times} "
            f"for the same point and run count; a stored error bar may be at most "
            f"{STDERR_PLAUSIBLE:g} x the run's own, a larger one only widens the band; fix: "
            f"restore it (git checkout -- data/reference/figures/{name or '<name>'}.json) or "
            "re-lock it with make accept")


def compare_figure(name: str, ref: dict, ours: dict | None, applicable: bool = True,
                   environment: dict | None = None, pointwise: bool = False,
                   check_stderr: bool = True) -> list[FigureCheck]:
    """A :class:`FigureCheck` per series of reference ``ref`` against figure data ``ours``
    (None: missing), a failing one per series it does not lock; n/a if not ``applicable``. A
    switching series goes point by point if ``pointwise`` or ``environment`` is the lock's;
    ``check_stderr`` refuses implausible stored standard errors (:func:`stderr_problem`)."""
    why = "forced" if pointwise else ""
    if not pointwise and any("switching" in s for s in ref["series"]):
        pointwise, why = same_environment((ref.get("locked") or {}).get("environment"),
                                          environment)
    by_id = {s["id"]: s for s in (ours or {}).get("series", [])}
    rows = []
    for i, s in enumerate(ref["series"]):
        spec, mine = s["tolerance"], by_id.get(s["id"])
        tol = f"{spec['k_stderr']:g} stderr" if "k_stderr" in spec else \
            f"rel {spec.get('rel', 0):.0e}"
        row = FigureCheck(ref["notebook"], f"{name}/{s['id']}", f"figure:{s['kind']}",
                          tolerance=tol, source=ref["source"], figure=name, series=s["id"],
                          points=len(s["y"]))
        rows.append(row)
        if not applicable:
            row.verdict, row.note = "n/a", "run in quick mode or with non-default parameters"
        elif mine is None:
            row.verdict = "missing"
            row.note = "series missing from the figure data" if ours is not None else ""
        elif check_stderr and (problem := stderr_problem(s, mine, name)):
            raise ReferenceError(f"series[{i}] ({s['id'][:60]!r}): {problem}")
        elif "switching" in s and not pointwise:
            _envelope(s, mine, row, why)
        else:
            row.tolerance += f"; pointwise: {why}" if "switching" in s else ""
            _pointwise(s, mine, row)
    locked = {s["id"] for s in ref["series"]}
    rows += [FigureCheck(ref["notebook"], f"{name}/{sid}", "figure:new", source=ref["source"],
                         note="a series the reference does not lock: re-lock with make accept",
                         figure=name, series=sid)
             for sid in by_id if sid not in locked and applicable]
    return rows


def run_figure_checks(figures_dir=None, figure_reference_dir=None, results_dir=None,
                      notebooks_dir=None) -> list[FigureCheck]:
    """Every locked figure's series against the last run's figure data (n/a for a quick or
    non-default run, missing without data); a full default run's figure without a reference
    fails (lock it with ``make accept``)."""
    refs = load_figure_reference(figure_reference_dir, notebooks_dir)
    figs, results = load_figure_data(figures_dir), load_results(results_dir)

    def applicable(nb):
        return nb not in results or default_run(results[nb], nb, notebooks_dir)

    rows = []
    for name, ref in refs.items():
        env = (results.get(ref["notebook"]) or {}).get("environment")
        try:
            compared = compare_figure(name, ref, figs.get(name), applicable(ref["notebook"]),
                                      env)
        except ReferenceError as exc:
            where = Path(figure_reference_dir or paths.FIGURE_REFERENCE) / f"{name}.json"
            raise ReferenceError(f"{where}: {exc}") from None
        for r in compared:
            r.locked = ref.get("locked")
        rows += compared
    rows += [FigureCheck(data["notebook"], name, "figure:new", figure=name,
                         note="figure data without a reference: lock it with make accept")
             for name, data in figs.items() if name not in refs and data.get("notebook")
             and not data.get("quick") and applicable(data["notebook"])]
    return rows


def format_figure_table(rows: list[FigureCheck]) -> str:
    """A plain-text table of curve checks (a failing row's note after it)."""
    table = _table(("figure", "series", "points", "worst x", "ours", "reference", "tolerance",
                    "verdict"),
                   [(r.figure, r.series[:48], str(r.points),
                     "" if r.worst_x is None else f"{r.worst_x:.6g}",
                     "" if r.ours is None else f"{r.ours:.6g}", r.reference, r.tolerance,
                     _shown(r.verdict)) for r in rows]).split("\n")
    notes = [f"  {r.note}" if r.verdict != "pass" and r.note else "" for r in rows]
    return "\n".join(table[:2] + [t + n for t, n in zip(table[2:], notes, strict=True)])


def draw_overlay(figure: str, figures_dir=None, figure_reference_dir=None, out_dir=None,
                 series=None, notebooks_dir=None) -> Path:
    """Draw a figure's data over its reference into ``<figures_dir>/drift/<figure>.png`` (the
    report embeds it): one panel per axes with a drifted series (or of ``series``; every
    axes when none drifted), the reference dashed, ours solid, the worst point circled."""
    from matplotlib.figure import Figure  # no pyplot: no backend, no global figure

    fdir = Path(figures_dir or paths.FIGURES)
    ref = load_figure_reference(figure_reference_dir, notebooks_dir).get(figure)
    ours = load_figure_data(fdir).get(figure)
    if ref is None or ours is None:
        raise NiteError(f"no reference or no figure data for {figure!r}; run make report")
    rows = {r.series: r for r in compare_figure(figure, ref, ours)}
    bad = {k for k, r in rows.items() if r.verdict != "pass"} if series is None else set(series)
    chosen = [s for s in ref["series"] if s["id"] in bad] or ref["series"]
    axes_ids = sorted({int(s["id"].split("/")[0]) for s in chosen})
    by_id = {s["id"]: s for s in ours["series"]}
    fig = Figure(figsize=(8, 2.8 * len(axes_ids)))
    axs = fig.subplots(len(axes_ids), 1, squeeze=False)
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
    path, tmp = out / f"{figure}.png", out / f".{figure}.png.tmp"
    fig.savefig(tmp, format="png", dpi=90, metadata={"Software": None})
    tmp.replace(path)
    return path
