"""Executing the notebooks: papermill on the project's own kernel, one notebook at a time.

``python -m nite.build execute NB`` runs ``notebooks/NB.ipynb`` into ``build/executed/NB.ipynb``
(written to a temporary file and moved into place only on success), with the parameters
stored in ``build/params/NB.txt`` by ``python -m nite.build params NB "a=1 b=2"``; that file
changes only when the parameters do, so make re-executes exactly what changed.

The kernel is always this interpreter: a kernelspec ``nite-venv`` pointing at
``sys.executable`` is written under ``build/jupyter`` and put first on ``JUPYTER_PATH``, so
whatever kernels the machine has registered, the notebooks run on the project's environment.
"""

from __future__ import annotations

import ast
import json
import os
import shlex
import sys
import time
from pathlib import Path

from ..errors import NiteError
from . import paths
from .parameters import notebook_defaults

__all__ = ["KERNEL_NAME", "ensure_kernel", "parse_params", "write_params", "execute", "main"]

KERNEL_NAME = "nite-venv"
JUPYTER_DIR = paths.JUPYTER


def ensure_kernel(jupyter_dir: Path = JUPYTER_DIR) -> str:
    """Write the ``nite-venv`` kernelspec for this interpreter and put it first on the path."""
    kdir = jupyter_dir / "kernels" / KERNEL_NAME
    kdir.mkdir(parents=True, exist_ok=True)
    spec = {"argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}",
                     "--IPKernelApp.log_level=ERROR"],
            "display_name": "nite (project venv)", "language": "python",
            "env": {"PYTHONHASHSEED": "0"}}
    path = kdir / "kernel.json"
    text = json.dumps(spec, indent=1)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    os.environ["JUPYTER_PATH"] = os.pathsep.join(
        [str(jupyter_dir)] + [p for p in os.environ.get("JUPYTER_PATH", "").split(os.pathsep)
                              if p and p != str(jupyter_dir)])
    return KERNEL_NAME


def parse_params(notebook: str, text: str, notebooks_dir=None) -> dict:
    """``"sigma=0.06 d=0.5"`` -> {"sigma": 0.06, "d": 0.5}, names checked against the
    notebook's ``parameters`` cell (an unknown name lists the valid ones)."""
    defaults = notebook_defaults(notebook, notebooks_dir)
    out = {}
    for item in shlex.split(text or ""):
        if "=" not in item:
            raise NiteError(f"parameter {item!r} must be NAME=VALUE, e.g. sigma=0.06")
        name, raw = item.split("=", 1)
        if name not in defaults or name.isupper():
            valid = sorted(k for k in defaults if not k.isupper())
            raise NiteError(f"{notebook} has no parameter {name!r}; valid parameters: "
                            f"{', '.join(valid)}")
        try:
            value = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            value = raw
        dv = defaults[name]
        if isinstance(dv, bool) and not isinstance(value, bool):
            raise NiteError(f"{notebook}: {name} is True or False, got {raw!r}")
        if isinstance(dv, (int, float)) and not isinstance(dv, bool) and not isinstance(
                value, (int, float)):
            raise NiteError(f"{notebook}: {name} is a number, got {raw!r}")
        out[name] = value
    return out


def write_params(notebook: str, text: str, params_dir: Path = paths.PARAMS) -> Path:
    """Store the parameters (validated), touching the file only when they change."""
    params = parse_params(notebook, text)
    params_dir.mkdir(parents=True, exist_ok=True)
    path = params_dir / f"{notebook}.txt"
    body = json.dumps(params, sort_keys=True)
    if not path.exists() or path.read_text() != body:
        path.write_text(body)
    return path


def execute(notebook: str, params: dict | None = None, out_dir: Path | None = None,
            results_dir=None, figures_dir=None, notebooks_dir=None, timeout=1800) -> Path:
    """Execute one notebook with papermill; raise NiteError naming the cell that failed."""
    import papermill as pm

    src = Path(notebooks_dir or paths.NOTEBOOKS) / f"{notebook}.ipynb"
    if not src.exists():
        valid = sorted(p.stem for p in Path(notebooks_dir or paths.NOTEBOOKS).glob("*.ipynb"))
        raise NiteError(f"no notebook {notebook!r}; valid: {', '.join(valid)}")
    out_dir = Path(out_dir or paths.EXECUTED)
    out_dir.mkdir(parents=True, exist_ok=True)
    final = out_dir / f"{notebook}.ipynb"
    tmp = out_dir / f".{notebook}.running.ipynb"
    p = dict(params or {})
    if results_dir is not None:
        p["results_dir"] = str(results_dir)
    if figures_dir is not None:
        p["figures_dir"] = str(figures_dir)
    kernel = ensure_kernel()
    os.environ["NITE_BATCH"] = "1"   # the kernel inherits it: no interactive widgets in batch
    t0 = time.perf_counter()
    try:
        pm.execute_notebook(str(src), str(tmp), parameters=p, kernel_name=kernel,
                            cwd=str(src.parent), progress_bar=False, log_output=False,
                            execution_timeout=timeout)
    except pm.PapermillExecutionError as exc:
        failed = out_dir.parent / "failed" / f"{notebook}.ipynb"
        failed.parent.mkdir(parents=True, exist_ok=True)
        if tmp.exists():
            tmp.replace(failed)
        raise NiteError(
            f"notebook {notebook} failed in cell {exc.cell_index} (In [{exc.exec_count}]): "
            f"{exc.ename}: {exc.evalue}  -- the partial run is in {failed}; the last good "
            "report is untouched") from None
    tmp.replace(final)
    print(f"executed {notebook} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return final


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m nite.build")
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("execute", help="execute one notebook")
    e.add_argument("notebook")
    e.add_argument("--params-file", default=None)
    e.add_argument("--quick", action="store_true")
    pp = sub.add_parser("params", help="store parameters for one notebook")
    pp.add_argument("notebook")
    pp.add_argument("params", nargs="?", default="")
    ns = ap.parse_args(argv)
    try:
        if ns.cmd == "params":
            write_params(ns.notebook, ns.params)
            return 0
        params = {}
        pf = Path(ns.params_file) if ns.params_file else paths.PARAMS / \
            f"{ns.notebook}.txt"
        if pf.exists():
            params = json.loads(pf.read_text() or "{}")
        if ns.quick:
            params["quick"] = True
        execute(ns.notebook, params)
    except NiteError as exc:
        print(f"build: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
