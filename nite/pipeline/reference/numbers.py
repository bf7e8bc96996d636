"""Number checks: each recorded result against its reference entry (``make check``).

A check has a ``kind``: ``paper`` (a number the paper states, ``source`` gives where),
``claim`` (a statement of the paper as an inequality), ``theory`` (nite's prediction against
nite's simulation) or ``regression`` (this project's own locked number, which ``make
accept`` re-locks). It compares with ``value`` (within ``abs`` + ``rel``·|value|, or a
measured ``sensitivity``), ``equals``, ``less_than``/``greater_than`` (a number or another
result's name) or ``abs_below``. ``"expect": "fail"`` with a ``why`` records a claim this
reproduction does not reproduce ("not reproduced"; a pass is drift). Results of non-default
parameters, or of the other mode (quick/full), are "n/a". Zero checks is a failure.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from ...errors import NiteError
from .. import paths
from ..parameters import non_default_params
from ..results import load_results
from .data import (
    FAILING,
    ReferenceError,
    format_value,
    load_reference,
    tolerance_problem,
    value_tolerance,
)

__all__ = ["Check", "run_checks", "check_rows", "environment_notes", "verdict_exit_code",
           "format_table"]


@dataclass
class Check:
    """One row of the check table."""

    notebook: str
    name: str
    kind: str
    ours: object
    reference: str
    tolerance: str
    difference: float | None
    verdict: str          # "pass", "fail", "n/a", "missing", "not reproduced"
    source: str
    note: str = ""
    #: the entry's lock stamp (date, commit, environment), if it has one
    locked: dict | None = None


def as_number(x):
    """A recorded value with ``"inf"``/``"-inf"`` (how results store them) as floats."""
    return float(x) if isinstance(x, str) and x in ("inf", "-inf") else x


def _compare(c: dict, values: dict):
    """(passed, reference text, tolerance text, difference)."""
    name = c["name"]
    ours = as_number(values[name]["value"])

    def other(ref):
        if isinstance(ref, str):
            if ref not in values:
                raise KeyError(ref)
            return as_number(values[ref]["value"]), f"{ref} = {format_value(values[ref]['value'])}"
        return ref, format_value(ref)

    if "equals" in c:
        return ours == c["equals"], format_value(c["equals"]), "exact", None
    if ours is None or isinstance(ours, (bool, str)):
        return False, "a number", "", None
    if "value" in c:
        ref, text = other(c["value"])
        if isinstance(c["value"], str):
            problem = tolerance_problem(c, ref if isinstance(ref, (int, float)) and
                                        math.isfinite(ref) else None)
            if problem:
                raise ReferenceError(f"checks entry {name!r} (against {c['value']} = "
                                     f"{format_value(ref)}): {problem}")
        if ref is None or isinstance(ref, (bool, str)):
            return False, text, "", None
        tol, tol_text = value_tolerance(c, ref)
        return abs(ours - ref) <= tol, text, tol_text, ours - ref
    if "abs_below" in c:
        return (abs(ours) < c["abs_below"], f"|x| < {format_value(c['abs_below'])}", "bound",
                abs(ours))
    if "less_than" in c:
        ref, text = other(c["less_than"])
        return ours < ref, f"< {text}", "bound", ours - ref
    ref, text = other(c["greater_than"])
    return ours > ref, f"> {text}", "bound", ours - ref


def run_checks(results_dir=None, reference_dir=None, notebooks_dir=None) -> list[Check]:
    """Compare every recorded result with its reference.

    A reference file with ``"mode": "quick"`` applies to results run with ``quick = True``;
    any other to full runs with the default parameters.

    Parameters
    ----------
    results_dir, reference_dir, notebooks_dir : path, optional
        Default ``reports/results``, ``data/reference``, ``notebooks``.

    Returns
    -------
    list of Check

    Raises
    ------
    ReferenceError
        The reference data fails validation, or no check was loaded.
    """
    refs = load_reference(reference_dir, notebooks_dir)
    rows = check_rows(refs, load_results(results_dir), notebooks_dir, reference_dir)
    if not rows:
        raise ReferenceError(f"no checks loaded from {reference_dir or paths.REFERENCE}; fix: "
                             "a drift check that checks nothing cannot pass")
    return rows


def check_rows(refs: dict, results: dict, notebooks_dir=None, reference_dir=None
               ) -> list[Check]:
    """:func:`run_checks` on references already loaded and results already read (the
    selftest feeds it mutated results in memory).

    Parameters
    ----------
    refs : dict
        By notebook, as :func:`~nite.pipeline.reference.load_reference` returns them.
    results : dict
        By notebook, as :func:`~nite.pipeline.results.load_results` returns them.
    notebooks_dir, reference_dir : path, optional
        For the default parameters and for naming the file in errors.

    Returns
    -------
    list of Check
        One row per check, in each file's order.

    Raises
    ------
    ReferenceError
        A by-name comparison's tolerance exceeds its cap at the recorded value.
    """
    rows = []
    for nb, ref in refs.items():
        rec = results.get(nb)
        quick_ref = ref.get("mode") == "quick"
        changed = non_default_params(nb, rec["params"], notebooks_dir) if rec else {}
        if rec and bool(rec["params"].get("quick")) != quick_ref:
            changed = {"quick": (rec["params"].get("quick"), quick_ref)}
        for c in ref["checks"]:
            src = c["source"]
            note = f"not reproduced: {c['why']}" if c.get("expect") == "fail" else \
                c.get("note", "")
            base = dict(notebook=nb, name=c["name"], kind=c["kind"], note=note,
                        source=src if isinstance(src, str) else json.dumps(src),
                        locked=c.get("locked"))
            if rec is None or c["name"] not in rec["results"]:
                rows.append(Check(**base, ours=None, reference="", tolerance="",
                                  difference=None, verdict="n/a" if changed else "missing"))
                continue
            try:
                ok, ref_text, tol_text, diff = _compare(c, rec["results"])
            except ReferenceError as exc:
                where = Path(reference_dir or paths.REFERENCE) / f"{nb}.json"
                raise ReferenceError(f"{where}: {exc}") from None
            except KeyError as exc:
                ok, ref_text, tol_text, diff = False, f"missing result {exc}", "", None
            if changed:
                verdict = "n/a"
            elif c.get("expect") == "fail":
                # a documented non-reproduction: failing is expected, passing is news
                verdict = "fail" if ok else "not reproduced"
                if ok:
                    base["note"] = "expected to fail (documented non-reproduction) but passed: " \
                                   "review the entry"
            else:
                verdict = "pass" if ok else "fail"
            rows.append(Check(**base, ours=rec["results"][c["name"]]["value"],
                              reference=ref_text, tolerance=tol_text, difference=diff,
                              verdict=verdict))
    return rows


def _lock_environment(rows) -> dict | None:
    """The environment of the newest lock stamp among ``rows`` that records one."""
    stamps = [r.locked for r in rows if isinstance(getattr(r, "locked", None), dict)
              and isinstance(r.locked.get("environment"), dict)]
    return max(stamps, key=lambda s: str(s.get("date", "")))["environment"] if stamps else None


def environment_notes(rows, results_dir=None) -> list[str]:
    """For each notebook with a failing check, one line: whether the environment of its
    results differs from its lock's, and how, so a platform difference tells itself
    from a code change.

    The lock's environment is that of the newest stamp among the notebook's failing checks
    that records one, else among all its checks.

    Parameters
    ----------
    rows : list of Check or FigureCheck
    results_dir : path, optional
        Default ``reports/results``.

    Returns
    -------
    list of str
    """
    from ...environment import describe_difference

    bad_nbs = sorted({r.notebook for r in rows if r.verdict in FAILING})
    if not bad_nbs:
        return []
    try:
        results = load_results(results_dir)
    except NiteError:
        results = {}
    out = []
    for nb in bad_nbs:
        mine = [r for r in rows if r.notebook == nb]
        locked = _lock_environment([r for r in mine if r.verdict in FAILING]) or \
            _lock_environment(mine)
        now = (results.get(nb) or {}).get("environment")
        if locked is None:
            out.append(f"{nb}: the lock records no environment; re-lock with make accept to "
                       "record one")
        elif nb not in results:
            out.append(f"{nb}: no results recorded, so no environment to compare with the "
                       "lock's; run make report")
        elif not isinstance(now, dict):
            out.append(f"{nb}: its results record no environment (written by an older nite); "
                       "rerun make report to record one")
        else:
            diff = describe_difference(locked, now)
            out.append(f"{nb}: environment differs from the lock's: {diff}" if diff else
                       f"{nb}: same environment as the lock in everything that can move a "
                       "number, so the drift is no platform difference (look at the code)")
    return out


def verdict_exit_code(checks) -> int:
    """The exit status for these rows (number and figure checks alike).

    Parameters
    ----------
    checks : iterable of Check

    Returns
    -------
    int
        1 if any failed or is missing, or there are none (a check of nothing is no pass);
        0 otherwise.
    """
    checks = list(checks)
    return 1 if not checks or any(r.verdict in FAILING for r in checks) else 0


def format_table(rows: list[Check]) -> str:
    """A plain-text table of number checks for the terminal.

    Parameters
    ----------
    rows : list of Check

    Returns
    -------
    str
    """
    head = ("notebook", "result", "kind", "ours", "reference", "tolerance", "diff", "verdict")
    lines = []
    for r in rows:
        diff = "" if r.difference is None or (isinstance(r.difference, float) and math.isnan(
            r.difference)) else f"{r.difference:+.3g}"
        lines.append((r.notebook, r.name, r.kind, format_value(r.ours), r.reference,
                      r.tolerance, diff,
                      r.verdict.upper() if r.verdict in FAILING else r.verdict))
    return text_table(head, lines)


def text_table(head, lines) -> str:
    """Columns padded to their widest cell, a rule under the head."""
    widths = [max(len(str(x)) for x in col) for col in zip(head, *lines, strict=True)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), fmt.format(*("-" * w for w in widths))] +
                     [fmt.format(*map(str, line)) for line in lines])
