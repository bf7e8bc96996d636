"""How far a result moves when nothing but rounding changes (``make sensitivity``).

Some results cannot be bit-identical across machines and library releases however careful
the code: an interior-point solver's iterates, a new scipy, a switching simulation whose
Hall edges fall one step earlier. For such a result the reference stores its
*sensitivity*: the spread of the result over an ensemble of runs perturbed at the rounding
level, and the check's tolerance is :data:`~nite.pipeline.reference.SPREAD_MULTIPLE` times
that spread (:func:`nite.pipeline.reference.sensitivity_tolerance`), not a blanket rel 1e-6.

The ensemble (:data:`SETTINGS`, :func:`ensemble`) is, for each notebook, K = 8 runs:

* the run as is;
* the BLAS kernels of other CPUs: ``OPENBLAS_CORETYPE`` = Prescott, Nehalem, Sandybridge
  (numpy's and scipy's OpenBLAS pick their kernels by this name instead of the CPU's);
* an AVX2 machine: ``OPENBLAS_CORETYPE=Haswell`` with numpy's AVX-512 dispatch turned off
  (``NPY_DISABLE_CPU_FEATURES``, the names numpy itself dispatches on, read from
  ``numpy._core._multiarray_umath.__cpu_dispatch__``: on numpy 2.4 "AVX512_ICL X86_V4"; the
  baseline features cannot be disabled and numpy refuses the attempt, so they are never
  named);
* numpy's AVX2 dispatch turned off too, and numba compiling for a generic x86-64
  (``NUMBA_CPU_NAME=generic``; its first run compiles the simulators for that target,
  minutes, cached beside the others);
* every float science parameter of the notebook's parameters cell one ulp up, then one ulp
  down (``np.nextafter``; in lists too), passed as papermill parameters. The time grid is
  not nudged (:data:`GRID_PARAMETER`: ``dt``, ``t_final``, ``d_time``, ``window_start``...):
  one ulp of ``t_final / dt`` can change the number of steps, which is a different
  computation, not a rounding.

Each run executes the notebook with :func:`nite.pipeline.build.execute` in its own process
(fresh kernel, the settings in its environment) into ``build/sensitivity/<mode>/<run>/``,
never into ``reports/``; the folder is removed when the command ends, however it ends
(Ctrl-C and SIGTERM stop the runs' process groups first).

For every ``regression`` check with a numeric ``value`` in ``data/reference/<nb>.json``
(full runs) and ``data/reference/quick/<nb>.json`` (quick runs), :func:`write_sensitivity`
writes beside the value::

    "sensitivity": {"spread": 3.1e-12, "min": ..., "max": ..., "ensemble": 8,
                    "settings": ["as is", "OPENBLAS_CORETYPE=Prescott", ...],
                    "date": "2026-12-15", "commit": "...", "replaces": {"rel": 1e-06}}

and drops the entry's ``abs``/``rel`` (kept under ``replaces``, so the tolerance it replaced
stays readable and ``make accept`` can restore it when a re-lock makes the spread stale). A
spread that would license a tolerance above the cap of
:func:`~nite.pipeline.reference.tolerance_problem` is not written: the command says so in
one line and exits 1. A locked value that none of the runs comes near (outside [min, max]
widened by the tolerance) is not written either: the reference was locked from other code
or another machine; re-lock it first (``make accept``), then rerun this command.

``python -m nite.pipeline.reference sensitivity [NB ...] [--only full|quick]
[--jobs N]`` (``make sensitivity``). Not run by ``make test`` or CI (minutes); CI checks
only that the stored spreads are consistent (the schema and
:func:`~nite.pipeline.reference.sensitivity_problem`).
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
from .data import ReferenceError, format_value, sensitivity_problem, validate_reference, \
    write_json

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
    ulp in ``direction`` (+1 or -1), the time grid excepted (:data:`GRID_PARAMETER`)."""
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
    """The runs of ``notebook``'s ensemble: ``{"setting", "env", "params"}`` each (the
    setting's name says which parameters an ulp run nudged)."""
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
           if k not in ("NITE_ZYGOTE", "NITE_IN_ZYGOTE", "OPENBLAS_CORETYPE",
                        "NPY_DISABLE_CPU_FEATURES", "NUMBA_CPU_NAME")}
    env.update(extra)
    env["NITE_WARM_KERNEL"] = "0"            # a fresh kernel: the settings act at its imports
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
    """``{result: {"spread", "min", "max", "ensemble", "settings"}}`` for every result that
    is a finite number in every run; a result that is a number in some runs only, or a
    label that differs between runs, gets ``{"problem": ...}`` instead."""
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
    """Write each ``regression`` value check's sensitivity into the reference file ``path``
    (validated before it is written); return (lines saying what was written, lines saying
    what was refused)."""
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
    """``make sensitivity``: run the ensembles and write the spreads; exit status 0 (all
    written), 1 (some refused, each said in one line)."""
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
