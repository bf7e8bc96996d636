"""When to draw a progress bar: one policy for ``simulate`` and ``sweep``.

A bar is drawn (tqdm, on stderr) when the caller asks for it, unless tqdm's own switch
``TQDM_DISABLE`` is set (the report build sets it for its kernels: there a bar's timings
would be captured into the executed notebook, and the report must rerun byte-identical).
The variable is read here, at each call, with tqdm's spelling of true (``1``, ``true``,
``yes``, ``on``, ``y``, ``t``): tqdm itself reads it once, when it is first imported, and
only for bars made without an explicit ``disable``, and the simulator's one-line "compiling"
notice must follow the same switch as the bars.
"""

from __future__ import annotations

import os

__all__ = ["bar_wanted", "bars_disabled"]

_TRUE = ("1", "true", "yes", "on", "y", "t")


def bars_disabled() -> bool:
    """Whether tqdm's ``TQDM_DISABLE`` switch is on in this process's environment.

    Returns
    -------
    bool
        True when ``TQDM_DISABLE`` holds one of tqdm's spellings of true.
    """
    return os.environ.get("TQDM_DISABLE", "").strip().lower() in _TRUE


def bar_wanted(progress) -> bool:
    """Whether to draw a bar for a ``progress`` argument.

    Parameters
    ----------
    progress : object
        The ``progress`` argument of :func:`nite.simulate` or :func:`nite.sweep.sweep`; only
        ``True`` asks for a bar (a callable gets the counts instead).

    Returns
    -------
    bool
        ``progress`` is True and tqdm's ``TQDM_DISABLE`` is not set.
    """
    return progress is True and not bars_disabled()
