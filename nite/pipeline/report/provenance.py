"""The report's provenance: commit, versions, the environment that computed the results,
and per notebook its run time, time split, parameters and slowest cells."""

from __future__ import annotations

import html
import platform
import re
import sys
import time
from importlib import metadata

from ...environment import table
from ..parameters import non_default_params
from ..reference import format_value as _fmt
from ..results import git_state

__all__ = ["PACKAGES", "PHASES", "execution_seconds", "provenance_html", "snippet"]

PACKAGES = ("numpy", "scipy", "control", "cvxpy", "clarabel", "numba", "matplotlib",
            "papermill", "nbconvert")
#: the time phases of a notebook run, in the order the provenance table shows them
PHASES = ("startup", "kernel_start", "imports", "cells", "shutdown", "compile", "simulation",
          "plotting", "other")
#: how the provenance table heads each phase: short words (a non-breaking hyphen), none
#: broken in a narrow column
PHASE_LABELS = {"startup": "wait", "kernel_start": "kernel start", "imports": "set\u2011up cell",
                "cells": "other cells", "compile": "numba compile",
                "simulation": "simulation", "plotting": "plotting"}
#: the parameters column's header (non-breaking hyphen: a printed header keeps its words)
PARAMS_HEAD = "parameters (non\u2011defaults in bold)"


def execution_seconds(prov: dict) -> float:
    """A notebook's execution from its provenance record (``<nb>.provenance.json``), as the
    build printed it ("executed NB in ... s"): its ``total`` less the wait before it started
    (``phases["startup"]``, which only the first notebooks of a build have).

    Parameters
    ----------
    prov : dict
        The provenance record.

    Returns
    -------
    float
        Seconds.

    Raises
    ------
    KeyError, TypeError, ValueError, AttributeError
        The record holds no such numbers.
    """
    return float(prov["total"]) - float((prov.get("phases") or {}).get("startup", 0.0))


#: the build stores at most this many characters of a slow cell's first line
_STORED = 60


def snippet(text: str, limit: int = 56, cut: bool | None = None) -> str:
    """``text`` cut to at most ``limit`` characters at a token boundary, with an ellipsis
    when cut (never ``runs=ru``).

    Parameters
    ----------
    text : str
        One line of code.
    limit : int
        Characters kept at most, the ellipsis not counted.
    cut : bool, optional
        Whether ``text`` was already cut somewhere unknown (its last token may be partial,
        so it is dropped); default: when it is as long as the build stores.

    Returns
    -------
    str
    """
    cut = len(text) >= _STORED if cut is None else cut
    tokens = re.findall(r"\s*(?:\w+|\S)", text)
    if cut:
        tokens = tokens[:-1]
    out = ""
    for tok in tokens:
        if len(out) + len(tok) > limit:
            cut = True
            break
        out += tok
    return " ".join(out.split()) + (" …" if cut else "")


def _version(pkg):
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "not installed"


def _phases_of(rec: dict, nb) -> dict:
    """The time phases of one notebook run, in seconds, from wherever the build put them."""
    prov = rec.get("provenance") or {}
    meta = nb.metadata.get("nite", {}) if nb is not None else {}
    for src in (prov.get("phases"), prov.get("timing"), rec.get("phases"), meta.get("phases")):
        if isinstance(src, dict) and src:
            return {str(k): v for k, v in src.items() if isinstance(v, (int, float))}
    return {}


def _environment_html(results, executed: dict) -> str:
    """The environment that computed the results (each record's ``environment``): one table
    when every notebook ran in the same one, else one per environment."""
    groups: list[tuple[dict, list[str]]] = []
    missing = []
    for name in executed:
        env = (results.get(name) or {}).get("environment")
        if not isinstance(env, dict):
            missing.append(name)
            continue
        for fp, names in groups:
            if fp == env:
                names.append(name)
                break
        else:
            groups.append((env, [name]))
    out = []
    for fp, names in groups:
        who = "every notebook" if len(names) == len(executed) else ", ".join(names)
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>"
                       for k, v in table(fp))
        out.append(f"<p>The environment that computed the results ({html.escape(who)}): what "
                   "can move a number.</p><table class='nite-summary nite-environment'>"
                   f"<tbody>{rows}</tbody></table>")
    if missing:
        out.append(f"<p>The results of {html.escape(', '.join(missing))} record no "
                   "environment (written by an older nite): rerun <code>make report</code> "
                   "to record it.</p>")
    return "".join(out)


def _row(name, nb, rec, shown_phases, phases, notebooks_dir) -> str:
    params = rec.get("params", {})
    changed = non_default_params(name, params, notebooks_dir) if params else {}
    try:            # the build's own clock: the sum of the split, as the build prints it
        duration = execution_seconds(rec.get("provenance") or {})
    except (KeyError, TypeError, ValueError, AttributeError):
        duration = nb.metadata.get("papermill", {}).get("duration")

    def show(k, v):
        text = f"{html.escape(k)}={html.escape(_fmt(v))}"
        if k in changed:
            return f"<b>{text}</b> (default {html.escape(_fmt(changed[k][1]))})"
        return text

    shown = ", ".join(show(k, v) for k, v in params.items()
                      if k not in ("results_dir", "figures_dir"))
    cells = "".join(f"<td class='num'>{phases[k]:.1f}</td>" if k in phases else "<td></td>"
                    for k in shown_phases)
    return (f"<tr class='prov{' changed' if changed else ''}'><td>{html.escape(name)}</td>"
            f"<td class='num'>{'' if duration is None else f'{duration:.1f}'}</td>"
            f"{cells}<td class='params'>{shown}</td></tr>")


def provenance_html(results, executed: dict, notebooks_dir) -> str:
    """The provenance section.

    Parameters
    ----------
    results : dict
        The results records by notebook (:func:`nite.pipeline.results.load_results`).
    executed : dict
        The executed notebooks (``nbformat`` nodes) by name.
    notebooks_dir : path or None
        Where the source notebooks are (their default parameters).

    Returns
    -------
    str
        HTML.
    """
    state = git_state()
    versions = ", ".join(f"{p} {_version(p)}" for p in PACKAGES)
    phases = {name: _phases_of(results.get(name, {}), nb) for name, nb in executed.items()}
    extra = sorted({k for p in phases.values() for k in p} - set(PHASES))
    # the parts of the execution first (they add up to it), then the wait before it
    order = [k for k in PHASES if k != "startup"] + ["startup"]
    shown_phases = [k for k in order if any(k in p for p in phases.values())] + extra
    rows = "".join(_row(name, nb, results.get(name, {}), shown_phases, phases[name],
                        notebooks_dir) for name, nb in executed.items())
    dirty = {True: "yes (uncommitted changes)", False: "no", None: "unknown"}[state["dirty"]]
    phase_head = "".join(f"<th>{html.escape(PHASE_LABELS.get(k, k.replace('_', ' ')))}</th>"
                         for k in shown_phases)
    phase_note = ("" if shown_phases else " The build recorded no time split (kernel start, "
                  "imports, compilation, simulation, plotting) for these runs.")
    slow = []
    for name, nb in executed.items():
        prov = results.get(name, {}).get("provenance") or {}
        top = prov.get("top_cells") or nb.metadata.get("nite", {}).get("top_cells") or []
        slow += [(float(c.get("seconds", 0)), name, c) for c in top if isinstance(c, dict)]
    slow.sort(key=lambda t: (-t[0], t[1]))

    def where(c):       # Jupyter's In [n] when recorded, else the index among all cells
        n = c.get("in")
        return f"In [{n}]" if isinstance(n, int) else f"cell {c.get('cell', '?')}"

    slow_html = "" if not slow else "<p>Slowest cells: " + "; ".join(
        f"{html.escape(n)} {html.escape(where(c))}, {sec:.1f} s: "
        f"<code>{html.escape(snippet(str(c.get('first_line', ''))))}</code>"
        for sec, n, c in slow[:5]) + ".</p>"
    return f"""
<h2 id="provenance">Provenance</h2>
<ul><li>commit <code>{state['commit'] or 'unknown'}</code>, dirty tree: {dirty}</li>
<li class="nite-date">built {time.strftime('%Y-%m-%d %H:%M:%S %Z')} on
{html.escape(platform.platform())}, Python {sys.version.split()[0]}</li>
<li>{html.escape(versions)}</li></ul>
{_environment_html(results, executed)}
<p>Wall-clock times in seconds of each notebook's last run (after <code>make
section</code> or a partial rebuild, rows come from different builds). <i>Execution</i> is
the notebook's run, as the build prints it ("executed NB in ... s"): the Jupyter kernel
start, the set-up cell (the first code cell), the other cells (and the gaps between cells)
and the shutdown, which add up to it. <i>Wait</i> comes before it: the build step's own
start. <i>Numba compile</i>, <i>simulation</i> and <i>plotting</i> are parts of the cells:
numba compiling a simulator (loading one from the disk cache is not compiling; the column
is left out when no notebook compiled), simulate's step loops, and saving and showing the
figures. They are summed over threads, so they can exceed the cells' time when a sweep
runs on several threads. The notebooks run in parallel, so the executions add up to more
than the build's wall time, and every column grows when other work shares the machine's
cores: compare builds made under the same load. <code>make report</code> prints the
report's own render time when it finishes.{phase_note}</p>
<table class="nite-summary nite-provenance">
<thead><tr><th>notebook</th><th>execution</th>
{phase_head}<th>{PARAMS_HEAD}</th></tr></thead>
<tbody>{rows}</tbody></table>
{slow_html}
"""
