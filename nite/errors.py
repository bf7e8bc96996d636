"""Exceptions, grouped by area. Every message says what is wrong and how to fix it.

All of them derive from :class:`ValueError`, so ``except ValueError`` catches any
bad-input error from nite; the command line turns them into one line on stderr
and exit status 2.

A broken environment or a failed write is the same kind of failure: one line naming the
problem and the fix, exit 2. The helpers at the end of this module do it once for every
entry point (stdlib only, so they work in a venv missing any package):

* :func:`missing_package` and :func:`write_failure` turn an ``ImportError`` of a third-party
  package ("run make install") or an ``OSError`` writing an output (a full disk, an
  unwritable or read-only folder) into an :class:`EnvironmentFailure`, or give None for
  anything else (a bug stays a traceback);
* :func:`writing` is the context manager a writer puts around a write, naming its target;
  :func:`importing` the one around an import of third-party packages;
* :func:`entry_point` decorates a ``main(argv)``: those failures become ``prog: error: ...``
  on stderr and exit status 2; :func:`exit_on_import_failure` does the same for the
  module-level imports of a module run with ``python -m``.
"""

import contextlib
import errno
import functools
import sys

__all__ = [
    "NiteError",
    "NiteTypeError",
    "ExpressionError",
    "LoopError",
    "AssumptionError",
    "SimulationError",
    "DivergenceError",
    "NiteWarning",
    "EnvironmentFailure",
    "MissingPackageError",
    "missing_package",
    "write_failure",
    "writing",
    "importing",
    "entry_point",
    "exit_on_import_failure",
]


class NiteError(ValueError):
    """Base class of every error nite raises on purpose."""


class NiteTypeError(NiteError, TypeError):
    """An argument of the wrong type (a string where a number belongs, a fraction where a
    whole number does). Also a ``TypeError``, so ``except TypeError`` catches it."""


class ExpressionError(NiteError):
    """A transfer-function expression is malformed or not plain arithmetic in ``s``."""


class LoopError(NiteError):
    """The loop (P, Pn, C, Q, limits) cannot be a DOB loop of the paper's Fig. 1."""


class AssumptionError(NiteError):
    """A hypothesis of Theorem 1 (Assumption 2, Eq. 9, or C0P0 + W0P0 > 0) fails."""


class SimulationError(NiteError):
    """The simulation was asked for something it cannot do (bad dt, horizon, runs...)."""


class DivergenceError(SimulationError):
    """The simulated state left every bound: the loop is unstable for these inputs."""


class NiteWarning(UserWarning):
    """Something is allowed but suspicious (a relative-degree mismatch, a coarse dt)."""


# ---- the environment and the disk: one line with the fix ---------------------------------

class EnvironmentFailure(NiteError):
    """Not the input but the machine: a package missing from the environment, an output that
    cannot be written (no space left, a folder without write permission, a read-only file
    system). The message names the problem and the fix."""


class MissingPackageError(EnvironmentFailure, ModuleNotFoundError):
    """A package nite needs is not importable. Also a ``ModuleNotFoundError`` (``name`` is
    the module), so code that treats a package as optional (``except ImportError``) still
    does."""


#: import name -> the package to install, where the two differ
_DISTRIBUTIONS = {"bs4": "beautifulsoup4", "yaml": "PyYAML", "zmq": "pyzmq", "PIL": "pillow",
                  "IPython": "ipython", "jupyter_client": "jupyter-client",
                  "dateutil": "python-dateutil"}

#: the errno of a write that no retry fixes, and what to do about each
_WRITE_ERRNOS = {
    errno.ENOSPC: ("no space left on device", "free space"),
    errno.EDQUOT: ("disk quota exceeded", "free space (or raise the quota)"),
    errno.EACCES: ("permission denied", "make {folder} writable (or write elsewhere)"),
    errno.EPERM: ("operation not permitted", "make {folder} writable (or write elsewhere)"),
    errno.EROFS: ("read-only file system", "write to a writable file system (or remount "
                  "{folder} read-write)"),
    errno.EISDIR: ("a folder is in the way", "remove that folder"),
}


def missing_package(exc: BaseException) -> MissingPackageError | None:
    """The one-line error for an ``ImportError`` of a third-party package (missing, or
    present but broken), or None when ``exc`` is something else: another exception, or an
    import of nite itself failing (a bug, which keeps its traceback).

    Parameters
    ----------
    exc : BaseException
        The exception caught.

    Returns
    -------
    MissingPackageError or None
        The error to raise instead, naming the package and ``make install``.
    """
    if isinstance(exc, MissingPackageError):
        return exc
    if not isinstance(exc, ImportError):
        return None
    name = exc.name or ""
    top = name.split(".")[0]
    if not top or top == "nite" or top in sys.builtin_module_names:
        return None
    package = _DISTRIBUTIONS.get(top, top)
    if isinstance(exc, ModuleNotFoundError):
        what = f"the package {package} is missing from this environment"
    else:
        what = f"the package {package} is broken in this environment ({str(exc)[:120]})"
    out = MissingPackageError(f"{what} ({sys.executable}): run make install")
    out.name = name
    return out


def write_failure(exc: BaseException, target=None,
                  rerun: str = "make report") -> EnvironmentFailure | None:
    """The one-line error for an ``OSError`` writing ``target`` that no retry fixes:
    ENOSPC, EDQUOT, EACCES, EPERM, EROFS. Without ``target``, the file the error names (a
    permission error there may have been a read: its message says "on", not "writing").
    None for any other exception, or when no file is known.

    Parameters
    ----------
    exc : BaseException
        The exception caught.
    target : str or os.PathLike, optional
        The file being written.
    rerun : str
        The command the message tells the user to run again.

    Returns
    -------
    EnvironmentFailure or None
        The error to raise instead, naming the file and the fix.
    """
    if not isinstance(exc, OSError) or exc.errno not in _WRITE_ERRNOS:
        return None
    known = target is not None
    target = target if known else exc.filename
    if target is None:
        return None
    import os
    from pathlib import Path

    target = Path(target)
    with contextlib.suppress(ValueError, OSError):      # as make shows it: reports/...
        here = Path.cwd()
        if target.is_absolute() and here in target.parents:
            target = Path(os.path.relpath(target, here))
    problem, fix = _WRITE_ERRNOS[exc.errno]
    if not known and exc.errno in (errno.EACCES, errno.EPERM):
        return EnvironmentFailure(f"{problem} on {target}: make it yours to read and write "
                                  f"(or work elsewhere) and run {rerun} again")
    fix = fix.format(folder=f"{target.parent}/")
    return EnvironmentFailure(f"{problem} writing {target}: {fix} and run {rerun} again")


@contextlib.contextmanager
def writing(target, rerun: str = "make report"):
    """Around a write of ``target`` (its temporary file included): an ``OSError`` that no
    retry fixes becomes an :class:`EnvironmentFailure` naming ``target`` and the fix. The
    caller still removes its temporary file (``finally``), so nothing is left behind.

    Parameters
    ----------
    target : str or os.PathLike
        The file being written.
    rerun : str
        The command the message tells the user to run again.

    Yields
    ------
    None
        The ``with`` block runs.

    Raises
    ------
    EnvironmentFailure
        The block raised an ``OSError`` that no retry fixes.
    """
    try:
        yield
    except OSError as exc:
        failure = write_failure(exc, target, rerun)
        if failure is None:
            raise
        raise failure from None


@contextlib.contextmanager
def importing():
    """Around an import of third-party packages: a missing or broken one becomes the
    one-line :class:`MissingPackageError` ("run make install"), e.g. in a notebook's cell.

    Yields
    ------
    None
        The ``with`` block runs.

    Raises
    ------
    MissingPackageError
        The block's import of a third-party package failed.
    """
    try:
        yield
    except ImportError as exc:
        failure = missing_package(exc)
        if failure is None:
            raise
        raise failure from None


def entry_point(prog: str):
    """Decorate a ``main(argv=None) -> int``: a missing or broken package
    (:func:`missing_package`), a failed write (:func:`write_failure`) or any
    :class:`EnvironmentFailure` the function lets out is printed as one line
    ``prog: error: ...`` on stderr and the exit status is 2. Anything else is raised as
    before.

    Parameters
    ----------
    prog : str
        The program's name, the start of the error line.

    Returns
    -------
    callable
        The decorator.
    """
    def decorate(main):
        @functools.wraps(main)
        def wrapper(*args, **kwargs):
            try:
                return main(*args, **kwargs)
            except (ImportError, OSError, EnvironmentFailure) as exc:
                failure = (exc if isinstance(exc, EnvironmentFailure)
                           else missing_package(exc) or write_failure(exc))
                if failure is None:
                    raise
                print(f"{prog}: error: {failure}", file=sys.stderr)
                return 2
        return wrapper
    return decorate


def exit_on_import_failure(exc: ImportError, prog: str, module: str):
    """For the module-level imports of an entry point: in a module run with ``python -m``
    (``module == "__main__"``) a missing package is one line and exit status 2; imported,
    the module raises the one-line :class:`MissingPackageError` (returned, for ``raise``).
    Anything that is not a missing package is returned as it is.

    Parameters
    ----------
    exc : ImportError
        The exception caught.
    prog : str
        The program's name, the start of the error line.
    module : str
        The caller's ``__name__``.

    Returns
    -------
    Exception
        What to raise: the one-line error, or ``exc`` itself.

    Raises
    ------
    SystemExit
        With status 2, when run as ``__main__`` and a package is missing.
    """
    failure = missing_package(exc)
    if failure is None:
        return exc
    if module == "__main__":
        print(f"{prog}: error: {failure}", file=sys.stderr)
        raise SystemExit(2)
    return failure
