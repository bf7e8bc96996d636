"""Recorded results: what each executed notebook writes to ``reports/results/<notebook>.json``.

Notebooks never type numbers into prose or files by hand: they call :meth:`Results.record`
and :meth:`Results.save`, which stores the named values together with the parameters the
notebook ran with, its runtime and the code version.
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from pathlib import Path

import numpy as np

from ..errors import NiteError
from . import paths

__all__ = ["Results", "save_figure", "show_figure", "git_state", "load_results"]


def git_state(root: Path = paths.ROOT) -> dict:
    """The commit and whether the tree was dirty (``None`` outside a git checkout)."""
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], check=True,
                                capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = bool(subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                     "--untracked-files=no"], check=True, capture_output=True,
                                    text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": dirty}


def _plain(value):
    if isinstance(value, (np.generic, np.ndarray)):
        value = np.asarray(value)
        value = value.item() if value.ndim == 0 else value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


class Results:
    """Named results of one notebook run.

    >>> res = Results("03_theorem", params={"sigma": 0.04})
    >>> res.record("e_ss_d0.4_s0.04", -0.4506, "steady-state error, Eq. (10)")
    >>> res.save()            # doctest: +SKIP
    """

    def __init__(self, notebook: str, params: dict, results_dir=None):
        self.notebook = notebook
        self.params = {k: _plain(v) for k, v in params.items()}
        self.dir = Path(results_dir) if results_dir else paths.RESULTS
        self.values: dict[str, dict] = {}
        self._t0 = time.perf_counter()

    @classmethod
    def for_notebook(cls, notebook: str, namespace: dict) -> Results:
        """Results whose params are the notebook's ``parameters`` cell names, read from
        ``namespace`` (pass ``globals()``), with the folders it names."""
        from .parameters import notebook_defaults

        names = notebook_defaults(notebook)
        params = {k: namespace[k] for k in names if k in namespace}
        return cls(notebook, params, results_dir=namespace.get("results_dir"))

    def record(self, name: str, value, description: str = "", unit: str = "", **extra):
        """Record one named result (a number, a bool, or a short list)."""
        if not isinstance(name, str) or not name:
            raise NiteError("a result needs a non-empty name")
        self.values[name] = {"value": _plain(value), "description": description, "unit": unit,
                             **{k: _plain(v) for k, v in extra.items()}}
        return value

    def __getitem__(self, name):
        return self.values[name]["value"]

    def save(self) -> Path:
        """Write the JSON (atomically) and return its path."""
        from .. import __version__

        self.dir.mkdir(parents=True, exist_ok=True)
        out = {
            "notebook": self.notebook, "params": self.params, "results": self.values,
            "runtime_s": round(time.perf_counter() - self._t0, 3),
            "nite_version": __version__, **git_state(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        }
        path = self.dir / f"{self.notebook}.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(out, indent=2))
        tmp.replace(path)
        return path


def load_results(results_dir=None) -> dict[str, dict]:
    """All recorded results, by notebook name."""
    d = Path(results_dir) if results_dir else paths.RESULTS
    return {p.stem: json.loads(p.read_text()) for p in sorted(d.glob("*.json"))}


def save_figure(fig, name: str, figures_dir=None) -> list[Path]:
    """Save ``fig`` as ``<figures_dir>/<name>.png`` and ``.svg`` (e.g. name = "fig03")."""
    d = Path(figures_dir) if figures_dir else paths.FIGURES
    d.mkdir(parents=True, exist_ok=True)
    out = []
    for ext in ("png", "svg"):
        p = d / f"{name}.{ext}"
        fig.savefig(p, dpi=110 if ext == "png" else None, bbox_inches="tight")
        out.append(p)
    return out


def _caption_of(fig) -> str:
    sup = getattr(fig, "_suptitle", None)
    if sup is not None and sup.get_text():
        return sup.get_text()
    for ax in fig.axes:
        if ax.get_title():
            return ax.get_title()
    return ""


def show_figure(fig, name: str, figures_dir=None, caption: str | None = None):
    """Save ``fig`` (PNG and SVG), show it in the notebook, and print its caption as text.

    The caption is a Markdown line under the figure, so the report's HTML and PDF carry it
    as text (a title drawn inside a PNG is not searchable).
    """
    import matplotlib.pyplot as plt
    from IPython.display import Markdown, display

    save_figure(fig, name, figures_dir)
    text = caption if caption is not None else _caption_of(fig)
    display(fig)
    plt.close(fig)
    display(Markdown(f'<p class="nite-caption">{text} <code>[{name}]</code></p>'))
