"""``python -m nite``: the command line (:func:`nite.cli.main`), as ``.venv/bin/nite``."""

import sys

from .cli import main

__all__: list[str] = []

sys.exit(main())
