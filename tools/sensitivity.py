"""Measured tolerances: how far a result moves when only rounding changes (``make
sensitivity``, ``python -m tools.sensitivity [NB ...]``).

Some results cannot be bit-identical across machines (an interior-point solver's iterates,
Hall edges one step earlier). For such a ``regression`` value the reference stores the
spread (max - min) over an ensemble of runs perturbed at the rounding level
(:data:`SETTINGS`): as is; OpenBLAS kernels of other CPUs; numpy's AVX-512, then AVX2
dispatch off, with numba compiling for a generic x86-64; every float science parameter one
ulp up, then down (never the time grid, :data:`GRID_PARAMETER`). The check then passes within
:data:`~nite.pipeline.reference.data.SPREAD_MULTIPLE` x the spread, in place of its abs/rel
(kept as ``replaces``; a hand-set ``abs`` alone, a solver's tolerance, is kept). A spread
above the cap, or whose range misses the locked value, is refused (exit 1). Each run
executes the notebook in its own process group into ``build/sensitivity/``, removed however
the command ends.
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

from nite.errors import NiteError
from nite.pipeline import paths
from nite.pipeline.build import _signals_interrupt
from nite.pipeline.reference.data import (
    ReferenceError,
    format_value,
    is_number,
    load_reference,
    sensitivity_problem,
    tolerance_problem,
    validate_reference,
)
from nite.pipeline.results import git_state
from tools._cli import failure_status
from tools.accept import write_json

__all__ = ["SETTINGS", "GRID_PARAMETER", "nudged_params", "numpy_dispatch_groups",
           "ensemble", "run_members", "spreads", "write_sensitivity", "sensitivity", "main"]

#: parameters that set the time grid or the averaging window: never nudged
GRID_PARAMETER = re.compile(r"^(dt|t_final|t_end|window_start|window_end)$|(^|_)(dt|time)($|_)")
#: the scratch folder of the ensemble's runs
SCRATCH = paths.BUILD / "sensitivity"
_DISPATCH = ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "NUMBA_CPU_NAME")


def numpy_dispatch_groups() -> tuple[str, str]:
    """``NPY_DISABLE_CPU_FEATURES`` turning off numpy's AVX-512, and AVX2 too (names this
    numpy dispatches on and this CPU has: numpy refuses to disable a baseline feature)."""
    try:
        from numpy._core import _multiarray_umath as mu
    except ImportError:                                   # numpy < 2
        from numpy.core import _multiarray_umath as mu
    have = [n for n in mu.__cpu_dispatch__ if mu.__cpu_features__.get(n)]
    avx512 = [n for n in have if "AVX512" in n or n == "X86_V4"]
    return " ".join(avx512), " ".join(avx512 + [n for n in have
                                               if n in ("X86_V3", "AVX2", "FMA3")])


def _settings() -> list[dict]:
    off512, off2 = numpy_dispatch_groups()
    envs = [{}, *({"OPENBLAS_CORETYPE": core} for core in ("Prescott", "Nehalem", "Sandybridge")),
            {"OPENBLAS_CORETYPE": "Haswell", **({"NPY_DISABLE_CPU_FEATURES": off512}
                                                if off512 else {})},
            {"NUMBA_CPU_NAME": "generic", **({"NPY_DISABLE_CPU_FEATURES": off2} if off2 else {})}]
    return [{"name": " ".join(f"{k}={v}" for k, v in env.items()) or "as is", "env": env}
            for env in envs] + [{"name": "+1 ulp", "nudge": +1}, {"name": "-1 ulp", "nudge": -1}]


#: the ensemble: one run as is, four dispatch settings, an AVX2-less generic build, and the
#: float science parameters one ulp up and down (see the module docstring)
SETTINGS = _settings()


def nudged_params(notebook: str, direction: int, notebooks_dir=None) -> dict:
    """Every float (or list of floats) science parameter but the time grid, one ulp on."""
    from nite.pipeline.parameters import science_defaults

    def nudge(v):
        return math.nextafter(v, math.copysign(math.inf, direction))

    out = {}
    for name, value in science_defaults(notebook, notebooks_dir).items():
        if GRID_PARAMETER.search(name):
            continue
        if isinstance(value, float):
            out[name] = nudge(value)
        elif isinstance(value, list) and value and all(isinstance(v, float) for v in value):
            out[name] = [nudge(v) for v in value]
    return out


def ensemble(notebook: str, notebooks_dir=None) -> list[dict]:
    """``notebook``'s runs, ``{"setting", "env", "params"}`` (an ulp run nudging nothing
    left out)."""
    runs = [{"setting": s["name"], "env": dict(s["env"]), "params": {}}
            for s in SETTINGS if "nudge" not in s]       # SETTINGS lists the nudges last
    for s in SETTINGS:
        if "nudge" in s and (params := nudged_params(notebook, s["nudge"], notebooks_dir)):
            runs.append({"setting": f"{s['name']}: {', '.join(sorted(params))}", "env": {},
                         "params": params})
    return runs


def _stop(procs):
    """SIGTERM every run's process group still alive, SIGKILL after 10 s."""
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


def run_members(members, quick: bool, scratch: Path, jobs: int = 2, notebooks_dir=None,
                say=print) -> tuple[list[dict], dict]:
    """Execute each ``(notebook, tag, setting, env, params)`` in its own process group into
    ``scratch/<mode>/<notebook>/<tag>/``, ``jobs`` at a time, ``scratch`` removed however it
    ends: each run's results and the seconds per notebook. SIGINT/SIGTERM stop every group,
    then raise KeyboardInterrupt."""
    mode = "quick" if quick else "full"
    running, procs, seconds, results = [], [], {}, [None] * len(members)

    def start(k):
        nb, tag, _, env, params = members[k]
        out = scratch / mode / nb / tag
        out.mkdir(parents=True, exist_ok=True)
        (out / "spec.json").write_text(json.dumps({
            "notebook": nb, "params": params, "quick": quick, "out": str(out),
            "notebooks_dir": str(notebooks_dir) if notebooks_dir else None}))
        with open(out / "log.txt", "w") as log:
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "tools.sensitivity", "_member",
                 str(out / "spec.json")], stdout=log, stderr=subprocess.STDOUT,
                env={**{k: v for k, v in os.environ.items() if k not in _DISPATCH}, **env},
                start_new_session=True, cwd=str(paths.ROOT)))
        return k, procs[-1], time.time(), out

    def end():
        _stop(procs)
        shutil.rmtree(scratch, ignore_errors=True)
        with contextlib.suppress(OSError):
            scratch.parent.rmdir()

    try:
        with _signals_interrupt():              # SIGTERM, like SIGINT: stop every group
            queue = list(range(len(members)))
            while queue or running:
                while queue and len(running) < max(1, jobs):
                    running.append(start(queue.pop(0)))
                time.sleep(0.2)
                for item in [r for r in running if r[1].poll() is not None]:
                    running.remove(item)
                    k, p, t0, out = item
                    nb, tag, setting = members[k][:3]
                    if p.returncode != 0:
                        tail = (out / "log.txt").read_text(errors="replace").strip().splitlines()
                        raise NiteError(f"sensitivity: {nb} ({mode}, {setting}) failed: "
                                        f"{tail[-1][:300] if tail else p.returncode}")
                    results[k] = json.loads(
                        (out / "results" / f"{nb}.json").read_text())["results"]
                    seconds[nb] = seconds.get(nb, 0.0) + time.time() - t0
                    say(f"sensitivity: {nb} ({mode}) {tag}: {setting} "
                        f"({time.time() - t0:.1f} s)")
    finally:
        paths.uninterrupted(end)
    return results, seconds


def _member(spec_path: str) -> int:
    """One run of the ensemble (a child process): execute the notebook into its folder."""
    from nite.pipeline import build

    spec = json.loads(Path(spec_path).read_text())
    out = Path(spec["out"])
    build.execute(spec["notebook"], dict(spec["params"]), out_dir=out / "executed",
                  results_dir=out / "results", figures_dir=out / "figures",
                  notebooks_dir=spec["notebooks_dir"], quick=spec["quick"])
    return 0


def spreads(runs: list[tuple[str, dict]]) -> dict[str, dict]:
    """The spread of every result over ``runs`` ((setting, results) each), or a problem (a
    number in some runs only, a label that differs)."""
    out, settings = {}, [s for s, _ in runs]
    for name in sorted(set().union(*(r.keys() for _, r in runs))):
        vals = [r.get(name, {}).get("value") for _, r in runs]
        nums = [v for v in vals if is_number(v)]
        shown = sorted({json.dumps(v) for v in vals})
        if len(nums) == len(vals):
            out[name] = {"spread": float(max(nums) - min(nums)), "min": min(nums),
                         "max": max(nums), "ensemble": len(vals), "settings": settings}
        elif nums:
            out[name] = {"problem": f"a finite number in {len(nums)} of {len(vals)} runs"}
        elif len(shown) > 1:
            out[name] = {"problem": f"differs between runs: {', '.join(shown)[:200]} (check "
                                    "it through the number it comes from)"}
    return out


def write_sensitivity(path: Path, found: dict[str, dict], state: dict,
                      notebooks_dir=None) -> tuple[list[str], list[str]]:
    """Write each ``regression`` value's spread (``found``, stamped with ``state``) into
    reference file ``path``; what was written, what was refused."""
    data = json.loads(Path(path).read_text())
    wrote, refused = [], []
    stamp = {"date": time.strftime("%Y-%m-%d"), "commit": state.get("commit")}
    for i, c in enumerate(data["checks"]):
        if c["kind"] != "regression" or not is_number(c.get("value")):
            continue
        f, where = found.get(c["name"]), f"{Path(path).parent.name}/{Path(path).name} {c['name']}"
        if "abs" in c and not c.get("rel") and "sensitivity" not in c:
            # a hand-set abs (a solver's tolerance, a sampling error) says how far the number
            # may honestly move; this machine's spread would be far tighter
            wrote.append(f"{where}: kept its stated tolerance ±{format_value(c['abs'])} "
                         f"(spread {format_value(f['spread']) if f and 'spread' in f else 'n/a'})")
            continue
        if f is None or "problem" in f:
            refused.append(f"{where}: {f['problem'] if f else 'not recorded by the runs'}; "
                           "nothing written")
            continue
        new = {k: v for k, v in c.items() if k not in ("abs", "rel")}
        new["sensitivity"] = {**f, **stamp, "replaces": c.get("sensitivity", {}).get(
            "replaces") or {k: c[k] for k in ("abs", "rel") if k in c}}
        if problem := tolerance_problem(new) or sensitivity_problem(new):
            refused.append(f"{where}: {problem}")
            continue
        data["checks"][i] = new
        wrote.append(f"{where}: spread {format_value(f['spread'])} over {f['ensemble']} runs "
                     f"(value {format_value(c['value'])})")
    try:
        validate_reference(json.loads(json.dumps(data)), path)
    except ReferenceError as exc:
        raise NiteError(f"sensitivity: would write an invalid reference: {exc}") from None
    write_json(Path(path), data)
    return wrote, refused


def sensitivity(notebooks=None, modes=("full", "quick"), jobs: int = 2, reference_dir=None,
                quick_reference_dir=None, notebooks_dir=None, require_clean: bool = True,
                say=print) -> int:
    """``make sensitivity``: run the ensembles and write the spreads; 0 all written, 1 some
    refused. A dirty tree is refused (a spread names the commit that computed it)."""
    names = list(notebooks or paths.notebook_names(notebooks_dir))
    for nb in names:
        paths.check_notebook(nb, notebooks_dir)
    state = git_state()
    if require_clean and (state["commit"] is None or state["dirty"]):
        raise NiteError("sensitivity: the working tree is dirty or no git checkout; fix: "
                        "commit the changes (git status), then rerun make sensitivity")
    ref_dirs = {"full": Path(reference_dir or paths.REFERENCE),
                "quick": Path(quick_reference_dir or paths.QUICK_REFERENCE)}
    for mode in modes:      # before any run: a folder that holds no references writes nothing
        load_reference(ref_dirs[mode], notebooks_dir)
    paths.remove_dead(SCRATCH, "run-")                  # what a killed run left
    scratch, refused_all, t_all = SCRATCH / f"run-{os.getpid()}.d", [], time.time()
    for mode in modes:
        t0 = time.time()
        members = [(nb, f"run{i}", m["setting"], m["env"], m["params"])
                   for nb in names for i, m in enumerate(ensemble(nb, notebooks_dir))]
        got, secs = run_members(members, mode == "quick", scratch, jobs, notebooks_dir, say)
        for nb in names:
            runs = [(m[2], r) for m, r in zip(members, got, strict=True) if m[0] == nb]
            p = ref_dirs[mode] / f"{nb}.json"
            if not p.exists():
                continue
            wrote, refused = write_sensitivity(p, spreads(runs), state, notebooks_dir)
            for line in wrote + refused:
                say(f"sensitivity: {line}")
            refused_all += refused
            say(f"sensitivity: {nb} ({mode}): {len(runs)} runs, {secs.get(nb, 0):.0f} s of "
                "run time")
        say(f"sensitivity: {mode} ensembles of {len(names)} notebooks in "
            f"{time.time() - t0:.0f} s wall")
    say(f"sensitivity: done in {time.time() - t_all:.0f} s wall"
        + (f"; {len(refused_all)} entries refused (above)" if refused_all else ""))
    return 1 if refused_all else 0


def main(argv=None) -> int:
    """The command line on ``argv`` (default ``sys.argv[1:]``): exit 0 every spread written,
    1 some refused, 2 bad input (one line on stderr), 128 + the signal when stopped by
    SIGINT or SIGTERM."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m tools.sensitivity",
                                 description="Measure each regression number's spread under "
                                             "rounding-level changes.")
    ap.add_argument("names", nargs="*", metavar="NB", help="the notebooks to run (default all)")
    ap.add_argument("--only", choices=("full", "quick"), default=None,
                    help="only the full or only the quick ensembles")
    ap.add_argument("--jobs", type=int, default=2, help="runs at a time (default 2)")
    ap.add_argument("--reference", default=None,
                    help="reference folder (default data/reference; its quick/ beside)")
    ap.add_argument("--notebooks", default=None, help="notebooks folder (default notebooks)")
    ns = ap.parse_args(argv)
    try:
        if ns.jobs < 1:
            raise NiteError(f"--jobs {ns.jobs}: give at least 1")
        with _signals_interrupt():
            return sensitivity(ns.names or None, (ns.only,) if ns.only else ("full", "quick"),
                               ns.jobs, ns.reference,
                               ns.reference and str(Path(ns.reference) / "quick"), ns.notebooks)
    except (NiteError, OSError, KeyboardInterrupt) as exc:
        return failure_status("sensitivity", exc, "the runs were stopped and their scratch "
                              "folder removed, no reference was written for the notebooks "
                              "not finished")


if __name__ == "__main__":  # pragma: no cover
    # ``_member SPEC``: one run of an ensemble, in its own process (:func:`run_members`)
    raise SystemExit(_member(sys.argv[2]) if sys.argv[1:2] == ["_member"] else main())
