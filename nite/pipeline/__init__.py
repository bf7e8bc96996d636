"""The reproduction pipeline: execute the notebooks, record results, check them, render.

Science lives in :mod:`nite` (it never imports this package); the pipeline lives here, so the
build can tell a science edit (re-execute notebooks) from a pipeline edit (re-render only).

* :mod:`~nite.pipeline.paths` — every path the project uses, defined once;
* :mod:`~nite.pipeline.parameters` — a notebook's ``parameters`` cell: defaults, which of
  them a user may set, and checking what they typed (a leaf module);
* :mod:`~nite.pipeline.results` — what a notebook records (numbers and figure data);
* :mod:`~nite.pipeline.reference` — the reference data and the drift check;
* :mod:`~nite.pipeline.build` — executing notebooks with papermill;
* :mod:`~nite.pipeline.report` — the HTML and PDF report.
"""
