"""Reading and validating reference files; the bounds on their tolerances; writing locks.

``data/reference/<notebook>.json`` holds number checks on the results a notebook recorded,
``data/reference/quick/`` the same for quick-mode runs, ``data/reference/figures/<name>.json``
the data behind one figure. Every file is validated against one schema
(``nite/pipeline/reference.schema.json``) before anything is compared; then every tolerance
is bounded, because a finite tolerance can check nothing as surely as an infinite one:

* ``value`` v: ``rel <= 0.25`` and ``abs + rel*|v| <= 0.25*max(|v|, 1)`` (:data:`TOL_FRACTION`);
  by name of another result, the same rule on that result's value when the check runs;
* ``abs_below`` at most 0.25 x the file's scale (max(1, largest locked ``value``/``equals``),
  never taken from a bound), a numeric ``less_than``/``greater_than`` within that scale;
* a ``sensitivity`` (``make sensitivity``) licenses :data:`SPREAD_MULTIPLE` x its spread, at
  least :data:`FLOOR_ULPS` ulp, under the same cap, from at least :data:`MIN_ENSEMBLE` runs,
  and its range must bracket the locked value;
* a check compared by name with itself, a statistic of itself (``_lo``/``_hi``/``_stderr``)
  or through a chain back to itself, and the same check twice, are refused;
* a figure series: with S = max|y|, ``rel <= 0.25``, ``abs + rel*S <= 0.25*S + 1e-9``,
  ``k_stderr <= 10`` and ``k_stderr*max(stderr) <= 0.25*S + 1e-9``; a ``switching`` window
  holds 2 points and its margins obey the same cap.

The loosest locked tolerances sit 25 times inside these caps. Each refusal is a
:class:`ReferenceError`: one line naming the file, the entry and the fix (the CLI exits 2).
This module imports nothing else of the checks (a leaf).
"""

from __future__ import annotations

import json
import math
import time
from functools import lru_cache
from pathlib import Path

import numpy as np

from ...errors import NiteError
from .. import paths

__all__ = ["ReferenceError", "SCHEMA_PATH", "read_reference_json", "validate_reference",
           "load_reference", "load_figure_reference", "tolerance_problem", "bound_problem",
           "reference_problem", "sensitivity_problem", "sensitivity_tolerance", "value_tolerance",
           "series_tolerance_problem", "switching_problem", "result_stem", "format_value",
           "notebook_names", "write_json", "lock_stamp", "COMPARISONS",
           "TOL_FRACTION", "SPREAD_MULTIPLE", "FLOOR_ULPS", "MIN_ENSEMBLE", "FAILING",
           "K_STDERR", "K_STDERR_MAX", "ABS_FLOOR"]

COMPARISONS = ("value", "equals", "less_than", "greater_than", "abs_below")
#: a tolerance (number or figure series) is at most this fraction of its scale; rel as well
TOL_FRACTION = 0.25
#: an ``abs_below`` bound is at most this fraction of the file's scale
ABS_BELOW_FRACTION = 0.25
#: a numeric less_than/greater_than bound lies within this multiple of the file's scale
BOUND_SCALE = 1.0
#: name endings of a statistic of a recorded result (derived from it: no independent check)
DERIVED_SUFFIXES = ("_lo", "_hi", "_stderr")
#: a measured sensitivity licenses this many times the ensemble's spread ...
SPREAD_MULTIPLE = 10
#: ... and at least this many ulp of the value (the tolerance of a spread of 0)
FLOOR_ULPS = 4
#: the fewest runs a sensitivity may be measured from
MIN_ENSEMBLE = 3
#: verdicts that fail the build
FAILING = ("fail", "missing")
#: band series (ensemble, Monte Carlo) pass within this many combined standard errors
K_STDERR = 5.0
K_STDERR_MAX = 10.0
#: a figure series' cap is TOL_FRACTION x max|y| plus this (an all-zero curve keeps 1e-12)
ABS_FLOOR = 1e-9
SCHEMA_PATH = Path(__file__).resolve().parents[1] / "reference.schema.json"
_SCHEMA_SHOWN = "nite/pipeline/reference.schema.json"


class ReferenceError(NiteError):
    """The reference data is missing, malformed or checks nothing (the CLI exits 2)."""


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

    Parameters
    ----------
    path : path
        The file.

    Returns
    -------
    object
        The parsed JSON.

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


def _where(data, error) -> str:
    """``checks[3] ('e_ss')`` or ``series[2] ('0/1: ...')`` for an error's path."""
    parts, node = [], data
    for i, key in enumerate(error.absolute_path):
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


def _fix(error) -> str:
    desc = error.schema.get("description") if isinstance(error.schema, dict) else None
    v = error.validator
    if v == "then" or (v == "anyOf" and "abs" in json.dumps(error.validator_value)):
        return ("give abs and/or rel (a finite tolerance >= 0) next to value, or k_stderr "
                "with stderr")
    if v == "dependentRequired":
        return ("add a why (the reason the paper's claim is not reproduced)" if "'why'" in
                error.message else "add a value for abs/rel to apply to, or remove them")
    if v == "additionalProperties":
        return f"remove or rename the unknown key (see {_SCHEMA_SHOWN})"
    if v == "required":
        return f"add the missing key ({desc})" if desc else "add the missing key"
    if desc:
        return f"write {desc}"
    if error.parent is not None and error.parent.schema.get("description"):
        return f"write {error.parent.schema['description']}"
    return f"see {_SCHEMA_SHOWN}"


@lru_cache(maxsize=4)
def _validator(what: str):
    import jsonschema

    schema = json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    return jsonschema.Draft202012Validator({**schema, "$ref": f"#/$defs/{what}"})


def _shortened(data, what):
    """A figure file with each series' x/y/stderr cut to one element once every element
    is checked here as the schema's item rule would (jsonschema is slow on 10^5 numbers
    one by one); anything this refuses is validated in full."""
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
                if not (isinstance(s[key], list) and all(
                        v is None or (type(v) in (int, float) and (minimum is None or
                                                                   v >= minimum))
                        for v in s[key])):
                    return data
                s[key] = s[key][:1]
        series.append(s)
    return {**data, "series": series}


def validate_reference(data, path: Path, what: str = "checks_file"):
    """Validate one reference file's parsed JSON: the schema, then the bounds of the
    module docstring.

    Parameters
    ----------
    data : object
        The parsed file (:func:`read_reference_json`).
    path : path
        Its path (named in errors; its stem must be the file's notebook or figure name).
    what : {"checks_file", "figure_file"}
        Which kind of file.

    Raises
    ------
    ReferenceError
        One line naming the file, the entry, what is wrong and the fix.
    """
    import jsonschema

    validator = _validator(what)
    error = jsonschema.exceptions.best_match(validator.iter_errors(_shortened(data, what)))
    if error is not None and what == "figure_file":
        error = jsonschema.exceptions.best_match(validator.iter_errors(data))   # exact path
    if error is not None:
        raise ReferenceError(f"{path}: {_where(data, error)}: {_problem(error)}; fix: "
                             f"{_fix(error)}")
    name_key = "notebook" if what == "checks_file" else "name"
    if data[name_key] != Path(path).stem:
        raise ReferenceError(f"{path}: {name_key} is {data[name_key]!r} but the file is "
                             f"{Path(path).name}; fix: make them the same")
    if what == "checks_file":
        _check_bounds(data, path)
        return
    for i, s in enumerate(data["series"]):
        n = len(s["y"])
        problem = ("x, y and stderr have different lengths; fix: re-lock it with make accept"
                   if len(s["x"]) != n or ("stderr" in s and len(s["stderr"]) != n)
                   else series_tolerance_problem(s) or switching_problem(s))
        if problem:
            raise ReferenceError(f"{path}: series[{i}] ({str(s['id'])[:60]!r}): {problem}")


# ---- bounds on number checks ----------------------------------------------------------

def is_number(x) -> bool:
    """A finite int or float, not a bool."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def tolerance_problem(c: dict, ref=None, scale: float = 1.0) -> str | None:
    """What is wrong with check ``c``'s tolerance, None if nothing (the module docstring).

    Parameters
    ----------
    c : dict
        The check entry.
    ref : float, optional
        The number a ``value`` check compares with (default ``c["value"]`` if a number).
    scale : float
        The file's scale, for ``abs_below``.

    Returns
    -------
    str or None
    """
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


def sensitivity_tolerance(c: dict) -> tuple[float, str]:
    """The tolerance of a check with a ``sensitivity``: :data:`SPREAD_MULTIPLE` x spread, at
    least :data:`FLOOR_ULPS` ulp of the value (a spread of 0: the ensemble was bit-identical).

    Parameters
    ----------
    c : dict
        A check entry with ``value`` and ``sensitivity``.

    Returns
    -------
    (float, str)
        The tolerance and the text the check table shows.
    """
    s = c["sensitivity"]
    floor = FLOOR_ULPS * math.ulp(abs(float(c["value"])))
    tol = SPREAD_MULTIPLE * s["spread"]
    runs = f"over {s['ensemble']} runs"
    if tol >= floor and s["spread"] > 0:
        return tol, f"{SPREAD_MULTIPLE:g} × spread {runs}"
    return floor, f"{FLOOR_ULPS} ulp; spread {s['spread']:.2g} {runs}"


def value_tolerance(c: dict, ref: float) -> tuple[float, str]:
    """The tolerance of a ``value`` check around the number ``ref``: its sensitivity's
    (:func:`sensitivity_tolerance`) or abs + rel*|ref|.

    Parameters
    ----------
    c : dict
        The check entry.
    ref : float
        The number it compares with.

    Returns
    -------
    (float, str)
        The tolerance and its text (``±1e-07``).
    """
    if "sensitivity" in c:
        tol, why = sensitivity_tolerance(c)
        return tol, f"±{tol:.3g} ({why})"
    tol = c.get("abs", 0.0) + c.get("rel", 0.0) * abs(ref)
    return tol, f"±{tol:.3g}"


def sensitivity_problem(c: dict) -> str | None:
    """What is wrong with check ``c``'s ``sensitivity``, None if nothing or none.

    It belongs to a ``regression`` check of a number, in place of abs/rel; at least
    :data:`MIN_ENSEMBLE` runs, one setting each; spread = max - min; the tolerance it
    licenses obeys the cap; the locked value lies in [min, max] widened by it (else stale).

    Parameters
    ----------
    c : dict
        The check entry.

    Returns
    -------
    str or None
    """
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


def _file_scale(checks) -> float:
    """max(1, largest |locked value or equals|): never a bound, which would license itself."""
    return max([1.0, *(abs(c[k]) for c in checks for k in ("value", "equals")
                       if isinstance(c.get(k), (int, float))
                       and not isinstance(c.get(k), bool))])


def bound_problem(c: dict, scale: float = 1.0) -> str | None:
    """What is wrong with a numeric ``less_than``/``greater_than`` of check ``c`` (None if
    nothing): ``|bound| <= max(1, scale)``; beyond it no result on that scale violates it.

    Parameters
    ----------
    c : dict
        The check entry.
    scale : float
        The file's scale (from locked values only).

    Returns
    -------
    str or None
    """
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
    """The result a recorded name is a statistic of (``p_error_7V_lo`` -> ``p_error_7V``).

    Parameters
    ----------
    name : str

    Returns
    -------
    str
    """
    for suffix in DERIVED_SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


def _operand_name(c: dict):
    for k in ("value", "less_than", "greater_than"):
        if isinstance(c.get(k), str):
            return c[k]
    return None


def reference_problem(c: dict, checks) -> str | None:
    """What is wrong with the result check ``c`` compares with by name (None if nothing):
    itself, a statistic of itself, or a chain of by-name comparisons back to it; such a
    check passes (or fails) by construction.

    Parameters
    ----------
    c : dict
        The check entry.
    checks : list of dict
        Every check of its file.

    Returns
    -------
    str or None
    """
    own, first = c["name"], _operand_name(c)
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


def _check_bounds(data: dict, path):
    """Refuse a tolerance that cannot fail in practice, the same check twice, and a
    ``not_checked`` entry that is checked or names no check."""
    scale = _file_scale(data["checks"])
    seen = {}
    for i, c in enumerate(data["checks"]):
        where = f"checks[{i}] ({str(c['name'])[:60]!r})"
        problem = (reference_problem(c, data["checks"]) or tolerance_problem(c, scale=scale)
                   or bound_problem(c, scale) or sensitivity_problem(c))
        if problem:
            raise ReferenceError(f"{path}: {where}: {problem}")
        key = (c["name"], c["kind"], next((k, json.dumps(c[k])) for k in COMPARISONS if k in c))
        if key in seen:
            raise ReferenceError(f"{path}: {where} repeats checks[{seen[key]}] (same name, "
                                 "kind and comparison) and would be counted twice; fix: "
                                 "remove one of them")
        seen[key] = i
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


# ---- bounds on figure series ----------------------------------------------------------

def arr(v) -> np.ndarray:
    """A JSON list of numbers (None for a gap) as a float array (NaN for a gap)."""
    return np.array([np.nan if e is None else e for e in v], dtype=float)


def series_scale(s: dict) -> float:
    """A series' scale: max|y| (0 for an all-empty series)."""
    y = arr(s["y"])
    return float(np.nanmax(np.abs(y))) if np.isfinite(y).any() else 0.0


def series_tolerance_problem(s: dict) -> str | None:
    """What is wrong with a reference series' tolerance (None if nothing), against its
    scale S = max|y| (the module docstring).

    Parameters
    ----------
    s : dict
        A series of a figure reference.

    Returns
    -------
    str or None
    """
    spec, scale = s["tolerance"], series_scale(s)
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
        se = np.nan_to_num(arr(s.get("stderr", [])))
        band = k * float(se.max()) if len(se) else 0.0
        if band > cap:
            return (f"the stderr band k_stderr x max(stderr) = {band:.3g} exceeds {cap:.3g} "
                    f"({TOL_FRACTION:g} x max|y| = {scale:.3g}, + {ABS_FLOOR:g}) and would "
                    f"accept almost any curve; fix: re-lock the series with make accept")
    return None


def window_stats(x, y, window):
    """(mean, min, max, count) of y over x in ``window``, None if no finite point there."""
    x, y = arr(x), arr(y)
    w = (x >= window[0]) & (x <= window[1]) & np.isfinite(y)
    if not w.any():
        return None
    return float(np.mean(y[w])), float(np.min(y[w])), float(np.max(y[w])), int(w.sum())


def switching_problem(s: dict) -> str | None:
    """What is wrong with a series' ``switching`` entry (None if nothing or none): a window
    holding at least 2 points, margins within the cap of :func:`series_tolerance_problem`.

    Parameters
    ----------
    s : dict
        A series of a figure reference.

    Returns
    -------
    str or None
    """
    sw = s.get("switching")
    if sw is None:
        return None
    if not sw["window"][0] < sw["window"][1]:
        return f"switching window {sw['window']} is empty; fix: give [start, end], start < end"
    stats = window_stats(s["x"], s["y"], sw["window"])
    if stats is None or stats[3] < 2:
        return (f"switching window {sw['window']} holds fewer than 2 points of the series; "
                "fix: give a window inside its x range")
    scale = series_scale(s)
    cap = TOL_FRACTION * scale + ABS_FLOOR
    for key in ("mean_abs", "band_abs"):
        if sw[key] > cap:
            return (f"switching {key} {sw[key]:.3g} exceeds {cap:.3g} ({TOL_FRACTION:g} x "
                    f"max|y| = {scale:.3g}, + {ABS_FLOOR:g}) and would accept almost any "
                    f"trace; fix: give {key} <= {cap:.3g}")
    return None


# ---- loading ----------------------------------------------------------------------------

def notebook_names(notebooks_dir=None) -> list[str]:
    """The section notebooks' names (``notebooks/[0-9]*.ipynb``), sorted."""
    return sorted(p.stem for p in Path(notebooks_dir or paths.NOTEBOOKS).glob("[0-9]*.ipynb"))


def load_reference(reference_dir=None, notebooks_dir=None) -> dict[str, dict]:
    """Every ``<notebook>.json`` of ``reference_dir``, validated, by notebook name.

    Every notebook needs a reference file and every file a notebook; each file needs at
    least one check.

    Parameters
    ----------
    reference_dir : path, optional
        Default ``data/reference``.
    notebooks_dir : path, optional
        Default ``notebooks``.

    Returns
    -------
    dict

    Raises
    ------
    ReferenceError
        The folder is missing, a notebook has no file, a file names no notebook, or a file
        fails validation (one line: file, entry, fix).
    """
    d = Path(reference_dir) if reference_dir else paths.REFERENCE
    if not d.is_dir():
        raise ReferenceError(f"reference folder {d} does not exist; fix: pass the folder that "
                             "holds <notebook>.json (default data/reference)")
    files = sorted(d.glob("*.json"))
    notebooks = notebook_names(notebooks_dir)
    have = {p.stem for p in files}
    for nb in notebooks:
        if nb not in have:
            raise ReferenceError(f"{d / (nb + '.json')}: notebook {nb} has no reference file; "
                                 "fix: write one with at least one check (see "
                                 f"{_SCHEMA_SHOWN})")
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


def load_figure_reference(figure_reference_dir=None, notebooks_dir=None) -> dict[str, dict]:
    """Every figure reference, validated (``$defs/figure_file`` and the series bounds).

    Parameters
    ----------
    figure_reference_dir : path, optional
        Default ``data/reference/figures``.
    notebooks_dir : path, optional
        Default ``notebooks``.

    Returns
    -------
    dict
        By figure name.

    Raises
    ------
    ReferenceError
        The folder is missing or empty, a file names no notebook, or a file fails validation.
    """
    d = Path(figure_reference_dir) if figure_reference_dir else paths.FIGURE_REFERENCE
    if not d.is_dir():
        raise ReferenceError(f"figure reference folder {d} does not exist; fix: lock the "
                             "figures with make accept (from a clean tree) and commit them")
    notebooks = notebook_names(notebooks_dir)
    out = {}
    for p in sorted(d.glob("*.json")):
        data = read_reference_json(p)
        validate_reference(data, p, "figure_file")
        if notebooks and data["notebook"] not in notebooks:
            raise ReferenceError(f"{p}: notebook is {data['notebook']!r}, which does not exist; "
                                 "fix: remove the file or name the notebook that draws it")
        out[p.stem] = data
    if not out:
        raise ReferenceError(f"figure reference folder {d} has no figure references; fix: "
                             "lock them with make accept")
    return out


# ---- writing ----------------------------------------------------------------------------

def format_value(x) -> str:
    """How a recorded value is shown in tables (6 significant digits for a float).

    Parameters
    ----------
    x : object

    Returns
    -------
    str
    """
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def write_json(path: Path, data):
    """Write ``data`` as indented JSON through a temporary file beside ``path``."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def lock_stamp(state: dict, environment=None) -> dict:
    """The ``locked`` stamp of an entry: date, commit, ``"dirty": false`` (when a commit is
    named) and the environment of the results being locked (if their record has one).

    Parameters
    ----------
    state : dict
        ``{"commit", "dirty"}`` (:func:`nite.pipeline.results.git_state`).
    environment : dict, optional
        The results' environment fingerprint.

    Returns
    -------
    dict

    Raises
    ------
    ReferenceError
        ``state`` is a dirty tree: no lock may say ``"dirty": true``.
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
