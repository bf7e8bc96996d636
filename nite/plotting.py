"""Figures in the paper's layout: output with reference, control u, saturated control v.

Plotting only; every number plotted comes from :mod:`nite.simulation` or :mod:`nite.theory`.
Each helper tags what it draws (a seeded realization, an ensemble mean with its standard
error, Monte Carlo points), so the figure data that the report's drift check compares
(:func:`nite.pipeline.results.figure_data`) knows which tolerance each series needs.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .stats import Z95

__all__ = ["response_panels", "add_ensemble", "add_monte_carlo", "style", "tag"]


def tag(artist, kind: str, stderr=None):
    """Mark ``artist`` as a series of ``kind`` ("curve", "realization", "ensemble",
    "monte_carlo") with the standard error of each point (for "ensemble"): the tag is a
    plain attribute read by :func:`nite.pipeline.results.figure_data` (not an SVG id, so
    two tagged artists never share one)."""
    if kind not in ("curve", "realization", "ensemble", "monte_carlo"):
        raise ValueError(f"series kind {kind!r} is not curve, realization, ensemble or "
                         "monte_carlo")
    artist._nite_series = {"kind": kind,
                           "stderr": None if stderr is None else np.asarray(stderr, float)}
    return artist


def style():
    """Set the plain, print-friendly figure style every notebook uses
    (:func:`nite.pipeline.results.start` calls it in the set-up cell).

    It updates the process's global ``plt.rcParams`` (dpi, grid, no top and right spines,
    font sizes, no legend frame, SVG text kept as text); any rcParam you set after it wins,
    for every later figure of the kernel (e.g. ``plt.rcParams["mathtext.fontset"] = "cm"``).

    Returns
    -------
    None
    """
    plt.rcParams.update({
        "figure.dpi": 100, "savefig.dpi": 110, "axes.grid": True, "grid.alpha": 0.3,
        "axes.spines.top": False, "axes.spines.right": False, "font.size": 10,
        "legend.fontsize": 9, "legend.frameon": False, "svg.fonttype": "none",
    })


def response_panels(res, title: str, output: int = 0, run: int = 0, u_lim=None,
                    y_label="y", unit="", show_mean: bool = True, figsize=(9, 6.2)):
    """Three stacked panels as in the paper's Figs. 2-4, 11-18: (a) y and r, (b) u, (c) v.

    ``res`` is a :class:`~nite.simulation.SimulationResult`; panel (a) shows realization
    ``run`` and, for a batch, the mean over all runs with a +-2 standard-error band.
    """
    fig, axes = plt.subplots(3, 1, figsize=figsize, sharex=True,
                             gridspec_kw={"height_ratios": [1.6, 1, 1]})
    t = res.t
    ax = axes[0]
    suffix = f" [{unit}]" if unit else ""
    noisy = "curve" if res.averaged or not np.any(np.asarray(res.sigma) > 0) else "realization"
    if res.y.shape[0]:
        tag(ax.plot(t, res.y[run, output], lw=0.6, color="0.55",
                    label="y, one realization" if res.runs > 1 else "y")[0], noisy)
    if show_mean and res.runs > 1:
        add_ensemble(ax, res, output)
    ax.plot(t, res.r[output], "k--", lw=1, label="r")
    ax.set_ylabel(y_label + suffix)
    ax.legend(loc="lower right", ncol=3)
    ax.set_title("(a) output and reference", fontsize=9, loc="left")
    c = min(output, res.u.shape[1] - 1)
    if res.u.shape[0]:
        tag(axes[1].plot(t, res.u[run, c], lw=0.5, color="C0")[0], noisy)
        tag(axes[2].plot(t, res.v[run, c], lw=0.5, color="C3")[0], noisy)
    axes[1].set_ylabel("u")
    if u_lim is not None:
        axes[1].set_ylim(*u_lim)
    axes[1].set_title("(b) control signal", fontsize=9, loc="left")
    axes[2].set_ylabel("v = sat(u)")
    axes[2].set_title("(c) saturated control signal", fontsize=9, loc="left")
    axes[2].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return fig


def add_ensemble(ax, res, output=0, color="C1", label=None):
    """The mean of y over all runs with a band of +-2 standard errors of that mean."""
    m = res.y_mean[output]
    se = res.y_std[output] / np.sqrt(max(res.runs, 1))
    tag(ax.plot(res.t, m, color=color, lw=1.2, label=label or f"mean of {res.runs} runs")[0],
        "ensemble", se)
    ax.fill_between(res.t, m - 2 * se, m + 2 * se, color=color, alpha=0.3, lw=0)


def add_monte_carlo(ax, outs, x: str, channel: int = 0, color="k", label=None):
    """Monte Carlo points of a sweep (:func:`nite.sweep.monte_carlo_point` outputs) as
    error bars (mean and 95% interval) at their ``x`` value ("d" or "sigma")."""
    xs = [o[x] for o in outs]
    ms = [o["mean_error"][channel] for o in outs]
    cis = [o["ci95"][channel] for o in outs]
    cont = ax.errorbar(xs, ms, yerr=cis, fmt="o", ms=3.5, color=color, capsize=2, lw=1,
                       label=label, zorder=5)
    tag(cont, "monte_carlo", np.asarray(cis, float) / Z95)
    return cont
