"""The selftest: every check can fail (``python -m tools.selftest``, run by CI).

Hostile reference files (:data:`HOSTILE`, :data:`FIGURE_HOSTILE`) must be refused at load;
on the real recorded results, mutated in memory, every number check's result is moved past
its tolerance (or across its bound) and every curve check's series is moved, and each must
fail; a Monte Carlo reference moved by 15 % with inflated error bars must be refused; and
real changes of the science (:data:`REAL_CHANGES`, rerun in quick mode) must fail the quick
references. The untouched results must pass first. Every check counts; none is skipped.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path

from nite.errors import NiteError
from nite.pipeline import paths
from nite.pipeline.build import _signals_interrupt
from nite.pipeline.reference.__main__ import add_folders
from nite.pipeline.reference.checks import (
    as_number,
    check_rows,
    compare_figure,
    run_checks,
    run_figure_checks,
    series_tolerance,
)
from nite.pipeline.reference.data import (
    FAILING,
    FLOOR_ULPS,
    ReferenceError,
    beside,
    format_value,
    is_number,
    load_figure_reference,
    load_reference,
    series_scale,
    value_tolerance,
)
from nite.pipeline.results import load_figure_data, load_results
from tools._cli import failure_status

__all__ = ["selftest", "main", "HOSTILE", "FIGURE_HOSTILE", "REAL_CHANGES"]

#: hostile reference files: each must be refused (exit 2). A dict edits one good check
#: (``drop``: a key removed, None: that key removed); a string names a whole-file case
HOSTILE = {
    "missing folder": None,
    "empty object": {},
    "no checks": {"checks": []},
    "infinite tolerance": "INF_TOL",
    "NaN value": "NAN_VALUE",
    "negative tolerance": {"abs": -1.0},
    "unknown kind": {"kind": "guess"},
    "unknown comparison": {"roughly": 1.0},
    "no comparison": {"drop": "value", "abs": None},
    "two comparisons": {"equals": 1.0},
    "value of the wrong type": {"value": [1, 2]},
    "tolerance of the wrong type": {"abs": "tiny"},
    "check that is not an object": "NOT_OBJECT",
    "no source": {"drop": "source"},
    "expected failure without why": {"expect": "fail"},
    "value without tolerance": {"drop": "abs"},
    # finite tolerances that cannot fail in practice (and the same check twice)
    "absurd abs": {"abs": 1e308},
    "absurd rel": {"drop": "abs", "rel": 1e300},
    "rel above the cap": {"drop": "abs", "rel": 0.3},
    "abs above a quarter of the value": {"value": 2.0, "abs": 0.6},
    "absurd abs_below": {"drop": "value", "abs": None, "abs_below": 1e300},
    "abs_below above the file's scale": {"drop": "value", "abs": None, "abs_below": 0.3},
    "the same check twice": "DUPLICATE",
}

#: hostile figure-reference tolerances (on the first series of the first figure)
FIGURE_HOSTILE = {
    "absurd abs": {"abs": 1e300},
    "absurd rel": {"rel": 1e300},
    "rel above the cap": {"rel": 0.3},
    "abs above a quarter of the curve": {"abs": "QUARTER"},
    "absurd k_stderr": {"k_stderr": 1e300},
    "k_stderr above the cap": {"k_stderr": 11.0},
    "absurd standard errors": {"k_stderr": 5.0, "stderr": 1e300},
}

#: real changes the check must catch on any machine: (notebook, what, the papermill
#: parameters that make it, {recorded name: the name it replaces}), run in quick mode
#: against data/reference/quick. The BLDC plant gain is no case: the DOB makes the steady
#: state blind to it, which is the disturbance observer doing its job
REAL_CHANGES = (
    ("05_bldc", "BLDC speed reference 2000 -> 2020 rpm (+1 %)", {"reference_rpm": 2020.0},
     {}),
    ("05_bldc", "BLDC load 7 -> 7.07 V (+1 %)", {"loads": [7.07, 8.5]},
     {"_7.07V": "_7V"}),
    ("01_motivation", "noise level sigma 0.04 -> 0.0404 (+1 %)", {"sigma": 0.0404}, {}),
)


def _hostile_files(ref_dir: Path, nb: str, case):
    """Spoil ``ref_dir/<nb>.json`` with one :data:`HOSTILE` case."""
    good = {"name": "x", "kind": "paper", "value": 1.0, "abs": 0.1, "source": "p. 1"}
    if case is None:
        return shutil.rmtree(ref_dir)
    if isinstance(case, str):
        data = {"notebook": nb, "checks": {"DUPLICATE": [good, dict(good, abs=0.2)],
                                           "NOT_OBJECT": ["x"]}.get(case, [good])}
    elif not case or "checks" in case:
        data = {**({"notebook": nb} if case else {}), **case}
    else:
        c = dict(good)
        for k, v in case.items():
            if k == "drop" or v is None:
                c.pop(v if k == "drop" else k)
            else:
                c[k] = v
        data = {"notebook": nb, "checks": [c]}
    text = json.dumps(data)
    for key, old, new in (("INF_TOL", '"abs": 0.1', '"abs": Infinity'),
                          ("NAN_VALUE", '"value": 1.0', '"value": NaN')):
        text = text.replace(old, new) if case == key else text
    (ref_dir / f"{nb}.json").write_text(text)


def _hostile_series(s: dict, case: dict) -> dict:
    """Series ``s`` spoiled with one :data:`FIGURE_HOSTILE` case."""
    s = dict(s, tolerance=dict(s["tolerance"]))
    for k, v in case.items():
        if k == "stderr":
            s["stderr"] = [v] * len(s["y"])
        else:
            s["tolerance"][k] = 0.3 * series_scale(s) + 1e-6 if v == "QUARTER" else v
    return s


def _refused(src: Path, shown: str, cases: dict, spoil, load, ignore=()) -> list[str]:
    """Each case spoils a copy of ``src``, which ``load`` must refuse: one line per case."""
    lines = []
    for what, case in cases.items():
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp) / Path(shown).name
            shutil.copytree(src, d, ignore=shutil.ignore_patterns(*ignore))
            spoil(d, case)
            try:
                load(d)
            except ReferenceError as exc:
                lines.append(f"{what}: refused -- {str(exc).replace(str(d), shown)}")
                continue
        raise NiteError(f"selftest: a reference with {what} was accepted")
    return lines


def _mutation(c: dict, values: dict) -> tuple[object, str]:
    """The recorded value that must fail ``c`` (an expected failure: pass), and what it did."""
    name, expect_fail = c["name"], c.get("expect") == "fail"
    ours = as_number(values[name]["value"])
    if "equals" in c:
        v = c["equals"]
        if expect_fail:
            return v, "set to its exact value"
        new = (not v if isinstance(v, bool) else f"{v} (mutated)" if isinstance(v, str)
               else v + max(1.0, abs(v)) if is_number(v) else 0.0)
        return new, f"{format_value(v)} changed to {format_value(new)} (exact)"
    if not is_number(ours):
        raise NiteError(f"selftest: cannot mutate {name}: its recorded value "
                        f"{format_value(ours)} is not a finite number")
    key = next(k for k in ("value", "abs_below", "less_than", "greater_than") if k in c)
    ref = as_number(values[c[key]]["value"]) if isinstance(c[key], str) else c[key]
    if key == "value":
        if expect_fail:
            return ref, "set to its reference (a documented failure made to pass)"
        tol = value_tolerance(c, ref)[0]
        step = 10 * max(tol, FLOOR_ULPS * math.ulp(abs(ref)), 1e-300)
        return ref + math.copysign(step, (ours - ref) or 1.0), f"+10 x {tol:.3g}"
    if key == "abs_below":
        f = 0.5 if expect_fail else 1.5
        return math.copysign(f * ref, ours or 1.0), f"|x| set to {f:g} x its bound " \
                                                    f"{format_value(ref)}"
    side = (-1.0 if key == "less_than" else 1.0) * (1.0 if expect_fail else -1.0)
    # mirrored across the bound, as far from it as it was, never the bound itself
    new = ref + side * (abs(ours - ref) or max(abs(ref) * 1e-6, 1e-12))
    new = new if new != ref else ref + side * max(abs(ref) * 1e-6, 1e-12)
    return new, f"mirrored across its bound {format_value(ref)} (now {format_value(new)})"


def _numbers(refs: dict, results: dict, notebooks_dir, reference_dir) -> list[str]:
    """Every number check's result mutated in memory, one at a time, must fail it."""
    lines = []
    for nb, ref in refs.items():
        rec = results.get(nb)
        for i, c in enumerate(ref["checks"]):
            label = f"{nb}.{c['name']} ({c['kind']}, checks[{i}])"
            if rec is None or c["name"] not in rec["results"]:
                raise NiteError(f"selftest: {label} has no recorded result to mutate: run make "
                                "report")
            new, how = _mutation(c, rec["results"])
            values = {**rec["results"], c["name"]: {**rec["results"][c["name"]], "value": new}}
            rows = check_rows({nb: ref}, {nb: {**rec, "results": values}}, notebooks_dir,
                              reference_dir)
            if rows[i].verdict != "fail":
                raise NiteError(f"selftest: {label} mutated ({how}) did not fail: "
                                f"{rows[i].verdict}; a check that cannot fail is a defect")
            lines.append(f"{label}: {how} -> fail (as it must)")
    return lines


def _inflated_stderr(refs, figs, envs) -> list[str]:
    """A Monte Carlo (else ensemble) reference moved 15 % with inflated bars is refused."""
    found = [(fig, j, s) for kind in ("monte_carlo", "ensemble") for fig in refs if fig in figs
             for j, s in enumerate(refs[fig]["series"])
             if s["kind"] == kind and "k_stderr" in s["tolerance"]]
    if not found:
        return []
    fig, j, s = found[0]
    series = list(refs[fig]["series"])
    series[j] = dict(s, y=[None if y is None else 1.15 * y for y in s["y"]],
                     stderr=[0.04 * series_scale(s)] * len(s["y"]))
    try:
        rows = compare_figure(fig, dict(refs[fig], series=series), figs[fig],
                              environment=envs[fig])
    except ReferenceError as exc:
        return [f"figure reference {fig} with {s['id']} moved by 15 % and its error bars "
                f"inflated to 0.04 x max|y|: refused -- {exc}"]
    verdict = next(r.verdict for r in rows if r.series == s["id"])
    raise NiteError(f"selftest: {fig}, {s['id']} moved by 15 % with inflated error bars was "
                    f"not refused (verdict {verdict})")


def _figures(figures_dir, figure_reference_dir, results_dir, notebooks_dir):
    """The figure cases of the module docstring: the lines, and the number of curve checks
    (a series' middle point moved 10 tolerances, a switching window 2 x ``mean_abs``)."""
    src = Path(figure_reference_dir or paths.FIGURE_REFERENCE)
    refs = load_figure_reference(src, notebooks_dir)
    name = sorted(refs)[0]

    def spoil(d, case):
        data = json.loads((d / f"{name}.json").read_text())
        data["series"][0] = _hostile_series(data["series"][0], case)
        (d / f"{name}.json").write_text(json.dumps(data))

    lines = ["figure reference with " + line for line in _refused(
        src, "data/reference/figures", FIGURE_HOSTILE, spoil,
        lambda d: load_figure_reference(d, notebooks_dir))]
    base = run_figure_checks(figures_dir, figure_reference_dir, results_dir, notebooks_dir)
    if bad := [r for r in base if r.verdict != "pass"]:
        raise NiteError(f"selftest needs passing figure data of the default parameters first "
                        f"({bad[0].name} is {bad[0].verdict}): run make report and make check")
    figs, results = load_figure_data(figures_dir), load_results(results_dir)
    envs = {fig: (results.get(refs[fig]["notebook"]) or {}).get("environment") for fig in refs}
    lines += _inflated_stderr(refs, figs, envs)
    for r in base:
        ref_s = next(x for x in refs[r.figure]["series"] if x["id"] == r.series)
        data = dict(figs[r.figure], series=[dict(x, y=list(x["y"]))
                                            for x in figs[r.figure]["series"]])
        s = next(x for x in data["series"] if x["id"] == r.series)
        if r.kind == "figure:switching":
            sw = ref_s["switching"]
            s["y"] = [y + 2 * sw["mean_abs"] if y is not None and
                      sw["window"][0] <= x <= sw["window"][1] else y
                      for x, y in zip(s["x"], s["y"], strict=True)]
            how, where = f"steady window shifted by {2 * sw['mean_abs']:g} (envelope)", None
        else:                                 # the point nearest the middle, a number in both
            n = len(s["y"])
            where = next((i for i in sorted(range(n), key=lambda j: (abs(j - n // 2), j))
                          if s["y"][i] is not None and i < len(ref_s["y"])
                          and ref_s["y"][i] is not None), None)
            if where is None:
                raise NiteError(f"selftest: {r.name} has no point with a number in both the "
                                "figure data and the reference, so its check cannot fail; "
                                "fix: re-lock it with make accept")
            s["y"][where] += 10 * max(float(series_tolerance(ref_s, s)[where]), 1e-9)
            how = f"point {where} moved by 10 tolerances"
        try:
            hit = [x for x in compare_figure(r.figure, refs[r.figure], data,
                                             environment=envs[r.figure]) if x.series == r.series]
        except ReferenceError as exc:
            raise NiteError(f"selftest: moving {r.name} raised instead of failing: {exc}") \
                from None
        if not hit or hit[0].verdict != "fail" or (where is not None and
                                                   hit[0].worst_index != where):
            raise NiteError(f"selftest: {r.name}: {how} did not fail the curve check; a check "
                            "that cannot fail is a defect")
        lines.append(f"figure {r.figure}, {r.series}: {how} -> fail (as it must)")
    return lines, len(base)


def _ratio(row) -> float:
    """A failed row's difference over the number in its tolerance text (``±1e-07 (...)``)."""
    try:
        tol = float(row.tolerance.lstrip("±").split()[0])
    except (ValueError, IndexError):
        tol = 0.0
    return abs(row.difference) / tol if tol else math.inf


def _real_changes(quick_reference_dir=None, notebooks_dir=None, jobs: int = 2,
                  cases=REAL_CHANGES) -> list[str]:
    """Each notebook of ``cases`` in quick mode as is must pass its quick references, each
    change must fail one; a changed run is relabelled with the default parameters (as a
    change of the code would leave them) and its names with the names they replace."""
    from nite.pipeline.parameters import notebook_defaults
    from tools.sensitivity import run_members

    qdir = Path(quick_reference_dir or paths.QUICK_REFERENCE)
    refs = load_reference(qdir, notebooks_dir)
    as_is = sorted({c[0] for c in cases})
    members = [(nb, "as-is", "as is", {}, {}) for nb in as_is] + [
        (nb, f"change{i}", what, {}, params) for i, (nb, what, params, _) in enumerate(cases)]
    paths.remove_dead(paths.BUILD / "selftest", "run-")     # what a killed run left
    scratch = paths.BUILD / "selftest" / f"run-{os.getpid()}.d"
    got, _ = run_members(members, True, scratch, jobs, notebooks_dir, say=lambda _: None)
    lines = []
    for (nb, _, what, _, _), case, results in zip(members, [None] * len(as_is) + list(cases),
                                                  got, strict=True):
        for new, old in (case[3] if case else {}).items():
            results = {k.replace(new, old): v for k, v in results.items()}
        params = {k: v for k, v in notebook_defaults(nb, notebooks_dir).items()
                  if k not in ("results_dir", "figures_dir")}
        rows = check_rows({nb: refs[nb]}, {nb: {"params": {**params, "quick": True},
                                                "results": results}}, notebooks_dir, qdir)
        bad = [r for r in rows if r.verdict in FAILING]
        if case is None:
            if bad or not rows:
                raise NiteError(f"selftest: {nb} as is does not pass its quick references "
                                f"({bad[0].name if bad else 'no checks'}); the real-change "
                                "cases would prove nothing: fix the references first")
            continue
        failed = [r for r in bad if r.verdict == "fail" and r.difference is not None]
        if not failed:
            raise NiteError(f"selftest: {what} passed every quick check of {nb}")
        worst = max(failed, key=_ratio)
        lines.append(f"real change, {what}: {len(failed)} of {len(rows)} checks of quick/{nb} "
                     f"fail (as they must); {worst.name} moved {worst.difference:+.3g}, "
                     f"{_ratio(worst):.3g} x its tolerance {worst.tolerance}")
    return lines


def selftest(results_dir=None, reference_dir=None, notebooks_dir=None, figures_dir=None,
             figure_reference_dir=None, real_changes: bool = True) -> list[str]:
    """Show that every check can fail (the module docstring), one line per case, the last
    counting the checks caught; a :class:`~nite.errors.NiteError` if a case is not caught or
    the results do not pass. ``real_changes=False`` skips the runs of :data:`REAL_CHANGES`."""
    figures_dir, figure_reference_dir = beside(results_dir, reference_dir, figures_dir,
                                               figure_reference_dir)
    src = Path(results_dir or paths.RESULTS)
    base = run_checks(src, reference_dir, notebooks_dir)
    if bad := [r for r in base if r.verdict in FAILING or r.verdict == "n/a"]:
        raise NiteError(f"selftest needs passing results of the default parameters first "
                        f"({bad[0].notebook}.{bad[0].name} is {bad[0].verdict}): run `make "
                        "report` and `make check`")
    rdir = Path(reference_dir or paths.REFERENCE)
    refs = load_reference(rdir, notebooks_dir)
    lines = _refused(rdir, "data/reference", HOSTILE,
                     lambda d, case: _hostile_files(d, sorted(refs)[0], case),
                     lambda d: load_reference(d, notebooks_dir), ignore=("figures", "quick"))
    numbers = _numbers(refs, load_results(src), notebooks_dir, reference_dir)
    curves, n_figs = _figures(figures_dir, figure_reference_dir, src, notebooks_dir)
    caught = [ln for ln in curves if ln.endswith("-> fail (as it must)")]
    if len(numbers) != len(base) or len(caught) != n_figs:
        raise NiteError(f"selftest: {len(numbers)} of {len(base)} number checks and "
                        f"{len(caught)} of {n_figs} curve checks were mutated; every check "
                        "must be")
    lines += numbers + curves
    if real_changes:
        lines += _real_changes(rdir / "quick" if reference_dir else None, notebooks_dir)
    return lines + [f"selftest: {len(numbers) + len(caught)} checks mutated and caught, of "
                    f"{len(base) + n_figs} loaded ({len(numbers)} number checks, "
                    f"{len(caught)} curve checks); none skipped"]


def main(argv=None) -> int:
    """The command line on ``argv`` (default ``sys.argv[1:]``): exit 0 every case caught,
    2 a case not caught, results that do not pass, or bad input (one line on stderr)."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m tools.selftest",
                                 description="Show that every drift check can fail.")
    add_folders(ap)
    ns = ap.parse_args(argv)
    try:
        with _signals_interrupt():      # SIGTERM too ends it by its clean-ups, in one line
            lines = selftest(ns.results, ns.reference, ns.notebooks, ns.figures,
                             ns.figure_reference)
    except (NiteError, OSError, KeyboardInterrupt) as exc:
        return failure_status("selftest", exc, "its runs were stopped and their scratch "
                              "folder removed")
    print("\n".join(lines) + f"\nselftest: all {len(lines) - 1} cases were caught "
          "(hostile references refused, every check mutated failed) and the recorded "
          "results passed")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
