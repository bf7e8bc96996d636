"""The course: four labs on the paper, their checks and the kit built from them.

* :mod:`~nite.course.exercises` — the checks the labs call (``from nite.course import
  exercises as check``): each computes the true answer from the student's own parameters;
* :mod:`~nite.course.kit` — ``make course`` and ``make setup`` (``python -m nite.course
  [setup]``): student notebooks, instructor pages, the session plan.

The course serves teaching, not the report: it lives beside :mod:`nite.pipeline`, which it
uses (paths, a notebook's parameters, the report's offline MathJax), never the other way.
"""
