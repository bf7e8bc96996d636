"""The report's provenance: commit, versions, the environment that computed the results,
and per notebook its run time, time split, parameters and slowest cells."""

from __future__ import annotations

import json
import platform
import re
import sys
import time
from html import escape

from ...environment import package_versions, table
from ..parameters import non_default_params
from ..reference import format_value
from ..results import git_state
from .checks import template

__all__ = ["PACKAGES", "PHASES", "PHASE_LABELS", "PARAMS_HEAD", "provenance_html", "snippet"]

PACKAGES = ("numpy", "scipy", "control", "cvxpy", "clarabel", "numba", "matplotlib",
            "papermill", "nbconvert")
#: the time phases of a notebook run, in the order the provenance table shows them
PHASES = ("startup", "kernel_start", "imports", "cells", "shutdown", "compile", "simulation",
          "plotting", "other")
#: the provenance table's headers: short words (non-breaking hyphens), none broken in a
#: narrow column
PHASE_LABELS = {"startup": "wait", "kernel_start": "kernel start", "imports": "set\u2011up cell",
                "cells": "other cells", "compile": "numba compile",
                "simulation": "simulation", "plotting": "plotting"}
PARAMS_HEAD = "parameters (non\u2011defaults in bold)"
_STORED = 60        # the build stores at most this many characters of a slow cell's line


def snippet(text: str, limit: int = 56, cut: bool | None = None) -> str:
    """``text`` cut to at most ``limit`` characters at a token boundary, with an ellipsis
    when cut (never ``runs=ru``); ``cut``: whether ``text`` was already cut somewhere
    (its last token is dropped), by default when it is as long as the build stores."""
    cut = len(text) >= _STORED if cut is None else cut
    tokens = re.findall(r"\s*(?:\w+|\S)", text)[:-1 if cut else None]
    out = ""
    for tok in tokens:
        if len(out) + len(tok) > limit:
            cut = True
            break
        out += tok
    return " ".join(out.split()) + (" …" if cut else "")


def _environment_html(results, executed: dict) -> str:
    """The environment that computed the results (each record's ``environment``): one table
    when every notebook ran in the same one, else one per environment."""
    groups: dict[str, tuple[dict, list[str]]] = {}      # by the environment's JSON
    missing = []
    for name in executed:
        env = (results.get(name) or {}).get("environment")
        if isinstance(env, dict):
            groups.setdefault(json.dumps(env, sort_keys=True), (env, []))[1].append(name)
        else:
            missing.append(name)
    out = []
    for fp, names in groups.values():
        who = "every notebook" if len(names) == len(executed) else ", ".join(names)
        rows = "".join(f"<tr><td>{escape(k)}</td><td>{escape(v)}</td></tr>" for k, v in table(fp))
        out.append(f"<p>The environment that computed the results ({escape(who)}): what "
                   "can move a number.</p><table class='nite-summary nite-environment'>"
                   f"<tbody>{rows}</tbody></table>")
    if missing:
        out.append(f"<p>The results of {escape(', '.join(missing))} record no environment "
                   "(written by an older nite): rerun <code>make report</code> to record it.</p>")
    return "".join(out)


def _row(name, nb, rec, shown_phases, notebooks_dir) -> str:
    params, prov = rec.get("params", {}), rec.get("provenance") or {}
    phases = prov.get("phases") or {}
    changed = non_default_params(name, params, notebooks_dir) if params else {}
    try:    # the build's clock ("executed NB in ... s"): its total less the wait before it
        duration = float(prov["total"]) - float(phases.get("startup", 0.0))
    except (KeyError, TypeError, ValueError):
        duration = nb.metadata.get("papermill", {}).get("duration")

    def show(k, v):
        text = f"{escape(k)}={escape(format_value(v))}"
        if k in changed:
            return f"<b>{text}</b> (default {escape(format_value(changed[k][1]))})"
        return text

    shown = ", ".join(show(k, v) for k, v in params.items()
                      if k not in ("results_dir", "figures_dir"))
    cells = "".join(f"<td class='num'>{phases[k]:.1f}</td>" if k in phases else "<td></td>"
                    for k in shown_phases)
    return (f"<tr class='prov{' changed' if changed else ''}'><td>{escape(name)}</td>"
            f"<td class='num'>{'' if duration is None else f'{duration:.1f}'}</td>"
            f"{cells}<td class='params'>{shown}</td></tr>")


def provenance_html(results, executed: dict, notebooks_dir) -> str:
    """The provenance section, from the results records (:func:`~..results.load_results`)
    and the executed notebooks (``nbformat`` nodes), both by notebook name."""
    state = git_state()
    recs = {name: results.get(name, {}) for name in executed}
    phases = [(r.get("provenance") or {}).get("phases") or {} for r in recs.values()]
    # the parts of the execution first (they add up to it), then the wait before it
    order = [*PHASES[1:], "startup", *sorted({k for p in phases for k in p} - set(PHASES))]
    shown_phases = [k for k in order if any(k in p for p in phases)]
    rows = "".join(_row(name, executed[name], rec, shown_phases, notebooks_dir)
                   for name, rec in recs.items())
    dirty = {True: "yes (uncommitted changes)", False: "no", None: "unknown"}[state["dirty"]]
    phase_head = "".join(f"<th>{escape(PHASE_LABELS.get(k, k.replace('_', ' ')))}</th>"
                         for k in shown_phases)
    phase_note = ("" if shown_phases else " The build recorded no time split (kernel start, "
                  "imports, compilation, simulation, plotting) for these runs.")
    slow = sorted(((float(c.get("seconds", 0)), name, c) for name, rec in recs.items()
                   for c in (rec.get("provenance") or {}).get("top_cells") or []
                   if isinstance(c, dict)), key=lambda t: (-t[0], t[1]))

    def where(c):       # Jupyter's In [n] when recorded, else the index among all cells
        return f"In [{c['in']}]" if isinstance(c.get("in"), int) else f"cell {c.get('cell', '?')}"

    slow_html = "" if not slow else "<p>Slowest cells: " + "; ".join(
        f"{escape(n)} {escape(where(c))}, {sec:.1f} s: "
        f"<code>{escape(snippet(str(c.get('first_line', ''))))}</code>"
        for sec, n, c in slow[:5]) + ".</p>"
    versions = ", ".join(f"{p} {v or 'not installed'}"
                         for p, v in package_versions(PACKAGES).items())
    return template("provenance.html.j2").render(
        commit=state["commit"] or "unknown", dirty=dirty,
        date=time.strftime("%Y-%m-%d %H:%M:%S %Z"), platform=escape(platform.platform()),
        python=sys.version.split()[0], versions=escape(versions),
        environment=_environment_html(results, executed), phase_note=phase_note,
        phase_head=phase_head, params_head=PARAMS_HEAD, rows=rows, slow=slow_html)
