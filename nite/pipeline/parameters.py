"""A notebook's ``parameters`` cell: its defaults, and which of them a user may set.

This is a leaf module (it imports nothing else from the pipeline), so the results, the
reference check and the build all read parameter cells the same way.

The cell is plain assignments of literals (``sigma = 0.04``), each of which may declare its
type (``runs: int = 64``, ``scheduler: Optional[str] = None``, ``noise: Noise =
"gaussian"``; papermill reads these forms, not ``str | None``).
A cell that declares any type declares every one: the declarations are what a value is
checked against (:func:`declared_kinds`, :func:`nite.validate.declared`), so that a
default edited into the wrong type (``runs = "32"``) is refused by the build at that
notebook, before it runs. A cell that declares none is checked against its defaults'
types. An enumerated type names the library's one definition of its choices
(:data:`ENUMERATIONS`: ``Noise`` is :class:`nite.noise.Noise`). The names in
:data:`BUILD_PARAMETERS` belong to the build (where to write, quick mode, the notebook's own
name); the others are the notebook's *science* parameters, the only ones ``make section``
may set.
"""

from __future__ import annotations

import ast
import json
import shlex

from ..errors import NiteError
from . import paths

__all__ = ["BUILD_PARAMETERS", "MAX_PARAMS_CHARS", "ENUMERATIONS", "notebook_defaults",
           "declared_kinds", "science_defaults", "non_default_params", "check_params",
           "parse_params"]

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


def _kind(node, where: str):
    """An annotation's AST as a kind of :func:`nite.validate.declared` (never evaluated)."""
    if isinstance(node, ast.Name) and node.id in _SIMPLE:
        return (node.id,)
    if isinstance(node, ast.Name) and node.id in ENUMERATIONS:
        what, options = ENUMERATIONS[node.id]
        return ("choice", what, tuple(options()))
    if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) \
            and node.value.id in ("list", "Optional"):
        inner = _kind(node.slice, where)
        return ("list", inner) if node.value.id == "list" else ("optional", inner)
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitOr):
        sides = [node.left, node.right]
        nones = [n for n in sides if isinstance(n, ast.Constant) and n.value is None]
        if len(nones) == 1:
            other = next(n for n in sides if n is not nones[0])
            return ("optional", _kind(other, where))
    known = ", ".join([*_SIMPLE, *ENUMERATIONS, "list[...]", "Optional[...]"])
    raise NiteError(f"{where}: the type {ast.unparse(node)[:40]!r} cannot be checked; "
                    f"declare one of {known}")


def _parameters_cell(notebook: str, notebooks_dir=None):
    """(path, the parameters cell's statements) of ``notebook``."""
    path = paths.notebook_path(notebook, notebooks_dir)
    try:
        nb = json.loads(path.read_text(encoding="utf-8"))
    except OSError:
        raise NiteError(f"no notebook {path}") from None
    except json.JSONDecodeError as exc:
        raise NiteError(f"{path} is not a notebook ({exc.msg})") from None
    for cell in nb.get("cells", []) if isinstance(nb, dict) else []:
        if "parameters" in cell.get("metadata", {}).get("tags", []):
            src = cell["source"] if isinstance(cell["source"], str) else "".join(cell["source"])
            try:
                return path, ast.parse(src).body
            except SyntaxError as exc:
                raise NiteError(f"{path}: its parameters cell is not Python (line "
                                f"{exc.lineno}: {exc.msg}); fix the cell") from None
    raise NiteError(f"{path} has no cell tagged 'parameters'")


def _assignments(body):
    """``(name, value node, annotation node or None)`` of each plain assignment."""
    for node in body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(
                node.targets[0], ast.Name):
            yield node.targets[0].id, node.value, None
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) \
                and node.value is not None:
            yield node.target.id, node.value, node.annotation


def notebook_defaults(notebook: str, notebooks_dir=None) -> dict:
    """The defaults of ``notebook``'s cell tagged ``parameters`` (literal values; a value that
    is not a literal is kept as its source text).

    Raises
    ------
    NiteError
        The notebook does not exist, is not JSON, or has no ``parameters`` cell.
    """
    _, body = _parameters_cell(notebook, notebooks_dir)
    out = {}
    for name, value, _ in _assignments(body):
        try:
            out[name] = ast.literal_eval(value)
        except ValueError:
            out[name] = ast.unparse(value)
    return out


def declared_kinds(notebook: str, notebooks_dir=None) -> dict:
    """``{name: kind}`` of every parameter, checked: each default is of its declared type
    (:func:`nite.validate.declared`); a cell that declares no type gets its defaults' types
    (an empty dict: :func:`check_params` then checks against the defaults).

    Raises
    ------
    NiteError
        A cell declares the type of some parameters but not of all, declares a type that
        cannot be checked, or has a default that is not of its declared type (the message
        names the parameter, its declared type and the notebook).
    """
    from ..validate import declared, describe_kind

    path, body = _parameters_cell(notebook, notebooks_dir)
    where = f"{notebook} (parameters cell of {paths.notebook_path(notebook).name})"
    items = list(_assignments(body))
    if not any(ann is not None for _, _, ann in items):
        return {}
    kinds = {}
    for name, value, ann in items:
        if ann is None:
            raise NiteError(f"{where}: {name} has no declared type while the cell's other "
                            f"parameters have one; write it as {name}: <type> = ...")
        kind = _kind(ann, where)
        try:
            default = ast.literal_eval(value)
        except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
            raise NiteError(f"{where}: {name}'s default {ast.unparse(value)[:40]} is not a "
                            "literal; write a value of its declared type "
                            f"{describe_kind(kind)}") from None
        try:
            declared(name, default, kind)
        except NiteError as exc:
            raise type(exc)(f"{where}: {exc} (declared {name}: {describe_kind(kind)}); fix "
                            "the default in the cell") from None
        kinds[name] = kind
    return kinds


def science_defaults(notebook: str, notebooks_dir=None) -> dict:
    """The defaults a user may change: every parameter but :data:`BUILD_PARAMETERS`."""
    return {k: v for k, v in notebook_defaults(notebook, notebooks_dir).items()
            if k not in BUILD_PARAMETERS}


def non_default_params(notebook: str, params: dict, notebooks_dir=None) -> dict:
    """``{name: (ran with, default)}`` for every science parameter that differs from its
    default (build parameters never count)."""
    try:
        defaults = science_defaults(notebook, notebooks_dir)
    except (OSError, NiteError):
        return {}
    return {k: (v, defaults[k]) for k, v in params.items() if k in defaults and defaults[k] != v}


#: the longest PARAMS text accepted (a command line, not a data file)
MAX_PARAMS_CHARS = 4000


def _literal(raw: str):
    """``raw`` as a Python literal, or ``raw`` itself when it is not one."""
    try:
        return ast.literal_eval(raw)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return raw


def check_params(notebook: str, params: dict, notebooks_dir=None) -> dict:
    """``params`` checked against ``notebook``'s parameters cell: every name a science
    parameter, every value of the type of its default (:func:`nite.validate.like_default`:
    ``True`` is not a number, a list stays a list).

    Returns
    -------
    dict
        The checked values (an int promoted to float where the default is a float).

    Raises
    ------
    NiteError
        A name is a build parameter or unknown (the message lists the settable ones).
    NiteTypeError
        A value is not of its default's type.
    """
    from ..validate import declared, like_default

    if not isinstance(params, dict):
        raise NiteError(f"parameters must be a dict of name: value, got {type(params).__name__}")
    defaults = science_defaults(notebook, notebooks_dir)
    kinds = declared_kinds(notebook, notebooks_dir)
    valid = ", ".join(sorted(defaults))
    out = {}
    for name, value in params.items():
        shown = str(name)[:40]
        if name in BUILD_PARAMETERS:
            raise NiteError(f"{notebook}: {shown} is set by the build, not by you; settable "
                            f"parameters: {valid}")
        if name not in defaults:
            raise NiteError(f"{notebook} has no parameter {shown!r}; valid parameters: {valid}")
        if name in kinds:
            out[name] = declared(f"{notebook}: {name}", value, kinds[name])
        else:
            out[name] = like_default(f"{notebook}: {name}", value, defaults[name])
    return out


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
    defaults = science_defaults(notebook, notebooks_dir)
    raw_params = {}
    for item in _join_open_brackets(items):
        name, eq, raw = item.partition("=")
        if not eq or not name.isidentifier():
            raise NiteError(f"PARAMS item {item[:40]!r} must be NAME=VALUE, e.g. sigma=0.06")
        if name in raw_params:
            raise NiteError(f"PARAMS sets {name} twice: give each parameter once")
        value = _literal(raw)
        if isinstance(defaults.get(name), str) and not isinstance(value, str):
            value = raw
        raw_params[name] = value
    return check_params(notebook, raw_params, notebooks_dir)
