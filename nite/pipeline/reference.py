"""Reference numbers and the drift check (``make check``, ``make accept``).

``data/reference/<notebook>.json`` holds a list of checks on the named results that the
executed notebook recorded (:mod:`nite.results`). Each check has a ``kind``:

* ``paper``: a number or claim the paper states; ``source`` gives page and place.
* ``claim``: a statement of the paper written as an inequality (``less_than``,
  ``greater_than``, ``abs_below``) rather than a number.
* ``theory``: nite's own prediction (e.g. Theorem 1 with the uniform-noise h) against nite's
  own simulation, for what the paper does not state.
* ``regression``: this project's own locked computation, with the date and commit it was
  locked at; ``make accept`` re-locks these (never the others) and says what changed.

An entry with ``"expect": "fail"`` and a ``why`` records a claim of the paper that this
reproduction does not reproduce: it is reported as "not reproduced", and a pass is drift.

A check compares with ``value`` (within ``abs`` + ``rel``·|value|), ``equals``,
``less_than``/``greater_than`` (a number or another result's name) or ``abs_below``. A
notebook run with parameters other than its defaults makes its checks "n/a".
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import NiteError
from . import paths
from .parameters import non_default_params
from .results import git_state, load_results

__all__ = ["Check", "load_reference", "run_checks", "format_table", "format_value", "accept",
           "main"]

KINDS = ("paper", "claim", "theory", "regression")
COMPARISONS = ("value", "equals", "less_than", "greater_than", "abs_below")


@dataclass
class Check:
    notebook: str
    name: str
    kind: str
    ours: object
    reference: str
    tolerance: str
    difference: float | None
    verdict: str          # "pass", "fail", "n/a", "missing"
    source: str
    note: str = ""


def load_reference(reference_dir=None) -> dict[str, dict]:
    """All reference files, validated, by notebook name."""
    d = Path(reference_dir) if reference_dir else paths.REFERENCE
    out = {}
    for p in sorted(d.glob("*.json")):
        try:
            data = json.loads(p.read_text())
        except json.JSONDecodeError as exc:
            raise NiteError(f"{p}: not valid JSON ({exc}); fix the file") from None
        for i, c in enumerate(data.get("checks", [])):
            where = f"{p.name}, check {i} ({c.get('name', '?')})"
            if c.get("expect") == "fail" and not c.get("why"):
                raise NiteError(f"{where}: an expected failure needs a 'why'")
            if c.get("kind") not in KINDS:
                raise NiteError(f"{where}: kind must be one of {KINDS}")
            if not any(k in c for k in COMPARISONS):
                raise NiteError(f"{where}: needs one of {COMPARISONS}")
            if not c.get("source"):
                raise NiteError(f"{where}: every reference needs a source")
        out[p.stem] = data
    return out


def _num(x):
    if isinstance(x, str) and x in ("inf", "-inf"):
        return float(x)
    return x


def _compare(c: dict, values: dict):
    """(passed, reference text, tolerance text, difference)."""
    name = c["name"]
    ours = _num(values[name]["value"])

    def other(ref):
        if isinstance(ref, str):
            if ref not in values:
                raise KeyError(ref)
            return _num(values[ref]["value"]), f"{ref} = {_fmt(values[ref]['value'])}"
        return ref, _fmt(ref)

    if "equals" in c:
        return ours == c["equals"], _fmt(c["equals"]), "exact", None
    if ours is None or isinstance(ours, (bool, str)):
        return False, "a number", "", None
    if "value" in c:
        ref, text = other(c["value"])
        tol = c.get("abs", 0.0) + c.get("rel", 0.0) * abs(ref)
        diff = ours - ref
        return abs(diff) <= tol, text, f"±{tol:.3g}", diff
    if "abs_below" in c:
        return abs(ours) < c["abs_below"], f"|x| < {_fmt(c['abs_below'])}", "bound", abs(ours)
    if "less_than" in c:
        ref, text = other(c["less_than"])
        return ours < ref, f"< {text}", "bound", ours - ref
    ref, text = other(c["greater_than"])
    return ours > ref, f"> {text}", "bound", ours - ref


def format_value(x) -> str:
    """How a recorded value is shown in tables (6 significant digits for floats)."""
    return _fmt(x)


def _fmt(x):
    if isinstance(x, float):
        return f"{x:.6g}"
    return str(x)


def run_checks(results_dir=None, reference_dir=None, notebooks_dir=None) -> list[Check]:
    """Compare every recorded result with its reference."""
    refs = load_reference(reference_dir)
    results = load_results(results_dir)
    rows = []
    for nb, ref in refs.items():
        rec = results.get(nb)
        changed = non_default_params(nb, rec["params"], notebooks_dir) if rec else {}
        if rec and rec["params"].get("quick"):
            changed = {"quick": (True, False)}
        for c in ref.get("checks", []):
            src = c["source"]
            src_text = src if isinstance(src, str) else json.dumps(src)
            note = c.get("note", "")
            if c.get("expect") == "fail":
                note = f"not reproduced: {c['why']}"
            base = dict(notebook=nb, name=c["name"], kind=c["kind"], source=src_text, note=note)
            if rec is None or c["name"] not in rec["results"]:
                rows.append(Check(**base, ours=None, reference="", tolerance="",
                                  difference=None, verdict="n/a" if changed else "missing"))
                continue
            ours = rec["results"][c["name"]]["value"]
            try:
                ok, ref_text, tol_text, diff = _compare(c, rec["results"])
            except KeyError as exc:
                ok, ref_text, tol_text, diff = False, f"missing result {exc}", "", None
            if changed:
                verdict = "n/a"
            elif c.get("expect") == "fail":
                # a documented non-reproduction: failing is expected, passing is news
                verdict = "not reproduced" if not ok else "fail"
                if ok:
                    base["note"] = "expected to fail (documented non-reproduction) but passed: " \
                                   "review the entry"
            else:
                verdict = "pass" if ok else "fail"
            rows.append(Check(**base, ours=ours, reference=ref_text, tolerance=tol_text,
                              difference=diff, verdict=verdict))
    return rows


def format_table(rows: list[Check], only_problems: bool = False) -> str:
    """A plain-text table for the terminal."""
    head = ("notebook", "result", "kind", "ours", "reference", "tolerance", "diff", "verdict")
    lines = []
    for r in rows:
        if only_problems and r.verdict in ("pass", "n/a", "not reproduced"):
            continue
        diff = "" if r.difference is None or (isinstance(r.difference, float) and math.isnan(
            r.difference)) else f"{r.difference:+.3g}"
        lines.append((r.notebook, r.name, r.kind, _fmt(r.ours), r.reference, r.tolerance, diff,
                      r.verdict.upper() if r.verdict in ("fail", "missing") else r.verdict))
    widths = [max(len(str(x)) for x in col) for col in zip(head, *lines, strict=True)] if lines \
        else [len(h) for h in head]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), fmt.format(*("-" * w for w in widths))] +
                     [fmt.format(*map(str, line)) for line in lines])


def accept(results_dir=None, reference_dir=None, notebooks_dir=None) -> list[str]:
    """Re-lock every ``regression`` entry to the recorded value; return what changed."""
    d = Path(reference_dir) if reference_dir else paths.REFERENCE
    results = load_results(results_dir)
    state = git_state()
    changes = []
    for p in sorted(d.glob("*.json")):
        data = json.loads(p.read_text())
        rec = results.get(p.stem)
        if rec is None:
            continue
        if non_default_params(p.stem, rec["params"], notebooks_dir):
            changes.append(f"{p.stem}: ran with non-default parameters, nothing accepted")
            continue
        dirty = False
        for c in data.get("checks", []):
            if (c["kind"] != "regression" or "value" not in c or isinstance(c["value"], str)
                    or c["name"] not in rec["results"]):
                continue
            new = rec["results"][c["name"]]["value"]
            if new != c["value"]:
                changes.append(f"{p.stem}.{c['name']}: {_fmt(c['value'])} -> {_fmt(new)}")
                c["value"] = new
                c["locked"] = {"date": time.strftime("%Y-%m-%d"), "commit": state["commit"],
                               "dirty": state["dirty"]}
                dirty = True
        if dirty:
            p.write_text(json.dumps(data, indent=2) + "\n")
    return changes


def selftest(results_dir=None, reference_dir=None, notebooks_dir=None) -> list[str]:
    """Show on the real recorded results that the check can fail: in a temporary copy,
    perturb each ``paper`` value result to 10 tolerances away and require a failure, and
    require the untouched copy to pass. Returns one line per perturbation."""
    import shutil
    import tempfile

    src = Path(results_dir) if results_dir else paths.RESULTS
    base = [r for r in run_checks(src, reference_dir, notebooks_dir)]
    if any(r.verdict in ("fail", "missing") for r in base):
        raise NiteError("selftest needs passing results first: run `make report` and `make check`")
    refs = load_reference(reference_dir)
    lines = []
    for nb, ref in refs.items():
        for c in ref["checks"]:
            if c["kind"] != "paper" or not isinstance(c.get("value"), (int, float)):
                continue
            tol = c.get("abs", 0.0) + c.get("rel", 0.0) * abs(c["value"])
            with tempfile.TemporaryDirectory() as tmp:
                shutil.copytree(src, tmp, dirs_exist_ok=True)
                p = Path(tmp) / f"{nb}.json"
                data = json.loads(p.read_text())
                if c["name"] not in data["results"]:
                    continue
                data["results"][c["name"]]["value"] = c["value"] + 10 * max(tol, 1e-12)
                p.write_text(json.dumps(data))
                rows = run_checks(tmp, reference_dir, notebooks_dir)
                hit = [r for r in rows if r.notebook == nb and r.name == c["name"]
                       and r.kind == "paper"]
                if not hit or hit[0].verdict != "fail":
                    raise NiteError(f"selftest: perturbing {nb}.{c['name']} by 10 tolerances "
                                    "did not fail the check")
                lines.append(f"{nb}.{c['name']}: +10 x {tol:.3g} -> fail (as it must)")
    return lines


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m nite.reference",
                                 description="Compare recorded results with data/reference.")
    ap.add_argument("action", choices=("check", "accept", "selftest"))
    ap.add_argument("--results", default=None, help="results folder (default reports/results)")
    ap.add_argument("--reference", default=None, help="reference folder (default data/reference)")
    ns = ap.parse_args(argv)
    try:
        if ns.action == "selftest":
            lines = selftest(ns.results, ns.reference)
            print("\n".join(lines) + f"\nselftest: the check failed on all {len(lines)} "
                  "perturbed paper values and passed on the recorded results")
            return 0
        if ns.action == "accept":
            changes = accept(ns.results, ns.reference)
            print("\n".join(changes) if changes else "accept: every regression entry already "
                  "matches the recorded results; nothing changed")
            return 0
        rows = run_checks(ns.results, ns.reference)
    except NiteError as exc:
        print(f"check: error: {exc}")
        return 2
    bad = [r for r in rows if r.verdict in ("fail", "missing")]
    na = sum(r.verdict in ("n/a", "not reproduced") for r in rows)
    print(format_table(rows))
    print(f"\ncheck: {len(rows) - len(bad) - na} passed, {len(bad)} failed")
    if na:
        print(f"({na} not counted: documented non-reproductions, or notebooks run with "
              "non-default parameters)")
    if bad:
        print("\nDrifted or missing:\n" + format_table(bad))
    return 1 if bad else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
