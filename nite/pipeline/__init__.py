"""The reproduction pipeline: execute the notebooks, record results, check them, render.
Science (:mod:`nite`) never imports it, so the build can tell a science edit (re-execute the
notebooks) from a pipeline edit (re-render only).

Every pipeline process imports this package first, so one setting lives here: jsonschema
(under papermill, nbformat and the reference check) imports the optional ``rfc3987_syntax``
whenever it is installed (jupyter-events requires it), which compiles a Lark grammar at
import for the ``iri`` format nothing here uses. Neither library has a switch; marking the
module absent in ``sys.modules`` (Python's documented way to make an import fail) makes
jsonschema skip that one format. The README's *Speed* section gives the measured cost.
"""

import sys as _sys

_sys.modules.setdefault("rfc3987_syntax", None)
