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
from pathlib import Path

from ..errors import NiteError
from . import paths

__all__ = ["BUILD_PARAMETERS", "notebook_defaults", "science_defaults", "non_default_params"]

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
