"""``python -m nite.course [setup]``: :func:`nite.course.kit.main`."""

from .kit import main

raise SystemExit(main())
