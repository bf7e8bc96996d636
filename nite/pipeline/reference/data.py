"""Reading and validating reference files; the bounds on their tolerances; writing locks.

``data/reference/<notebook>.json`` holds number checks on the results a notebook recorded,
``data/reference/quick/`` the same for quick-mode runs, ``data/reference/figures/<name>.json``
the data behind one figure. Every file is validated against one schema
(``nite/pipeline/reference.schema.json``: types, ``rel <= 0.25``, ``k_stderr <= 10``, at
least 3 runs in a sensitivity) before anything is compared. A finite tolerance can check
nothing as surely as an infinite one, so what a schema cannot say (a bound relative to
another number) is checked here:

* ``value`` v: abs + rel*|v| (or what a ``sensitivity`` licenses, :data:`SPREAD_MULTIPLE` x
  its spread, at least :data:`FLOOR_ULPS` ulp) at most 0.25*max(|v|, 1); by name of another
  result, the same rule on that result's value when the check runs;
* ``abs_below`` at most 0.25 x the file's scale (max(1, largest locked ``value``/``equals``),
  never taken from a bound), a numeric ``less_than``/``greater_than`` within that scale;
* a sensitivity's range brackets the locked value, one setting per run;
* a check compared by name with itself, a statistic of itself (``_lo``/``_hi``/``_stderr``)
  or through a chain back to itself, and the same check twice, are refused;
* a figure series: with S = max|y|, abs + rel*S, k_stderr*max(stderr) and a ``switching``
  entry's margins at most 0.25*S + 1e-9; a switching window holds 2 points.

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

__all__ = ["ReferenceError", "validate_reference", "load_reference", "load_figure_reference",
           "tolerance_problem", "sensitivity_tolerance", "value_tolerance",
           "series_tolerance_problem", "format_value", "write_json", "lock_stamp", "beside",
           "SPREAD_MULTIPLE", "FLOOR_ULPS", "K_STDERR", "FAILING"]

COMPARISONS = ("value", "equals", "less_than", "greater_than", "abs_below")
#: a tolerance or bound is at most this fraction of its scale
TOL_FRACTION = 0.25
#: a measured sensitivity licenses this many times the ensemble's spread ...
SPREAD_MULTIPLE = 10
#: ... and at least this many ulp of the value (the tolerance of a spread of 0)
FLOOR_ULPS = 4
#: band series (ensemble, Monte Carlo) pass within this many combined standard errors
K_STDERR = 5.0
#: a figure series' cap is TOL_FRACTION x max|y| plus this (an all-zero curve keeps 1e-12)
ABS_FLOOR = 1e-9
#: verdicts that fail the build
FAILING = ("fail", "missing")
SCHEMA_PATH = Path(__file__).resolve().parents[1] / "reference.schema.json"
_SCHEMA = "nite/pipeline/reference.schema.json"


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


def is_number(x) -> bool:
    """A finite int or float, not a bool."""
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _read(path: Path):
    """A file's JSON, with non-finite numbers kept as markers :func:`validate_reference`
    refuses."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"), parse_constant=_NonFinite,
                          parse_float=_parse_float)
    except OSError as exc:
        raise ReferenceError(f"{path}: cannot be read ({exc.strerror}); restore it from git "
                             "(git checkout -- data/reference)") from None
    except json.JSONDecodeError as exc:
        raise ReferenceError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno}); fix the "
                             "file") from None
    except RecursionError:
        raise ReferenceError(f"{path}: nested too deeply to be a reference file; fix the "
                             "file") from None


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


_FIXES = {"additionalProperties": f"remove or rename the unknown key (see {_SCHEMA})",
          "dependentRequired": "add the key it needs (a why beside expect, a value beside "
                               "abs/rel)",
          "then": "give abs and/or rel next to a numeric value, or measure a sensitivity",
          "anyOf": "give abs and/or rel next to a numeric value, or measure a sensitivity"}


def _explain(error) -> str:
    """What is wrong, and the fix: the validator's own words, or the schema's description."""
    v, inst = error.validator, error.instance
    desc = error.schema.get("description") if isinstance(error.schema, dict) else None
    if error.parent is not None and not desc:
        desc = error.parent.schema.get("description")
    fix = _FIXES.get(v) or (f"add the missing key ({desc})" if v == "required" and desc else
                            f"write {desc}" if desc else f"see {_SCHEMA}")
    if isinstance(inst, _NonFinite):
        problem = f"non-finite number {inst.text}"
    elif v == "oneOf" and isinstance(inst, dict):
        found = [k for k in COMPARISONS if k in inst]
        problem = (f"has {len(found)} comparisons ({', '.join(found) or 'none'}); needs "
                   f"exactly one of {', '.join(COMPARISONS)}")
    elif v in ("then", "anyOf"):
        problem = "a numeric value needs a tolerance"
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
    """Validate one parsed reference file (``what``: ``checks_file`` or ``figure_file``):
    the schema, then the bounds of the module docstring; a :class:`ReferenceError` names
    the file, the entry, what is wrong and the fix."""
    import jsonschema

    best = jsonschema.exceptions.best_match
    error = best(_validator(what).iter_errors(_shortened(data) if what == "figure_file"
                                              else data))
    if error is not None and what == "figure_file":
        error = best(_validator(what).iter_errors(data))              # the exact path
    if error is not None:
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
    scale, seen = _file_scale(data["checks"]), {}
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
    names = {c["name"] for c in data["checks"]}
    for i, e in enumerate(data.get("not_checked", [])):
        where = f"{path}: not_checked[{i}] ({e['name'][:60]!r})"
        if e["name"] in names:
            raise ReferenceError(f"{where} is also checked; fix: remove it from not_checked "
                                 "or remove its checks")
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
    for suffix in ("_lo", "_hi", "_stderr"):
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return name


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
    return np.array([np.nan if e is None else e for e in v], dtype=float)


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

def _files(d: Path, what: str, fix: str) -> dict[str, Path]:
    if not d.is_dir():
        raise ReferenceError(f"{what} folder {d} does not exist; fix: {fix}")
    files = {p.stem: p for p in sorted(d.glob("*.json"))}
    if not files:
        raise ReferenceError(f"{what} folder {d} has no {what}s; fix: {fix}")
    return files


def load_reference(reference_dir=None, notebooks_dir=None) -> dict[str, dict]:
    """Every ``<notebook>.json`` of ``reference_dir`` (default ``data/reference``),
    validated, by notebook name; every notebook needs a file and every file a notebook."""
    d = Path(reference_dir or paths.REFERENCE)
    files = _files(d, "reference", "pass the folder that holds <notebook>.json (default "
                                   "data/reference)")
    notebooks = paths.notebook_names(notebooks_dir)
    for nb in notebooks:
        if nb not in files:
            raise ReferenceError(f"{d / (nb + '.json')}: notebook {nb} has no reference file; "
                                 f"fix: write one with at least one check (see {_SCHEMA})")
    for stem, p in files.items():
        if notebooks and stem not in notebooks:
            raise ReferenceError(f"{p}: no notebook {stem}.ipynb; fix: remove the file or "
                                 "rename it to a notebook's name")
    out = {stem: _read(p) for stem, p in files.items()}
    for stem, data in out.items():
        validate_reference(data, files[stem], "checks_file")
    return out


def load_figure_reference(figure_reference_dir=None, notebooks_dir=None) -> dict[str, dict]:
    """Every figure reference (default ``data/reference/figures``), validated, by name."""
    files = _files(Path(figure_reference_dir or paths.FIGURE_REFERENCE), "figure reference",
                   "lock the figures with make accept (from a clean tree) and commit them")
    notebooks = paths.notebook_names(notebooks_dir)
    out = {}
    for stem, p in files.items():
        out[stem] = data = _read(p)
        validate_reference(data, p, "figure_file")
        if notebooks and data["notebook"] not in notebooks:
            raise ReferenceError(f"{p}: notebook is {data['notebook']!r}, which does not exist; "
                                 "fix: remove the file or name the notebook that draws it")
    return out


# ---- writing ----------------------------------------------------------------------------

def format_value(x) -> str:
    """How a recorded value is shown in tables (6 significant digits for a float)."""
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def write_json(path: Path, data):
    """Write ``data`` as indented JSON through a temporary file beside ``path``."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def lock_stamp(state: dict, environment=None) -> dict:
    """The ``locked`` stamp of an entry: date, commit, ``"dirty": false`` when a commit is
    named, and the environment of the results being locked; refused for a dirty tree."""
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


def beside(results_dir, reference_dir, figures_dir=None, figure_reference_dir=None):
    """The figure folders that go with a results and a reference folder: ``reports/results``
    -> ``reports/figures``, ``data/reference`` -> ``data/reference/figures``."""
    if figures_dir is None and results_dir is not None:
        figures_dir = Path(results_dir).parent / "figures"
    if figure_reference_dir is None and reference_dir is not None:
        figure_reference_dir = Path(reference_dir) / "figures"
    return figures_dir, figure_reference_dir
