"""A notebook's ``parameters`` cell: defaults, declared types and meanings, what a user may
set (``make section PARAMS=...``); ``tools.readme`` writes the README's tables of them.

papermill's :func:`~papermill.inspect_notebook` reads the cell (names, declared types,
defaults as written, ``# comments``). It lacks, and this module adds: the defaults as values
(:func:`ast.literal_eval`) checked against their declared types (:func:`nite.validate.declared`;
else against their own) before a notebook runs; a refusal of the lines papermill skips
silently (``x: str | None = None``); and PARAMS read as data: bounded, split like a shell
(:func:`shlex.split`, which runs nothing), each value a literal of its type, each name a
science parameter (not one of :data:`BUILD_PARAMETERS`). papermill is imported on first use.
"""

from __future__ import annotations

import ast
import difflib
import json
import re
import shlex
from importlib import import_module
from pathlib import Path

from ..errors import NiteError
from . import paths

__all__ = ["BUILD_PARAMETERS", "MAX_PARAMS_CHARS", "ENUMERATIONS", "notebook_parameters",
           "parameter_names", "notebook_defaults", "declared_kinds", "science_defaults",
           "non_default_params", "check_params", "parse_params"]

#: parameters that say how and where to build, not what to compute
BUILD_PARAMETERS = ("NOTEBOOK", "quick", "results_dir", "figures_dir")
#: the longest PARAMS text accepted (a command line, not a data file)
MAX_PARAMS_CHARS = 4000
#: the enumerated types a cell may declare, each the library's one definition of its
#: choices: ``noise: Noise = "gaussian"`` takes the random kinds of :class:`nite.noise.Noise`
ENUMERATIONS = {"Noise": ("noise kind", lambda: import_module("nite.noise").KINDS)}

_SIMPLE = ("bool", "int", "float", "str")
_NOT_LITERAL = (ValueError, SyntaxError, TypeError, MemoryError, RecursionError)
#: a top-level assignment of a cell line (``name = ...`` or ``name: type = ...``)
_ASSIGNMENT = re.compile(r"([A-Za-z_]\w*)\s*(?::[^=]*)?=(?!=)")


def _literal(text: str):
    """``text`` as a Python literal, or the text itself when it is not one."""
    try:
        return ast.literal_eval(text)
    except _NOT_LITERAL:
        return text


def _kind(text: str, where: str):
    """A declared type's text as a kind of :func:`nite.validate.declared` (never evaluated)."""
    text = text.strip().strip("'\"")
    if text in _SIMPLE:
        return (text,)
    if text in ENUMERATIONS:
        return ("choice", ENUMERATIONS[text][0], tuple(ENUMERATIONS[text][1]()))
    if m := re.fullmatch(r"(list|Optional)\s*\[(.*)\]", text):
        return (m[1].lower(), _kind(m[2], where))
    known = ", ".join([*_SIMPLE, *ENUMERATIONS, "list[...]", "Optional[...]"])
    raise NiteError(f"{where}: the type {text[:40]!r} cannot be checked; declare one of {known}")


def _source(notebook: str, notebooks_dir=None) -> tuple[Path, str]:
    """``(path, source)`` of ``notebook``'s cell tagged ``parameters``."""
    path = paths.notebook_path(notebook, notebooks_dir)
    try:
        nb = json.loads(paths.read_file(path).decode("utf-8"))
    except FileNotFoundError:
        raise NiteError(f"no notebook {path}") from None
    except OSError as exc:
        raise NiteError(f"{path} cannot be read ({exc.strerror}); restore it "
                        f"(git checkout -- {path})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise NiteError(f"{path} is not a notebook ({getattr(exc, 'msg', exc)})") from None
    cells = nb.get("cells", []) if isinstance(nb, dict) else []
    source = next((c.get("source", "") for c in cells if isinstance(c, dict)
                   and "parameters" in c.get("metadata", {}).get("tags", [])), None)
    if source is None:
        raise NiteError(f"{path} has no cell tagged 'parameters'")
    return path, source if isinstance(source, str) else "".join(source)


def parameter_names(notebook: str, notebooks_dir=None) -> list[str]:
    """The names the parameters cell assigns, in order, without importing papermill (for a
    notebook's kernel; the build has checked that papermill reads the same names)."""
    _, source = _source(notebook, notebooks_dir)
    return list(dict.fromkeys(m[1] for m in map(_ASSIGNMENT.match, source.splitlines()) if m))


def _cell(notebook: str, notebooks_dir=None) -> tuple[str, dict]:
    """``(where, notebook_parameters)``; ``where`` names the notebook for messages."""
    path, source = _source(notebook, notebooks_dir)
    where = f"{notebook} (parameters cell of {path.name})"

    import papermill

    try:
        found = papermill.inspect_notebook(str(path))
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:160]
        raise NiteError(f"{where}: papermill cannot read it ({first}); give the notebook a "
                        "python kernelspec and one assignment per line") from None
    for line in source.splitlines():
        if (m := _ASSIGNMENT.match(line)) and m[1] not in found:
            raise NiteError(f"{where}: papermill cannot read the line {line.strip()[:60]!r}; "
                            "write one parameter a line as name: type = value (Optional[...] "
                            "for a None default, no '=' in its comment)")
    return where, {name: {"type": None if (t := r["inferred_type_name"]) in ("None", "") else t,
                          "default": _literal(r["default"]), "text": r["default"],
                          "help": r["help"].strip(), "build": name in BUILD_PARAMETERS}
                   for name, r in found.items()}


def notebook_parameters(notebook: str, notebooks_dir=None) -> dict:
    """The cell as papermill reads it: ``{name: {"type": declared or None, "default": value
    (text if no literal), "text": as written, "help": the comment, "build": bool}}``."""
    return _cell(notebook, notebooks_dir)[1]


def notebook_defaults(notebook: str, notebooks_dir=None) -> dict:
    """``{name: default}`` of the cell, build parameters included (a non-literal as text)."""
    return {k: p["default"] for k, p in notebook_parameters(notebook, notebooks_dir).items()}


def declared_kinds(notebook: str, notebooks_dir=None) -> dict:
    """``{name: kind}`` for :func:`nite.validate.declared`, each default checked against it
    (``{}`` if no type is declared; refused if some are not, or one cannot be checked)."""
    from ..validate import declared, describe_kind

    where, found = _cell(notebook, notebooks_dir)
    if all(p["type"] is None for p in found.values()):
        return {}
    kinds = {}
    for name, p in found.items():
        if p["type"] is None:
            raise NiteError(f"{where}: {name} has no declared type while the cell's other "
                            f"parameters have one; write it as {name}: <type> = ...")
        kinds[name] = kind = _kind(p["type"], where)
        try:
            declared(name, ast.literal_eval(p["text"]), kind)
        except NiteError as exc:        # before _NOT_LITERAL: NiteTypeError is a TypeError
            raise type(exc)(f"{where}: {exc} (declared {name}: {describe_kind(kind)}); fix "
                            "the default in the cell") from None
        except _NOT_LITERAL:
            raise NiteError(f"{where}: {name}'s default {p['text'][:40]} is not a "
                            "literal; write a value of its declared type") from None
    return kinds


def science_defaults(notebook: str, notebooks_dir=None) -> dict:
    """The defaults a user may change: every parameter but :data:`BUILD_PARAMETERS`."""
    return {k: v for k, v in notebook_defaults(notebook, notebooks_dir).items()
            if k not in BUILD_PARAMETERS}


def non_default_params(notebook: str, params: dict, notebooks_dir=None) -> dict:
    """``{name: (ran with, default)}`` for each science parameter of ``params`` off its
    default; an unreadable notebook is an error (such results must not pass as defaults')."""
    defaults = science_defaults(notebook, notebooks_dir)
    return {k: (v, defaults[k]) for k, v in params.items() if k in defaults and defaults[k] != v}


def _in_int64(label: str, value) -> None:
    """Refuse a whole number that no notebook could use (a 400-digit ``runs``)."""
    if isinstance(value, list):
        for i, v in enumerate(value):
            _in_int64(f"{label}[{i}]", v)
    elif isinstance(value, int) and not isinstance(value, bool) and abs(value) > 2**63 - 1:
        raise NiteError(f"{label} has {len(str(abs(value)))} digits: a whole number must lie "
                        "within +-9.2e18 (64 bits); give a smaller value")


def check_params(notebook: str, params: dict, notebooks_dir=None) -> dict:
    """``params`` checked against the cell and returned (an int promoted where a float is
    declared): each name a science parameter (else the closest is suggested), each value of
    its declared type (else of its default's: ``True`` is no number), whole numbers 64-bit."""
    from ..validate import declared, like_default

    defaults = science_defaults(notebook, notebooks_dir)
    if not isinstance(params, dict):
        raise NiteError(f"parameters must be a dict of name: value, got {type(params).__name__}")
    kinds, valid = declared_kinds(notebook, notebooks_dir), ", ".join(sorted(defaults))
    out = {}
    for name, value in params.items():
        if name in BUILD_PARAMETERS:
            raise NiteError(f"{notebook}: {name} is set by the build, not by you; settable "
                            f"parameters: {valid}")
        if name not in defaults:
            close = difflib.get_close_matches(str(name)[:80], list(defaults), n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise NiteError(f"{notebook} has no parameter {str(name)[:40]!r}{hint}; valid "
                            f"parameters: {valid}")
        label = f"{notebook}: {name}"
        out[name] = (declared(label, value, kinds[name]) if name in kinds
                     else like_default(label, value, defaults[name]))
        _in_int64(label, out[name])
    return out


def parse_params(notebook: str, text: str, notebooks_dir=None) -> dict:
    """``"sigma=0.06 d=0.5"`` -> ``{"sigma": 0.06, "d": 0.5}``: split like a shell (nothing
    runs; ``limits=[-1, 1]`` is one item), each value a literal (or, for a string default,
    the text as typed: ``plant=1/(s+1)``), checked by :func:`check_params`."""
    if not isinstance(text, str):
        raise NiteError(f"PARAMS must be text, got {type(text).__name__}")
    if len(text) > MAX_PARAMS_CHARS:
        raise NiteError(f"PARAMS is {len(text)} characters; at most {MAX_PARAMS_CHARS} "
                        "(set a few parameters, e.g. PARAMS=\"sigma=0.06 d=0.5\")")
    try:
        words = shlex.split(text)
    except ValueError as exc:
        raise NiteError(f"PARAMS cannot be read ({exc}): quote values like sigma=0.06 "
                        "plant='1/(s+1)'") from None
    items = []
    for word in words:
        name, eq, _ = word.partition("=")
        if items and not (eq and name.isidentifier()) \
                and sum(map(items[-1].count, "([{")) > sum(map(items[-1].count, ")]}")):
            items[-1] += " " + word
        else:
            items.append(word)
    found = notebook_parameters(notebook, notebooks_dir)
    typed = {}
    for item in items:
        name, eq, raw = item.partition("=")
        if not eq or not name.isidentifier():
            raise NiteError(f"PARAMS item {item[:40]!r} must be NAME=VALUE, no space around "
                            "the =, e.g. sigma=0.06")
        if name in typed:
            raise NiteError(f"PARAMS sets {name} twice: give each parameter once")
        typed[name] = value = _literal(raw)
        if isinstance(found.get(name, {}).get("default"), str) and not isinstance(value, str):
            typed[name] = raw
    return check_params(notebook, typed, notebooks_dir)
