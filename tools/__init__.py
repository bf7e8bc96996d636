"""What maintains the checkout and is no step of its build: the tools that write
``data/reference`` (which the pipeline only reads) and the README's generated tables, and
CI's proof that the checks can fail. Run from the checkout's root, ``python -m
tools.NAME``; not installed with nite.

* :mod:`tools.accept` -- re-locks the references to recorded results (``make accept``,
  ``make accept-quick``);
* :mod:`tools.sensitivity` -- each regression number's spread under rounding-level changes,
  written beside it (``make sensitivity``);
* :mod:`tools.selftest` -- every drift check can fail (CI runs it after the report);
* :mod:`tools.readme` -- the README's tables of notebook parameters, from the notebooks.
"""
