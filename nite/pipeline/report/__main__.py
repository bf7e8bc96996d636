"""``python -m nite.pipeline.report``: see :func:`nite.pipeline.report.main`."""

from . import main

raise SystemExit(main())
