"""Measured tolerances: how far a result moves when nothing but rounding changes
(``make sensitivity``).

Some results cannot be bit-identical across machines (an interior-point solver's iterates,
a switching simulation whose Hall edges fall one step earlier). For such a ``regression``
value the reference stores its *sensitivity*: the spread (max - min) over an ensemble of
runs perturbed at the rounding level (:data:`SETTINGS`): the run as is; OpenBLAS kernels of
other CPUs (``OPENBLAS_CORETYPE``); numpy's AVX-512, then AVX2 dispatch turned off
(``NPY_DISABLE_CPU_FEATURES``, in the names this numpy dispatches on) with numba compiling
for a generic x86-64; and every float science parameter one ulp up, then down (never the
time grid, :data:`GRID_PARAMETER`: one ulp of ``t_final / dt`` can change the step count).
The check then passes within :data:`~.data.SPREAD_MULTIPLE` x the spread
(:func:`~.data.sensitivity_tolerance`).

Each run executes the notebook (:func:`nite.pipeline.build.execute`) in its own process
group into ``build/sensitivity/``, removed however the command ends. :func:`write_sensitivity`
writes ``"sensitivity": {"spread", "min", "max", "ensemble", "settings", "date", "commit",
"replaces"}`` beside each value, in place of its abs/rel (kept under ``replaces``); a spread
above the cap, or whose range misses the locked value, is refused (exit 1). A hand-set
``abs`` alone (a solver's tolerance) is kept. Not run by ``make test`` or CI; CI checks that
the stored spreads are consistent (:func:`~.data.sensitivity_problem`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from ...errors import NiteError
from .. import paths
from ..results import git_state
from .data import ReferenceError, format_value, sensitivity_problem, validate_reference, write_json

__all__ = ["SETTINGS", "GRID_PARAMETER", "nudged_params", "numpy_dispatch_groups",
           "ensemble", "run_ensemble", "run_members", "spreads", "write_sensitivity", "sensitivity"]

#: parameters that set the time grid or the averaging window: never nudged
GRID_PARAMETER = re.compile(r"^(dt|t_final|t_end|window_start|window_end)$|(^|_)(dt|time)($|_)")

#: the scratch folder of the ensemble's runs
SCRATCH = paths.BUILD / "sensitivity"


def numpy_dispatch_groups() -> tuple[str, str]:
    """The ``NPY_DISABLE_CPU_FEATURES`` values that turn off numpy's AVX-512 dispatch, and
    its AVX2 dispatch as well, in the names this numpy dispatches on (only names numpy
    dispatches on and this CPU has: numpy refuses to disable a baseline feature)."""
    try:
        from numpy._core import _multiarray_umath as mu
    except ImportError:                                   # numpy < 2
        from numpy.core import _multiarray_umath as mu
    have = [n for n in mu.__cpu_dispatch__ if mu.__cpu_features__.get(n)]
    avx512 = [n for n in have if "AVX512" in n or n == "X86_V4"]
    avx2 = avx512 + [n for n in have if n in ("X86_V3", "AVX2", "FMA3")]
    return " ".join(avx512), " ".join(avx2)


def _settings() -> list[dict]:
    off512, off2 = numpy_dispatch_groups()
    out = [{"name": "as is", "env": {}}]
    for core in ("Prescott", "Nehalem", "Sandybridge"):
        out.append({"name": f"OPENBLAS_CORETYPE={core}", "env": {"OPENBLAS_CORETYPE": core}})
    env = {"OPENBLAS_CORETYPE": "Haswell"}
    if off512:
        env["NPY_DISABLE_CPU_FEATURES"] = off512
    out.append({"name": " ".join(f"{k}={v}" for k, v in env.items()), "env": env})
    env = {"NUMBA_CPU_NAME": "generic"}
    if off2:
        env["NPY_DISABLE_CPU_FEATURES"] = off2
    out.append({"name": " ".join(f"{k}={v}" for k, v in env.items()), "env": env})
    out.append({"name": "+1 ulp", "nudge": +1})
    out.append({"name": "-1 ulp", "nudge": -1})
    return out


#: the ensemble: one run as is, four dispatch settings, an AVX2-less generic build, and the
#: float science parameters one ulp up and down (see the module docstring)
SETTINGS = _settings()


def _nudge(value, direction: int):
    import numpy as np

    if isinstance(value, float):
        return float(np.nextafter(value, math.copysign(math.inf, direction)))
    if isinstance(value, list) and value and all(isinstance(v, float) for v in value):
        return [_nudge(v, direction) for v in value]
    return None


def nudged_params(notebook: str, direction: int, notebooks_dir=None) -> dict:
    """Every float science parameter of ``notebook`` (and every list of floats) moved one
    ulp in ``direction``, the time grid excepted (:data:`GRID_PARAMETER`).

    Parameters
    ----------
    notebook : str
    direction : {+1, -1}
    notebooks_dir : path, optional

    Returns
    -------
    dict
        Papermill parameters.
    """
    from ..parameters import science_defaults

    out = {}
    for name, value in science_defaults(notebook, notebooks_dir).items():
        if GRID_PARAMETER.search(name):
            continue
        new = _nudge(value, direction)
        if new is not None:
            out[name] = new
    return out


def ensemble(notebook: str, notebooks_dir=None) -> list[dict]:
    """The runs of ``notebook``'s ensemble (an ulp run that would nudge nothing is left out).

    Parameters
    ----------
    notebook : str
    notebooks_dir : path, optional

    Returns
    -------
    list of dict
        ``{"setting", "env", "params"}`` each.
    """
    runs = []
    for s in SETTINGS:
        if "nudge" in s:
            params = nudged_params(notebook, s["nudge"], notebooks_dir)
            if not params:
                continue                      # nothing to nudge: the run would repeat "as is"
            runs.append({"setting": f"{s['name']}: {', '.join(sorted(params))}", "env": {},
                         "params": params})
        else:
            runs.append({"setting": s["name"], "env": dict(s["env"]), "params": {}})
    return runs


# ---- running ------------------------------------------------------------------------------

def _member_env(extra: dict) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "NUMBA_CPU_NAME")}
    env.update(extra)
    return env


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(OSError):
                os.killpg(p.pid, signal.SIGTERM)
    deadline = time.time() + 10
    for p in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=max(0.1, deadline - time.time()))
        if p.poll() is None:
            with contextlib.suppress(OSError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def run_ensemble(notebooks: list[str], quick: bool, scratch: Path, jobs: int = 2,
                 notebooks_dir=None, say=print) -> dict:
    """Execute every run of every notebook's ensemble (``jobs`` at a time, each in its own
    process group) into ``scratch``; return ``{notebook: [(setting, results dict)]}`` and
    the seconds each notebook's runs took in ``{"_seconds": {notebook: s}}``.

    Raises
    ------
    NiteError
        A run failed (naming the notebook, the setting and the error).
    """
    members = [(nb, f"run{i}", m["setting"], m["env"], m["params"])
               for nb in notebooks for i, m in enumerate(ensemble(nb, notebooks_dir))]
    got, seconds = run_members(members, quick, scratch, jobs, notebooks_dir, say)
    out = {}
    for (nb, _, setting, _, _), results in zip(members, got, strict=True):
        out.setdefault(nb, []).append((setting, results))
    out["_seconds"] = seconds
    return out


def run_members(members, quick: bool, scratch: Path, jobs: int = 2, notebooks_dir=None,
                say=print) -> tuple[list[dict], dict]:
    """Execute each ``(notebook, tag, setting, env, params)`` in its own process (its own
    process group, ``env`` added to its environment, ``params`` as papermill parameters)
    into ``scratch/<mode>/<notebook>/<tag>/``, ``jobs`` at a time; return each run's
    results (in the order given) and the seconds per notebook. SIGINT/SIGTERM stop every
    run's process group before the exception goes on.

    Raises
    ------
    NiteError
        A run failed (naming the notebook, the setting and the error).
    """
    mode = "quick" if quick else "full"
    running, procs, seconds = [], [], {}
    results: list = [None] * len(members)

    def start(k):
        nb, tag, _, env, params = members[k]
        out = scratch / mode / nb / tag
        out.mkdir(parents=True, exist_ok=True)
        spec = {"notebook": nb, "params": params, "quick": quick, "out": str(out),
                "notebooks_dir": str(notebooks_dir) if notebooks_dir else None}
        (out / "spec.json").write_text(json.dumps(spec))
        with open(out / "log.txt", "w") as log:
            p = subprocess.Popen([sys.executable, "-m", "nite.pipeline.reference.sensitivity",
                                  "_member", str(out / "spec.json")], env=_member_env(env),
                                 stdout=log, stderr=subprocess.STDOUT,
                                 start_new_session=True, cwd=str(paths.ROOT))
        procs.append(p)
        return k, p, time.time(), out

    old = signal.getsignal(signal.SIGTERM)

    def on_term(signum, frame):
        raise KeyboardInterrupt("SIGTERM")

    signal.signal(signal.SIGTERM, on_term)
    try:
        queue = list(range(len(members)))
        while queue or running:
            while queue and len(running) < max(1, jobs):
                running.append(start(queue.pop(0)))
            time.sleep(0.2)
            for item in list(running):
                k, p, t0, out = item
                if p.poll() is None:
                    continue
                running.remove(item)
                nb, tag, setting = members[k][:3]
                if p.returncode != 0:
                    tail = (out / "log.txt").read_text(errors="replace").strip().splitlines()
                    raise NiteError(f"sensitivity: {nb} ({mode}, {setting}) failed: "
                                    f"{tail[-1][:300] if tail else p.returncode}")
                results[k] = json.loads((out / "results" / f"{nb}.json").read_text())["results"]
                seconds[nb] = seconds.get(nb, 0.0) + time.time() - t0
                say(f"sensitivity: {nb} ({mode}) {tag}: {setting} ({time.time() - t0:.1f} s)")
    finally:
        _stop(procs)
        signal.signal(signal.SIGTERM, old)
    return results, seconds


def _member(spec_path: str) -> int:
    """One run of the ensemble (a child process): execute the notebook into its folder."""
    from .. import build

    spec = json.loads(Path(spec_path).read_text())
    out = Path(spec["out"])
    build.execute(spec["notebook"], dict(spec["params"]), out_dir=out / "executed",
                  results_dir=out / "results", figures_dir=out / "figures",
                  notebooks_dir=spec["notebooks_dir"], quick=spec["quick"])
    return 0


# ---- spreads ------------------------------------------------------------------------------

def spreads(runs: list[tuple[str, dict]]) -> dict[str, dict]:
    """The spread of every result over the runs.

    Parameters
    ----------
    runs : list of (str, dict)
        (setting, recorded results) per run.

    Returns
    -------
    dict
        ``{result: {"spread", "min", "max", "ensemble", "settings"}}`` for a result that is
        a finite number in every run; ``{"problem": ...}`` for one that is a number in some
        runs only, or a label that differs between runs.
    """
    names = set().union(*(r.keys() for _, r in runs)) if runs else set()
    out = {}
    settings = [s for s, _ in runs]
    for name in sorted(names):
        vals = [r.get(name, {}).get("value") for _, r in runs]
        nums = [v for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool)
                and math.isfinite(v)]
        if len(nums) == len(vals):
            lo, hi = min(nums), max(nums)
            out[name] = {"spread": float(hi - lo), "min": lo, "max": hi,
                         "ensemble": len(vals), "settings": settings}
        elif nums:
            out[name] = {"problem": f"a finite number in {len(nums)} of {len(vals)} runs"}
        elif len({json.dumps(v) for v in vals}) > 1:
            out[name] = {"problem": "differs between runs: "
                         + ", ".join(sorted({json.dumps(v) for v in vals}))[:200]
                         + " (check it through the number it comes from)"}
    return out


def write_sensitivity(path: Path, found: dict[str, dict], state: dict,
                      notebooks_dir=None) -> tuple[list[str], list[str]]:
    """Write each ``regression`` value check's sensitivity into the reference file ``path``.

    Parameters
    ----------
    path : path
        The reference file (validated before it is written).
    found : dict
        :func:`spreads` of its notebook's runs.
    state : dict
        The git state (date and commit of the stamp).
    notebooks_dir : path, optional

    Returns
    -------
    (list of str, list of str)
        What was written, what was refused.

    Raises
    ------
    NiteError
        The file would become invalid.
    """
    data = json.loads(Path(path).read_text())
    wrote, refused = [], []
    stamp = {"date": time.strftime("%Y-%m-%d"), "commit": state.get("commit")}
    for c in data["checks"]:
        if c["kind"] != "regression" or not isinstance(c.get("value"), (int, float)) or \
                isinstance(c.get("value"), bool):
            continue
        f = found.get(c["name"])
        where = f"{Path(path).parent.name}/{Path(path).name} {c['name']}"
        if "abs" in c and not c.get("rel") and "sensitivity" not in c:
            # a hand-set absolute tolerance (abs alone: the LMI margin's, the solver's
            # tolerance; the quick BLDC errors', their measured sampling error) says
            # how far the number may honestly move with another solver release; a spread
            # over this machine's dispatch settings would be far tighter than that
            wrote.append(f"{where}: kept its stated tolerance ±{format_value(c['abs'])} "
                         f"(spread {format_value(f['spread']) if f and 'spread' in f else 'n/a'})")
            continue
        if f is None:
            refused.append(f"{where}: not recorded by the runs; nothing written")
            continue
        if "problem" in f:
            refused.append(f"{where}: {f['problem']}; nothing written")
            continue
        replaces = c.get("sensitivity", {}).get("replaces") or \
            {k: c[k] for k in ("abs", "rel") if k in c}
        new = dict(c)
        new.pop("abs", None)
        new.pop("rel", None)
        new["sensitivity"] = {**f, **stamp, "replaces": replaces}
        problem = sensitivity_problem(new)
        if problem:
            refused.append(f"{where}: {problem}")
            continue
        c.clear()
        c.update(new)
        wrote.append(f"{where}: spread {format_value(f['spread'])} over {f['ensemble']} runs "
                     f"(value {format_value(c['value'])})")
    try:
        validate_reference(json.loads(json.dumps(data)), path, "checks_file")
    except ReferenceError as exc:
        raise NiteError(f"sensitivity: would write an invalid reference: {exc}") from None
    write_json(Path(path), data)
    return wrote, refused


def sensitivity(notebooks=None, modes=("full", "quick"), jobs: int = 2, reference_dir=None,
                quick_reference_dir=None, notebooks_dir=None, require_clean: bool = True,
                say=print) -> int:
    """``make sensitivity``: run the ensembles and write the spreads.

    Parameters
    ----------
    notebooks : list of str, optional
        Default every section notebook.
    modes : tuple of {"full", "quick"}
    jobs : int
        Runs at a time.
    reference_dir, quick_reference_dir, notebooks_dir : path, optional
    require_clean : bool
        Refuse a dirty tree (a spread names the commit that computed it).
    say : callable
        Where progress lines go.

    Returns
    -------
    int
        0 all written, 1 some refused (each said in one line).

    Raises
    ------
    NiteError
        The tree is dirty, a notebook is unknown, or a run failed.
    """
    names = list(notebooks or paths.notebook_names(notebooks_dir))
    for nb in names:
        paths.check_notebook(nb, notebooks_dir)
    state = git_state()
    if require_clean and (state["commit"] is None or state["dirty"]):
        raise NiteError("sensitivity: the working tree has uncommitted changes or is not a git "
                        "checkout, so a spread would name no commit that computed it; fix: "
                        "commit them (git status), then rerun make sensitivity")
    ref_dirs = {"full": Path(reference_dir or paths.REFERENCE),
                "quick": Path(quick_reference_dir or paths.QUICK_REFERENCE)}
    scratch = SCRATCH / f"run-{os.getpid()}"
    refused_all = []
    t_all = time.time()
    try:
        for mode in modes:
            t0 = time.time()
            got = run_ensemble(names, mode == "quick", scratch, jobs, notebooks_dir, say)
            secs = got.pop("_seconds")
            for nb in names:
                p = ref_dirs[mode] / f"{nb}.json"
                if not p.exists():
                    continue
                wrote, refused = write_sensitivity(p, spreads(got[nb]), state, notebooks_dir)
                for line in wrote + refused:
                    say(f"sensitivity: {line}")
                refused_all += refused
                say(f"sensitivity: {nb} ({mode}): {len(got[nb])} runs, "
                    f"{secs.get(nb, 0):.0f} s of run time")
            say(f"sensitivity: {mode} ensembles of {len(names)} notebooks in "
                f"{time.time() - t0:.0f} s wall")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        with contextlib.suppress(OSError):
            SCRATCH.rmdir()
    say(f"sensitivity: done in {time.time() - t_all:.0f} s wall"
        + (f"; {len(refused_all)} entries refused (above)" if refused_all else ""))
    return 1 if refused_all else 0


if __name__ == "__main__":  # pragma: no cover: one run of an ensemble, in its own process
    raise SystemExit(_member(sys.argv[2]) if sys.argv[1:2] == ["_member"] else 2)
