"""Tools that maintain the checkout but are no step of its build (run from the checkout's
root, ``python -m tools.NAME``; not installed with nite):

* :mod:`tools.selftest` -- every drift check can fail (CI runs it after the report);
* :mod:`tools.sensitivity` -- each regression number's spread under rounding-level changes,
  written beside it in ``data/reference`` (``make sensitivity``);
* :mod:`tools.readme` -- the README's tables of notebook parameters, from the notebooks.
"""
