"""Checking recorded results against ``data/reference`` (``make check``).

:mod:`.data` reads and validates reference files and bounds their tolerances (a leaf);
:mod:`.checks` holds the number and figure-data checks; :mod:`.__main__` is the command
line. The pipeline reads the references and never writes them: the tools that do live in
the checkout's ``tools/`` (``tools.accept`` re-locks, ``make accept``; ``tools.sensitivity``
measures tolerances, ``make sensitivity``; ``tools.selftest`` shows every check can fail).
"""

from . import checks as _checks
from . import data as _data
from .checks import *  # noqa: F403
from .data import *  # noqa: F403

__all__ = [*_checks.__all__, *_data.__all__]
