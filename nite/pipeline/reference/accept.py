"""Re-locking the references to recorded results (``make accept``, ``make accept-quick``).

Only ``regression`` entries and figure series are re-locked, and only those that moved
beyond their tolerance (a change within it is counted, not locked: the lock keeps its value,
date and commit). Nothing is re-locked while a paper, claim or theory check fails or any
check is missing, from a dirty tree, or from results a dirty tree computed; no lock says
``"dirty": true``. A measured sensitivity whose range no longer holds the new value is
dropped and the tolerance it replaced restored.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from .. import paths
from ..parameters import non_default_params
from ..results import git_state, load_figure_data, load_results
from .curves import compare_figure, stderr_problem
from .data import (
    K_STDERR,
    ReferenceError,
    format_value,
    is_number,
    load_figure_reference,
    load_reference,
    lock_stamp,
    notebook_names,
    validate_reference,
    value_tolerance,
    write_json,
)
from .numbers import Check, check_rows

__all__ = ["accept", "accept_quick", "accept_figures", "lock_figure", "relock", "TOLERANCES",
           "beside"]

_TIGHT = {"abs": 1e-12, "rel": 1e-6}
#: the tolerance each kind of figure series is locked with, and why
TOLERANCES = {
    "curve": {**_TIGHT, "why": "a deterministic computation, bit-identical on a rerun: rel "
              "1e-6 of the series' largest |y| leaves room only for floating-point "
              "reassociation across library versions"},
    "realization": {**_TIGHT, "why": "one seeded realization, bit-identical on a rerun of the "
                    "same random stream (rel 1e-6 of its largest |y|); a new stream moves it, "
                    "so re-lock it with make accept"},
    "ensemble": {"k_stderr": K_STDERR, **_TIGHT, "why": "mean of seeded runs: within 5 "
                 "combined standard errors (ours and the reference's), which a new random "
                 "stream stays inside and a shift of the mean by several standard errors "
                 "leaves"},
    "monte_carlo": {"k_stderr": K_STDERR, **_TIGHT, "why": "Monte Carlo points: within 5 "
                    "combined standard errors (each the 95% half-width / 1.96), which a new "
                    "random stream stays inside"},
}
#: a stamp that names no commit (``require_clean=False``, a library parameter for the tests)
NO_COMMIT = {"commit": None, "dirty": None}
QUICK_SOURCE = "regression, quick mode"
QUICK_NOTE = ("a quick-mode run is seeded and bit-identical on a rerun; rel 1e-6 (and abs "
              "1e-9 near zero) leave room only for floating-point reassociation across library "
              "versions; re-lock with python -m nite.pipeline.reference accept --quick")


def beside(results_dir, reference_dir, figures_dir=None, figure_reference_dir=None):
    """The figure folders that go with a results and a reference folder: a results
    folder's figures beside it (``reports/results`` -> ``reports/figures``), a reference
    folder's figure references inside it (``data/reference/figures``).

    Returns
    -------
    (path or None, path or None)
    """
    if figures_dir is None and results_dir is not None:
        figures_dir = Path(results_dir).parent / "figures"
    if figure_reference_dir is None and reference_dir is not None:
        figure_reference_dir = Path(reference_dir) / "figures"
    return figures_dir, figure_reference_dir


def _require_clean(root=None, results=None):
    """Refuse to lock from a dirty tree (or from results a dirty tree computed)."""
    state = git_state(Path(root) if root else paths.ROOT)
    if state["commit"] is None:
        raise ReferenceError("accept: not a git checkout, so the lock cannot name a commit; "
                             "fix: run make report and make accept in a clone of the project")
    if state["dirty"]:
        raise ReferenceError("accept: the working tree has uncommitted changes (git status), "
                             "so the locked numbers would name no commit that computed them; "
                             "fix: commit or discard them, rerun make report, then make accept")
    for nb, rec in sorted((results or {}).items()):
        prov = rec.get("provenance") or {}
        if prov.get("dirty"):
            raise ReferenceError(f"accept: the results of {nb} were computed from a dirty tree "
                                 f"(commit {str(prov.get('commit'))[:12]}); fix: rerun make "
                                 "report from a clean tree, then make accept")
    return state


def relock(c: dict, key: str, new) -> tuple[str, str]:
    """Whether regression entry ``c`` (compared by ``key``: value or equals) re-locks to
    the recorded ``new``.

    Returns
    -------
    (str, str)
        ("same", ""), ("within", "") for a change within its tolerance (not re-locked), or
        ("moved", text naming old, new, the change and the tolerance).
    """
    old = c[key]
    if new == old and type(new) is type(old):
        return "same", ""
    tol, tol_text = (0.0, "exact") if key == "equals" or not is_number(old) else \
        value_tolerance(c, old)
    numbers = key == "value" and is_number(new) and is_number(old)
    if numbers and abs(new - old) <= tol:
        return "within", ""
    shown = f"{format_value(old)} -> {format_value(new)}"
    if is_number(old) and is_number(new) and not isinstance(old, int | bool):
        # as many digits as it takes to tell them apart (6 at least)
        shown = next((f"{a} -> {b}" for d in range(6, 18)
                      if (a := f"{old:.{d}g}") != (b := f"{new:.{d}g}")), shown)
    change = f"moved {new - old:+.3g}, " if numbers else ""
    return "moved", f"{shown} ({change}tolerance {tol_text})"


def _blockers(rows, what: str):
    """Refuse while a check accept never re-locks fails or is missing, or any is missing."""
    bad = [r for r in rows if r.verdict == "missing" or (r.verdict == "fail" and
                                                         r.kind != "regression")]
    if not bad:
        return
    shown = ", ".join(
        f"{r.notebook}.{r.name} ({r.kind}, {r.verdict.upper()}"
        + (f": {format_value(r.ours)} against {r.reference}" if r.verdict == "fail" else "")
        + ")" for r in bad[:6]) + (f" and {len(bad) - 6} more" if len(bad) > 6 else "")
    raise ReferenceError(f"{what}: refused: {len(bad)} checks fail or are missing that accept "
                         f"does not re-lock -- {shown}; fix: make them pass first (run make "
                         "report; make check shows each; a result no longer recorded needs its "
                         "entry removed by hand), then accept re-locks the regression values")


def _summary(what: str, moved: int, within: int) -> str:
    return (f"{what}: {moved} moved beyond their tolerance and re-locked (listed above); "
            f"{within} changed within their tolerance (last-place changes, counted, not "
            "re-locked: each lock keeps its value, date and commit)")


def _keep_sensitivity(c: dict, new_value) -> str:
    """Keep ``c``'s sensitivity if its ensemble saw ``new_value``; else drop it, restore
    the abs/rel it replaced, and say so ("" when there was nothing to do)."""
    s = c.get("sensitivity")
    if s is None or (isinstance(new_value, (int, float)) and s["min"] <= new_value <= s["max"]):
        return ""
    c.pop("sensitivity")
    back = s.get("replaces") or {"rel": 1e-6}
    c.update(back)
    return (" (its sensitivity was measured on other code: dropped, tolerance back to "
            f"{', '.join(f'{k} {v:g}' for k, v in back.items())}; rerun make sensitivity)")


def accept(results_dir=None, reference_dir=None, notebooks_dir=None, figures_dir=None,
           figure_reference_dir=None, require_clean: bool = True, root=None) -> list[str]:
    """Re-lock every ``regression`` entry and figure series that moved beyond its tolerance.

    Parameters
    ----------
    results_dir, reference_dir, notebooks_dir, figures_dir, figure_reference_dir : path
        Default the project's (figure folders: :func:`beside`).
    require_clean : bool
        Refuse a dirty git tree (a library parameter for the tests: without it the locks
        name no commit).
    root : path, optional
        The checkout whose git state is read.

    Returns
    -------
    list of str
        Each result that moved (old, new, the change, the tolerance), numbers then curves;
        notebooks not accepted; a summary last.

    Raises
    ------
    ReferenceError
        The tree (or the results' provenance) is dirty, a check accept does not re-lock
        fails or is missing, or the reference data is invalid.
    """
    figures_dir, figure_reference_dir = beside(results_dir, reference_dir, figures_dir,
                                               figure_reference_dir)
    d = Path(reference_dir) if reference_dir else paths.REFERENCE
    refs = load_reference(d, notebooks_dir)          # validate before touching anything
    results = load_results(results_dir)
    state = _require_clean(root, results) if require_clean else NO_COMMIT
    rows = check_rows(refs, results, notebooks_dir, d)
    figs = load_figure_data(figures_dir)
    fdir = Path(figure_reference_dir) if figure_reference_dir else paths.FIGURE_REFERENCE
    frefs = load_figure_reference(fdir, notebooks_dir) if fdir.is_dir() and any(
        fdir.glob("*.json")) else {}                 # none yet: accept locks the first ones
    for name, fref in frefs.items():
        rec = results.get(fref["notebook"])
        if name not in figs and rec is not None and not rec["params"].get("quick") and \
                not non_default_params(fref["notebook"], rec["params"], notebooks_dir):
            rows.append(Check(fref["notebook"], f"figure {name}", "regression", None, "", "",
                              None, "missing", fref.get("source", "")))
    _blockers(rows, "accept")
    moved, notes, within = [], [], 0
    for p in sorted(d.glob("*.json")):
        data = json.loads(p.read_text())
        rec = results.get(p.stem)
        if rec is None:
            continue
        if non_default_params(p.stem, rec["params"], notebooks_dir) or rec["params"].get("quick"):
            notes.append(f"{p.stem}: ran in quick mode or with non-default parameters, "
                         "nothing accepted")
            continue
        changed = False
        for c in data["checks"]:
            key = "value" if is_number(c.get("value")) else "equals" if "equals" in c else None
            if c["kind"] != "regression" or c["name"] not in rec["results"] or key is None:
                continue
            new = rec["results"][c["name"]]["value"]
            how, text = relock(c, key, new)
            within += how == "within"
            if how != "moved":
                continue
            if key == "value" and not is_number(new):
                raise ReferenceError(f"accept: {p.stem}.{c['name']} recorded "
                                     f"{format_value(new)}, not a finite number, so it cannot "
                                     "be locked; fix: the notebook's result, then make report")
            moved.append(f"{p.stem}.{c['name']}: {text}" + _keep_sensitivity(c, new))
            c[key] = new
            c["locked"] = lock_stamp(state, rec.get("environment"))
            changed = True
        if changed:
            validate_reference(json.loads(json.dumps(data)), p, "checks_file")
            write_json(p, data)
    fig_moved, fig_within = accept_figures(figures_dir, figure_reference_dir, results_dir,
                                           notebooks_dir, state=state)
    return moved + fig_moved + notes + [_summary("accept", len(moved) + len(fig_moved),
                                                 within + fig_within)]


def accept_quick(results_dir, reference_dir=None, notebooks_dir=None, require_clean=True,
                 root=None) -> list[str]:
    """Lock ``data/reference/quick/<notebook>.json`` from the results of a quick build.

    Every recorded number becomes a ``value`` (rel 1e-6, abs 1e-9, or the abs/rel set by
    hand in the existing entry), every string and boolean an ``equals``; kind
    ``regression``. As :func:`accept`: within tolerance is not re-locked, non-regression
    entries are kept as they are and while one fails or is missing nothing is locked;
    ``not_checked`` results are never locked.

    Parameters
    ----------
    results_dir : path
        The quick build's results.
    reference_dir, notebooks_dir : path, optional
        Default ``data/reference/quick``, ``notebooks``.
    require_clean : bool
        As :func:`accept`.
    root : path, optional
        As :func:`accept`.

    Returns
    -------
    list of str
        The lines to print, a summary last.

    Raises
    ------
    ReferenceError
        The tree is dirty, the results are no quick run of the defaults, or a quick file's
        non-regression check fails or is missing.
    """
    d = Path(reference_dir) if reference_dir else paths.QUICK_REFERENCE
    results = load_results(results_dir)
    if not results:
        raise ReferenceError(f"accept --quick: no results in {results_dir}; fix: pass the "
                             "results folder of a quick build")
    state = _require_clean(root, results) if require_clean else NO_COMMIT
    for nb, rec in sorted(results.items()):
        if not rec["params"].get("quick") or non_default_params(nb, rec["params"],
                                                                 notebooks_dir):
            raise ReferenceError(f"accept --quick: {nb} was not run in quick mode with its "
                                 "default parameters; fix: pass the results of a quick build")
    if d.is_dir() and all((d / f"{nb}.json").exists() for nb in notebook_names(notebooks_dir)):
        refs = load_reference(d, notebooks_dir)       # validate before touching anything
        _blockers([r for r in check_rows(refs, results, notebooks_dir, d)
                   if r.kind != "regression"], "accept --quick")
    d.mkdir(parents=True, exist_ok=True)
    moved, within = [], 0
    for nb, rec in sorted(results.items()):
        p = d / f"{nb}.json"
        old_data = json.loads(p.read_text()) if p.exists() else {}
        old = {c["name"]: c for c in old_data.get("checks", []) if c.get("kind") == "regression"}
        checks = [c for c in old_data.get("checks", []) if c.get("kind") != "regression"]
        unchecked = {e["name"] for e in old_data.get("not_checked", [])}
        for name, entry in rec["results"].items():
            v, prev = entry["value"], old.get(name, {})
            if name in unchecked:
                continue                     # checked through another result (not_checked)
            if isinstance(v, bool | str):
                key = "equals"
            elif isinstance(v, (int, float)) and math.isfinite(v):
                # a number an entry checks exactly (equals, set by hand) stays exact
                key = "equals" if is_number(prev.get("equals")) else "value"
            else:
                continue                     # lists and NaN are not locked
            how, text = relock(prev, key, v) if key in prev else (
                "moved", f"{format_value(prev.get('value', prev.get('equals')))} -> "
                         f"{format_value(v)} (was {'a number' if 'value' in prev else 'exact'})")
            if how != "moved":
                within += how == "within"
                checks.append(prev)          # as locked: value, date, commit
                continue
            note = ""
            c = {"name": name, "kind": "regression", key: v}
            if key == "value":
                if "sensitivity" in prev:
                    c["sensitivity"] = prev["sensitivity"]
                    note = _keep_sensitivity(c, v)
                if "sensitivity" not in c:     # a hand-set abs/rel is kept as it was given
                    c.update({k: prev[k] for k in ("abs", "rel") if k in prev}
                             or {"abs": 1e-9, "rel": 1e-6})
            c.update(source=QUICK_SOURCE, note=prev.get("note", QUICK_NOTE),
                     locked=lock_stamp(state, rec.get("environment")))
            moved.append(f"quick/{nb}.{name}: "
                         f"{text if prev else 'new -> ' + format_value(v)}{note}")
            checks.append(c)
        for name in sorted(set(old) - {c["name"] for c in checks}):
            moved.append(f"quick/{nb}.{name}: no longer recorded, dropped")
        data = {"notebook": nb, "mode": "quick", "checks": checks,
                **({"not_checked": old_data["not_checked"]} if "not_checked" in old_data
                   else {})}
        validate_reference(json.loads(json.dumps(data)), p, "checks_file")
        if data != old_data:
            write_json(p, data)
    return moved + [_summary("accept --quick", len(moved), within)]


def lock_figure(data: dict, source: str = "regression: nite's own figure data, locked by "
                                         "make accept") -> dict:
    """A figure reference from figure data: every series with its kind's :data:`TOLERANCES`.

    Parameters
    ----------
    data : dict
        Figure data (:func:`nite.pipeline.results.figure_data`).
    source : str
        The reference's ``source``.

    Returns
    -------
    dict
    """
    series = []
    for s in data["series"]:
        tol = dict(TOLERANCES[s["kind"]])
        if "stderr" not in s:
            tol.pop("k_stderr", None)
        series.append({**{k: s[k] for k in ("id", "label", "axes", "kind", "x", "y", "stderr",
                                            "downsampled") if k in s}, "tolerance": tol})
    return {"figure": data["figure"], "name": data["name"], "notebook": data["notebook"],
            "source": source, "series": series}


def accept_figures(figures_dir=None, figure_reference_dir=None, results_dir=None,
                   notebooks_dir=None, state=None) -> tuple[list[str], int]:
    """Re-lock every figure of a full default run whose data moved beyond its tolerance.

    A figure none of whose series moved keeps its file; in a re-locked figure each series
    within tolerance keeps its old data (with the old lock stamp when its data differs);
    a series whose stored error bars are implausible (:func:`~.curves.stderr_problem`)
    counts as moved. ``switching`` entries are kept.

    Parameters
    ----------
    figures_dir, figure_reference_dir, results_dir, notebooks_dir : path, optional
        Default the project's.
    state : dict, optional
        The git state to stamp the locks with (none: no stamp).

    Returns
    -------
    (list of str, int)
        One line per series that moved or new figure; the number of series that changed
        within their tolerance.
    """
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
        marks = {s["id"]: s["switching"] for s in (old or {}).get("series", [])
                 if "switching" in s}
        for s in new["series"]:
            if s["id"] in marks:
                s["switching"] = marks[s["id"]]
        if old is None:
            changes.append(f"figure {name}: new, {len(new['series'])} series locked")
        else:
            ours = {s["id"]: s for s in data["series"]}
            moved = [r for r in compare_figure(name, old, data, pointwise=True,
                                               check_stderr=False) if r.verdict != "pass"]
            implausible = {s["id"]: why for s in old["series"]
                           if (why := stderr_problem(s, ours.get(s["id"]), name))}
            moved_ids = {r.series for r in moved} | set(implausible)
            old_by_id = {s["id"]: s for s in old["series"]}
            kept = {s["id"] for s in new["series"] if s["id"] in old_by_id
                    and s["id"] not in moved_ids and any(
                        s.get(k) != old_by_id[s["id"]].get(k) for k in ("x", "y", "stderr"))}
            within += len(kept)
            if not moved_ids:
                continue
            for r in moved:
                where = f" at x = {r.worst_x:.6g}: {r.ours:.6g} (was {r.reference}, " \
                        f"tolerance {r.tolerance})" if r.ours is not None else f" ({r.note})"
                changes.append(f"figure {name}, {r.series}: moved{where}")
            for sid, why in implausible.items():
                if sid not in {r.series for r in moved}:
                    changes.append(f"figure {name}, {sid}: stored error bars implausible "
                                   f"({why.split('; fix')[0]}): re-locked from this run")
            for i, s in enumerate(new["series"]):
                if s["id"] in old_by_id and s["id"] not in moved_ids:
                    keep = dict(old_by_id[s["id"]])
                    if s["id"] in kept and old.get("locked") and "locked" not in keep:
                        keep["locked"] = old["locked"]
                    new["series"][i] = keep
        if state:       # the environment of the run whose figure data is locked
            new["locked"] = lock_stamp(state, rec.get("environment"))
        validate_reference(json.loads(json.dumps(new)), p, "figure_file")
        write_json(p, new)
    return changes, within
