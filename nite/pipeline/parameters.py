"""A notebook's ``parameters`` cell: its defaults, their types and meaning, and which of them
a user may set; and the README's table of them.

papermill reads the cell (:func:`papermill.inspect_notebook`: each parameter's name, declared
type, default as written and its trailing ``# comment`` as help), the same reading with which
it injects the parameters it is given. What it lacks, and this module adds:

* the defaults as values (:func:`ast.literal_eval` of the text papermill returns; nothing is
  evaluated) and each declared type as a check (:func:`declared_kinds`, through
  :func:`nite.validate.declared`), so that a default edited into the wrong type (``runs =
  "32"``) stops the build at that notebook, before it runs;
* a refusal of a cell line that papermill cannot read, which it skips silently (``x: str |
  None = None``, two ``=`` on a line, ...), so that no parameter goes unseen;
* the checking of what a user typed (``make section PARAMS="sigma=0.06 d=0.5"``), read as
  data: bounded in length, split like a shell would (but run by none), each value a literal
  of its declared type, each name a science parameter (:func:`parse_params`).

The cell is plain assignments of literals, one a line, each declaring its type (``runs: int =
64``, ``scheduler: Optional[str] = None``, ``noise: Noise = "gaussian"``) with its meaning as
the comment: the README's parameter table is generated from them (:func:`parameter_table`,
``python -m nite.pipeline.parameters --readme``). A cell that declares any type declares
every one; a cell that declares none is checked against its defaults' types. An enumerated
type names the library's one definition of its choices (:data:`ENUMERATIONS`). The names in
:data:`BUILD_PARAMETERS` belong to the build (where to write, quick mode, the notebook's own
name); the others are the notebook's *science* parameters, the only ones ``make section``
may set. papermill is imported on first use (it takes a second or so).
"""

from __future__ import annotations

import ast
import difflib
import json
import re
import shlex
import sys
from pathlib import Path

from ..errors import NiteError
from . import paths

__all__ = ["BUILD_PARAMETERS", "MAX_PARAMS_CHARS", "ENUMERATIONS", "notebook_parameters",
           "parameter_names", "notebook_defaults", "declared_kinds", "science_defaults",
           "non_default_params", "check_params", "parse_params", "README_BLOCKS",
           "parameter_table", "update_readme", "main"]

#: parameters that say how and where to build, not what to compute
BUILD_PARAMETERS = ("NOTEBOOK", "quick", "results_dir", "figures_dir")


def _noise_kinds() -> tuple:
    from ..noise import KINDS

    return KINDS


#: the enumerated types a parameters cell may declare, each the library's one definition of
#: its choices: ``noise: Noise = "gaussian"`` takes the random noise kinds of
#: :class:`nite.noise.Noise` (``gaussian``, ``uniform``)
ENUMERATIONS = {"Noise": ("noise kind", _noise_kinds)}

_SIMPLE = ("bool", "int", "float", "str")
_INT64 = 2**63 - 1
#: a top-level assignment of a cell line (``name = ...`` or ``name: type = ...``)
_ASSIGNMENT = re.compile(r"([A-Za-z_]\w*)\s*(?::[^=]*)?=(?!=)")


def _kind(node, where: str):
    """A type annotation's AST as a kind of :func:`nite.validate.declared` (never evaluated)."""
    if isinstance(node, ast.Name) and node.id in _SIMPLE:
        return (node.id,)
    if isinstance(node, ast.Name) and node.id in ENUMERATIONS:
        what, options = ENUMERATIONS[node.id]
        return ("choice", what, tuple(options()))
    if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) \
            and node.value.id in ("list", "Optional"):
        inner = _kind(node.slice, where)
        return ("list", inner) if node.value.id == "list" else ("optional", inner)
    known = ", ".join([*_SIMPLE, *ENUMERATIONS, "list[...]", "Optional[...]"])
    raise NiteError(f"{where}: the type {ast.unparse(node)[:40]!r} cannot be checked; "
                    f"declare one of {known}")


def _source(notebook: str, notebooks_dir=None) -> tuple[Path, str]:
    """``(path, source)`` of ``notebook``'s cell tagged ``parameters``."""
    path = paths.notebook_path(notebook, notebooks_dir)
    try:
        nb = json.loads(path.read_text(encoding="utf-8"))
    except OSError:
        raise NiteError(f"no notebook {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise NiteError(f"{path} is not a notebook ({getattr(exc, 'msg', exc)})") from None
    cells = nb.get("cells", []) if isinstance(nb, dict) else []
    source = next((c.get("source", "") for c in cells if isinstance(c, dict)
                   and "parameters" in c.get("metadata", {}).get("tags", [])), None)
    if source is None:
        raise NiteError(f"{path} has no cell tagged 'parameters'")
    return path, source if isinstance(source, str) else "".join(source)


def parameter_names(notebook: str, notebooks_dir=None) -> list[str]:
    """The names the parameters cell assigns, in order, without importing papermill.

    A notebook's kernel calls this (:meth:`nite.pipeline.results.Results.for_notebook`) to
    know which of its globals are parameters; the build has already checked, through
    :func:`notebook_parameters`, that papermill reads the same names.

    Parameters
    ----------
    notebook : str
        A notebook's name (``03_theorem``).
    notebooks_dir : path, optional
        Where the notebook is (default: the section notebooks).

    Returns
    -------
    list of str

    Raises
    ------
    NiteError
        The notebook does not exist, is not JSON or has no ``parameters`` cell.
    """
    _, source = _source(notebook, notebooks_dir)
    names = (m[1] for m in map(_ASSIGNMENT.match, source.splitlines()) if m)
    return list(dict.fromkeys(names))


def _cell(notebook: str, notebooks_dir=None) -> tuple[str, dict]:
    """``(where, {name: papermill's record})`` of ``notebook``'s parameters cell, in order.

    ``where`` names the notebook for messages; each record has papermill's keys ``name``,
    ``inferred_type_name`` (``"None"`` when undeclared), ``default`` (the text as written)
    and ``help`` (the trailing comment).
    """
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
        m = _ASSIGNMENT.match(line)
        if m and m[1] not in found:
            raise NiteError(f"{where}: papermill cannot read the line {line.strip()[:60]!r}; "
                            "write one parameter a line as name: type = value (Optional[...] "
                            "for a None default, no '=' in its comment)")
    return where, found


def _value(where: str, record: dict, strict: bool):
    """The default of papermill's ``record`` as a value; its text where it is not a literal
    (``strict``: an error)."""
    text = record["default"]
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        if strict:
            raise NiteError(f"{where}: {record['name']}'s default {text[:40]} is not a "
                            "literal; write a value of its declared type") from None
        return text


def _declared_type(record: dict) -> str | None:
    text = record["inferred_type_name"]
    return None if text in ("None", "", None) else text


def notebook_parameters(notebook: str, notebooks_dir=None) -> dict:
    """Every parameter of ``notebook``'s cell tagged ``parameters``, as papermill reads it.

    Parameters
    ----------
    notebook : str
        A notebook's name (``03_theorem``).
    notebooks_dir : path, optional
        Where the notebook is (default: the section notebooks).

    Returns
    -------
    dict
        ``{name: {"type": declared type as written or None, "default": the value (its text
        where it is not a literal), "text": the default as written, "help": the comment,
        "build": whether it is one of BUILD_PARAMETERS}}``, in the cell's order.

    Raises
    ------
    NiteError
        The notebook does not exist, is not JSON, has no ``parameters`` cell, or a line of
        it that papermill cannot read.
    """
    where, found = _cell(notebook, notebooks_dir)
    return {name: {"type": _declared_type(r), "default": _value(where, r, False),
                   "text": r["default"], "help": r["help"].strip(),
                   "build": name in BUILD_PARAMETERS}
            for name, r in found.items()}


def notebook_defaults(notebook: str, notebooks_dir=None) -> dict:
    """The defaults of ``notebook``'s cell tagged ``parameters`` (literal values; a value that
    is not a literal is kept as its source text).

    Parameters
    ----------
    notebook : str
        A notebook's name (``03_theorem``).
    notebooks_dir : path, optional
        Where the notebook is (default: the section notebooks).

    Returns
    -------
    dict
        ``{name: default}``, build parameters included, in the cell's order.

    Raises
    ------
    NiteError
        As :func:`notebook_parameters`.
    """
    return {k: p["default"] for k, p in notebook_parameters(notebook, notebooks_dir).items()}


def _kinds(where: str, found: dict) -> dict:
    from ..validate import declared, describe_kind

    declared_any = [_declared_type(r) is not None for r in found.values()]
    if not any(declared_any):
        return {}
    kinds = {}
    for name, r in found.items():
        text = _declared_type(r)
        if text is None:
            raise NiteError(f"{where}: {name} has no declared type while the cell's other "
                            f"parameters have one; write it as {name}: <type> = ...")
        try:
            node = ast.parse(text.strip("'\""), mode="eval").body
        except SyntaxError:
            node = ast.Constant(text)
        kind = _kind(node, where)
        default = _value(where, r, True)
        try:
            declared(name, default, kind)
        except NiteError as exc:
            raise type(exc)(f"{where}: {exc} (declared {name}: {describe_kind(kind)}); fix "
                            "the default in the cell") from None
        kinds[name] = kind
    return kinds


def declared_kinds(notebook: str, notebooks_dir=None) -> dict:
    """``{name: kind}`` of every parameter, checked: each default is of its declared type
    (:func:`nite.validate.declared`); a cell that declares no type gets its defaults' types
    (an empty dict: :func:`check_params` then checks against the defaults).

    Parameters
    ----------
    notebook : str
        A notebook's name (``03_theorem``).
    notebooks_dir : path, optional
        Where the notebook is (default: the section notebooks).

    Returns
    -------
    dict
        ``{name: kind}`` in the form :func:`nite.validate.declared` takes.

    Raises
    ------
    NiteError
        A cell declares the type of some parameters but not of all, declares a type that
        cannot be checked, or has a default that is not of its declared type (the message
        names the parameter, its declared type and the notebook).
    """
    return _kinds(*_cell(notebook, notebooks_dir))


def science_defaults(notebook: str, notebooks_dir=None) -> dict:
    """The defaults a user may change: every parameter but :data:`BUILD_PARAMETERS`.

    Parameters
    ----------
    notebook : str
        A notebook's name (``03_theorem``).
    notebooks_dir : path, optional
        Where the notebook is (default: the section notebooks).

    Returns
    -------
    dict
        ``{name: default}`` of the science parameters.

    Raises
    ------
    NiteError
        As :func:`notebook_parameters`.
    """
    return {k: v for k, v in notebook_defaults(notebook, notebooks_dir).items()
            if k not in BUILD_PARAMETERS}


def non_default_params(notebook: str, params: dict, notebooks_dir=None) -> dict:
    """``{name: (ran with, default)}`` for every science parameter that differs from its
    default (build parameters never count).

    Parameters
    ----------
    notebook : str
        A notebook's name.
    params : dict
        The parameters it ran with (a results record's).
    notebooks_dir : path, optional
        Where the notebook is (default: the section notebooks).

    Returns
    -------
    dict

    Raises
    ------
    NiteError
        The notebook cannot be read: results whose parameters cannot be compared with the
        defaults must not pass as the defaults' results.
    """
    defaults = science_defaults(notebook, notebooks_dir)
    return {k: (v, defaults[k]) for k, v in params.items() if k in defaults and defaults[k] != v}


#: the longest PARAMS text accepted (a command line, not a data file)
MAX_PARAMS_CHARS = 4000


def _literal(raw: str):
    """``raw`` as a Python literal, or ``raw`` itself when it is not one."""
    try:
        return ast.literal_eval(raw)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return raw


def _in_int64(label: str, value) -> None:
    """Refuse a whole number that no notebook could use (a 400-digit ``runs``)."""
    if isinstance(value, list):
        for i, v in enumerate(value):
            _in_int64(f"{label}[{i}]", v)
    elif isinstance(value, int) and not isinstance(value, bool) and abs(value) > _INT64:
        raise NiteError(f"{label} has {len(str(abs(value)))} digits: a whole number must lie "
                        "within +-9.2e18 (64 bits); give a smaller value")


def _check(notebook: str, where: str, found: dict, params) -> dict:
    from ..validate import declared, like_default

    if not isinstance(params, dict):
        raise NiteError(f"parameters must be a dict of name: value, got {type(params).__name__}")
    defaults = {k: _value(where, r, False) for k, r in found.items()
                if k not in BUILD_PARAMETERS}
    kinds = _kinds(where, found)
    valid = ", ".join(sorted(defaults))
    out = {}
    for name, value in params.items():
        shown = str(name)[:40]
        if name in BUILD_PARAMETERS:
            raise NiteError(f"{notebook}: {shown} is set by the build, not by you; settable "
                            f"parameters: {valid}")
        if name not in defaults:
            close = difflib.get_close_matches(str(name)[:80], list(defaults), n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise NiteError(f"{notebook} has no parameter {shown!r}{hint}; valid parameters: "
                            f"{valid}")
        label = f"{notebook}: {name}"
        if name in kinds:
            out[name] = declared(label, value, kinds[name])
        else:
            out[name] = like_default(label, value, defaults[name])
        _in_int64(label, out[name])
    return out


def check_params(notebook: str, params: dict, notebooks_dir=None) -> dict:
    """``params`` checked against ``notebook``'s parameters cell: every name a science
    parameter, every value of its declared type (:func:`nite.validate.declared`; of its
    default's type where the cell declares none: ``True`` is not a number, a list stays a
    list), every whole number within 64 bits.

    Parameters
    ----------
    notebook : str
        A notebook's name.
    params : dict
        ``{name: value}`` to set.
    notebooks_dir : path, optional
        Where the notebook is (default: the section notebooks).

    Returns
    -------
    dict
        The checked values (an int promoted to float where a float is declared).

    Raises
    ------
    NiteError
        A name is a build parameter or unknown (the message suggests the closest name and
        lists the settable ones), or a number is out of range.
    NiteTypeError
        A value is not of its parameter's type.
    """
    where, found = _cell(notebook, notebooks_dir)
    return _check(notebook, where, found, params)


def _open_brackets(text: str) -> int:
    return sum(text.count(c) for c in "([{") - sum(text.count(c) for c in ")]}")


def _join_open_brackets(items: list[str]) -> list[str]:
    """Words split inside a bracket joined again: ``limits=[-1, 1]`` typed without quotes
    reaches here as ``limits=[-1,`` and ``1]``; a word that does not start a ``NAME=VALUE``
    item continues the previous item while that one's brackets are open."""
    out = []
    for item in items:
        name, eq, _ = item.partition("=")
        starts = bool(eq) and name.isidentifier()
        if out and not starts and _open_brackets(out[-1]) > 0:
            out[-1] += " " + item
        else:
            out.append(item)
    return out


def parse_params(notebook: str, text: str, notebooks_dir=None) -> dict:
    """``"sigma=0.06 d=0.5"`` -> ``{"sigma": 0.06, "d": 0.5}``: what ``make section
    PARAMS=...`` typed, read as data and checked by :func:`check_params`.

    The text is split like a shell would split it (:func:`shlex.split`, which runs
    nothing; a list typed with spaces, ``limits=[-1, 1]``, is one item) and each value
    read with :func:`ast.literal_eval` (literals only, nothing is evaluated). Where the
    default is a string, an unquoted value is taken as its text (``plant=1/(s+1)``).

    Parameters
    ----------
    notebook : str
        A notebook's name.
    text : str
        What PARAMS holds: ``NAME=VALUE`` items separated by spaces.
    notebooks_dir : path, optional
        Where the notebook is (default: the section notebooks).

    Returns
    -------
    dict
        The checked values (:func:`check_params`).

    Raises
    ------
    NiteError
        The text is too long, has an unclosed quote, an item is not ``NAME=VALUE``, a name
        repeats, or :func:`check_params` refuses it.
    """
    if not isinstance(text, str):
        raise NiteError(f"PARAMS must be text, got {type(text).__name__}")
    if len(text) > MAX_PARAMS_CHARS:
        raise NiteError(f"PARAMS is {len(text)} characters; at most {MAX_PARAMS_CHARS} "
                        "(set a few parameters, e.g. PARAMS=\"sigma=0.06 d=0.5\")")
    try:
        items = shlex.split(text)
    except ValueError as exc:
        raise NiteError(f"PARAMS cannot be read ({exc}): quote values like sigma=0.06 "
                        "plant='1/(s+1)'") from None
    where, found = _cell(notebook, notebooks_dir)
    raw_params = {}
    for item in _join_open_brackets(items):
        name, eq, raw = item.partition("=")
        if not eq or not name.isidentifier():
            raise NiteError(f"PARAMS item {item[:40]!r} must be NAME=VALUE, e.g. sigma=0.06")
        if name in raw_params:
            raise NiteError(f"PARAMS sets {name} twice: give each parameter once")
        value = _literal(raw)
        if name in found and isinstance(_value(where, found[name], False), str) \
                and not isinstance(value, str):
            value = raw
        raw_params[name] = value
    return _check(notebook, where, found, raw_params)


# ---- the README's tables ----------------------------------------------------------------

#: the README's generated blocks: ``<!-- NAME:begin -->`` ... ``<!-- NAME:end -->``
README_BLOCKS = ("parameters", "parameter-names")


def _cell_text(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _typed(name: str, p: dict) -> str:
    """``name=default`` as one would type it in PARAMS (a string in single quotes)."""
    value = p["default"]
    return f"{name}={value!r}" if isinstance(value, str) else f"{name}={p['text']}"


def parameter_table(notebooks_dir=None, compact: bool = False) -> str:
    """Markdown: every section notebook's science parameters with their declared type,
    default as written and meaning (the comment on its line), one table.

    Parameters
    ----------
    notebooks_dir : path, optional
        Where the notebooks are (default: the section notebooks).
    compact : bool
        One row a notebook instead, its parameters as ``name=default``, as PARAMS takes them.

    Returns
    -------
    str
        The table: one row a parameter, the notebook named on its first row (or one row a
        notebook).

    Raises
    ------
    NiteError
        A notebook's parameters cell cannot be read (as :func:`notebook_parameters`).
    """
    if compact:
        rows = ["| notebook | its parameters, at their defaults |", "|---|---|"]
    else:
        rows = ["| notebook | parameter | type | default | meaning |", "|---|---|---|---|---|"]
    for nb in paths.notebook_names(notebooks_dir):
        science = {k: p for k, p in notebook_parameters(nb, notebooks_dir).items()
                   if not p["build"]}
        if compact:
            rows.append(f"| `{nb}` | " + " ".join(f"`{_cell_text(_typed(k, p))}`"
                                                   for k, p in science.items()) + " |")
            continue
        first = f"`{nb}`"
        for name, p in science.items():
            rows.append(f"| {first} | `{name}` | {_cell_text(p['type'] or '')} | "
                        f"`{_cell_text(p['text'])}` | {_cell_text(p['help'])} |")
            first = ""
    return "\n".join(rows)


def update_readme(text: str, notebooks_dir=None) -> str:
    """``text`` (a README) with each generated block (:data:`README_BLOCKS`) rewritten from
    the notebooks: between ``<!-- parameters:begin -->`` and ``<!-- parameters:end -->`` the
    full :func:`parameter_table`, between ``<!-- parameter-names:begin -->`` and its end the
    compact one.

    Parameters
    ----------
    text : str
        The README's text.
    notebooks_dir : path, optional
        Where the notebooks are (default: the section notebooks).

    Returns
    -------
    str
        The text with its blocks rewritten (the same text when they were up to date).

    Raises
    ------
    NiteError
        A block's markers are missing, repeated or out of order.
    """
    for block in README_BLOCKS:
        begin, end = f"<!-- {block}:begin -->", f"<!-- {block}:end -->"
        start, stop = text.find(begin), text.find(end)
        if text.count(begin) != 1 or text.count(end) != 1 or stop < start:
            raise NiteError(f"the README needs one {begin} line and, after it, one {end} "
                            "line: the generated table goes between them")
        table = parameter_table(notebooks_dir, compact=block == "parameter-names")
        text = f"{text[:start]}{begin}\n{table}\n{text[stop:]}"
    return text


def main(argv=None) -> int:
    """``python -m nite.pipeline.parameters --readme [README]``: rewrite the README's
    parameter tables in place; ``--check``: exit 1 when they differ from the notebooks.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default: the command line's).

    Returns
    -------
    int
        0 done or up to date, 1 ``--check`` found a difference, 2 an error (one line).
    """
    import argparse

    parser = argparse.ArgumentParser(prog="python -m nite.pipeline.parameters",
                                     description="the README's table of notebook parameters")
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--readme", action="store_true", help="rewrite the table in place")
    mode.add_argument("--check", action="store_true",
                      help="exit 1 when the table and the notebooks disagree")
    parser.add_argument("path", nargs="?", default=None, help="the README (default: ./README.md "
                        "of the checkout)")
    ns = parser.parse_args(argv)
    path = Path(ns.path) if ns.path else paths.ROOT / "README.md"
    try:
        old = path.read_text(encoding="utf-8")
        new = update_readme(old)
    except (OSError, NiteError) as exc:
        print(f"parameters: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    if new == old:
        print(f"{path.name}: the parameter table matches the notebooks")
        return 0
    if ns.check:
        print(f"{path.name}: the parameter table differs from the notebooks: run python -m "
              "nite.pipeline.parameters --readme", file=sys.stderr)
        return 1
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(new, encoding="utf-8")
    tmp.replace(path)
    print(f"{path.name}: parameter table rewritten from the notebooks")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
