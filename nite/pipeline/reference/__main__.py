"""``python -m nite.pipeline.reference check`` (``make check``; re-locking is
``tools.accept``).

Exit 0 every check passes, 1 a check failed or is missing (or checks of non-default runs
were not applied), 2 bad input or bad reference data (one line on stderr).
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter

from ...errors import NiteError
from .. import paths
from .checks import (
    environment_notes,
    format_figure_table,
    format_table,
    run_checks,
    run_figure_checks,
    verdict_exit_code,
)
from .data import FAILING, beside

__all__ = ["main", "add_folders"]

#: the commands that moved to the checkout's tools/ (they write the references, or test them)
_MOVED = {"accept": "python -m tools.accept (make accept)",
          "selftest": "python -m tools.selftest", "sensitivity": "make sensitivity"}


def add_folders(ap: argparse.ArgumentParser) -> None:
    """The folder options every command on the references takes (``--results`` etc.)."""
    for name, default in (("results", "reports/results"), ("reference", "data/reference"),
                          ("figures", "reports/figures"),
                          ("figure-reference", "data/reference/figures"),
                          ("notebooks", "notebooks")):
        ap.add_argument(f"--{name}", default=None, help=f"{name} folder (default {default})")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m nite.pipeline.reference",
                                 description="Compare recorded results with data/reference.")
    ap.add_argument("action", choices=("check", *_MOVED))
    add_folders(ap)
    ap.add_argument("--allow-na", action="store_true",
                    help="check: let checks of notebooks run with non-default parameters show "
                         "n/a without failing (by default they fail: they verify nothing)")
    ap.add_argument("--quick", action="store_true",
                    help="check the quick-mode references (data/reference/quick) "
                         "against the results of a quick build (give --results)")
    return ap


def _run(ns) -> int:
    """The check of ``ns``; its exit status (the module docstring)."""
    nbs = ns.notebooks
    rows = run_checks(ns.results, ns.reference or (paths.QUICK_REFERENCE if ns.quick else None),
                      nbs)
    figs = [] if ns.quick else run_figure_checks(ns.figures, ns.figure_reference, ns.results,
                                                 nbs)
    allrows = rows + figs
    count = Counter(r.verdict for r in allrows)
    bad = [r for r in allrows if r.verdict in FAILING]
    print(format_table(rows) + ("\n\n" + format_figure_table(figs) if figs else ""))
    print(f"\ncheck: {count['pass']} passed, {len(bad)} failed"
          + (f", {count['not reproduced']} not reproduced (documented)"
             if count["not reproduced"] else "")
          + (f", {count['n/a']} n/a (non-default parameters)" if count["n/a"] else "")
          + f"; of {len(rows)} number checks and {len(figs)} curve checks")
    if count["n/a"] and not ns.allow_na:
        # the gate checks what the defaults compute: results that claim other parameters
        # (a make section, a quick build, or an edited file) verify nothing
        nbs_na = sorted({r.notebook for r in allrows if r.verdict == "n/a"})
        print(f"check: error: {count['n/a']} checks of {', '.join(nbs_na)} were not applied "
              "(results from non-default parameters or quick mode); run `make report` to "
              "check the defaults", file=sys.stderr)
        return 1
    if bad:
        print("\nDrifted or missing:")
        for table, these in ((format_table, [r for r in bad if r in rows]),
                             (format_figure_table, [r for r in bad if r not in rows])):
            if these:
                print(table(these))
        print("\nEnvironment (this run's results against the reference's lock):")
        print("\n".join(environment_notes(allrows, ns.results)))
    return verdict_exit_code(allrows)


def main(argv=None) -> int:
    """Run the command line on ``argv`` (default ``sys.argv[1:]``); the exit status."""
    ns = _parser().parse_args(argv)
    if ns.action in _MOVED:
        print(f"{ns.action}: moved: it is now {_MOVED[ns.action]}, run from the checkout's "
              "root", file=sys.stderr)
        return 2
    ns.figures, ns.figure_reference = beside(ns.results, ns.reference, ns.figures,
                                             ns.figure_reference)
    try:
        return _run(ns)
    except NiteError as exc:
        print(f"check: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
