"""The science modules' public API: documented argument by argument, and cheap to import.

In the manner of python-control's ``control/tests/docstrings_test.py``: every public function
and method of the science modules (a name in the module's ``__all__``; a class's methods and
properties not starting with ``_``) has a numpydoc docstring whose Parameters section
documents exactly the parameters of its signature, a Returns (or Yields) section when it
returns (yields) a value, and a Raises section when its body raises. Classes with a
hand-written ``__init__`` document its parameters in the class docstring. numpydoc is not a
dependency of nite, so the sections are read here by a small parser of numpydoc's layout
(a title underlined with dashes; an entry ``name : type`` at the section's indentation).

The main entry points' Examples sections run as doctests (``test_examples``).
"""

from __future__ import annotations

import ast
import doctest
import importlib
import inspect
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import nite

#: the science modules: every nite/*.py but the CLI and the plots
#: (other owners), and the private modules (a leading underscore)
PACKAGE = Path(nite.__file__).parent
NOT_SCIENCE = {"cli", "plotting", "__main__", "__init__"}
MODULES = sorted(p.stem for p in PACKAGE.glob("*.py")
                 if p.stem not in NOT_SCIENCE and not p.stem.startswith("_"))

#: the entry points whose Examples run as doctests
EXAMPLES = ["nite.loop.DOBLoop", "nite.theory.theorem1", "nite.simulation.simulate",
            "nite.sweep.sweep", "nite.guidelines.assess"]

_SECTION = re.compile(r"^([A-Z][A-Za-z ]+)\n-{3,}$", re.M)


# --- a minimal numpydoc reader -------------------------------------------------------

def sections(doc: str) -> dict[str, str]:
    """The docstring's sections by title (the summary is under ``""``)."""
    doc = inspect.cleandoc(doc or "")
    out, last, start = {}, "", 0
    for m in _SECTION.finditer(doc):
        out[last] = doc[start:m.start()]
        last, start = m.group(1).strip(), m.end()
    out[last] = doc[start:]
    return out


def entries(text: str) -> list[str]:
    """The names an entry list documents: lines at the list's indentation, ``a, b : type``."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        return []
    indent = min(len(ln) - len(ln.lstrip()) for ln in lines)
    names = []
    for ln in lines:
        if len(ln) - len(ln.lstrip()) == indent:
            head = re.split(r"\s:(?:\s|$)", ln)[0].strip()
            names += [n.strip() for n in head.split(",") if n.strip()]
    return names


def _own_body(fn) -> list[ast.AST]:
    """The nodes of ``fn``'s body, not descending into nested functions or classes."""
    try:
        source = textwrap.dedent(inspect.getsource(fn))
    except (OSError, TypeError):
        return []
    tree = ast.parse(source).body[0]
    nodes, todo = [], list(ast.iter_child_nodes(tree))
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda)):
            continue
        nodes.append(node)
        todo.extend(ast.iter_child_nodes(node))
    return nodes


def problems(obj, name: str) -> list[str]:
    """What is wrong with the docstring of function, method or class ``obj``."""
    doc = inspect.getdoc(obj) if not isinstance(obj, property) else obj.__doc__
    if not doc or not doc.strip():
        return [f"{name}: no docstring"]
    if isinstance(obj, property):
        return []                       # an attribute: its docstring says what it holds
    sec = sections(doc)
    if inspect.isclass(obj):
        init = obj.__dict__.get("__init__")
        if init is None or getattr(obj, "__dataclass_fields__", None) is not None:
            return []                   # no hand-written constructor to document
        fn = init
    else:
        fn = obj
    found = []
    params = [p for p in inspect.signature(fn).parameters.values()
              if p.name not in ("self", "cls") and not p.name.startswith("_")]
    want = {("*" if p.kind is p.VAR_POSITIONAL else "**" if p.kind is p.VAR_KEYWORD else "")
            + p.name for p in params}
    have = set(entries(sec.get("Parameters", "")))
    have |= set(entries(sec.get("Other Parameters", "")))
    for p in sorted(want - have):
        found.append(f"{name}: parameter {p!r} is not documented")
    for p in sorted(have - want):
        found.append(f"{name}: documents {p!r}, which is not in its signature")
    if fn is obj:
        body = _own_body(fn)
        returns = any(isinstance(n, ast.Return) and n.value is not None
                      and not (isinstance(n.value, ast.Constant) and n.value.value is None)
                      for n in body)
        yields = any(isinstance(n, (ast.Yield, ast.YieldFrom)) for n in body)
        raises = any(isinstance(n, ast.Raise) and n.exc is not None for n in body)
        if yields and not sec.get("Yields", "").strip():
            found.append(f"{name}: yields but has no Yields section")
        elif returns and not yields and not sec.get("Returns", "").strip():
            found.append(f"{name}: returns a value but has no Returns section")
        if raises and not sec.get("Raises", "").strip():
            found.append(f"{name}: raises but has no Raises section")
    return found


def public_objects():
    """``(qualified name, object)`` of every public function, class, method and property."""
    out = []
    for mod_name in MODULES:
        mod = importlib.import_module(f"nite.{mod_name}")
        for attr in mod.__all__:
            obj = getattr(mod, attr)
            if not (inspect.isfunction(obj) or inspect.isclass(obj)):
                continue                # a constant
            if getattr(obj, "__module__", None) != mod.__name__:
                continue                # re-exported: checked where it is defined
            out.append((f"{mod_name}.{attr}", obj))
            if inspect.isclass(obj) and not issubclass(obj, BaseException):
                for meth, member in vars(obj).items():
                    if meth.startswith("_"):
                        continue
                    if isinstance(member, (staticmethod, classmethod)):
                        member = member.__func__
                    if inspect.isfunction(member) or isinstance(member, property):
                        out.append((f"{mod_name}.{attr}.{meth}", member))
    return out


# --- the checks ------------------------------------------------------------------------

@pytest.mark.parametrize("mod_name", MODULES)
def test_every_module_has_an_all_of_names_it_defines(mod_name):
    mod = importlib.import_module(f"nite.{mod_name}")
    assert isinstance(getattr(mod, "__all__", None), list | tuple), f"nite.{mod_name}: no __all__"
    missing = [n for n in mod.__all__ if not hasattr(mod, n)]
    assert not missing, f"nite.{mod_name}.__all__ names what it lacks: {missing}"


def test_every_public_function_documents_its_parameters_returns_and_raises():
    objs = public_objects()
    assert len(objs) > 100              # the survey found them (a broken walk finds none)
    found = [p for name, obj in objs for p in problems(obj, name)]
    assert not found, f"{len(found)} docstring problems:\n" + "\n".join(found)


# the checker must fail on what it exists to catch
def _bad_missing_parameter(a, b):
    """Add.

    Parameters
    ----------
    a : float
        One.

    Returns
    -------
    float
        The sum.
    """
    return a + b


def _bad_extra_parameter(a):
    """Twice.

    Parameters
    ----------
    a : float
        One.
    b : float
        Not there.

    Returns
    -------
    float
        Twice ``a``.
    """
    return 2 * a


def _bad_no_returns(a):
    """Half.

    Parameters
    ----------
    a : float
        One.
    """
    return a / 2


def _bad_no_raises(a):
    """Check.

    Parameters
    ----------
    a : float
        Must be positive.
    """
    if a <= 0:
        raise ValueError("a must be positive")


def _good(a, b=1.0, *rest, scale: float = 1.0, **options):
    """Scaled sum.

    Parameters
    ----------
    a, b : float
        The terms.
    *rest : float
        More terms.
    scale : float
        The factor.
    **options
        Ignored.

    Returns
    -------
    float
        ``scale * (a + b + sum(rest))``.

    Raises
    ------
    ValueError
        ``scale`` is negative.
    """
    if scale < 0:
        raise ValueError("scale must not be negative")
    return scale * (a + b + sum(rest))


class _BadClass:
    """A class whose constructor's parameter is undocumented.

    Parameters
    ----------
    x : float
        Documented.
    """

    def __init__(self, x, y):
        self.x, self.y = x, y


@pytest.mark.parametrize("fn, expected", [
    (_bad_missing_parameter, "parameter 'b' is not documented"),
    (_bad_extra_parameter, "documents 'b', which is not in its signature"),
    (_bad_no_returns, "returns a value but has no Returns section"),
    (_bad_no_raises, "raises but has no Raises section"),
    (_BadClass, "parameter 'y' is not documented"),
])
def test_the_checker_fails_on_a_bad_docstring(fn, expected):
    found = problems(fn, fn.__name__)
    assert len(found) == 1 and expected in found[0], found


def test_the_checker_passes_a_complete_docstring():
    assert problems(_good, "_good") == []


# --- Examples, run as doctests ---------------------------------------------------------

def _run_examples(obj, name):
    """Run the doctests of ``obj``'s own docstring; ``(failed, attempted)``."""
    finder = doctest.DocTestFinder(recurse=False)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    for t in finder.find(obj, name, globs={}):
        runner.run(t, out=lambda text: None)
    result = runner.summarize(verbose=False)
    return result.failed, result.attempted


@pytest.mark.parametrize("qualname", EXAMPLES)
def test_examples(qualname):
    mod_name, attr = qualname.rsplit(".", 1)
    obj = getattr(importlib.import_module(mod_name), attr)
    assert "Examples" in sections(inspect.getdoc(obj)), f"{qualname}: no Examples section"
    failed, attempted = _run_examples(obj, qualname)
    assert attempted > 0 and failed == 0, f"{qualname}: {failed} of {attempted} examples fail"


def _wrong_example():
    """Add.

    Examples
    --------
    >>> round(0.1 + 0.2, 2)
    0.31
    """


def test_a_wrong_example_fails():
    assert _run_examples(_wrong_example, "_wrong_example") == (1, 1)


# --- import nite is cheap --------------------------------------------------------------

HEAVY = ("control", "numba", "matplotlib", "dask", "distributed", "cvxpy", "scipy")


@pytest.mark.parametrize("code", [
    "import nite",
    "import nite; nite.DOBLoop, nite.theorem1, nite.simulate, nite.assess, nite.paper",
    "import nite.sweep, nite.stability, nite.mimo, nite.timing",
])
def test_import_nite_loads_no_heavy_library(code):
    probe = f"{code}\nimport sys\nprint(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.strip() == "", f"{code!r} imports {out.stdout.strip()}"


def test_the_lazy_namespace_lists_and_resolves_its_names():
    assert set(nite.__all__) <= set(dir(nite))
    for name in nite.__all__:
        assert getattr(nite, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        nite.nope  # noqa: B018
