"""A notebook's ``parameters`` cell: its defaults, and which of them a user may set.

This is a leaf module (it imports nothing else from the pipeline), so the results, the
reference check and the build all read parameter cells the same way.

The cell is plain assignments of literals (``sigma = 0.04``). The names in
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

__all__ = ["BUILD_PARAMETERS", "MAX_PARAMS_CHARS", "notebook_defaults", "science_defaults",
           "non_default_params", "check_params", "parse_params"]

#: parameters that say how and where to build, not what to compute
BUILD_PARAMETERS = ("NOTEBOOK", "quick", "results_dir", "figures_dir")


def notebook_defaults(notebook: str, notebooks_dir=None) -> dict:
    """The defaults of ``notebook``'s cell tagged ``parameters`` (literal values; a value that
    is not a literal is kept as its source text).

    Raises
    ------
    NiteError
        The notebook does not exist, is not JSON, or has no ``parameters`` cell.
    """
    path = paths.notebook_path(notebook, notebooks_dir)
    try:
        nb = json.loads(path.read_text(encoding="utf-8"))
    except OSError:
        raise NiteError(f"no notebook {path}") from None
    except json.JSONDecodeError as exc:
        raise NiteError(f"{path} is not a notebook ({exc.msg})") from None
    for cell in nb.get("cells", []):
        if "parameters" in cell.get("metadata", {}).get("tags", []):
            src = cell["source"] if isinstance(cell["source"], str) else "".join(cell["source"])
            out = {}
            for node in ast.parse(src).body:
                if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(
                        node.targets[0], ast.Name):
                    try:
                        out[node.targets[0].id] = ast.literal_eval(node.value)
                    except ValueError:
                        out[node.targets[0].id] = ast.unparse(node.value)
            return out
    raise NiteError(f"{path} has no cell tagged 'parameters'")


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
    from ..validate import like_default

    if not isinstance(params, dict):
        raise NiteError(f"parameters must be a dict of name: value, got {type(params).__name__}")
    defaults = science_defaults(notebook, notebooks_dir)
    valid = ", ".join(sorted(defaults))
    out = {}
    for name, value in params.items():
        shown = str(name)[:40]
        if name in BUILD_PARAMETERS:
            raise NiteError(f"{notebook}: {shown} is set by the build, not by you; settable "
                            f"parameters: {valid}")
        if name not in defaults:
            raise NiteError(f"{notebook} has no parameter {shown!r}; valid parameters: {valid}")
        out[name] = like_default(f"{notebook}: {name}", value, defaults[name])
    return out


def parse_params(notebook: str, text: str, notebooks_dir=None) -> dict:
    """``"sigma=0.06 d=0.5"`` -> ``{"sigma": 0.06, "d": 0.5}``: what ``make section
    PARAMS=...`` typed, read as data and checked by :func:`check_params`.

    The text is split like a shell would split it (:func:`shlex.split`, which runs
    nothing) and each value read with :func:`ast.literal_eval` (literals only, nothing is
    evaluated). Where the default is a string, an unquoted value is taken as its text
    (``plant=1/(s+1)``).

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
    for item in items:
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
