"""Checking recorded results against ``data/reference`` (``make check``, ``make accept``).

:mod:`.data` reads and validates reference files and bounds their tolerances (a leaf);
:mod:`.checks` holds the number and figure-data checks; :mod:`.accept` re-locks;
:mod:`.__main__` is the command line. The tools that maintain the references without being
a build step live in the checkout's ``tools/``: ``tools.selftest`` shows every check can
fail (CI), ``tools.sensitivity`` measures tolerances (``make sensitivity``).
"""

from . import accept as _accept
from . import checks as _checks
from . import data as _data
from .accept import *  # noqa: F403
from .checks import *  # noqa: F403
from .data import *  # noqa: F403

__all__ = [*_accept.__all__, *_checks.__all__, *_data.__all__]
