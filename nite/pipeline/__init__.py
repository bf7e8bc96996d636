"""The reproduction pipeline: execute the notebooks, record results, check them, render.

Science lives in :mod:`nite` and never imports this package, so the build can tell a
science edit (re-execute notebooks) from a pipeline edit (re-render only).

One import-time setting lives here, as every pipeline process imports this package first:
jsonschema (imported by papermill, nbformat and the reference check) imports the optional
``rfc3987_syntax`` whenever it is installed (jupyter-events requires it), and that package
compiles a Lark grammar at import, for the ``iri`` format that nothing here uses. Neither
library has a switch for it; marking the module absent in ``sys.modules`` (Python's
documented way to make an import fail) makes jsonschema skip that one format. The README's
*Speed* section gives the measured cost.
"""

import sys as _sys

_sys.modules.setdefault("rfc3987_syntax", None)
