"""``python -m nite.pipeline.reference check|accept|selftest|sensitivity``.

Exit 0 every check passes, 1 a check failed or is missing (or checks of non-default runs
were not applied), 2 bad input, bad reference data or a refused accept (one line on
stderr), 130 a sensitivity run stopped by a signal.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ...errors import NiteError
from .. import paths
from .accept import accept, accept_quick, beside
from .curves import format_figure_table, run_figure_checks
from .data import FAILING
from .numbers import environment_notes, format_table, run_checks, verdict_exit_code
from .selftest import selftest

__all__ = ["main"]


def _error(exc) -> int:
    print(f"check: error: {exc}", file=sys.stderr)
    return 2


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m nite.pipeline.reference",
                                 description="Compare recorded results with data/reference.")
    ap.add_argument("action", choices=("check", "accept", "selftest", "sensitivity"))
    ap.add_argument("names", nargs="*", metavar="NB",
                    help="sensitivity: the notebooks to run (default all)")
    ap.add_argument("--only", choices=("full", "quick"), default=None,
                    help="sensitivity: only the full or only the quick ensembles")
    ap.add_argument("--jobs", type=int, default=2,
                    help="sensitivity: runs at a time (default 2)")
    ap.add_argument("--results", default=None, help="results folder (default reports/results)")
    ap.add_argument("--reference", default=None, help="reference folder (default data/reference)")
    ap.add_argument("--figures", default=None, help="figure data folder (default reports/figures)")
    ap.add_argument("--figure-reference", default=None,
                    help="figure reference folder (default data/reference/figures)")
    ap.add_argument("--notebooks", default=None, help="notebooks folder (default notebooks)")
    ap.add_argument("--allow-na", action="store_true",
                    help="check: let checks of notebooks run with non-default parameters show "
                         "n/a without failing (by default they fail: they verify nothing)")
    ap.add_argument("--quick", action="store_true",
                    help="check/accept the quick-mode references (data/reference/quick) "
                         "against the results of a quick build (give --results)")
    return ap


def _sensitivity(ns) -> int:
    """The ensembles of :mod:`.sensitivity`; Ctrl-C stops the runs and removes their
    scratch folder (exit 130)."""
    from .sensitivity import sensitivity

    modes = (ns.only,) if ns.only else ("full", "quick")
    try:
        return sensitivity(ns.names or None, modes, ns.jobs, ns.reference,
                           None if ns.reference is None else str(Path(ns.reference) / "quick"),
                           ns.notebooks)
    except KeyboardInterrupt as exc:
        print(f"sensitivity: stopped by {str(exc) or 'SIGINT'}; the runs were stopped and "
              "their scratch folder removed, no reference was written for the notebooks "
              "not finished", file=sys.stderr)
        return 130


def main(argv=None) -> int:
    """Run the command line.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status (the module docstring).
    """
    ns = _parser().parse_args(argv)
    ns.figures, ns.figure_reference = beside(ns.results, ns.reference, ns.figures,
                                             ns.figure_reference)
    nbs = ns.notebooks
    if ns.names and ns.action != "sensitivity":
        return _error(f"{ns.action} takes no notebook names (got {ns.names[0][:40]!r}); "
                      "fix: leave them out")
    if ns.jobs < 1:
        return _error(f"--jobs {ns.jobs}: give at least 1")
    try:
        if ns.action == "sensitivity":
            return _sensitivity(ns)
        if ns.action == "selftest":
            lines = selftest(ns.results, ns.reference, nbs, ns.figures, ns.figure_reference)
            print("\n".join(lines) + f"\nselftest: all {len(lines) - 1} cases were caught "
                  "(hostile references refused, every check mutated failed) and the recorded "
                  "results passed")
            return 0
        if ns.action == "accept":
            if ns.quick and not ns.results:
                return _error("accept --quick needs --results DIR (a quick build's results)")
            print("\n".join(accept_quick(ns.results, ns.reference, nbs) if ns.quick else
                            accept(ns.results, ns.reference, nbs, ns.figures,
                                   ns.figure_reference)))
            return 0
        if ns.quick:
            rows, figs = run_checks(ns.results, ns.reference or paths.QUICK_REFERENCE, nbs), []
        else:
            rows = run_checks(ns.results, ns.reference, nbs)
            figs = run_figure_checks(ns.figures, ns.figure_reference, ns.results, nbs)
    except NiteError as exc:
        return _error(exc)
    allrows = rows + figs
    bad = [r for r in allrows if r.verdict in FAILING]
    skipped = [r for r in allrows if r.verdict == "n/a"]
    not_reproduced = sum(r.verdict == "not reproduced" for r in allrows)
    print(format_table(rows))
    if figs:
        print("\n" + format_figure_table(figs))
    print(f"\ncheck: {len(allrows) - len(bad) - len(skipped) - not_reproduced} passed, "
          f"{len(bad)} failed"
          + (f", {not_reproduced} not reproduced (documented)" if not_reproduced else "")
          + (f", {len(skipped)} n/a (non-default parameters)" if skipped else "")
          + f"; of {len(rows)} number checks and {len(figs)} curve checks")
    if skipped and not ns.allow_na:
        # the gate checks what the defaults compute: results that claim other parameters
        # (a make section, a quick build, or an edited file) verify nothing
        nbs_na = sorted({r.notebook for r in skipped})
        print(f"check: error: {len(skipped)} checks of {', '.join(nbs_na)} were not applied "
              "(results from non-default parameters or quick mode); run `make report` to "
              "check the defaults", file=sys.stderr)
        return 1
    if bad:
        print("\nDrifted or missing:")
        num_bad = [r for r in bad if r in rows]
        if num_bad:
            print(format_table(num_bad))
        if len(num_bad) < len(bad):
            print(format_figure_table([r for r in bad if r not in rows]))
        print("\nEnvironment (this run's results against the reference's lock):")
        print("\n".join(environment_notes(allrows, ns.results)))
    return verdict_exit_code(allrows)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
