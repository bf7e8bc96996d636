"""``python -m nite.pipeline.report``: see :func:`nite.pipeline.report.main`."""

import sys

from ...errors import MissingPackageError

try:
    from . import main
except MissingPackageError as exc:      # one line and exit 2, as main's own errors
    print(f"report: error: {exc}", file=sys.stderr)
    raise SystemExit(2) from None

raise SystemExit(main())
