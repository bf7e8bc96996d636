"""Reading and validating reference files; the bounds on their tolerances; writing locks.

``data/reference/<notebook>.json`` holds number checks, ``quick/`` those of quick-mode runs,
``figures/<name>.json`` the data behind one figure. Each file is validated against
``nite/pipeline/reference.schema.json`` (types, ``rel <= 0.25``, ``k_stderr <= 10``, 3 runs
or more in a sensitivity), then here by what a schema cannot say, since a finite tolerance
can check nothing as surely as an infinite one: a value's tolerance (abs + rel*|v|, or
:data:`SPREAD_MULTIPLE` x a measured spread, at least :data:`FLOOR_ULPS` ulp) at most
0.25*max(|v|, 1), for a value named by another result when the check runs; ``abs_below`` at
most 0.25 x the file's scale (max(1, largest locked number), never a bound), numeric bounds
within it; a spread's range holding the locked value; no check against itself, a statistic
of itself (``_lo``/``_hi``/``_stderr``) or a chain back to it, nor the same check twice; a
figure series' margins (abs + rel*S, k_stderr*max(stderr), switching) at most 0.25*S + 1e-9,
S = max|y|. The loosest locked tolerances sit 25 times inside these caps. A refusal is a
one-line :class:`ReferenceError` naming the file, the entry and the fix (the CLI exits 2).
"""

from __future__ import annotations

import json
import math
import re
from collections import namedtuple
from functools import lru_cache
from pathlib import Path

import numpy as np

from ...errors import NiteError
from .. import paths

__all__ = ["ReferenceError", "validate_reference", "read_reference", "load_reference",
           "load_figure_reference", "tolerance_problem", "sensitivity_tolerance",
           "value_tolerance", "series_tolerance_problem", "format_value", "beside",
           "SPREAD_MULTIPLE", "FLOOR_ULPS", "K_STDERR", "FAILING"]

COMPARISONS = ("value", "equals", "less_than", "greater_than", "abs_below")
TOL_FRACTION = 0.25         # a tolerance or bound is at most this fraction of its scale
SPREAD_MULTIPLE = 10        # a sensitivity licenses this many times its spread ...
FLOOR_ULPS = 4              # ... and at least this many ulp of the value
K_STDERR = 5.0              # band series pass within this many combined standard errors
ABS_FLOOR = 1e-9            # a series' cap is TOL_FRACTION x max|y| plus this
FAILING = ("fail", "missing")                    # the verdicts that fail the build
SCHEMA_PATH = Path(__file__).resolve().parents[1] / "reference.schema.json"
_SCHEMA = "nite/pipeline/reference.schema.json"


class ReferenceError(NiteError):
    """The reference data is missing, malformed or checks nothing (the CLI exits 2)."""


#: what ``NaN``, ``Infinity`` or an overflowing literal parse to: neither a number nor a
#: string, so the schema refuses it wherever it stands (and names the entry)
_NonFinite = namedtuple("_NonFinite", "text")


def is_number(x) -> bool:
    """A finite int or float, not a bool."""
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _read(path: Path):
    """A file's JSON, non-finite numbers kept for :func:`validate_reference` to refuse."""
    try:
        return json.loads(paths.read_file(path).decode("utf-8"), parse_constant=_NonFinite,
                          parse_float=lambda t: float(t) if math.isfinite(float(t)) else
                          _NonFinite(t))
    except OSError as exc:
        problem = f"cannot be read ({exc.strerror}); fix: restore it (git checkout -- {path})"
    except json.JSONDecodeError as exc:
        problem = f"not valid JSON ({exc.msg}, line {exc.lineno}); fix the file"
    except RecursionError:
        problem = "nested too deeply to be a reference file; fix the file"
    except UnicodeDecodeError as exc:
        problem = f"not UTF-8 text (byte {exc.start}); fix the file"
    except ValueError as exc:        # e.g. an integer beyond Python's 4300-digit limit
        problem = f"holds a number JSON cannot read here ({str(exc)[:80]}); fix the file"
    raise ReferenceError(f"{path}: {problem}")


def _where(data, error) -> str:
    """``checks[3] ('e_ss').abs`` for an error's path."""
    out, node = "", data
    for key in error.absolute_path:
        if isinstance(key, int) and isinstance(node, list):
            node = node[key]
            label = node.get("name", node.get("id")) if isinstance(node, dict) else None
            out += f"[{key}]" + (f" ({label[:60]!r})" if isinstance(label, str) else "")
        else:
            out += f".{key}" if out else str(key)
            node = node.get(key) if isinstance(node, dict) else None
    return out or "top level"


_TOLERANCE = "give abs and/or rel next to a numeric value, or measure a sensitivity"
_FIXES = {"additionalProperties": f"remove or rename the unknown key (see {_SCHEMA})",
          "dependentRequired": "add the key it needs (a why beside expect, a value beside "
                               "abs/rel)", "then": _TOLERANCE, "anyOf": _TOLERANCE}


def _explain(error) -> str:
    """What is wrong, and the fix: the validator's own words, or the schema's description."""
    v, inst = error.validator, error.instance
    desc = error.schema.get("description") or (error.parent and error.parent.schema.get(
        "description")) if isinstance(error.schema, dict) else None
    fix = _FIXES.get(v) or (f"add the missing key ({desc})" if v == "required" and desc else
                            f"write {desc}" if desc else f"see {_SCHEMA}")
    if isinstance(inst, _NonFinite):
        problem = f"non-finite number {inst.text}"
    elif v in ("then", "anyOf"):
        problem = "a numeric value needs a tolerance"
    elif v == "oneOf":
        found = [k for k in COMPARISONS if k in inst] if isinstance(inst, dict) else None
        problem = f"{str(inst)[:60]} has the wrong type" if found is None else (
            f"has {len(found)} comparisons ({', '.join(found) or 'none'}); needs exactly one "
            f"of {', '.join(COMPARISONS)}")
    elif v in ("minimum", "exclusiveMinimum", "maximum"):
        problem = (f"{inst!r} is {'above' if v == 'maximum' else 'below'} the allowed {v} "
                   f"{error.validator_value}")
    elif v == "const":
        problem = f"is {json.dumps(inst)}, must be {json.dumps(error.validator_value)}"
    else:
        problem = "is empty" if v == "minItems" else error.message[:160]
    return f"{problem}; fix: {fix}"


@lru_cache(maxsize=4)
def _validator(what: str):
    import jsonschema

    schema = json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    return jsonschema.Draft202012Validator({**schema, "$ref": f"#/$defs/{what}"})


def _shortened(data):
    """A figure file with x/y/stderr cut to one item when every item is what the schema's
    item rule allows (jsonschema is slow on 10^5 numbers one by one); else the file."""
    keys = ("x", "y", "stderr")
    try:
        if all(v is None or (type(v) in (int, float) and (k != "stderr" or v >= 0))
               for s in data["series"] for k in keys for v in s.get(k, ())):
            return {**data, "series": [{**s, **{k: s[k][:1] for k in keys if k in s}}
                                       for s in data["series"]]}
    except (TypeError, KeyError, AttributeError):
        pass
    return data


def validate_reference(data, path: Path, what: str = "checks_file"):
    """Validate a parsed ``checks_file`` or ``figure_file``: the schema, then the bounds of
    the module docstring; a :class:`ReferenceError` names the file, entry, problem and fix."""
    import jsonschema

    best = jsonschema.exceptions.best_match
    error = best(_validator(what).iter_errors(_shortened(data)))
    if error is not None:           # the exact path, from the file in full
        error = best(_validator(what).iter_errors(data))
        raise ReferenceError(f"{path}: {_where(data, error)}: {_explain(error)}")
    key = "notebook" if what == "checks_file" else "name"
    if data[key] != Path(path).stem:
        raise ReferenceError(f"{path}: {key} is {data[key]!r} but the file is "
                             f"{Path(path).name}; fix: make them the same")
    if what == "figure_file":
        for i, s in enumerate(data["series"]):
            if problem := series_tolerance_problem(s):
                raise ReferenceError(f"{path}: series[{i}] ({s['id'][:60]!r}): {problem}")
        return
    scale, seen, names = _file_scale(data["checks"]), {}, {c["name"] for c in data["checks"]}
    for i, c in enumerate(data["checks"]):
        where = f"{path}: checks[{i}] ({c['name'][:60]!r})"
        if problem := (reference_problem(c, data["checks"]) or tolerance_problem(c, scale=scale)
                       or sensitivity_problem(c)):
            raise ReferenceError(f"{where}: {problem}")
        key = (c["name"], c["kind"], next((k, json.dumps(c[k])) for k in COMPARISONS if k in c))
        if key in seen:
            raise ReferenceError(f"{where} repeats checks[{seen[key]}] (same name, kind and "
                                 "comparison); fix: remove one of them")
        seen[key] = i
    for i, e in enumerate(data.get("not_checked", [])):
        where = f"{path}: not_checked[{i}] ({e['name'][:60]!r})"
        if e["name"] in names:
            raise ReferenceError(f"{where} is also checked; fix: remove it from not_checked")
        if e["checked_by"] not in names:
            raise ReferenceError(f"{where} says it is checked by {e['checked_by'][:60]!r}, "
                                 "which no check names; fix: add that check or name one")


# ---- bounds on number checks ----------------------------------------------------------

def sensitivity_tolerance(c: dict) -> tuple[float, str]:
    """The tolerance a ``sensitivity`` licenses, and its text: :data:`SPREAD_MULTIPLE` x
    spread, at least :data:`FLOOR_ULPS` ulp of the value (a bit-identical ensemble)."""
    s = c["sensitivity"]
    floor, tol = FLOOR_ULPS * math.ulp(abs(float(c["value"]))), SPREAD_MULTIPLE * s["spread"]
    if tol >= floor and s["spread"] > 0:
        return tol, f"{SPREAD_MULTIPLE:g} × spread over {s['ensemble']} runs"
    return floor, f"{FLOOR_ULPS} ulp; spread {s['spread']:.2g} over {s['ensemble']} runs"


def value_tolerance(c: dict, ref: float) -> tuple[float, str]:
    """The tolerance of a ``value`` check around ``ref`` (its sensitivity's, or abs +
    rel*|ref|) and its text (``±1e-07``)."""
    if "sensitivity" in c:
        tol, why = sensitivity_tolerance(c)
        return tol, f"±{tol:.3g} ({why})"
    tol = c.get("abs", 0.0) + c.get("rel", 0.0) * abs(ref)
    return tol, f"±{tol:.3g}"


def tolerance_problem(c: dict, ref=None, scale: float = 1.0) -> str | None:
    """What is wrong with check ``c``'s tolerance or numeric bound (compared with ``ref``,
    default its value, in a file of scale ``scale``), None if nothing."""
    ref, big = c.get("value") if ref is None else ref, max(scale, 1.0)
    file = f"the file's scale, max(1, largest |number| it locks) = {big:.3g}"
    limits = []
    if "value" in c and is_number(ref):
        tol, text = value_tolerance(c, ref)
        limits.append((f"tolerance {text}", tol, TOL_FRACTION * max(abs(ref), 1.0),
                       f"{TOL_FRACTION:g} x max(|{ref:.6g}|, 1)"))
    if "abs_below" in c:
        limits.append((f"abs_below {c['abs_below']:.3g}", c["abs_below"], TOL_FRACTION * big,
                       f"{TOL_FRACTION:g} x {file}"))
    limits += [(f"|{k}| = {abs(c[k]):.3g}", abs(c[k]), big, file)
               for k in ("less_than", "greater_than") if is_number(c.get(k))]
    for what, x, cap, of in limits:
        if x > cap:
            return (f"{what} exceeds {cap:.3g} ({of}) and would accept almost any result; "
                    f"fix: give at most {cap:.3g}, or check a number beside it")
    return None


def sensitivity_problem(c: dict) -> str | None:
    """What is wrong with check ``c``'s ``sensitivity`` (None if nothing or none): it
    belongs to a regression value in place of abs/rel, one setting per run, spread = max -
    min, and its range widened by its tolerance holds the locked value (else it is stale)."""
    s, v = c.get("sensitivity"), c.get("value")
    if s is None:
        return None
    fix = "fix: rerun make sensitivity"
    if c["kind"] != "regression" or not is_number(v):
        return ("a sensitivity belongs only to a regression check of a number; fix: remove it "
                "or make the check a regression value")
    if "abs" in c or "rel" in c:
        return ("a check with a sensitivity takes its tolerance from the spread, not from "
                "abs/rel beside it; fix: remove abs and rel, or the sensitivity")
    if len(s["settings"]) != s["ensemble"]:
        return f"the ensemble has {s['ensemble']} runs but {len(s['settings'])} settings; {fix}"
    if not s["min"] <= s["max"] or s["spread"] != s["max"] - s["min"]:
        return f"spread {s['spread']!r} is not max - min of the ensemble; {fix}"
    tol = sensitivity_tolerance(c)[0]
    if not s["min"] - tol <= v <= s["max"] + tol:
        return (f"the locked value {v:.17g} lies outside the ensemble's range [{s['min']:.17g}, "
                f"{s['max']:.17g}] widened by its tolerance {tol:.3g}: the spread was measured "
                f"on other code; {fix}")
    return None


def _file_scale(checks) -> float:
    """max(1, largest |locked value or equals|): never a bound, which would license itself."""
    return max([1.0, *(abs(c[k]) for c in checks for k in ("value", "equals")
                       if is_number(c.get(k)))])


def result_stem(name: str) -> str:
    """The result a recorded name is a statistic of (``p_error_7V_lo`` -> ``p_error_7V``)."""
    return re.sub(r"(.)_(lo|hi|stderr)$", r"\1", name)


def _operand(c: dict):
    return next((c[k] for k in ("value", "less_than", "greater_than")
                 if isinstance(c.get(k), str)), None)


def reference_problem(c: dict, checks) -> str | None:
    """What is wrong with the result check ``c`` compares with by name (None if nothing):
    itself, a statistic of itself, or a chain of by-name comparisons back to it."""
    own, first = c["name"], _operand(c)
    if first is None:
        return None
    edges = {}
    for other in checks:
        if _operand(other) is not None:
            edges.setdefault(other["name"], []).append(_operand(other))
    chain, stack = {first: [own, first]}, [first]
    while stack:                           # each name visited once: bounded by the file
        node = stack.pop()
        path = chain[node]
        if result_stem(node) == result_stem(own):
            how = ("itself" if node == own else f"{node!r}, a statistic derived from the same "
                   f"result {result_stem(own)!r}") if len(path) == 2 else \
                f"itself through the chain {' -> '.join(path)}"
            return (f"compares {own!r} with {how}: it passes (or fails) whatever the notebook "
                    "computes; fix: compare with a number (a locked value or the paper's) or "
                    "with an independent result")
        for nxt in edges.get(node, ()):
            if nxt not in chain:
                chain[nxt] = [*path, nxt]
                stack.append(nxt)
    return None


# ---- bounds on figure series ----------------------------------------------------------

def arr(v) -> np.ndarray:
    """A JSON list of numbers (None for a gap) as a float array (NaN for a gap)."""
    return np.array(v, dtype=float)          # numpy reads None as NaN


def series_scale(s: dict) -> float:
    """A series' scale: max|y| (0 for an all-empty series)."""
    y = arr(s["y"])
    return float(np.nanmax(np.abs(y))) if np.isfinite(y).any() else 0.0


def window_stats(x, y, window):
    """(mean, min, max, count) of y over x in ``window``, None if no finite point there."""
    x, y = arr(x), arr(y)
    w = (x >= window[0]) & (x <= window[1]) & np.isfinite(y)
    if not w.any():
        return None
    return float(np.mean(y[w])), float(np.min(y[w])), float(np.max(y[w])), int(w.sum())


def series_tolerance_problem(s: dict) -> str | None:
    """What is wrong with a reference series (None if nothing): lengths, and each margin
    against the cap 0.25*max|y| + 1e-9 (the module docstring)."""
    n, sw, spec = len(s["y"]), s.get("switching"), s["tolerance"]
    if len(s["x"]) != n or len(s.get("stderr", s["y"])) != n:
        return "x, y and stderr have different lengths; fix: re-lock it with make accept"
    scale = series_scale(s)
    margins = [("tolerance abs + rel*max|y|",
                spec.get("abs", 0.0) + spec.get("rel", 0.0) * scale)]
    if "k_stderr" in spec:
        se = np.nan_to_num(arr(s["stderr"]))
        margins.append(("the stderr band k_stderr x max(stderr)",
                        spec["k_stderr"] * float(se.max()) if len(se) else 0.0))
    if sw is not None:
        if not sw["window"][0] < sw["window"][1]:
            return f"switching window {sw['window']} is empty; fix: give [start, end], start < end"
        stats = window_stats(s["x"], s["y"], sw["window"])
        if stats is None or stats[3] < 2:
            return (f"switching window {sw['window']} holds fewer than 2 points of the "
                    "series; fix: give a window inside its x range")
        margins += [(f"switching {k}", sw[k]) for k in ("mean_abs", "band_abs")]
    cap = TOL_FRACTION * scale + ABS_FLOOR
    for what, x in margins:
        if x > cap:
            return (f"{what} = {x:.3g} exceeds {cap:.3g} ({TOL_FRACTION:g} x max|y| = "
                    f"{scale:.3g}, + {ABS_FLOOR:g}) and would accept almost any curve; fix: "
                    f"give a tolerance <= {cap:.3g}, or re-lock it with make accept")
    return None


# ---- loading ----------------------------------------------------------------------------

def _load(d: Path, what: str, notebooks_dir, fix: str) -> dict[str, dict]:
    """Every file of folder ``d``, validated as ``what``, by name."""
    kind = "reference" if what == "checks_file" else "figure reference"
    files = {p.stem: p for p in sorted(d.glob("[!.]*.json"))}   # no editor temp files
    if not files:
        problem = f"has no {kind}s" if d.is_dir() else "does not exist"
        raise ReferenceError(f"{kind} folder {d} {problem}; fix: {fix}")
    notebooks = paths.notebook_names(notebooks_dir)
    missing = [nb for nb in notebooks if nb not in files] if what == "checks_file" else []
    if missing:
        raise ReferenceError(f"{d / missing[0]}.json: notebook {missing[0]} has no reference "
                             f"file; fix: write one with at least one check (see {_SCHEMA})")
    out = {}
    for stem, p in files.items():
        if what == "checks_file" and notebooks and stem not in notebooks:
            raise ReferenceError(f"{p}: no notebook {stem}.ipynb; fix: remove the file or "
                                 "rename it to a notebook's name")
        out[stem] = data = read_reference(p, what)
        if what == "figure_file" and notebooks and data["notebook"] not in notebooks:
            raise ReferenceError(f"{p}: notebook is {data['notebook']!r}, which does not exist; "
                                 "fix: remove the file or name the notebook that draws it")
    return out


def read_reference(path: Path, what: str = "checks_file"):
    """One reference file, read (bounded: :func:`~nite.pipeline.paths.read_file`) and
    validated as ``what``; a one-line :class:`ReferenceError` otherwise."""
    data = _read(Path(path))
    validate_reference(data, path, what)
    return data


def load_reference(reference_dir=None, notebooks_dir=None) -> dict[str, dict]:
    """Every ``<notebook>.json`` of ``reference_dir`` (default ``data/reference``),
    validated, by notebook name; every notebook needs a file and every file a notebook."""
    return _load(Path(reference_dir or paths.REFERENCE), "checks_file", notebooks_dir,
                 "pass the folder that holds <notebook>.json (default data/reference)")


def load_figure_reference(figure_reference_dir=None, notebooks_dir=None) -> dict[str, dict]:
    """Every figure reference (default ``data/reference/figures``), validated, by name."""
    return _load(Path(figure_reference_dir or paths.FIGURE_REFERENCE), "figure_file",
                 notebooks_dir, "lock the figures with make accept (from a clean tree)")


# ---- writing ----------------------------------------------------------------------------

def format_value(x) -> str:
    """How a recorded value is shown in tables (6 significant digits for a float)."""
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def beside(results_dir, reference_dir, figures_dir=None, figure_reference_dir=None):
    """The figure folders that go with a results and a reference folder: ``reports/results``
    -> ``reports/figures``, ``data/reference`` -> ``data/reference/figures``."""
    if figures_dir is None and results_dir is not None:
        figures_dir = Path(results_dir).parent / "figures"
    if figure_reference_dir is None and reference_dir is not None:
        figure_reference_dir = Path(reference_dir) / "figures"
    return figures_dir, figure_reference_dir
