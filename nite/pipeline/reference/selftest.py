"""The selftest: every check can fail (``python -m nite.pipeline.reference selftest``).

Hostile reference files (:data:`HOSTILE`, :data:`FIGURE_HOSTILE`) must be refused at load;
on the real recorded results, mutated in memory, every number check's result is moved past
its tolerance (or across its bound) and every curve check's series is moved, and each must
fail; a Monte Carlo reference moved by 15 % with inflated error bars must be refused; and
real changes of the science (:data:`REAL_CHANGES`, rerun in quick mode) must fail the quick
references. The untouched results must pass first. Every check counts; none is skipped.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ...errors import NiteError
from .. import paths
from ..results import load_figure_data, load_results
from .accept import beside
from .curves import compare_figure, run_figure_checks, series_tolerance
from .data import (
    FAILING,
    FLOOR_ULPS,
    ReferenceError,
    arr,
    format_value,
    is_number,
    load_figure_reference,
    load_reference,
    value_tolerance,
)
from .numbers import as_number, check_rows, run_checks

__all__ = ["selftest", "selftest_schema", "selftest_numbers", "selftest_figures",
           "selftest_figure_schema", "selftest_real_changes", "expect_refused", "HOSTILE",
           "FIGURE_HOSTILE", "REAL_CHANGES"]

#: hostile reference files the selftest feeds the loader: each must be refused (exit 2)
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
    path = ref_dir / f"{nb}.json"
    text = {"INF_TOL": ('"abs": 0.1', '"abs": Infinity'),
            "NAN_VALUE": ('"value": 1.0', '"value": NaN')}
    if case is None:
        shutil.rmtree(ref_dir)
    elif isinstance(case, str) and case in text:
        path.write_text(json.dumps({"notebook": nb, "checks": [good]}).replace(*text[case]))
    elif case == "DUPLICATE":
        path.write_text(json.dumps({"notebook": nb, "checks": [good, dict(good, abs=0.2)]}))
    elif case == "NOT_OBJECT":
        path.write_text(json.dumps({"notebook": nb, "checks": ["x"]}))
    elif not case or "checks" in case:
        path.write_text(json.dumps({**({"notebook": nb} if case else {}), **case}))
    else:
        c = dict(good)
        for k, v in case.items():
            if k == "drop":
                c.pop(v)
            elif v is None:
                c.pop(k)
            else:
                c[k] = v
        path.write_text(json.dumps({"notebook": nb, "checks": [c]}))


def expect_refused(src: Path, shown: str, spoil, load, what: str, ignore=()) -> str:
    """Copy the folder ``src`` to a temporary one, ``spoil(folder)`` it, and require
    ``load(folder)`` to raise a :class:`~.data.ReferenceError`.

    Parameters
    ----------
    src : path
        The reference folder.
    shown : str
        How the copy is named in the line returned.
    spoil, load : callable
        Each takes the copy's path.
    what : str
        The case's name.
    ignore : tuple of str
        Names not copied.

    Returns
    -------
    str
        The line saying it was refused, and how.

    Raises
    ------
    NiteError
        The damaged reference was accepted.
    """
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / Path(shown).name
        shutil.copytree(src, d, ignore=shutil.ignore_patterns(*ignore))
        spoil(d)
        try:
            load(d)
        except ReferenceError as exc:
            return f"{what}: refused -- {str(exc).replace(str(d), shown)}"
    raise NiteError(f"selftest: a reference with {what} was accepted")


def selftest_schema(reference_dir=None, notebooks_dir=None) -> list[str]:
    """Every :data:`HOSTILE` reference must be refused by the loader.

    Returns
    -------
    list of str
        One line per case.

    Raises
    ------
    NiteError
        A hostile reference was accepted.
    """
    src = Path(reference_dir) if reference_dir else paths.REFERENCE
    nb = sorted(load_reference(src, notebooks_dir))[0]
    return [expect_refused(src, "data/reference", lambda d, case=case: _hostile_files(d, nb, case),
                           lambda d: load_reference(d, notebooks_dir), what,
                           ignore=("figures", "quick"))
            for what, case in HOSTILE.items()]


def _mutation(c: dict, values: dict) -> tuple[object, str]:
    """The recorded value that must turn check ``c`` to "fail", and what was done: moved by
    10 tolerances, an exact value changed, a bound crossed (mirrored across it), |x| at 1.5
    x its abs_below. An expected failure is made to pass instead (which is drift).

    Raises
    ------
    NiteError
        The check's result is not a number the comparison could be moved by.
    """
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

    def operand(key):
        return as_number(values[c[key]]["value"]) if isinstance(c[key], str) else c[key]

    if "value" in c:
        ref = operand("value")
        tol = value_tolerance(c, ref)[0]
        if expect_fail:
            return ref, "set to its reference (a documented failure made to pass)"
        step = 10 * max(tol, FLOOR_ULPS * math.ulp(abs(ref)), 1e-300)
        return ref + math.copysign(step, (ours - ref) or 1.0), f"+10 x {tol:.3g}"
    if "abs_below" in c:
        f = 0.5 if expect_fail else 1.5
        return (math.copysign(f * c["abs_below"], ours or 1.0),
                f"|x| set to {f:g} x its bound {format_value(c['abs_below'])}")
    key = "less_than" if "less_than" in c else "greater_than"
    b = operand(key)
    side = (-1.0 if key == "less_than" else 1.0) * (1.0 if expect_fail else -1.0)
    # mirrored across the bound, as far from it as it was, never the bound itself
    step = abs(ours - b) or max(abs(b) * 1e-6, 1e-12)
    new = b + side * step
    new = new if new != b else b + side * max(abs(b) * 1e-6, 1e-12)
    return new, f"mirrored across its bound {format_value(b)} (now {format_value(new)})"


def selftest_numbers(refs: dict, results: dict, notebooks_dir=None, reference_dir=None
                     ) -> list[str]:
    """Mutate the recorded result of every number check, one at a time, in memory
    (:func:`~.numbers.check_rows`), and require that check to fail.

    Returns
    -------
    list of str
        One line per check.

    Raises
    ------
    NiteError
        A mutated check did not fail, or one could not be mutated or has no result.
    """
    lines = []
    for nb, ref in refs.items():
        rec = results.get(nb)
        for i, c in enumerate(ref["checks"]):
            label = f"{nb}.{c['name']} ({c['kind']}, checks[{i}])"
            if rec is None or c["name"] not in rec["results"]:
                raise NiteError(f"selftest: {label} has no recorded result to mutate: run make "
                                "report")
            new, how = _mutation(c, rec["results"])
            mutated = {**rec, "results": {**rec["results"], c["name"]: {
                **rec["results"][c["name"]], "value": new}}}
            rows = check_rows({nb: ref}, {nb: mutated}, notebooks_dir, reference_dir)
            if len(rows) != len(ref["checks"]) or rows[i].verdict != "fail":
                raise NiteError(f"selftest: {label} mutated ({how}) did not fail: "
                                f"{rows[i].verdict if len(rows) > i else 'no row'}; a check "
                                "that cannot fail is a defect")
            lines.append(f"{label}: {how} -> fail (as it must)")
    return lines


def _hostile_series(s: dict, case: dict) -> dict:
    s = dict(s, tolerance=dict(s["tolerance"]))
    y = arr(s["y"])
    scale = float(np.nanmax(np.abs(y))) if np.isfinite(y).any() else 0.0
    for k, v in case.items():
        if k == "stderr":
            s["stderr"] = [v] * len(s["y"])
        else:
            s["tolerance"][k] = 0.3 * scale + 1e-6 if v == "QUARTER" else v
    return s


def selftest_figure_schema(figure_reference_dir=None, notebooks_dir=None) -> list[str]:
    """Every :data:`FIGURE_HOSTILE` tolerance (on the first series of the first figure
    reference) must be refused by the loader.

    Returns
    -------
    list of str
        One line per case.

    Raises
    ------
    NiteError
        A hostile figure reference was accepted.
    """
    src = Path(figure_reference_dir) if figure_reference_dir else paths.FIGURE_REFERENCE
    name = sorted(load_figure_reference(src, notebooks_dir))[0]

    def spoil(d, case):
        data = json.loads((d / f"{name}.json").read_text())
        data["series"][0] = _hostile_series(data["series"][0], case)
        (d / f"{name}.json").write_text(json.dumps(data))

    return ["figure reference with " + expect_refused(
        src, "data/reference/figures", lambda d, case=case: spoil(d, case),
        lambda d: load_figure_reference(d, notebooks_dir), what)
        for what, case in FIGURE_HOSTILE.items()]


def _inflated_stderr(refs, figs, envs) -> list[str]:
    """A Monte Carlo reference (else an ensemble) moved by 15 % with its error bars inflated
    to 0.04 x max|y| must be refused (issue 17's attack)."""
    for kind in ("monte_carlo", "ensemble"):
        for fig, ref in refs.items():
            if fig not in figs:
                continue
            for j, s in enumerate(ref["series"]):
                if s["kind"] != kind or "k_stderr" not in s["tolerance"]:
                    continue
                big = 0.04 * float(np.nanmax(np.abs(arr(s["y"]))))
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


def selftest_figures(figures_dir=None, figure_reference_dir=None, results_dir=None,
                     notebooks_dir=None) -> list[str]:
    """Move every curve check's series, in a copy of its figure data, and require it to
    fail: a point-by-point series' middle point by 10 tolerances, a switching series'
    steady window by twice its ``mean_abs``. Also the hostile figure references and the
    inflated error bars.

    Returns
    -------
    list of str
        One line per case; the mutated series' lines end in "-> fail (as it must)".

    Raises
    ------
    NiteError
        A moved series passed, a series could not be moved, or the untouched data fails.
    """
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
    lines += _inflated_stderr(refs, figs, envs)
    for r in base:
        ref = refs[r.figure]
        ref_s = next(x for x in ref["series"] if x["id"] == r.series)
        data = dict(figs[r.figure], series=list(figs[r.figure]["series"]))
        k = next(j for j, x in enumerate(data["series"]) if x["id"] == r.series)
        s = data["series"][k]
        if r.kind == "figure:switching":
            sw = ref_s["switching"]
            data["series"][k] = dict(s, y=[y + 2 * sw["mean_abs"] if y is not None and
                                           sw["window"][0] <= x <= sw["window"][1] else y
                                           for x, y in zip(s["x"], s["y"], strict=True)])
            how, where = f"steady window shifted by {2 * sw['mean_abs']:g} (envelope)", None
        else:
            # the point nearest the middle with a number in both
            n = len(s["y"])
            where = next((i for i in sorted(range(n), key=lambda j: (abs(j - n // 2), j))
                          if s["y"][i] is not None and i < len(ref_s["y"])
                          and ref_s["y"][i] is not None), None)
            if where is None:
                raise NiteError(f"selftest: {r.name} has no point with a number in both the "
                                "figure data and the reference, so its check cannot fail; "
                                "fix: re-lock it with make accept")
            s = dict(s, y=list(s["y"]))
            s["y"][where] += 10 * max(float(series_tolerance(ref_s, s)[where]), 1e-9)
            data["series"][k] = s
            how = f"point {where} moved by 10 tolerances"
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


def _tolerance_number(text: str) -> float:
    """The number in a row's tolerance text (``±1e-07 (...)``), 0 if none."""
    try:
        return float(text.lstrip("±").split()[0])
    except (ValueError, IndexError):
        return 0.0


def selftest_real_changes(quick_reference_dir=None, notebooks_dir=None, jobs: int = 2,
                          cases=REAL_CHANGES) -> list[str]:
    """Rerun each notebook of ``cases`` in quick mode as is and with each change (into
    ``build/selftest``, removed afterwards): the run as is must pass its quick references,
    each changed run must fail a value check of them. A changed run's results are
    relabelled with the default parameters (a change made in the code leaves them as they
    were) and a name carrying the changed parameter gets the name it replaces.

    Parameters
    ----------
    quick_reference_dir, notebooks_dir : path, optional
        Default ``data/reference/quick``, ``notebooks``.
    jobs : int
        Runs at a time.
    cases : tuple
        As :data:`REAL_CHANGES`.

    Returns
    -------
    list of str
        One line per case.

    Raises
    ------
    NiteError
        A run as is does not pass, a changed run passes, or a case was not run.
    """
    from ..parameters import notebook_defaults
    from .sensitivity import run_members

    qdir = Path(quick_reference_dir) if quick_reference_dir else paths.QUICK_REFERENCE
    nbs = sorted({c[0] for c in cases})
    members = [(nb, "as-is", "as is", {}, {}) for nb in nbs]
    members += [(nb, f"change{i}", what, {}, params)
                for i, (nb, what, params, _) in enumerate(cases)]
    scratch = paths.BUILD / "selftest" / f"run-{os.getpid()}"
    try:
        got, _ = run_members(members, True, scratch, jobs, notebooks_dir, say=lambda _: None)
        lines = []
        for (nb, tag, what, _, _), results in zip(members, got, strict=True):
            case = None if tag == "as-is" else cases[int(tag[len("change"):])]
            for new, old in (case[3] if case else {}).items():
                results = {k.replace(new, old): v for k, v in results.items()}
            d = scratch / "check" / nb / tag
            d.mkdir(parents=True)
            params = {k: v for k, v in notebook_defaults(nb, notebooks_dir).items()
                      if k not in ("results_dir", "figures_dir")}
            (d / f"{nb}.json").write_text(json.dumps(
                {"notebook": nb, "params": {**params, "quick": True}, "results": results}))
            rows = [r for r in run_checks(d, qdir, notebooks_dir) if r.notebook == nb]
            if not rows:
                raise NiteError(f"selftest: {nb} has no quick checks; the case {what} checks "
                                "nothing")
            if case is None:
                bad = [r for r in rows if r.verdict in FAILING]
                if bad:
                    raise NiteError(f"selftest: {nb} as is does not pass its quick references "
                                    f"({bad[0].name}: {bad[0].verdict}); the real-change cases "
                                    "would prove nothing: fix the references first")
                continue
            failed = [r for r in rows if r.verdict == "fail" and r.difference is not None]
            if not failed:
                raise NiteError(f"selftest: {what} passed every quick check of {nb}")

            def ratio(r):
                tol = _tolerance_number(r.tolerance)
                return abs(r.difference) / tol if tol else math.inf

            worst = max(failed, key=ratio)
            lines.append(f"real change, {what}: {len(failed)} of {len(rows)} checks of "
                         f"quick/{nb} fail (as they must); {worst.name} moved "
                         f"{worst.difference:+.3g}, {ratio(worst):.3g} x its tolerance "
                         f"{worst.tolerance}")
        if len(lines) != len(cases):
            raise NiteError(f"selftest: {len(cases) - len(lines)} real-change cases were not "
                            "run")
        return lines
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        with contextlib.suppress(OSError):
            scratch.parent.rmdir()


def selftest(results_dir=None, reference_dir=None, notebooks_dir=None, figures_dir=None,
             figure_reference_dir=None, real_changes: bool = True) -> list[str]:
    """Show that the checks can fail (the module docstring); the last line counts the
    checks mutated and caught, which must be every check loaded.

    Parameters
    ----------
    results_dir, reference_dir, notebooks_dir, figures_dir, figure_reference_dir : path
        Default the project's (figure folders: :func:`~.accept.beside`).
    real_changes : bool
        Also rerun the :data:`REAL_CHANGES` (notebook runs).

    Returns
    -------
    list of str
        One line per case.

    Raises
    ------
    NiteError
        A case that should have been caught passed, a check was skipped, or the real
        results do not pass.
    """
    figures_dir, figure_reference_dir = beside(results_dir, reference_dir, figures_dir,
                                               figure_reference_dir)
    src = Path(results_dir) if results_dir else paths.RESULTS
    base = run_checks(src, reference_dir, notebooks_dir)
    bad = [r for r in base if r.verdict in FAILING or r.verdict == "n/a"]
    if bad:
        raise NiteError(f"selftest needs passing results of the default parameters first "
                        f"({bad[0].notebook}.{bad[0].name} is {bad[0].verdict}): run `make "
                        "report` and `make check`")
    lines = selftest_schema(reference_dir, notebooks_dir)
    refs = load_reference(reference_dir, notebooks_dir)
    numbers = selftest_numbers(refs, load_results(src), notebooks_dir, reference_dir)
    curves = selftest_figures(figures_dir, figure_reference_dir, src, notebooks_dir)
    figs = run_figure_checks(figures_dir, figure_reference_dir, src, notebooks_dir)
    caught = [ln for ln in curves if ln.endswith("-> fail (as it must)")]
    if len(numbers) != len(base) or len(caught) != len(figs):
        raise NiteError(f"selftest: {len(numbers)} of {len(base)} number checks and "
                        f"{len(caught)} of {len(figs)} curve checks were mutated; every check "
                        "must be")
    lines += numbers + curves
    if real_changes:
        lines += selftest_real_changes(None if reference_dir is None else
                                       Path(reference_dir) / "quick", notebooks_dir)
    lines.append(f"selftest: {len(numbers) + len(caught)} checks mutated and caught, of "
                 f"{len(base) + len(figs)} loaded ({len(numbers)} number checks, "
                 f"{len(caught)} curve checks); none skipped")
    return lines
