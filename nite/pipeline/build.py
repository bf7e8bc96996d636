"""The build's Python steps (``python -m nite.pipeline.build STEP``); make decides which run,
and none of them runs make.

``params``
    First, every time: checks the section asked for (``make section`` passes NB and PARAMS as
    data in ``NITE_NB``/``NITE_PARAMS``), removes what an interrupted build left, writes each
    notebook's ``build/params/NB.json`` atomically and only when it changes (so make
    re-executes exactly what changed), touches it when the notebook's outputs are missing or
    corrupt (checked against its manifest), and touches ``build/render.stamp`` when the
    report's recorded verdict is not its own.
``execute NB``
    papermill's stock ``execute_notebook`` on the standard ``python3`` kernel. The notebook
    writes into ``build/staging/NB/``; only when it succeeds are its files promoted by atomic
    renames into ``reports/figures``, ``reports/results`` and last ``build/executed/NB.ipynb``
    (make's target). A failed run goes to ``build/failed/NB/``; SIGINT/SIGTERM stop the kernel
    and its workers and remove the stage. Either way the last good outputs stay.
``verdict``
    The last recipe of ``make report``/``make section``: exits with the status the report step
    recorded (``build/verdict.json``), printing its line when it is a failure, so a rerun
    after a failed build still fails until a build makes it pass.

Builds in one checkout are serialised with :mod:`filelock` (``flock`` underneath, released
when a process dies, so never stale): ``params`` holds the build lock, each ``execute`` its
notebook's lock, and debris is removed only under the lock of the notebook it belongs to.
"""

from __future__ import annotations

import signal

if __name__ == "__main__":
    # Ctrl-C while the step is still importing ends it as a SIGINT ends a program (make says
    # "Interrupt"), not with a traceback; nothing has started. main() takes over.
    signal.signal(signal.SIGINT, signal.SIG_DFL)

import contextlib
import datetime as _dt
import errno
import hashlib
import importlib.util
import json
import os
import re
import shutil
import sys
import threading
import time
from pathlib import Path

from ..errors import NiteError, missing_package, write_failure
from . import paths
from .parameters import check_params, parse_params
from .report.verdict import read_verdict

__all__ = ["KERNEL_NAME", "parse_params", "execute", "phases", "longest_first",
           "read_verdict", "main"]

#: the standard kernelspec every Jupyter has; run from the venv it is the venv's ipykernel
KERNEL_NAME = "python3"
#: what the notebooks need beyond the library (the ``notebooks`` extra)
NOTEBOOK_MODULES = ("papermill", "nbformat", "nbconvert", "ipykernel", "jupyter_client",
                    "filelock")
PROMOTE_PLAN = "PROMOTE.json"
LOCKS = paths.BUILD / "locks"
#: a prerequisite of the report, touched when it must be rendered again though nothing it is
#: made from changed (its recorded verdict is lost or not its own)
RENDER_STAMP = paths.BUILD / "render.stamp"
#: when this module was imported: the "startup" phase runs from here to papermill's call
_IMPORTED = time.time()


class Interrupted(KeyboardInterrupt):
    """SIGTERM or SIGINT arrived: stop, clean up, keep the last good outputs."""


def _on_signal(signum, frame):
    raise Interrupted(signal.Signals(signum).name)


@contextlib.contextmanager
def _signals_interrupt():
    """Within the block SIGTERM, like SIGINT, raises :class:`Interrupted`."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _write_atomic(path: Path, text: str) -> None:
    """Write ``path`` whole or not at all (a temporary file beside it, renamed)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _shown(path: Path) -> str:
    """``path`` relative to the checkout when it lies inside, else as it is."""
    try:
        return str(Path(path).relative_to(paths.ROOT))
    except ValueError:
        return str(path)


def _line(exc: BaseException) -> str:
    """An error as one line; a missing package or a failed write names its fix."""
    if isinstance(exc, NiteError):
        return str(exc)
    known = missing_package(exc) or write_failure(exc)
    if known is not None:
        return str(known)
    where = f": {_shown(exc.filename)}" if getattr(exc, "filename", None) else ""
    return f"{getattr(exc, 'strerror', None) or exc}{where}"


# ---- locks and debris -----------------------------------------------------------------------

@contextlib.contextmanager
def _lock(lock: Path = paths.LOCK, wait: bool = True, what: str = "another build"):
    """Hold the :class:`filelock.FileLock` ``lock``; when another process holds it, wait,
    saying so in one line, or (``wait=False``) raise a NiteError."""
    from filelock import FileLock, Timeout

    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fl = FileLock(lock)
        try:
            fl.acquire(timeout=0)
        except Timeout:
            if not wait:
                raise NiteError(f"{what} is running in this checkout ({_shown(lock)} is "
                                "held): wait for it to finish") from None
            print(f"build: waiting for {what} to finish", file=sys.stderr, flush=True)
            fl.acquire()
    except PermissionError as exc:
        raise NiteError(f"cannot open the build lock {_shown(lock)} ({exc.strerror}): "
                        f"remove it (rm -f '{_shown(lock)}') or build as its owner") from None
    try:
        yield
    finally:
        fl.release()


def _notebook_lock(notebook: str, wait: bool = True):
    paths.notebook_path(notebook)                       # the name check
    return _lock(LOCKS / f"{notebook}.lock", wait, f"another build executing {notebook}")


def _clean_debris(names=None, say=print) -> list[str]:
    """Under each notebook's lock (skipping one another build executes now): finish a
    promotion a crash cut short, remove an unfinished stage and the temporary files an
    interrupted step left; say what was done in one line, and return it."""
    staged = [p.name for p in paths.STAGING.iterdir()] if paths.STAGING.is_dir() else []
    names = names if names is not None else paths.notebook_names()
    done = []
    for name in sorted(set(staged) | set(names)):
        if not paths.NOTEBOOK_NAME.fullmatch(name):
            continue
        try:
            with _notebook_lock(name, wait=False):
                stage = paths.STAGING / name
                if (stage / PROMOTE_PLAN).exists():
                    done.append(f"finished promoting {name} ({_roll_forward(stage)} files)")
                elif stage.is_dir():
                    shutil.rmtree(stage, ignore_errors=True)
                    done.append(f"removed the unfinished run {_shown(stage)}")
                # temporary files are named .<target>.<pid>.tmp; figures name no notebook
                for d in (paths.EXECUTED, paths.RESULTS, paths.PARAMS, paths.MANIFESTS,
                          paths.FIGURES):
                    pattern = ".*.tmp*" if d == paths.FIGURES else f".{name}.*tmp*"
                    for p in sorted(d.glob(pattern)) if d.is_dir() else []:
                        if p.is_file():
                            p.unlink(missing_ok=True)
                            done.append(f"removed {_shown(p)}")
        except NiteError:
            continue                                   # executing now, in another build
    if done:
        say("build: an interrupted build left debris: " + "; ".join(done))
    return done


# ---- staging, promotion, and the manifest that verifies what was promoted ---------------------

def _move(src: Path, dest: Path) -> None:
    """Rename ``src`` to ``dest`` atomically (through a copy beside ``dest`` across file
    systems)."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.replace(src, dest)
    except OSError as exc:
        if exc.errno != errno.EXDEV:
            raise
        tmp = dest.with_name(f".{dest.name}.{os.getpid()}.tmp")
        shutil.copy2(src, tmp)
        os.replace(tmp, dest)
        src.unlink()


def _plan(stage: Path, notebook: str, executed: Path, results: Path, figures: Path,
          manifest: Path) -> list[tuple[Path, Path]]:
    """What moves where: figures, results, the manifest, and last the executed notebook
    (make's target). The manifest, written into the stage here, records every destination
    with the sha256 of what will land there."""
    pairs = [(f, dest / f.name) for sub, dest in (("figures", figures), ("results", results))
             for f in sorted((stage / sub).glob("*")) if f.is_file()]
    pairs.append((stage / executed.name, executed))
    files = [{"path": _shown(d), "sha256": _sha256(s), "bytes": s.stat().st_size}
             for s, d in pairs]
    _write_atomic(stage / "manifest.json",
                  json.dumps({"notebook": notebook, "files": files}, indent=1) + "\n")
    return pairs[:-1] + [(stage / "manifest.json", manifest)] + pairs[-1:]


def _promote(stage: Path, pairs) -> int:
    """Move the staged files into place. The plan is written first, so a crash half-way is
    rolled forward by the next build: every staged file was complete before the first
    rename."""
    _write_atomic(stage / PROMOTE_PLAN, json.dumps([[str(s), str(d)] for s, d in pairs]))
    return _roll_forward(stage)


def _roll_forward(stage: Path) -> int:
    moved = 0
    for src, dest in json.loads((stage / PROMOTE_PLAN).read_text()):
        if Path(src).exists():
            _move(Path(src), Path(dest))
            moved += 1
    shutil.rmtree(stage, ignore_errors=True)
    return moved


def _output_problems(notebook: str) -> list[str]:
    """What is wrong with a notebook's last outputs, as short phrases; empty when they are as
    its manifest records them, or when it has never been executed."""
    mpath = paths.MANIFESTS / f"{notebook}.json"
    try:
        record = json.loads(mpath.read_bytes())
        files = [(paths.ROOT / f["path"], str(f["sha256"])) for f in record["files"]]
        if record.get("notebook") != notebook or not files:
            raise ValueError("not this notebook's")
    except FileNotFoundError:
        executed = paths.EXECUTED / f"{notebook}.ipynb"
        return [f"no record of what it wrote ({_shown(mpath)} is missing)"] \
            if executed.exists() else []
    except (OSError, ValueError, KeyError, TypeError):
        return [f"its record {_shown(mpath)} is corrupt"]
    problems = []
    for path, sha in files:
        try:
            if _sha256(path) == sha:
                continue
            corrupt = False
            if path.suffix in (".json", ".ipynb"):
                try:
                    json.loads(path.read_bytes())
                except ValueError:
                    corrupt = True
            problems.append(f"{_shown(path)} is "
                            + ("corrupt (not JSON)" if corrupt else "not what the build wrote"))
        except FileNotFoundError:
            problems.append(f"{_shown(path)} is missing")
        except OSError as exc:
            problems.append(f"{_shown(path)} cannot be read ({exc.strerror})")
    return problems


# ---- the params and verdict steps ------------------------------------------------------------

def _prepare(section: str | None = None, section_params: str = "", say=print) -> list[Path]:
    """The ``params`` step: check the section asked for (a NiteError when it is unknown or its
    parameters are bad), clean up, write every notebook's parameter file, and touch what must
    be remade (a notebook whose outputs are lost, the report whose verdict is)."""
    names = paths.notebook_names()
    if section is not None:
        if not section:
            raise NiteError(f"give NB=<notebook>, one of: {', '.join(names)}")
        section = paths.check_notebook(section)
        section_params = parse_params(section, section_params)
    for name in NOTEBOOK_MODULES:                 # looked up, not imported (it is quicker)
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            raise missing_package(ModuleNotFoundError(name=name))
    with _lock():
        _clean_debris(names, say=say)
        params_dir = paths.output_dir(paths.PARAMS, "parameters folder")
        params_dir.mkdir(parents=True, exist_ok=True)
        files = []
        for name in names:
            path = params_dir / f"{name}.json"
            # every notebook's cell is checked, not only the section's
            body = json.dumps(check_params(name, section_params if name == section else {}),
                              sort_keys=True)
            if not path.exists() or path.read_text() != body:
                _write_atomic(path, body)
            files.append(path)
            # make has read its targets' times already, but not those of the files this
            # step makes: to re-execute or re-render, touch what the target depends on
            problems = _output_problems(name)
            if problems:
                say(f"build: {name}: {'; '.join(problems)[:400]}: re-executing it")
                os.utime(path)
        if not RENDER_STAMP.exists():        # old, but not 0: make reads 0 as "no such file"
            RENDER_STAMP.touch()
            os.utime(RENDER_STAMP, (1e9, 1e9))
        if paths.REPORT_HTML.exists() and read_verdict() is None:
            say(f"build: {_shown(paths.REPORT_HTML)} has no recorded verdict of its checks "
                "(or changed since): rendering it again")
            os.utime(RENDER_STAMP)
    return files


def _verdict_step(section: str | None = None) -> int:
    """The recorded verdict's exit status, and its line when it is a failure (the report
    step printed it when it rendered)."""
    rec = read_verdict()
    if rec is None:                           # the next build renders it (and checks) again
        print(f"build: {_shown(paths.REPORT_HTML)} has no recorded verdict of its checks: "
              "run make report again (it renders the report and its checks)", file=sys.stderr)
        return 2
    rc = min(rec["rc"], 2) if rec["rc"] else 0
    if rc:
        print(rec["line"] or f"the report's checks failed (exit {rc})", file=sys.stderr)
    elif section:
        pf = paths.PARAMS / f"{paths.check_notebook(section)}.json"
        shown = " ".join(f"{k}={v!r}" for k, v in json.loads(pf.read_text()).items())
        print(f"section {section} ran with: {shown[:300] or 'its defaults'} (its checks "
              "show n/a; plain 'make report' restores the defaults)")
    return rc


# ---- executing one notebook ------------------------------------------------------------------

def _epoch(iso) -> float | None:
    if not iso:
        return None
    t = _dt.datetime.fromisoformat(str(iso).replace("Z", "+00:00"))
    return (t if t.tzinfo else t.replace(tzinfo=_dt.UTC)).timestamp()   # papermill: UTC


def phases(nb, t_start: float, t_call: float, t_done: float) -> dict:
    """Where one execution spent its time, in seconds, from papermill's per-cell
    ``start_time``/``end_time``/``duration``, with ``t_start``, ``t_call``, ``t_done`` the
    epoch times of this step's import, the call to papermill and its return.

    ``{"phases": {...}, "total": s, "top_cells": [the slowest five: {"cell": index, "in":
    execution count, "seconds": s, "first_line": the line that simulates, else the first
    that does something}]}``; the phases are ``startup`` (import to papermill's call),
    ``kernel_start`` (to the first cell), ``imports`` (the set-up cell, the first after the
    parameters), ``cells`` (the others and the gaps between) and ``shutdown``.
    """
    meta = [(i, c, c.metadata.get("papermill", {})) for i, c in enumerate(nb.cells)
            if c.cell_type == "code"]
    starts = [_epoch(m.get("start_time")) for _, _, m in meta]
    ends = [_epoch(m.get("end_time")) for _, _, m in meta]
    first = next((s for s in starts if s is not None), None)
    last = next((e for e in reversed(ends) if e is not None), None)
    setup = next((i for i, c, _ in meta if not ({"parameters", "injected-parameters"}
                                                  & set(c.metadata.get("tags", [])))), None)
    imports = cellsum = 0.0
    timed = []
    for i, c, m in meta:
        dur = float(m.get("duration") or 0.0)
        if i == setup:
            imports += dur
        else:
            cellsum += dur
        src = c.source.strip().splitlines()
        doing = [ln for ln in src if ln.strip() and not ln.lstrip().startswith(
            ("import ", "from ", "#", "%"))]
        sims = [ln for ln in doing if re.search(r"\b(simulate|sweep|monte_carlo_point)\(",
                                                ln)]
        timed.append((dur, i, (sims or doing or src or [""])[0][:60], c.get("execution_count")))
    split = {
        "startup": round(t_call - t_start, 3),
        "kernel_start": round((first - t_call) if first else 0.0, 3),
        "imports": round(imports, 3),
        "cells": round((last - first - imports) if first and last else cellsum, 3),
        "shutdown": round((t_done - last) if last else 0.0, 3),
    }
    top = [{"cell": i, "seconds": round(d, 3), "first_line": line, "in": n}
           for d, i, line, n in sorted(timed, key=lambda t: (-t[0], t[1]))[:5]]
    return {"phases": split, "total": round(t_done - t_start, 3), "top_cells": top}


def _stop_kernels() -> None:
    """Stop the kernels this process started (its children running ``ipykernel_launcher``,
    read from Linux's /proc) with their workers: jupyter starts each kernel in a session of
    its own, so its process group is the kernel and what it spawned."""
    kernels = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            if (int(stat.read_text().rsplit(")", 1)[1].split()[1]) == os.getpid()
                    and b"ipykernel_launcher" in (stat.parent / "cmdline").read_bytes()):
                kernels.append(int(stat.parent.name))
    for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 0.0)):
        for k in kernels:
            with contextlib.suppress(OSError):
                os.killpg(k, sig)
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and any(Path(f"/proc/{k}").exists() for k in kernels):
            time.sleep(0.1)
            for k in kernels:
                with contextlib.suppress(ChildProcessError, OSError):
                    os.waitpid(k, os.WNOHANG)


def _kernel_environ(base) -> dict:
    """What :func:`execute` adds to ``base`` for its kernels: no progress bars (tqdm's own
    switch), fixed hashing, the project root, and this checkout first on ``PYTHONPATH``."""
    here = str(paths.PACKAGE.parents[1])
    rest = [q for q in base.get("PYTHONPATH", "").split(os.pathsep) if q and q != here]
    return {"TQDM_DISABLE": "1", "PYTHONHASHSEED": "0", "NITE_ROOT": str(paths.ROOT),
            "PYTHONPATH": os.pathsep.join([here, *rest])}


def _rel(path: Path, start: Path) -> str:
    """``path`` relative to ``start`` when both lie in the checkout, else absolute."""
    root, path, start = paths.ROOT.resolve(), path.resolve(), start.resolve()
    if root in path.parents and root in start.parents:
        return os.path.relpath(path, start)
    return str(path)


def execute(notebook: str, params: dict | None = None, out_dir: Path | None = None,
            results_dir=None, figures_dir=None, notebooks_dir=None, timeout=1800,
            quick: bool = False) -> Path:
    """Execute ``notebooks_dir/<notebook>.ipynb`` with papermill, staged, and return the
    executed notebook: it, the results and the figures reach ``out_dir``, ``results_dir``
    and ``figures_dir`` (default ``build/executed``, ``reports/results``,
    ``reports/figures``) only when it succeeds. ``params`` are checked against its parameters
    cell and may hold ``quick`` (its short run); ``timeout`` is seconds per cell.

    A bad name or parameter, or a failed run (naming the cell; the partial run kept in the
    failed folder) raises a one-line NiteError; SIGINT or SIGTERM stop the kernels, remove the
    stage and raise :class:`Interrupted`. Either way the output folders are as they were.
    """
    try:
        import nbformat
        import papermill as pm
    except ImportError as exc:
        raise missing_package(exc) or exc from None
    nb_dir = Path(notebooks_dir or paths.NOTEBOOKS)
    src = paths.notebook_path(notebook, nb_dir)
    if not src.exists():
        paths.check_notebook(notebook, nb_dir)          # raises, listing the valid names
    p = dict(params or {})
    quick = bool(p.pop("quick", quick))
    run = check_params(notebook, p, nb_dir)
    executed = Path(out_dir or paths.EXECUTED) / f"{notebook}.ipynb"
    base = Path(out_dir).parent if out_dir else None      # its own build folder, or build/
    stage = (base / "staging" if base else paths.STAGING) / notebook
    failed = (base / "failed" if base else paths.FAILED) / notebook
    manifest = (base / "manifests" if base else paths.MANIFESTS) / f"{notebook}.json"
    shutil.rmtree(stage, ignore_errors=True)
    for sub in ("results", "figures"):
        (stage / sub).mkdir(parents=True)
    run.update(results_dir=_rel(stage / "results", src.parent),
               figures_dir=_rel(stage / "figures", src.parent))
    if quick:
        run["quick"] = True
    staged_nb = stage / executed.name
    os.environ.update(_kernel_environ(os.environ))
    t_call = time.time()
    with _signals_interrupt():
        try:
            try:
                pm.execute_notebook(str(src), str(staged_nb), parameters=run,
                                    kernel_name=KERNEL_NAME, cwd=str(src.parent),
                                    progress_bar=False, log_output=False,
                                    execution_timeout=timeout,
                                    # every cell has run and the notebook is written: a
                                    # graceful shutdown only waits
                                    shutdown_kernel="immediate",
                                    # jupyter_client interrupts a kernel before it stops it;
                                    # ipykernel logs that at ERROR level on the build's stderr
                                    extra_arguments=["--IPKernelApp.log_level=CRITICAL"])
            finally:
                _stop_kernels()             # and whatever they left (a sweep's workers)
        except Interrupted:
            shutil.rmtree(stage, ignore_errors=True)
            raise
        except Exception as exc:
            shutil.rmtree(failed, ignore_errors=True)
            if stage.exists():
                failed.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(stage, failed)
            where = (f"failed in cell {exc.cell_index} (In [{exc.exec_count}]): {exc.ename}: "
                     f"{str(exc.evalue)[:300]}" if isinstance(exc, pm.PapermillExecutionError)
                     else f"could not run: {type(exc).__name__}: {str(exc)[:300]}")
            raise NiteError(f"notebook {notebook} {where}  -- the partial run is in {failed}; "
                            "the last good outputs are untouched") from None
        t_done = time.time()
        try:
            nb = nbformat.read(staged_nb, as_version=4)
            timing = phases(nb, _IMPORTED, t_call, t_done)
            nb.metadata.setdefault("nite", {}).update(timing)
            _write_atomic(staged_nb, nbformat.writes(nb).rstrip("\n") + "\n")
            prov = stage / "results" / f"{notebook}.provenance.json"
            if prov.exists():              # the time split beside the run's other provenance
                record = json.loads(prov.read_text())
                within = record.get("within_cells") or {}
                timing["phases"].update({k: within[k] for k in ("compile", "simulation",
                                                                "plotting")
                                         if isinstance(within.get(k), (int, float))})
                _write_atomic(prov, json.dumps(record | timing, indent=2) + "\n")
            pairs = _plan(stage, notebook, executed, Path(results_dir or paths.RESULTS),
                          Path(figures_dir or paths.FIGURES), manifest)
        except BaseException as exc:      # a full disk, an interrupt: nothing was promoted
            shutil.rmtree(stage, ignore_errors=True)
            if isinstance(exc, OSError):
                raise NiteError(f"notebook {notebook} ran, but its outputs could not be "
                                f"written: {_line(exc)}; the last good outputs are kept"
                                ) from None
            raise
        try:
            _promote(stage, pairs)
        except OSError as exc:          # the plan stays: the next build finishes the moves
            raise NiteError(f"notebook {notebook} ran, but its outputs could not be put in "
                            f"place: {_line(exc)}") from None
    print(f"executed {notebook} in {t_done - t_call:.1f} s", file=sys.stderr)
    return executed


def longest_first(names=None, results_dir: Path = paths.RESULTS) -> list[str]:
    """``names`` (default every section notebook) in the order make should start them: the
    longest last run first (its ``<nb>.provenance.json``'s ``total`` in ``results_dir``), one
    never run ahead of all, ties by name; with ``-j2`` the two slots then finish together."""
    def last_total(name):
        try:
            return float(json.loads(
                (results_dir / f"{name}.provenance.json").read_text())["total"])
        except (OSError, ValueError, KeyError, TypeError):
            return float("inf")

    names = list(names if names is not None else paths.notebook_names())
    return sorted(names, key=lambda n: (-last_total(n), n))


def main(argv=None) -> int:
    """``python -m nite.pipeline.build params|execute NB|verdict|quick|order``: exit 0 done
    (``verdict``: the recorded verdict), 2 an error (one line), 130 stopped."""
    import argparse

    # from here on Ctrl-C is Python's KeyboardInterrupt, caught below: one line, exit 130
    signal.signal(signal.SIGINT, signal.default_int_handler)
    ap = argparse.ArgumentParser(prog="python -m nite.pipeline.build")
    sub = ap.add_subparsers(dest="cmd", required=True)
    pa = sub.add_parser("params", help="clean up and write every notebook's parameters")
    e = sub.add_parser("execute", help="execute one notebook (what make runs)")
    e.add_argument("notebook")
    e.add_argument("--quick", action="store_true")
    v = sub.add_parser("verdict", help="the report's recorded verdict: its line and exit status")
    for p in (pa, v):
        p.add_argument("--section", action="store_true",
                       help="for make section (NB and PARAMS in NITE_NB, NITE_PARAMS)")
    q = sub.add_parser("quick", help="every notebook in quick mode into a build/ folder")
    q.add_argument("folder", nargs="?", default=str(paths.BUILD / "quick"))
    sub.add_parser("order", help="the notebooks, longest last run first (for make)")
    ns = ap.parse_args(argv)
    section = os.environ.get("NITE_NB", "") if getattr(ns, "section", False) else None
    try:
        if ns.cmd == "params":
            _prepare(section, os.environ.get("NITE_PARAMS", ""),
                     say=lambda m: print(m, file=sys.stderr))
        elif ns.cmd == "execute":
            paths.check_notebook(ns.notebook)
            pf = paths.PARAMS / f"{ns.notebook}.json"
            params = json.loads(pf.read_text() or "{}") if pf.exists() else {}
            with _notebook_lock(ns.notebook):
                execute(ns.notebook, params, quick=ns.quick)
        elif ns.cmd == "verdict":
            return _verdict_step(section)
        elif ns.cmd == "quick":
            out = paths.output_dir(ns.folder, "quick build folder")
            with _lock():
                for name in paths.notebook_names():
                    execute(name, quick=True, out_dir=out / "executed",
                            results_dir=out / "results", figures_dir=out / "figures")
        else:
            print(" ".join(longest_first()))
        return 0
    except KeyboardInterrupt as exc:       # Interrupted (SIGINT, SIGTERM) or a plain one
        print(f"build: stopped by {str(exc) or 'SIGINT'}; the last good outputs are kept",
              file=sys.stderr)
        return 130
    except (NiteError, OSError, ImportError) as exc:
        if ns.cmd != "params":
            what, tail = "build", ""
        elif section is None:
            what, tail = "make report", ""
        else:
            what, tail = "make section", "; nothing ran"
        print(f"{what}: error: {_line(exc)}{tail}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
