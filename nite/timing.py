"""Where a process spent its time: compiling, simulating, plotting (for the provenance).

The build records, per notebook, how long the kernel took to start and each cell ran
(:func:`nite.pipeline.build.phases`); inside the kernel these counters split the cells'
time further. ``compile`` is numba compiling any function (a load from its disk cache is
not compiling), from numba's own ``numba:compile`` events, outermost only; ``simulation``
is the time :func:`nite.simulate` spends running the step loop (its set-up, building and
discretizing the realization, apart), less the compiling that happened inside it; other
phases (e.g. ``plotting``) are added by whoever times them with :func:`timed`. Wall-clock
seconds, summed over threads that time concurrently.

numba is not imported by this module: :mod:`nite._philox`, the first of nite's numba
modules to load, calls :func:`listen_to_numba`, so the listener is in place before anything
of nite compiles, and ``import nite.timing`` stays cheap.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager

__all__ = ["timed", "add", "totals", "compile_seconds", "listen_to_numba"]

_LOCK = threading.Lock()
_TOTALS: dict[str, float] = {}
_COMPILE = None          # numba's TimingListener, once listen_to_numba ran
_clock = time.perf_counter   # the clock timed() reads (a test replaces it)


def listen_to_numba() -> None:
    """Register the listener of numba's ``numba:compile`` events (once per process).

    Imports numba; called by :mod:`nite._philox` when it loads.
    """
    global _COMPILE
    with _LOCK:
        if _COMPILE is None:
            from numba.core import event

            _COMPILE = event.TimingListener()
            event.register("numba:compile", _COMPILE)


def compile_seconds() -> float:
    """Seconds numba has spent compiling in this process.

    Returns
    -------
    float
        Outermost ``numba:compile`` events since :func:`listen_to_numba` (loading from
        numba's disk cache is not compiling); 0 before numba is loaded.
    """
    listener = _COMPILE
    return listener.duration if listener is not None and listener.done else 0.0


def add(phase: str, seconds: float) -> None:
    """Add ``seconds`` to ``phase``.

    Parameters
    ----------
    phase : str
        The phase's name, e.g. ``"plotting"``.
    seconds : float
        Seconds to add to it.
    """
    with _LOCK:
        _TOTALS[phase] = _TOTALS.get(phase, 0.0) + float(seconds)


@contextmanager
def timed(phase: str, exclude_compile: bool = True):
    """Time the ``with`` block into ``phase`` (less the numba compiling done inside it).

    Parameters
    ----------
    phase : str
        The phase the block's time is added to.
    exclude_compile : bool
        Subtract the numba compiling that happened during the block.

    Yields
    ------
    None
        The block runs; its time is added when it ends, even by an exception.
    """
    c0, t0 = compile_seconds(), _clock()
    try:
        yield
    finally:
        spent = _clock() - t0
        if exclude_compile:
            spent -= compile_seconds() - c0
        add(phase, max(spent, 0.0))


def totals() -> dict[str, float]:
    """``{phase: seconds}`` so far in this process, ``compile`` included, rounded to ms.

    Returns
    -------
    dict
        Each phase timed so far; ``compile`` only when numba compiled anything (loading
        from its disk cache is not compiling).
    """
    with _LOCK:
        out = dict(_TOTALS)
    c = compile_seconds()
    if c:
        out["compile"] = c
    return {k: round(v, 3) for k, v in sorted(out.items())}
