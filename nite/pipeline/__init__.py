"""The reproduction pipeline: execute the notebooks, record results, check them, render.

Science lives in :mod:`nite` (it never imports this package); the pipeline lives here, so the
build can tell a science edit (re-execute notebooks) from a pipeline edit (re-render only).

* :mod:`~nite.pipeline.paths` — every path the project uses, defined once;
* :mod:`~nite.pipeline.parameters` — a notebook's ``parameters`` cell (papermill's
  ``inspect_notebook``): defaults, which of them a user may set, checking what they typed;
* :mod:`~nite.pipeline.results` — what a notebook records (numbers, figure data, images);
* :mod:`~nite.pipeline.reference` — the reference data and the drift check (a package);
* :mod:`~nite.pipeline.build` — the steps make runs: parameters, one notebook, the verdict;
* :mod:`~nite.pipeline.report` — the HTML and PDF report (a package);
* :mod:`~nite.pipeline.course` — the course kit.

One import-time setting lives here, because every pipeline process imports this package
first: jsonschema (which papermill, nbformat and the reference check import) imports the
optional ``rfc3987_syntax`` whenever it is installed (jupyter-events requires it), and that
package compiles a Lark grammar at import, for the ``iri`` string format that no notebook or
reference uses. Neither library has a switch for it; marking the module absent in
``sys.modules`` (Python's documented way to make an import fail) makes jsonschema skip that
one format. The README's *Speed* section gives the measured cost.
"""

import sys as _sys

_sys.modules.setdefault("rfc3987_syntax", None)
