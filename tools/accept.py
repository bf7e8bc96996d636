"""Re-locking the references to recorded results (``make accept``, ``make accept-quick``;
``python -m tools.accept [--quick --results DIR]``).

Only ``regression`` entries and figure series are re-locked, and only those that moved
beyond their tolerance (a change within it is counted, not locked: the lock keeps its value,
date and commit). Nothing is re-locked while a paper, claim or theory check fails or any
check is missing, from a dirty tree, or from results a dirty tree computed; no lock says
``"dirty": true``. A measured sensitivity whose range no longer holds the new value is
dropped and the tolerance it replaced restored.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from nite.errors import NiteError
from nite.pipeline import paths
from nite.pipeline.reference.__main__ import add_folders
from nite.pipeline.reference.checks import (
    Check,
    check_rows,
    compare_figure,
    default_run,
    stderr_problem,
)
from nite.pipeline.reference.data import (
    K_STDERR,
    ReferenceError,
    beside,
    format_value,
    is_number,
    load_figure_reference,
    load_reference,
    read_reference,
    validate_reference,
    value_tolerance,
)
from nite.pipeline.results import PROVENANCE_SUFFIX, git_state, load_figure_data, load_results
from tools._cli import failure_status

__all__ = ["accept", "accept_quick", "lock_figure", "lock_stamp", "write_json", "TOLERANCES",
           "main"]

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
#: the git state of ``require_clean=False`` (for the tests): the locks name no commit
NO_COMMIT = {"commit": None, "dirty": None}
QUICK_SOURCE = "regression, quick mode"
QUICK_NOTE = ("a quick-mode run is seeded and bit-identical on a rerun; rel 1e-6 (and abs "
              "1e-9 near zero) leave room only for floating-point reassociation across library "
              "versions; re-lock with make accept-quick")


def write_json(path: Path, data):
    """Write ``data`` as indented JSON through a temporary file beside ``path``."""
    paths.write_atomic(path, json.dumps(data, indent=2) + "\n")


def lock_stamp(state: dict, environment=None) -> dict:
    """The ``locked`` stamp of an entry: date, commit, ``"dirty": false`` when a commit is
    named, and the environment of the results being locked; refused for a dirty tree."""
    if state.get("dirty"):
        raise ReferenceError("accept: refusing to stamp a lock from a dirty tree (it would "
                             "name a commit that did not compute the numbers); fix: commit or "
                             "discard the changes, rerun make report, then make accept")
    commit = state.get("commit")
    return {"date": time.strftime("%Y-%m-%d"), "commit": commit,
            **({"dirty": False} if commit is not None else {}),
            **({"environment": environment} if isinstance(environment, dict) and environment
               else {})}


def _require_clean(root, results) -> dict[str, dict]:
    """The git state each notebook's locks name: the clean commit its provenance says
    computed its results. Refused for a dirty tree, and for results whose provenance is
    lost, unreadable (:func:`~nite.pipeline.results.load_results` reads it as ``{}``), dirty
    or names no commit: then nothing tells which code computed them."""
    state = git_state(Path(root) if root else paths.ROOT)
    if state["commit"] is None:
        raise ReferenceError("accept: not a git checkout, so no lock can name a commit; fix: "
                             "run it in a clone")
    if state["dirty"]:
        raise ReferenceError("accept: the working tree has uncommitted changes; fix: commit or "
                             "discard them, rerun make report, then make accept")
    states = {}
    for nb, rec in sorted(results.items()):
        prov = rec.get("provenance") if isinstance(rec.get("provenance"), dict) else {}
        commit = prov.get("commit")
        if prov.get("dirty"):
            why = f"were computed from a dirty tree (commit {str(commit)[:12]})"
        elif prov.get("dirty") is not False or not isinstance(commit, str) or not commit:
            why = (f"have no provenance naming the clean commit that computed them "
                   f"({nb}{PROVENANCE_SUFFIX}.json is missing, unreadable or incomplete)")
        else:
            states[nb] = {"commit": commit, "dirty": False}
            continue
        raise ReferenceError(f"accept: the results of {nb} {why}; fix: rerun make report from "
                             "a clean tree, then make accept")
    return states


def _relock(c: dict, key: str, new, stamp: dict) -> tuple[str, str]:
    """Re-lock ``c[key]`` to ``new`` if it moved beyond its tolerance: ("same" | "within",
    "") or ("moved", what changed), a sensitivity that did not see ``new`` dropped."""
    old = c[key]
    if new == old and type(new) is type(old):
        return "same", ""
    numbers = key == "value" and is_number(new) and is_number(old)
    tol, tol_text = value_tolerance(c, old) if numbers else (0.0, "exact")
    if numbers and abs(new - old) <= tol:
        return "within", ""
    if key == "value" and not is_number(new):
        raise ReferenceError(f"accept: {c['name']} recorded {format_value(new)}, not a finite "
                             "number, so it cannot be locked; fix: the notebook, then make "
                             "report")
    text = f"{format_value(old)} -> {format_value(new)}"
    if is_number(old) and is_number(new) and not isinstance(old, int):   # digits telling them apart
        text = next((f"{a} -> {b}" for d in range(6, 18)
                     if (a := f"{old:.{d}g}") != (b := f"{new:.{d}g}")), text)
    text += f" ({f'moved {new - old:+.3g}, ' if numbers else ''}tolerance {tol_text})"
    c[key], c["locked"] = new, stamp
    s = c.get("sensitivity")
    if s is not None and not s["min"] <= new <= s["max"]:
        back = s.get("replaces") or {"rel": 1e-6}
        c.pop("sensitivity")
        c.update(back)
        text += (" (its sensitivity was measured on other code: dropped, tolerance back to "
                 f"{', '.join(f'{k} {v:g}' for k, v in back.items())}; rerun make sensitivity)")
    return "moved", text


def _blockers(rows, what: str):
    """Refuse while a check accept never re-locks fails or is missing, or any is missing."""
    bad = [r for r in rows if r.verdict == "missing" or (r.verdict == "fail" and
                                                         r.kind != "regression")]
    if bad:
        shown = ", ".join(
            f"{r.notebook}.{r.name} ({r.kind}, {r.verdict.upper()}"
            + (f": {format_value(r.ours)} against {r.reference}" if r.verdict == "fail" else "")
            + ")" for r in bad[:6]) + (f" and {len(bad) - 6} more" if len(bad) > 6 else "")
        raise ReferenceError(f"{what}: refused: {len(bad)} checks fail or are missing that "
                             f"accept does not re-lock -- {shown}; fix: make them pass first "
                             "(make report, make check; a result no longer recorded needs its "
                             "entry removed by hand), then accept re-locks the regression values")


def _summary(what: str, moved: int, within: int) -> str:
    return (f"{what}: {moved} moved beyond their tolerance and re-locked"
            + (" (listed above)" if moved else "") + f"; {within} changed within their "
            "tolerance (last-place changes, counted, not re-locked: each lock keeps its value, "
            "date and commit)")


def accept(results_dir=None, reference_dir=None, notebooks_dir=None, figures_dir=None,
           figure_reference_dir=None, require_clean: bool = True, root=None) -> list[str]:
    """Re-lock every ``regression`` entry and figure series that moved beyond its tolerance;
    the lines say what moved (numbers, then curves), what was not accepted, and a summary.
    ``require_clean=False`` (for the tests) skips the check of ``root``'s git state."""
    figures_dir, figure_reference_dir = beside(results_dir, reference_dir, figures_dir,
                                               figure_reference_dir)
    d = Path(reference_dir or paths.REFERENCE)
    refs = load_reference(d, notebooks_dir)          # validate before touching anything
    results = load_results(results_dir)
    states = _require_clean(root, results) if require_clean else {}
    fdir = Path(figure_reference_dir or paths.FIGURE_REFERENCE)
    if not fdir.is_dir():       # a mistyped folder would take every figure as new, unchecked
        raise ReferenceError(f"accept: no figure reference folder {str(fdir)[:200]}; fix: give "
                             "the folder that holds the figure locks (to lock figures for the "
                             "first time, create it)")
    frefs = load_figure_reference(fdir, notebooks_dir) if any(fdir.glob("*.json")) else {}
    figs = load_figure_data(figures_dir)
    _blockers(check_rows(refs, results, notebooks_dir, d) + [
        Check(f["notebook"], f"figure {name}", "regression", verdict="missing")
        for name, f in frefs.items() if name not in figs
        and default_run(results.get(f["notebook"]), f["notebook"], notebooks_dir)], "accept")
    moved, notes, within = [], [], 0
    for nb, data in refs.items():
        rec = results.get(nb)
        if rec is None:
            continue
        if not default_run(rec, nb, notebooks_dir):
            notes.append(f"{nb}: ran in quick mode or with non-default parameters, nothing "
                         "accepted")
            continue
        stamp = lock_stamp(states.get(nb, NO_COMMIT), rec.get("environment"))
        before = len(moved)
        for c in data["checks"]:
            key = "value" if is_number(c.get("value")) else "equals" if "equals" in c else None
            if c["kind"] == "regression" and key and c["name"] in rec["results"]:
                how, text = _relock(c, key, rec["results"][c["name"]]["value"], stamp)
                within += how == "within"
                moved += [f"{nb}.{c['name']}: {text}"] if text else []
        if len(moved) > before:
            validate_reference(data, d / f"{nb}.json")
            write_json(d / f"{nb}.json", data)
    fig_moved, fig_within = _accept_figures(figs, frefs, fdir, results, notebooks_dir, states)
    return moved + fig_moved + notes + [_summary("accept", len(moved) + len(fig_moved),
                                                 within + fig_within)]


def accept_quick(results_dir, reference_dir=None, notebooks_dir=None, require_clean=True,
                 root=None) -> list[str]:
    """Lock ``data/reference/quick/<notebook>.json`` from a quick build's results: each
    number a ``value`` (rel 1e-6, abs 1e-9, or the abs/rel set by hand), each string and
    boolean an ``equals``, none of ``not_checked``; otherwise as :func:`accept`."""
    d = Path(reference_dir or paths.QUICK_REFERENCE)
    results = load_results(results_dir)
    if not results:
        raise ReferenceError(f"accept --quick: no results in {results_dir}; fix: pass the "
                             "results folder of a quick build")
    states = _require_clean(root, results) if require_clean else {}
    for nb, rec in sorted(results.items()):
        if not default_run(rec, nb, notebooks_dir, quick=True):
            raise ReferenceError(f"accept --quick: {nb} was not run in quick mode with its "
                                 "default parameters; fix: pass the results of a quick build")
    if d.is_dir() and all((d / f"{nb}.json").exists() for nb in paths.notebook_names(
            notebooks_dir)):
        refs = load_reference(d, notebooks_dir)       # validate before touching anything
        _blockers([r for r in check_rows(refs, results, notebooks_dir, d)
                   if r.kind != "regression"], "accept --quick")
    try:
        d.mkdir(exist_ok=True)                # a new folder, but never a mistyped tree
    except OSError as exc:
        raise ReferenceError(f"accept --quick: cannot make the folder {str(d)[:200]} "
                             f"({exc.strerror}); fix: give an existing folder") from None
    # every existing file read (bounded) and validated before the first one is written
    olds = {nb: read_reference(d / f"{nb}.json") if (d / f"{nb}.json").exists() else {}
            for nb in results}
    moved, within = [], 0
    for nb, rec in sorted(results.items()):
        p, old_data = d / f"{nb}.json", olds[nb]
        old = {c["name"]: c for c in old_data.get("checks", []) if c["kind"] == "regression"}
        checks = [c for c in old_data.get("checks", []) if c["kind"] != "regression"]
        unchecked = {e["name"] for e in old_data.get("not_checked", [])}
        stamp = lock_stamp(states.get(nb, NO_COMMIT), rec.get("environment"))
        for name, entry in rec["results"].items():
            v, prev = entry["value"], old.get(name, {})
            if name in unchecked or not (isinstance(v, bool | str) or is_number(v)):
                continue                   # checked through another result; lists, NaN
            # a number an entry checks exactly (equals, set by hand) stays exact
            key = "value" if is_number(v) and not is_number(prev.get("equals")) else "equals"
            if key in prev:
                c = dict(prev)
                how, text = _relock(c, key, v, stamp)
                within += how == "within"
            else:
                c = {"name": name, "kind": "regression", key: v,
                     **({"abs": 1e-9, "rel": 1e-6} if key == "value" else {}),
                     "source": QUICK_SOURCE, "note": prev.get("note", QUICK_NOTE),
                     "locked": stamp}
                was = format_value(prev.get("value", prev.get("equals"))) if prev else "new"
                how, text = "moved", f"{was} -> {format_value(v)}"
            moved += [f"quick/{nb}.{name}: {text}"] if how == "moved" else []
            checks.append(c)
        moved += [f"quick/{nb}.{name}: no longer recorded, dropped"
                  for name in sorted(set(old) - {c["name"] for c in checks})]
        data = {"notebook": nb, "mode": "quick", "checks": checks,
                **{k: old_data[k] for k in ("description", "not_checked") if k in old_data}}
        validate_reference(data, p)
        if data != old_data:
            write_json(p, data)
    return moved + [_summary("accept --quick", len(moved), within)]


def lock_figure(data: dict, source: str = "regression: nite's own figure data, locked by "
                                         "make accept") -> dict:
    """A figure reference from figure data: every series with its kind's :data:`TOLERANCES`."""
    series = []
    for s in data["series"]:
        tol = {k: v for k, v in TOLERANCES[s["kind"]].items()
               if k != "k_stderr" or "stderr" in s}
        series.append({**{k: s[k] for k in ("id", "label", "axes", "kind", "x", "y", "stderr",
                                            "downsampled") if k in s}, "tolerance": tol})
    return {"figure": data["figure"], "name": data["name"], "notebook": data["notebook"],
            "source": source, "series": series}


def _accept_figures(figs, frefs, d: Path, results, notebooks_dir, states):
    """Re-lock each figure that moved (series within tolerance keep their data and stamp,
    implausible error bars count as moved): the lines, and the count changed within it."""
    changes, within = [], 0
    for name, data in figs.items():
        nb, old = data.get("notebook"), frefs.get(name)
        if not nb or data.get("quick") or not default_run(results.get(nb), nb, notebooks_dir):
            continue
        new = lock_figure(data)
        if old is None:
            changes.append(f"figure {name}: new, {len(new['series'])} series locked")
        else:
            olds, ours = ({s["id"]: s for s in f["series"]} for f in (old, data))
            moved = {r.series: r for r in compare_figure(name, old, data, pointwise=True,
                                                         check_stderr=False)
                     if r.verdict != "pass"}
            bars = {sid: why for sid, s in olds.items() if sid not in moved
                    and (why := stderr_problem(s, ours.get(sid), name))}
            for i, s in enumerate(new["series"]):
                o = olds.get(s["id"])
                if o is not None and s["id"] not in moved and s["id"] not in bars:
                    if any(s.get(k) != o.get(k) for k in ("x", "y", "stderr")):
                        within += 1
                        o = {**o, "locked": old["locked"]} if old.get("locked") and \
                            "locked" not in o else o
                    new["series"][i] = o
                elif o is not None and "switching" in o:
                    s["switching"] = o["switching"]
            if not moved and not bars:
                continue
            changes += [f"figure {name}, {sid}: moved" + (
                f" at x = {r.worst_x:.6g}: {r.ours:.6g} (was {r.reference}, tolerance "
                f"{r.tolerance})" if r.ours is not None else f" ({r.note})")
                for sid, r in moved.items()]
            changes += [f"figure {name}, {sid}: stored error bars implausible "
                        f"({why.split('; fix')[0]}): re-locked from this run"
                        for sid, why in bars.items()]
        new["locked"] = lock_stamp(states.get(nb, NO_COMMIT), results[nb].get("environment"))
        validate_reference(new, d / f"{name}.json", "figure_file")
        write_json(d / f"{name}.json", new)
    return changes, within


def main(argv=None) -> int:
    """The command line on ``argv`` (default ``sys.argv[1:]``): exit 0 when re-locked (or
    nothing moved), 2 a refused accept or bad input (one line on stderr)."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m tools.accept",
                                 description="Re-lock the regression references to the "
                                             "recorded results.")
    add_folders(ap)
    ap.add_argument("--quick", action="store_true",
                    help="lock the quick-mode references (data/reference/quick) from the "
                         "results of a quick build (give --results)")
    ns = ap.parse_args(argv)
    try:
        if ns.quick and not ns.results:
            raise NiteError("accept --quick needs --results DIR (a quick build's results)")
        print("\n".join(accept_quick(ns.results, ns.reference, ns.notebooks) if ns.quick else
                        accept(ns.results, ns.reference, ns.notebooks, ns.figures,
                               ns.figure_reference)))
    except (NiteError, OSError) as exc:
        return failure_status("accept --quick" if ns.quick else "accept", exc)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
