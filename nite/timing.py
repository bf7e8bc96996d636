"""Where a process spent its time: compiling, simulating, plotting (for the provenance).

The build records, per notebook, how long the kernel took to start and each cell ran
(:func:`nite.pipeline.build.phases`); inside the kernel these counters split the cells'
time further. ``compile`` is numba compiling any function (a load from its disk cache is
not compiling), from numba's own ``numba:compile`` events, outermost only; ``simulation``
is the time :func:`nite.simulate` spends running the step loop (its set-up, building and
discretizing the realization, apart), less the compiling that happened inside it; other
phases (e.g. ``plotting``) are added by whoever times them with :func:`timed`. Wall-clock
seconds, summed over threads that time concurrently.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager

from numba.core import event

__all__ = ["timed", "add", "totals", "compile_seconds"]

_LOCK = threading.Lock()
_TOTALS: dict[str, float] = {}
_COMPILE = event.TimingListener()
event.register("numba:compile", _COMPILE)


def compile_seconds() -> float:
    """Seconds numba has spent compiling in this process (loading from its cache is not
    compiling)."""
    return _COMPILE.duration if _COMPILE.done else 0.0


def add(phase: str, seconds: float) -> None:
    """Add ``seconds`` to ``phase``."""
    with _LOCK:
        _TOTALS[phase] = _TOTALS.get(phase, 0.0) + float(seconds)


@contextmanager
def timed(phase: str, exclude_compile: bool = True):
    """Time the ``with`` block into ``phase`` (less the numba compiling done inside it)."""
    c0, t0 = compile_seconds(), time.perf_counter()
    try:
        yield
    finally:
        spent = time.perf_counter() - t0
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
