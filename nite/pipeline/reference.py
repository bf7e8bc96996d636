"""Reference numbers and the drift check (``make check``, ``make accept``).

``data/reference/<notebook>.json`` holds a list of checks on the named results that the
executed notebook recorded (:mod:`nite.pipeline.results`); ``data/reference/quick/`` the same
for quick-mode runs (``make test``); ``data/reference/figures/`` the data behind every figure
(:mod:`nite.pipeline.figures`). Every file is validated against one schema,
``nite/pipeline/reference.schema.json``, before anything is compared: a missing folder, a
notebook without a reference file, a file without checks, an unknown kind, key or
comparison, a non-finite number or a negative tolerance, a wrong type: each is a
:class:`ReferenceError` (the command line: exit 2, one line on stderr naming the file, the
entry and the fix). Zero checks is a failure, never a pass.

A finite tolerance can check nothing as surely as an infinite one (``"abs": 1e308``), so
after the schema every tolerance is bounded (:func:`tolerance_problem`):

* ``value`` with a number v: ``rel <= 0.25`` and ``abs + rel*|v| <= 0.25*max(|v|, 1)``
  (:data:`TOL_FRACTION`); with the name of another result the same rule is applied to that
  result's recorded value when the check runs;
* ``abs_below``: at most ``0.25*max(1, |x|)`` where x is the largest number the same file
  locks as a ``value`` or ``equals`` (the file's scale: a claim "is about zero" is only a
  claim on the scale of the numbers beside it; never taken from a bound, which would
  license the bound it came from);
* a numeric ``less_than``/``greater_than``: within the file's scale (:func:`bound_problem`).

A check must be able to fail (issue 17): one compared by name with itself, with a statistic
of its own result (``_lo``/``_hi``/``_stderr``) or through a chain of by-name comparisons
back to it is refused (:func:`reference_problem`), and the selftest mutates every check and
requires each to fail (:func:`selftest_numbers`). ``make accept`` re-locks only what moved
beyond its tolerance (:func:`relock`), refuses while a paper, claim or theory check fails or
any check is missing, and never writes a lock that says ``"dirty": true``.

The data these bounds were chosen from (every file under ``data/reference/``, quick ones
included): the loosest ``value`` tolerance is 0.01 on -0.4506 (``01_motivation``
``gaussian_error``, 1 % of max(|v|, 1)), the largest ``rel`` 1e-6, the loosest
``abs_below`` 1.0 rpm in ``05_bldc`` (whose scale is 53.34 rpm, bound 13.3), the others
<= 0.01 on a scale of 1; so 25 times headroom, while a tolerance of a quarter of the value
(or of 1) still tells the paper's NITE of -0.45 from no NITE at all. A check that needs
more is not a check. The same check (name, kind, comparison and operand) twice in one file is
refused too: it would be counted twice.

Each check has a ``kind``:

* ``paper``: a number or claim the paper states; ``source`` gives page and place.
* ``claim``: a statement of the paper written as an inequality (``less_than``,
  ``greater_than``, ``abs_below``) rather than a number.
* ``theory``: nite's own prediction (e.g. Theorem 1 with the uniform-noise h) against nite's
  own simulation, for what the paper does not state.
* ``regression``: this project's own locked computation, with the date and commit it was
  locked at; ``make accept`` re-locks these (never the others), from a clean git tree only,
  and says what changed.

An entry with ``"expect": "fail"`` and a ``why`` records a claim of the paper that this
reproduction does not reproduce: it is reported as "not reproduced", and a pass is drift.

A check compares with ``value`` (within ``abs`` + ``rel``·|value|), ``equals``,
``less_than``/``greater_than`` (a number or another result's name) or ``abs_below``. A
notebook run with parameters other than its defaults makes its checks "n/a", and so does a
quick run for the full references (and a full run for the quick ones).

Measured tolerances (issue 16 §3). A ``regression`` value that cannot be bit-identical across
machines may carry a ``sensitivity`` instead of abs/rel: the spread (max - min) of the result
over an ensemble of runs perturbed at the rounding level, written by ``make sensitivity``
(:mod:`nite.pipeline.sensitivity`). The check then passes within :data:`SPREAD_MULTIPLE`
(10) times the spread, at least :data:`FLOOR_ULPS` (4) ulp of the value -- a spread of 0
means the ensemble was bit-identical, and the check asks for the same number to a few ulp
(:func:`sensitivity_tolerance`). The tolerance it licenses obeys the cap above; a
sensitivity above it, one measured from fewer than :data:`MIN_ENSEMBLE` runs, one whose
range no longer brackets the locked value (stale), or one beside abs/rel is refused
(:func:`sensitivity_problem`). ``make accept`` keeps a spread whose range holds the new
value and otherwise drops it, restoring the tolerance it replaced.

A verdict label near a boundary (the LMI's "marginal" against "infeasible") is checked
through its number (``lmi_margin`` within ``lmi_tol``, :func:`nite.pipeline.results.record_lmi`)
and listed under the file's ``not_checked``, which ``accept --quick`` never locks. The
selftest also reruns real changes in quick mode (:data:`REAL_CHANGES`: the BLDC speed
reference and load, the noise level, each +1 %) and requires them to fail
(:func:`selftest_real_changes`).

``python -m nite.pipeline.reference check|accept|selftest|sensitivity [--quick] [--results
DIR]``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from ..errors import NiteError
from . import paths
from .parameters import non_default_params
from .results import git_state, load_results

__all__ = ["Check", "ReferenceError", "SCHEMA_PATH", "load_reference", "read_reference_json",
           "validate_reference", "tolerance_problem", "run_checks", "environment_notes",
           "verdict_exit_code",
           "format_table", "format_value", "accept", "accept_quick", "selftest", "main"]

KINDS = ("paper", "claim", "theory", "regression")
#: a ``value`` tolerance is at most this fraction of max(|value|, 1); ``rel`` at most this
TOL_FRACTION = 0.25
#: an ``abs_below`` bound is at most this fraction of the file's scale max(1, largest |number|)
ABS_BELOW_FRACTION = 0.25
COMPARISONS = ("value", "equals", "less_than", "greater_than", "abs_below")
#: a numeric less_than/greater_than bound lies within this multiple of the file's scale
BOUND_SCALE = 1.0
#: the name endings of a statistic of a recorded result (its 95 % ends, its standard error):
#: ``x_lo`` is derived from ``x``, and a check of ``x`` against it cannot fail
DERIVED_SUFFIXES = ("_lo", "_hi", "_stderr")
#: a check with a measured sensitivity passes within this many times the ensemble's spread
SPREAD_MULTIPLE = 10
#: ... and at least this many ulp of the value (the tolerance of a spread of 0)
FLOOR_ULPS = 4
#: the fewest runs a sensitivity may be measured from
MIN_ENSEMBLE = 3
SCHEMA_PATH = Path(__file__).resolve().with_name("reference.schema.json")
#: verdicts that fail the build
FAILING = ("fail", "missing")


class ReferenceError(NiteError):
    """The reference data is missing, malformed or checks nothing (the CLI exits 2)."""


@dataclass
class Check:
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


class _NonFinite:
    """What ``NaN``, ``Infinity`` or an overflowing literal parse to: neither a number nor a
    string, so the schema refuses it wherever it stands (and names the entry)."""

    def __init__(self, text):
        self.text = text

    def __repr__(self):
        return self.text


def _parse_float(text):
    x = float(text)
    return x if math.isfinite(x) else _NonFinite(text)


def read_reference_json(path: Path):
    """A reference file's JSON, with non-finite numbers kept as markers the schema refuses.

    Raises
    ------
    ReferenceError
        The file cannot be read or is not JSON.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ReferenceError(f"{path}: cannot be read ({exc.strerror}); restore it from git "
                             "(git checkout -- data/reference)") from None
    try:
        return json.loads(text, parse_constant=_NonFinite, parse_float=_parse_float)
    except json.JSONDecodeError as exc:
        raise ReferenceError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno}); fix the "
                             "file") from None
    except RecursionError:
        raise ReferenceError(f"{path}: nested too deeply to be a reference file; fix the "
                             "file") from None


@lru_cache(maxsize=1)
def _schema():
    return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))


def _where(data, error) -> str:
    """``checks[3] ('e_ss')`` or ``series[2] ('0/1: ...')`` for an error's path."""
    path = list(error.absolute_path)
    parts = []
    node = data
    for i, key in enumerate(path):
        if isinstance(key, int) and isinstance(node, list) and 0 <= key < len(node):
            item = node[key]
            label = item.get("name", item.get("id")) if isinstance(item, dict) else None
            parts.append(f"[{key}]" + (f" ({str(label)[:60]!r})" if isinstance(label, str)
                                        else ""))
            node = item
        else:
            parts.append(("." if i else "") + str(key))
            node = node.get(key) if isinstance(node, dict) else None
    return "".join(parts) or "top level"


def _problem(error) -> str:
    v, inst = error.validator, error.instance
    if isinstance(inst, _NonFinite):
        return f"non-finite number {inst.text}"
    if v == "oneOf" and "required" in json.dumps(error.validator_value):
        found = [k for k in COMPARISONS if isinstance(inst, dict) and k in inst]
        return (f"has {len(found)} comparisons ({', '.join(found) or 'none'}); needs exactly "
                f"one of {', '.join(COMPARISONS)}")
    if v in ("minimum", "exclusiveMinimum"):
        bound = "minimum" if v == "minimum" else "exclusive minimum"
        return f"{inst!r} is below the allowed {bound} {error.validator_value}"
    if v == "minItems":
        return "is empty"
    if v == "const":
        return f"is {json.dumps(inst)}, must be {json.dumps(error.validator_value)}"
    if v == "then" or (v == "anyOf" and "abs" in json.dumps(error.validator_value)):
        return "a numeric value needs a tolerance"
    if v == "oneOf":
        return f"{str(inst)[:60]} has the wrong type"
    msg = error.message
    return msg if len(msg) <= 160 else msg[:157] + "..."


_FIXES = {
    "then": "give abs and/or rel (a finite tolerance >= 0) next to value, or k_stderr with "
            "stderr",
    "additionalProperties": "remove or rename the unknown key (see "
                            "nite/pipeline/reference.schema.json)",
    "required": "add the missing key",
}


def _fix(error) -> str:
    desc = error.schema.get("description") if isinstance(error.schema, dict) else None
    if error.validator == "anyOf" and "abs" in json.dumps(error.validator_value):
        return _FIXES["then"]
    if error.validator == "dependentRequired":
        return ("add a why (the reason the paper's claim is not reproduced)" if "'why'" in
                error.message else "add a value for abs/rel to apply to, or remove them")
    if error.validator in _FIXES and not (error.validator == "required" and desc):
        return _FIXES[error.validator]
    if error.validator == "required" and desc:
        return f"add the missing key ({desc})"
    if desc:
        return f"write {desc}"
    for parent in (error.parent,):
        if parent is not None and parent.schema.get("description"):
            return f"write {parent.schema['description']}"
    return "see nite/pipeline/reference.schema.json"


def _jsonschema():
    """``jsonschema``, imported lazily (``nite.pipeline`` has marked its slow optional
    ``rfc3987_syntax`` import absent)."""
    import jsonschema

    return jsonschema


@lru_cache(maxsize=4)
def _validator(what: str):
    jsonschema = _jsonschema()

    return jsonschema.Draft202012Validator({**_schema(), "$ref": f"#/$defs/{what}"})


def _plain_numbers(values, minimum=None) -> bool:
    """What the schema's ``items: {"type": ["number", "null"]}`` (and ``minimum``) accept."""
    return isinstance(values, list) and all(
        v is None or (type(v) in (int, float) and (minimum is None or v >= minimum))
        for v in values)


def _shortened(data, what):
    """For a figure file, the same document with each series' long x/y/stderr arrays cut to
    their first element once every element has been checked here exactly as the schema's
    item rule would: validating 10^5 numbers one by one through jsonschema takes seconds,
    this takes milliseconds. Anything this check refuses is validated in full."""
    if what != "figure_file" or not isinstance(data, dict) or not isinstance(
            data.get("series"), list):
        return data
    series = []
    for s in data["series"]:
        if not isinstance(s, dict):
            return data
        s = dict(s)
        for key, minimum in (("x", None), ("y", None), ("stderr", 0)):
            if key in s:
                if not _plain_numbers(s[key], minimum):
                    return data
                s[key] = s[key][:1]
        series.append(s)
    return {**data, "series": series}


def validate_reference(data, path: Path, what: str = "checks_file"):
    """Validate one reference file's parsed JSON against :data:`SCHEMA_PATH` (``what`` is
    ``checks_file`` or ``figure_file``).

    Raises
    ------
    ReferenceError
        One line naming the file, the entry, what is wrong and the fix.
    """
    jsonschema = _jsonschema()
    validator = _validator(what)
    error = jsonschema.exceptions.best_match(validator.iter_errors(_shortened(data, what)))
    if error is not None and what == "figure_file":
        error = jsonschema.exceptions.best_match(validator.iter_errors(data))   # exact path
    if error is not None:
        # best_match descends into oneOf/anyOf; for a check, report at the check's level
        raise ReferenceError(f"{path}: {_where(data, error)}: {_problem(error)}; fix: "
                             f"{_fix(error)}")
    name_key = "notebook" if what == "checks_file" else "name"
    if data[name_key] != Path(path).stem:
        raise ReferenceError(f"{path}: {name_key} is {data[name_key]!r} but the file is "
                             f"{Path(path).name}; fix: make them the same")
    if what == "checks_file":
        _check_bounds(data, path)
    if what == "figure_file":
        for i, s in enumerate(data["series"]):
            n = len(s["y"])
            if len(s["x"]) != n or ("stderr" in s and len(s["stderr"]) != n):
                raise ReferenceError(f"{path}: series[{i}] ({s['id']!r}): x, y and stderr "
                                     "have different lengths; fix: re-lock it with make accept")


def tolerance_problem(c: dict, ref=None, scale: float = 1.0) -> str | None:
    """What is wrong with check ``c``'s tolerance (None if nothing): the bounds of the module
    docstring. ``ref`` is the number a ``value`` check compares with (default ``c["value"]``
    when it is a number); ``scale`` the file's scale for ``abs_below``."""
    if "value" in c:
        ref = c["value"] if ref is None else ref
        a, r = c.get("abs", 0.0), c.get("rel", 0.0)
        if r > TOL_FRACTION:
            return (f"rel {r:g} is above the cap {TOL_FRACTION:g} (a looser check checks "
                    f"nothing); fix: give rel <= {TOL_FRACTION:g}")
        if isinstance(ref, (int, float)) and not isinstance(ref, bool):
            tol, cap = a + r * abs(ref), TOL_FRACTION * max(abs(ref), 1.0)
            if tol > cap:
                return (f"tolerance abs + rel*|value| = {tol:.3g} exceeds {cap:.3g} "
                        f"({TOL_FRACTION:g} x max(|{ref:.6g}|, 1)) and would accept almost "
                        f"any value; fix: give a tolerance <= {cap:.3g}")
    if "abs_below" in c:
        cap = ABS_BELOW_FRACTION * max(scale, 1.0)
        if c["abs_below"] > cap:
            return (f"abs_below {c['abs_below']:.3g} exceeds {cap:.3g} ({ABS_BELOW_FRACTION:g} "
                    f"x the file's scale max(1, largest |number| it locks), {max(scale, 1.0):.3g}"
                    f") and would accept almost any value; fix: give a bound <= {cap:.3g}")
    return None


# ---- tolerances measured by make sensitivity ---------------------------------------------

def sensitivity_tolerance(c: dict) -> tuple[float, str]:
    """The tolerance of a check with a ``sensitivity`` (written by ``make sensitivity``,
    :mod:`nite.pipeline.sensitivity`): :data:`SPREAD_MULTIPLE` times the spread of the
    result over the ensemble, at least :data:`FLOOR_ULPS` ulp of the value (a spread of 0
    means the ensemble was bit-identical: the check then asks for the same number to a few
    ulp). Returns the tolerance and the text the check table shows."""
    s = c["sensitivity"]
    floor = FLOOR_ULPS * math.ulp(abs(float(c["value"])))
    tol = SPREAD_MULTIPLE * s["spread"]
    runs = f"over {s['ensemble']} runs"
    if tol >= floor and s["spread"] > 0:
        return tol, f"{SPREAD_MULTIPLE:g} × spread {runs}"
    return floor, f"{FLOOR_ULPS} ulp; spread {s['spread']:.2g} {runs}"


def sensitivity_problem(c: dict) -> str | None:
    """What is wrong with check ``c``'s ``sensitivity`` (None if nothing, or if it has
    none): it belongs to a ``regression`` check of a number, in place of abs/rel; its
    ensemble has at least :data:`MIN_ENSEMBLE` runs, one setting named per run; spread =
    max - min; the tolerance it licenses obeys the cap of :func:`tolerance_problem`; and the
    locked value lies within [min, max] widened by that tolerance (else the spread was
    measured on other code than the value was locked from: it is stale)."""
    s = c.get("sensitivity")
    if s is None:
        return None
    fix = "fix: rerun make sensitivity (python -m nite.pipeline.reference sensitivity)"
    v = c.get("value")
    if c.get("kind") != "regression" or not isinstance(v, (int, float)) or isinstance(v, bool):
        return ("a sensitivity belongs only to a regression check of a number; fix: remove it "
                "or make the check a regression value")
    if "abs" in c or "rel" in c:
        return ("a check with a sensitivity takes its tolerance from the spread, not from "
                "abs/rel beside it; fix: remove abs and rel, or the sensitivity")
    if s["ensemble"] < MIN_ENSEMBLE or len(s["settings"]) != s["ensemble"]:
        return (f"the ensemble has {s['ensemble']} runs and {len(s['settings'])} settings "
                f"(needs at least {MIN_ENSEMBLE} runs, one setting each); {fix}")
    if not s["min"] <= s["max"] or s["spread"] != s["max"] - s["min"]:
        return f"spread {s['spread']!r} is not max - min of the ensemble; {fix}"
    tol, why = sensitivity_tolerance(c)
    cap = TOL_FRACTION * max(abs(v), 1.0)
    if tol > cap:
        return (f"spread {s['spread']:.3g} over {s['ensemble']} runs licenses a tolerance of "
                f"{tol:.3g} ({why}), above the cap {cap:.3g} ({TOL_FRACTION:g} x max(|{v:.6g}|,"
                " 1)): rounding moves this result too far for a regression check; fix: check "
                "what it claims instead (a claim entry, or its figure's envelope) and remove "
                "the sensitivity")
    if not s["min"] - tol <= v <= s["max"] + tol:
        return (f"the locked value {v:.17g} lies outside the ensemble's range [{s['min']:.17g}, "
                f"{s['max']:.17g}] widened by its tolerance {tol:.3g}: the spread was measured "
                f"on other code than the value was locked from; {fix}")
    return None


def _keep_sensitivity(c: dict, new_value) -> str:
    """When ``make accept`` re-locks check ``c`` to ``new_value``: keep its sensitivity if the
    ensemble saw that value (within [min, max]); else drop it, restore the abs/rel it had
    replaced, and say so ("" when there was nothing to do)."""
    s = c.get("sensitivity")
    if s is None or (isinstance(new_value, (int, float)) and s["min"] <= new_value <= s["max"]):
        return ""
    c.pop("sensitivity")
    c.update(s.get("replaces") or {"rel": 1e-6})
    return (" (its sensitivity was measured on other code: dropped, tolerance back to "
            f"{', '.join(f'{k} {v:g}' for k, v in (s.get('replaces') or {'rel': 1e-6}).items())}"
            "; rerun make sensitivity)")


def _file_scale(checks) -> float:
    """The file's scale: the largest |number| it locks (a numeric ``value`` or ``equals``),
    at least 1. Never a bound (``less_than``, ``greater_than``, ``abs_below``): a scale taken
    from a bound would license the very bound it came from (``greater_than: -1e300`` made
    ``abs_below: 1e299`` beside it pass)."""
    nums = [abs(c[k]) for c in checks for k in ("value", "equals")
            if isinstance(c.get(k), (int, float)) and not isinstance(c.get(k), bool)]
    return max([1.0, *nums])


def bound_problem(c: dict, scale: float = 1.0) -> str | None:
    """What is wrong with a numeric ``less_than``/``greater_than`` bound of check ``c`` (None
    if nothing): it lies within the file's scale, ``|bound| <= max(1, scale)``
    (:func:`_file_scale`, from locked values only). A bound beyond every number the file
    locks is one no result on that scale can violate (``greater_than: -1e300``)."""
    for key in ("less_than", "greater_than"):
        b = c.get(key)
        if isinstance(b, (int, float)) and not isinstance(b, bool):
            cap = BOUND_SCALE * max(scale, 1.0)
            if abs(b) > cap:
                return (f"{key} {b:.3g} lies beyond the file's scale {cap:.3g} (max(1, largest "
                        f"|number| it locks)): no result on that scale can violate it; fix: "
                        f"give a bound within +-{cap:.3g}, or lock the quantity's value in a "
                        "check beside it")
    return None


def result_stem(name: str) -> str:
    """The result a recorded name is a statistic of: the name without a trailing
    :data:`DERIVED_SUFFIXES` (``p_error_7V_lo`` -> ``p_error_7V``)."""
    for suffix in DERIVED_SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


def _operand_name(c: dict):
    """The result a check compares with by name (``value``/``less_than``/``greater_than``
    given as a string), else None."""
    for k in ("value", "less_than", "greater_than"):
        if isinstance(c.get(k), str):
            return c[k]
    return None


def reference_problem(c: dict, checks) -> str | None:
    """What is wrong with the result check ``c`` compares with by name (None if nothing, or
    if it compares with a number). Refused: its own name; a result derived from it (the same
    :func:`result_stem`: its ``_lo``/``_hi``/``_stderr``, or it the stem of its sibling); and
    a chain of string references (check A compares with B, a check of B with C, ...) that
    comes back to it or to a result derived from it. Such a check passes (or fails) by
    construction, whatever the notebook computes."""
    own = c["name"]
    first = _operand_name(c)
    if first is None:
        return None
    edges = {}
    for other in checks:
        if isinstance(other, dict) and isinstance(other.get("name"), str):
            op = _operand_name(other)
            if op is not None:
                edges.setdefault(other["name"], []).append(op)
    chain, seen, stack = {first: [own, first]}, {first}, [first]
    while stack:                         # each name visited once: bounded by the file
        node = stack.pop()
        path = chain[node]
        if result_stem(node) == result_stem(own):
            fix = ("fix: compare with a number (a locked value or the paper's) or with an "
                   "independent result")
            if len(path) == 2 and node == own:
                return (f"compares {own!r} with itself: it passes whatever the notebook "
                        f"computes; {fix}")
            if len(path) == 2:
                return (f"compares {own!r} with {node!r}, a statistic derived from the same "
                        f"result {result_stem(own)!r}: it holds (or fails) by construction, "
                        f"whatever the notebook computes; {fix}")
            return (f"compares {own!r} with itself through the chain {' -> '.join(path)}: "
                    "around a loop the results are checked only against each other, and the "
                    f"loop's last check adds nothing the others do not; {fix}")
        for nxt in edges.get(node, ()):
            if nxt not in seen:
                seen.add(nxt)
                chain[nxt] = [*path, nxt]
                stack.append(nxt)
    return None


def _operand_key(c: dict):
    for k in COMPARISONS:
        if k in c:
            return k, json.dumps(c[k])
    return None


def _check_bounds(data: dict, path):
    """Refuse a tolerance that cannot fail in practice, and the same check twice."""
    scale = _file_scale(data["checks"])
    seen = {}
    for i, c in enumerate(data["checks"]):
        where = f"checks[{i}] ({str(c['name'])[:60]!r})"
        problem = (reference_problem(c, data["checks"]) or tolerance_problem(c, scale=scale)
                   or bound_problem(c, scale) or sensitivity_problem(c))
        if problem:
            raise ReferenceError(f"{path}: {where}: {problem}")
        key = (c["name"], c["kind"], _operand_key(c))
        if key in seen:
            raise ReferenceError(f"{path}: {where} repeats checks[{seen[key]}] (same name, "
                                 "kind and comparison) and would be counted twice; fix: "
                                 "remove one of them")
        seen[key] = i
    _check_not_checked(data, path)


def _check_not_checked(data: dict, path):
    """A ``not_checked`` result is not also checked, and the check said to cover it exists."""
    names = {c["name"] for c in data["checks"]}
    for i, e in enumerate(data.get("not_checked", [])):
        where = f"not_checked[{i}] ({str(e['name'])[:60]!r})"
        if e["name"] in names:
            raise ReferenceError(f"{path}: {where} is also checked; fix: remove it from "
                                 "not_checked or remove its checks")
        if e["checked_by"] not in names:
            raise ReferenceError(f"{path}: {where} says it is checked by "
                                 f"{str(e['checked_by'])[:60]!r}, which no check names; fix: "
                                 "add that check or name an existing one")


def _notebook_names(notebooks_dir=None) -> list[str]:
    return sorted(p.stem for p in Path(notebooks_dir or paths.NOTEBOOKS).glob("[0-9]*.ipynb"))


def load_reference(reference_dir=None, notebooks_dir=None) -> dict[str, dict]:
    """Every ``<notebook>.json`` in ``reference_dir`` (default ``data/reference``), validated
    against the schema, by notebook name.

    Every notebook needs a reference file and every file a notebook; each file needs at
    least one check.

    Raises
    ------
    ReferenceError
        The folder is missing, a notebook has no file, a file names no notebook, or a file
        fails the schema (one line: file, entry, fix).
    """
    d = Path(reference_dir) if reference_dir else paths.REFERENCE
    if not d.is_dir():
        raise ReferenceError(f"reference folder {d} does not exist; fix: pass the folder that "
                             "holds <notebook>.json (default data/reference)")
    files = sorted(d.glob("*.json"))
    notebooks = _notebook_names(notebooks_dir)
    have = {p.stem for p in files}
    for nb in notebooks:
        if nb not in have:
            raise ReferenceError(f"{d / (nb + '.json')}: notebook {nb} has no reference file; "
                                 "fix: write one with at least one check (see "
                                 "nite/pipeline/reference.schema.json)")
    out = {}
    for p in files:
        if notebooks and p.stem not in notebooks:
            raise ReferenceError(f"{p}: no notebook {p.stem}.ipynb; fix: remove the file or "
                                 "rename it to a notebook's name")
        data = read_reference_json(p)
        validate_reference(data, p, "checks_file")
        out[p.stem] = data
    if not out:
        raise ReferenceError(f"reference folder {d} has no reference files; fix: pass the "
                             "folder that holds <notebook>.json")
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
        if isinstance(c["value"], str):
            problem = tolerance_problem(c, ref if isinstance(ref, (int, float)) and
                                        math.isfinite(ref) else None)
            if problem:
                raise ReferenceError(f"checks entry {name!r} (against {c['value']} = "
                                     f"{_fmt(ref)}): {problem}")
        if ref is None or isinstance(ref, (bool, str)):
            return False, text, "", None
        if "sensitivity" in c:
            tol, why = sensitivity_tolerance(c)
            diff = ours - ref
            return abs(diff) <= tol, text, f"±{tol:.3g} ({why})", diff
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
    """Compare every recorded result with its reference.

    A reference file with ``"mode": "quick"`` applies to results run with ``quick = True``
    (and is n/a for full runs); any other file applies to full runs with the default
    parameters (and is n/a for quick runs or changed parameters).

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
    """What :func:`run_checks` computes, on reference files already loaded and validated
    (:func:`load_reference`) and results already read (:func:`load_results`): one row per
    check, in each file's order (the selftest feeds it mutated results in memory)."""
    rows = []
    for nb, ref in refs.items():
        rec = results.get(nb)
        quick_ref = ref.get("mode") == "quick"
        changed = non_default_params(nb, rec["params"], notebooks_dir) if rec else {}
        if rec and bool(rec["params"].get("quick")) != quick_ref:
            changed = {"quick": (rec["params"].get("quick"), quick_ref)}
        for c in ref["checks"]:
            src = c["source"]
            src_text = src if isinstance(src, str) else json.dumps(src)
            note = c.get("note", "")
            if c.get("expect") == "fail":
                note = f"not reproduced: {c['why']}"
            base = dict(notebook=nb, name=c["name"], kind=c["kind"], source=src_text, note=note,
                        locked=c.get("locked"))
            if rec is None or c["name"] not in rec["results"]:
                rows.append(Check(**base, ours=None, reference="", tolerance="",
                                  difference=None, verdict="n/a" if changed else "missing"))
                continue
            ours = rec["results"][c["name"]]["value"]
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
                verdict = "not reproduced" if not ok else "fail"
                if ok:
                    base["note"] = "expected to fail (documented non-reproduction) but passed: " \
                                   "review the entry"
            else:
                verdict = "pass" if ok else "fail"
            rows.append(Check(**base, ours=ours, reference=ref_text, tolerance=tol_text,
                              difference=diff, verdict=verdict))
    return rows


def _lock_environment(rows) -> dict | None:
    """The environment of the newest lock stamp among ``rows`` that records one."""
    stamps = [r.locked for r in rows if isinstance(getattr(r, "locked", None), dict)
              and isinstance(r.locked.get("environment"), dict)]
    if not stamps:
        return None
    return max(stamps, key=lambda s: str(s.get("date", "")))["environment"]


def environment_notes(rows, results_dir=None) -> list[str]:
    """For each notebook with a failing check, one line: whether the environment that
    produced its results differs from the one its reference was locked in, and how
    (:func:`nite.environment.describe_difference`), so that a reader can tell a platform
    difference from a code change.

    The lock's environment is that of the newest lock stamp among the notebook's failing
    checks that records one, else among all its checks (a ``paper`` or ``theory`` entry
    carries no stamp).
    """
    from ..environment import describe_difference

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
    """The exit status a command should return for these check rows (number checks and
    figure checks alike): 1 if any failed or is missing, or if there are none at all
    (a check of nothing is not a pass); 0 otherwise."""
    checks = list(checks)
    if not checks or any(r.verdict in FAILING for r in checks):
        return 1
    return 0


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


def _beside(results_dir, reference_dir, figures_dir, figure_reference_dir):
    """The figure folders that go with a results and a reference folder: a results folder's
    figures sit beside it (``reports/results`` -> ``reports/figures``), a reference folder's
    figure references inside it (``data/reference/figures``)."""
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


def _lock_stamp(state, environment=None) -> dict:
    """The ``locked`` stamp of an entry: date, commit, ``"dirty": false`` and the
    environment of the results being locked (their record's ``environment``; a record of an
    older nite has none, and the stamp then has none either: the current process did not
    compute them). A state without a commit (``require_clean=False``, for the tests) gives
    a stamp that names none and no dirty flag.

    Raises
    ------
    ReferenceError
        The state is a dirty tree: no lock may say ``"dirty": true`` (it would name a
        commit that did not compute the locked numbers).
    """
    if state.get("dirty"):
        raise ReferenceError("accept: refusing to stamp a lock from a dirty tree (it would "
                             "name a commit that did not compute the numbers); fix: commit or "
                             "discard the changes, rerun make report, then make accept")
    stamp = {"date": time.strftime("%Y-%m-%d"), "commit": state.get("commit")}
    if stamp["commit"] is not None:
        stamp["dirty"] = False
    if isinstance(environment, dict) and environment:
        stamp["environment"] = environment
    return stamp


#: a stamp that names no commit: what ``require_clean=False`` (a library parameter for the
#: tests) locks with
NO_COMMIT = {"commit": None, "dirty": None}


def entry_tolerance(c: dict, locked) -> tuple[float, str]:
    """The tolerance of regression entry ``c`` around its locked number: its sensitivity's
    (:func:`sensitivity_tolerance`) or abs + rel*|locked|; (0, "exact") for ``equals``."""
    if "equals" in c or not _is_number(locked):
        return 0.0, "exact"
    if "sensitivity" in c:
        tol, why = sensitivity_tolerance(c)
        return tol, f"±{tol:.3g} ({why})"
    tol = c.get("abs", 0.0) + c.get("rel", 0.0) * abs(locked)
    return tol, f"±{tol:.3g}"


def _moved_text(old, new) -> str:
    """``old -> new`` with as many digits as it takes to tell them apart (6 at least)."""
    if _is_number(old) and _is_number(new) and not isinstance(old, int | bool):
        for digits in range(6, 18):
            a, b = f"{old:.{digits}g}", f"{new:.{digits}g}"
            if a != b:
                return f"{a} -> {b}"
    return f"{_fmt(old)} -> {_fmt(new)}"


def relock(c: dict, key: str, new) -> tuple[str, str]:
    """Whether regression entry ``c`` (compared by ``key``: value or equals) re-locks to the
    recorded ``new``: ("same", ""), ("within", "") for a change within its tolerance (not
    re-locked: the lock keeps its value, date and commit), or ("moved", text) for one
    beyond it, the text naming old, new, the change and the tolerance."""
    old = c[key]
    if new == old and type(new) is type(old):
        return "same", ""
    tol, tol_text = entry_tolerance(c, old)
    if key == "value" and _is_number(new) and _is_number(old) and abs(new - old) <= tol:
        return "within", ""
    change = f"moved {new - old:+.3g}, " if _is_number(new) and _is_number(old) and \
        key == "value" else ""
    return "moved", f"{_moved_text(old, new)} ({change}tolerance {tol_text})"


def _accept_blockers(rows, what: str):
    """Refuse to re-lock while a check accept never re-locks (paper, claim, theory) fails or
    is missing, or while any check is missing (a result no longer recorded cannot be
    re-locked), naming them (one line)."""
    bad = [r for r in rows if r.verdict == "missing" or (r.verdict == "fail" and
                                                         r.kind != "regression")]
    if not bad:
        return
    shown = ", ".join(
        f"{r.notebook}.{r.name} ({r.kind}, {r.verdict.upper()}"
        + (f": {_fmt(r.ours)} against {r.reference}" if r.verdict == "fail" else "") + ")"
        for r in bad[:6]) + (f" and {len(bad) - 6} more" if len(bad) > 6 else "")
    raise ReferenceError(f"{what}: refused: {len(bad)} checks fail or are missing that accept "
                         f"does not re-lock -- {shown}; fix: make them pass first (run make "
                         "report; make check shows each; a result no longer recorded needs its "
                         "entry removed by hand), then accept re-locks the regression values")


def _summary(what: str, moved: int, within: int) -> str:
    return (f"{what}: {moved} moved beyond their tolerance and re-locked (listed above); "
            f"{within} changed within their tolerance (last-place changes, counted, not "
            "re-locked: each lock keeps its value, date and commit)")


def accept(results_dir=None, reference_dir=None, notebooks_dir=None, figures_dir=None,
           figure_reference_dir=None, require_clean: bool = True, root=None) -> list[str]:
    """Re-lock every ``regression`` entry whose recorded value moved beyond its tolerance,
    and every figure's series that did (:func:`nite.pipeline.figures.accept_figures`).
    Returns the lines to print: each result that moved (old, new, the change, the
    tolerance), first the numbers then the curves; notebooks not accepted; and last a
    summary that counts the changes within tolerance, which are not re-locked (the lock
    keeps its value, date and commit).

    Paper, claim and theory entries are never touched, and while one of them fails or is
    missing (or any check is missing) nothing is re-locked (:func:`_accept_blockers`).
    ``require_clean`` (a library parameter for the tests, not a command-line flag) refuses a
    dirty git tree; without it the locks name no commit. No lock says ``"dirty": true``.

    Raises
    ------
    ReferenceError
        The tree (or the results' provenance) is dirty, a check accept does not re-lock
        fails or is missing, or the reference data is invalid.
    """
    from .figures import accept_figures, load_figure_data, load_figure_reference

    figures_dir, figure_reference_dir = _beside(results_dir, reference_dir, figures_dir,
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
    _accept_blockers(rows, "accept")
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
            if (c["kind"] != "regression" or c["name"] not in rec["results"]):
                continue
            key = "value" if _is_number(c.get("value")) else \
                "equals" if "equals" in c else None
            if key is None:
                continue
            new = rec["results"][c["name"]]["value"]
            how, text = relock(c, key, new)
            within += how == "within"
            if how != "moved":
                continue
            if key == "value" and not _is_number(new):
                raise ReferenceError(f"accept: {p.stem}.{c['name']} recorded {_fmt(new)}, not "
                                     "a finite number, so it cannot be locked; fix: the "
                                     "notebook's result, then make report")
            moved.append(f"{p.stem}.{c['name']}: {text}" + _keep_sensitivity(c, new))
            c[key] = new
            c["locked"] = _lock_stamp(state, rec.get("environment"))
            changed = True
        if changed:
            validate_reference(json.loads(json.dumps(data)), p, "checks_file")
            _write_json(p, data)
    fig_moved, fig_within = accept_figures(figures_dir, figure_reference_dir, results_dir,
                                           notebooks_dir, state=state)
    return moved + fig_moved + notes + [_summary("accept", len(moved) + len(fig_moved),
                                                 within + fig_within)]


def _not_checked(data: dict) -> set[str]:
    """The results a reference file lists under ``not_checked``: recorded for the reader
    (a verdict label) and checked through the number it comes from, so ``accept --quick``
    never locks them as an exact label."""
    return {e["name"] for e in (data or {}).get("not_checked", [])}


def _write_json(path: Path, data):
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


QUICK_SOURCE = "regression, quick mode"
QUICK_NOTE = ("a quick-mode run is seeded and bit-identical on a rerun; rel 1e-6 (and abs "
              "1e-9 near zero) leave room only for floating-point reassociation across library "
              "versions; re-lock with python -m nite.pipeline.reference accept --quick")


def accept_quick(results_dir, reference_dir=None, notebooks_dir=None, require_clean=True,
                 root=None) -> list[str]:
    """Lock ``data/reference/quick/<notebook>.json`` from quick-mode results: every recorded
    number (``value`` with rel 1e-6, abs 1e-9), string and boolean (``equals``), kind
    ``regression``, source "regression, quick mode". A tolerance edited by hand in an
    existing entry is kept. As :func:`accept`: an entry whose recorded value moved within
    its tolerance is not re-locked (it keeps its value, date and commit; counted), one that
    moved beyond it is listed first with old, new and the tolerance; a non-regression entry
    of a quick file is kept as it is, and while one fails or is missing nothing is locked.
    Returns the lines to print, a summary last.

    Raises
    ------
    ReferenceError
        The tree is dirty, the results were not run in quick mode, or a quick file's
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
    if d.is_dir() and all((d / f"{nb}.json").exists() for nb in _notebook_names(notebooks_dir)):
        refs = load_reference(d, notebooks_dir)       # validate before touching anything
        _accept_blockers([r for r in check_rows(refs, results, notebooks_dir, d)
                          if r.kind != "regression"], "accept --quick")
    d.mkdir(parents=True, exist_ok=True)
    moved, within = [], 0
    for nb, rec in sorted(results.items()):
        p = d / f"{nb}.json"
        old, old_data = {}, {}
        if p.exists():
            old_data = json.loads(p.read_text())
            old = {c["name"]: c for c in old_data.get("checks", [])
                   if c.get("kind") == "regression"}
        checks = [c for c in old_data.get("checks", []) if c.get("kind") != "regression"]
        unchecked = _not_checked(old_data)
        for name, entry in rec["results"].items():
            v = entry["value"]
            prev = old.get(name, {})
            if name in unchecked:
                continue                     # checked through another result (not_checked)
            if isinstance(v, bool) or isinstance(v, str):
                key = "equals"
            elif isinstance(v, (int, float)) and math.isfinite(v):
                # a number an entry checks exactly (equals, set by hand) stays exact
                key = "equals" if _is_number(prev.get("equals")) else "value"
            else:
                continue                     # lists and NaN are not locked
            how, text = relock(prev, key, v) if key in prev else (
                "moved", f"{_fmt(prev.get('value', prev.get('equals')))} -> {_fmt(v)} (was "
                         f"{'a number' if 'value' in prev else 'exact'})")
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
                    given = {k: prev[k] for k in ("abs", "rel") if k in prev}
                    c.update(given or {"abs": 1e-9, "rel": 1e-6})
            c.update(source=QUICK_SOURCE, note=prev.get("note", QUICK_NOTE))
            c["locked"] = _lock_stamp(state, rec.get("environment"))
            moved.append(f"quick/{nb}.{name}: {text if prev else 'new -> ' + _fmt(v)}{note}")
            checks.append(c)
        for name in sorted(set(old) - {c["name"] for c in checks}):
            moved.append(f"quick/{nb}.{name}: no longer recorded, dropped")
        data = {"notebook": nb, "mode": "quick", "checks": checks,
                **({"not_checked": old_data["not_checked"]} if "not_checked" in old_data
                   else {})}
        validate_reference(json.loads(json.dumps(data)), p, "checks_file")
        if data != old_data:
            _write_json(p, data)
    return moved + [_summary("accept --quick", len(moved), within)]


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


def _hostile_files(ref_dir: Path, nb: str, case):
    good = {"name": "x", "kind": "paper", "value": 1.0, "abs": 0.1, "source": "p. 1"}
    path = ref_dir / f"{nb}.json"
    if case is None:
        import shutil

        shutil.rmtree(ref_dir)
        return
    if case == "INF_TOL":
        path.write_text(json.dumps({"notebook": nb, "checks": [good]}).replace(
            '"abs": 0.1', '"abs": Infinity'))
        return
    if case == "NAN_VALUE":
        path.write_text(json.dumps({"notebook": nb, "checks": [good]}).replace(
            '"value": 1.0', '"value": NaN'))
        return
    if case == "DUPLICATE":
        path.write_text(json.dumps({"notebook": nb, "checks": [good, dict(good, abs=0.2)]}))
        return
    if case == "NOT_OBJECT":
        path.write_text(json.dumps({"notebook": nb, "checks": ["x"]}))
        return
    if not case or "checks" in case:
        path.write_text(json.dumps({**({"notebook": nb} if case else {}), **case}))
        return
    c = dict(good)
    for k, v in case.items():
        if k == "drop":
            c.pop(v)
        elif v is None:
            c.pop(k)
        else:
            c[k] = v
    path.write_text(json.dumps({"notebook": nb, "checks": [c]}))


def selftest_schema(reference_dir=None, notebooks_dir=None) -> list[str]:
    """Feed every :data:`HOSTILE` reference to the loader (in a temporary copy) and require a
    :class:`ReferenceError`; returns one line per case."""

    src = Path(reference_dir) if reference_dir else paths.REFERENCE
    refs = load_reference(src, notebooks_dir)
    nb = sorted(refs)[0]
    lines = []
    for what, case in HOSTILE.items():
        lines.append(expect_refused(
            src, "data/reference", lambda d, case=case: _hostile_files(d, nb, case),
            lambda d: load_reference(d, notebooks_dir), what,
            ignore=("figures", "quick")))
    return lines


def expect_refused(src: Path, shown: str, spoil, load, what: str, ignore=()) -> str:
    """Copy the reference folder ``src`` to a temporary one, let ``spoil(folder)`` damage
    it, and require ``load(folder)`` to raise a :class:`ReferenceError` (the selftests of
    the numbers and of the figures); returns the line saying so, the folder shown as
    ``shown``.

    Raises
    ------
    NiteError
        The damaged reference was accepted.
    """
    import shutil
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / Path(shown).name
        shutil.copytree(src, d, ignore=shutil.ignore_patterns(*ignore))
        spoil(d)
        try:
            load(d)
        except ReferenceError as exc:
            return f"{what}: refused -- {str(exc).replace(str(d), shown)}"
    raise NiteError(f"selftest: a reference with {what} was accepted")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _away(x: float, b: float, sign: float) -> float:
    """A number on the ``sign`` side of bound ``b``, as far from it as ``x`` is on the other
    (``x`` mirrored across ``b``), and never ``b`` itself."""
    d = abs(x - b) or max(abs(b) * 1e-6, 1e-12)
    y = b + sign * d
    return y if y != b else b + sign * max(abs(b) * 1e-6, 1e-12)


def _mutation(c: dict, values: dict) -> tuple[object, str]:
    """The recorded value of check ``c``'s result that must turn its verdict to "fail",
    and what was done: a value moved by 10 tolerances, an exact value changed, a bound
    crossed (the result mirrored across it), |x| put at 1.5 x its abs_below. For an
    expected failure (a documented non-reproduction) the mutation makes it pass, which is
    drift.

    Raises
    ------
    NiteError
        The check's result is not a number the comparison could be moved by.
    """
    name = c["name"]
    ours = _num(values[name]["value"])
    expect_fail = c.get("expect") == "fail"
    if "equals" in c:
        v = c["equals"]
        if expect_fail:
            return v, "set to its exact value"
        new = (not v if isinstance(v, bool) else f"{v} (mutated)" if isinstance(v, str)
               else v + max(1.0, abs(v)) if _is_number(v) else 0.0)
        return new, f"{_fmt(v)} changed to {_fmt(new)} (exact)"
    if not _is_number(ours):
        raise NiteError(f"selftest: cannot mutate {name}: its recorded value {_fmt(ours)} is "
                        "not a finite number")

    def operand(key):
        ref = c[key]
        return _num(values[ref]["value"]) if isinstance(ref, str) else ref

    if "value" in c:
        ref = operand("value")
        if "sensitivity" in c:
            tol = sensitivity_tolerance(c)[0]
        else:
            tol = c.get("abs", 0.0) + c.get("rel", 0.0) * abs(ref)
        if expect_fail:
            return ref, "set to its reference (a documented failure made to pass)"
        step = 10 * max(tol, FLOOR_ULPS * math.ulp(abs(ref)), 1e-300)
        return ref + math.copysign(step, (ours - ref) or 1.0), f"+10 x {tol:.3g}"
    if "abs_below" in c:
        b = c["abs_below"]
        new = math.copysign((0.5 if expect_fail else 1.5) * b, ours or 1.0)
        return new, f"|x| set to {0.5 if expect_fail else 1.5:g} x its bound {_fmt(b)}"
    key = "less_than" if "less_than" in c else "greater_than"
    b = operand(key)
    passing_side = -1.0 if key == "less_than" else 1.0
    new = _away(ours, b, passing_side if expect_fail else -passing_side)
    return new, f"mirrored across its bound {_fmt(b)} (now {_fmt(new)})"


def selftest_numbers(refs: dict, results: dict, notebooks_dir=None, reference_dir=None
                     ) -> list[str]:
    """Mutate the recorded result of every number check, one check at a time (in memory:
    :func:`check_rows` on the mutated results, what :func:`run_checks` runs), and require
    that check to fail; every check counts, none is skipped. Returns one line per check.

    Raises
    ------
    NiteError
        A mutated check did not fail, a check could not be mutated, or a check is not
        applicable (n/a: nothing to mutate).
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
            mutated = {**rec, "results": {**rec["results"],
                                          c["name"]: {**rec["results"][c["name"]],
                                                      "value": new}}}
            rows = check_rows({nb: ref}, {nb: mutated}, notebooks_dir, reference_dir)
            if len(rows) != len(ref["checks"]) or rows[i].verdict != "fail":
                raise NiteError(f"selftest: {label} mutated ({how}) did not fail: "
                                f"{rows[i].verdict if len(rows) > i else 'no row'}; a check "
                                "that cannot fail is a defect")
            lines.append(f"{label}: {how} -> fail (as it must)")
    return lines


def selftest(results_dir=None, reference_dir=None, notebooks_dir=None, figures_dir=None,
             figure_reference_dir=None, real_changes: bool = True) -> list[str]:
    """Show that the check can fail: every hostile reference is refused; on the real
    recorded results (mutated in memory) every number check's result is mutated and the
    check must fail (:func:`selftest_numbers`), every curve check's series is moved and must
    fail (:func:`nite.pipeline.figures.selftest_figures`), and the untouched results pass.
    The last line counts the checks mutated and caught, which must be every check loaded.
    Returns one line per case.

    Raises
    ------
    NiteError
        A case the check should have caught passed, a check was skipped, or the real results
        do not pass.
    """
    from .figures import run_figure_checks, selftest_figures

    figures_dir, figure_reference_dir = _beside(results_dir, reference_dir, figures_dir,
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


def _run_sensitivity(ns) -> int:
    """``reference sensitivity [NB ...]``: the ensembles of :mod:`nite.pipeline.sensitivity`
    (Ctrl-C stops the runs and removes their scratch folder: exit 130)."""
    from .sensitivity import sensitivity

    modes = (ns.only,) if ns.only else ("full", "quick")
    try:
        return sensitivity(ns.names or None, modes, ns.jobs,
                           ns.reference, None if ns.reference is None else
                           str(Path(ns.reference) / "quick"), ns.notebooks)
    except KeyboardInterrupt as exc:
        print(f"sensitivity: stopped by {str(exc) or 'SIGINT'}; the runs were stopped and "
              "their scratch folder removed, no reference was written for the notebooks "
              "not finished", file=sys.stderr)
        return 130


#: real changes the check must catch on any machine (issue 16 §3): (notebook, what, the
#: papermill parameters that make the change, {recorded name: the name it replaces}); run in
#: quick mode and compared with the quick references (data/reference/quick/), which are what
#: make test checks. The BLDC plant gain is no case: the DOB makes the steady state blind to
#: it (a +1 % gain moves no 05 error by more than 0.04 rpm, within the errors' sampling
#: noise), which is the disturbance observer doing its job, not a check too weak to see it
REAL_CHANGES = (
    ("05_bldc", "BLDC speed reference 2000 -> 2020 rpm (+1 %)", {"reference_rpm": 2020.0},
     {}),
    ("05_bldc", "BLDC load 7 -> 7.07 V (+1 %)", {"loads": [7.07, 8.5]},
     {"_7.07V": "_7V"}),
    ("01_motivation", "noise level sigma 0.04 -> 0.0404 (+1 %)", {"sigma": 0.0404}, {}),
)


def selftest_real_changes(quick_reference_dir=None, notebooks_dir=None, jobs: int = 2,
                          cases=REAL_CHANGES) -> list[str]:
    """Rerun each notebook of :data:`REAL_CHANGES` in quick mode as is and with each change
    (into ``build/selftest``, removed afterwards), and require: the run as is passes its
    quick references, and each changed run fails a value check of them. The changed run's
    results are relabelled with the default parameters first -- a change made in the code
    leaves the parameters as they were, and otherwise its checks would only say "n/a" --
    and a result whose name carries the changed parameter gets the name it replaces. Every
    case counts; one that could not be run is an error, never a skip. Returns one line per
    case.

    Raises
    ------
    NiteError
        A case's run as is does not pass, a changed run passes, or a case was not run.
    """
    import shutil

    from .parameters import notebook_defaults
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
            if case:
                for new, old in case[3].items():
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


def _tolerance_number(text: str) -> float:
    """The number in a check row's tolerance text (``±1e-07 (...)``), 0 if none."""
    try:
        return float(text.lstrip("±").split()[0])
    except (ValueError, IndexError):
        return 0.0


def _error(exc) -> int:
    print(f"check: error: {exc}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    """``python -m nite.pipeline.reference check|accept|selftest``: exit 0 (all pass), 1 (a
    check failed or is missing) or 2 (bad reference data or a refused accept; one line on
    stderr)."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m nite.pipeline.reference",
                                 description="Compare recorded results with data/reference.")
    ap.add_argument("action", choices=("check", "accept", "selftest", "sensitivity"))
    ap.add_argument("names", nargs="*", metavar="NB",
                    help="sensitivity: the notebooks to run (default all)")
    ap.add_argument("--only", choices=("full", "quick"), default=None,
                    help="sensitivity: only the full or only the quick ensembles")
    ap.add_argument("--jobs", type=int, default=2,
                    help="sensitivity: runs at a time (default 2)")
    ap.add_argument("--results", default=None, help="results folder (default reports/results)")
    ap.add_argument("--reference", default=None, help="reference folder (default data/reference)")
    ap.add_argument("--figures", default=None, help="figure data folder (default reports/figures)")
    ap.add_argument("--figure-reference", default=None,
                    help="figure reference folder (default data/reference/figures)")
    ap.add_argument("--notebooks", default=None, help="notebooks folder (default notebooks)")
    ap.add_argument("--allow-na", action="store_true",
                    help="check: let checks of notebooks run with non-default parameters show "
                         "n/a without failing (by default they fail: they verify nothing)")
    ap.add_argument("--quick", action="store_true",
                    help="check/accept the quick-mode references (data/reference/quick) "
                         "against the results of a quick build (give --results)")
    ns = ap.parse_args(argv)
    from .figures import run_figure_checks

    # a results folder's figures sit beside it (reports/results, reports/figures), and a
    # reference folder's figure references inside it (data/reference/figures)
    if ns.figures is None and ns.results is not None:
        ns.figures = str(Path(ns.results).parent / "figures")
    if ns.figure_reference is None and ns.reference is not None:
        ns.figure_reference = str(Path(ns.reference) / "figures")
    nbs = ns.notebooks

    if ns.names and ns.action != "sensitivity":
        return _error(f"{ns.action} takes no notebook names (got {ns.names[0][:40]!r}); "
                      "fix: leave them out")
    if ns.jobs < 1:
        return _error(f"--jobs {ns.jobs}: give at least 1")
    try:
        if ns.action == "sensitivity":
            return _run_sensitivity(ns)
        if ns.action == "selftest":
            lines = selftest(ns.results, ns.reference, nbs, ns.figures, ns.figure_reference)
            print("\n".join(lines) + f"\nselftest: all {len(lines) - 1} cases were caught "
                  "(hostile references refused, every check mutated failed) and the recorded "
                  "results passed")
            return 0
        if ns.action == "accept":
            if ns.quick:
                if not ns.results:
                    return _error("accept --quick needs --results DIR (a quick build's results)")
                changes = accept_quick(ns.results, ns.reference, nbs)
            else:
                changes = accept(ns.results, ns.reference, nbs, ns.figures,
                                 ns.figure_reference)
            print("\n".join(changes))
            return 0
        if ns.quick:
            rows = run_checks(ns.results, ns.reference or paths.QUICK_REFERENCE, nbs)
            figs = []
        else:
            rows = run_checks(ns.results, ns.reference, nbs)
            figs = run_figure_checks(ns.figures, ns.figure_reference, ns.results, nbs)
    except NiteError as exc:
        return _error(exc)
    allrows = rows + figs
    bad = [r for r in allrows if r.verdict in FAILING]
    na = sum(r.verdict in ("n/a", "not reproduced") for r in allrows)
    print(format_table(rows))
    if figs:
        from .figures import format_figure_table

        print("\n" + format_figure_table(figs))
    skipped = [r for r in allrows if r.verdict == "n/a"]
    not_reproduced = na - len(skipped)
    print(f"\ncheck: {len(allrows) - len(bad) - na} passed, {len(bad)} failed"
          + (f", {not_reproduced} not reproduced (documented)" if not_reproduced else "")
          + (f", {len(skipped)} n/a (non-default parameters)" if skipped else "")
          + f"; of {len(rows)} number checks and {len(figs)} curve checks")
    if skipped and not ns.allow_na:
        # the gate checks what the defaults compute: results that claim other parameters
        # (a make section, a quick build, or an edited file) verify nothing
        nbs_na = sorted({r.notebook for r in skipped})
        print(f"check: error: {len(skipped)} checks of {', '.join(nbs_na)} were not applied "
              "(results from non-default parameters or quick mode); run `make report` to "
              "check the defaults", file=sys.stderr)
        return max(verdict_exit_code(allrows), 1)
    if bad:
        num_bad = [r for r in bad if r in rows]
        fig_bad = [r for r in bad if r not in rows]
        print("\nDrifted or missing:")
        if num_bad:
            print(format_table(num_bad))
        if fig_bad:
            from .figures import format_figure_table

            print(format_figure_table(fig_bad))
        print("\nEnvironment (this run's results against the reference's lock):")
        print("\n".join(environment_notes(allrows, ns.results)))
    return verdict_exit_code(allrows)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
