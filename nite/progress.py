"""When to draw a progress bar: one policy for ``simulate`` and ``sweep``.

A bar is drawn (tqdm, on stderr) when the caller asks for it, except in a batch build
(``NITE_BATCH=1``, set by the report build for its kernels): there a bar's timings would be
captured into the executed notebook, and the report must rerun byte-identical.
"""

from __future__ import annotations

import os

__all__ = ["bar_wanted"]


def bar_wanted(progress: bool) -> bool:
    """``progress`` is True and this is not a batch build."""
    return progress is True and os.environ.get("NITE_BATCH") != "1"
