"""The build's Python steps: each one does one thing, and make decides which run.

The Makefile runs these steps (``python -m nite.pipeline.build STEP``); none of them runs
make:

``params``
    Before anything else, every time: checks the section a user asked for (``make section``
    passes ``NB`` and ``PARAMS`` as data in ``NITE_NB``/``NITE_PARAMS``), removes what an
    interrupted build left, writes each notebook's parameters to ``build/params/NB.json``
    (atomically and only when they change, so that make re-executes exactly what changed),
    marks for re-execution every notebook whose outputs are missing or corrupt
    (:func:`_verify_outputs`), and marks the report for rendering when its recorded verdict
    is not its own.
``execute NB``
    Executes ``notebooks/NB.ipynb`` with papermill's stock ``execute_notebook`` on the
    standard ``python3`` kernel (this interpreter's ipykernel). The notebook writes its
    figures and results into ``build/staging/NB/``; only when it has succeeded are they
    promoted, file by file with atomic renames, into ``reports/figures``,
    ``reports/results`` and last ``build/executed/NB.ipynb`` (make's target). A failed
    notebook leaves those folders as they were (its partial run goes to
    ``build/failed/NB/``); SIGINT/SIGTERM stop its kernel and the kernel's workers and
    remove the stage.
``verdict``
    The last recipe of ``make report``/``make section``: exits with the status that the
    report step recorded with the report (``build/verdict.json``: 0 every check passes, 1
    drift, 2 an error), printing its line when it is a failure, so that a rerun after a
    failed build still fails until a build makes it pass. (When the report step itself
    fails, make stops there with its status: run in question mode, make exits with a
    recipe's status, see the Makefile.)

Concurrent builds in one checkout are serialised with :mod:`filelock` (``fcntl.flock``
underneath, released by the kernel when a process dies, so a lock is never stale): the
``params`` step holds the build lock, each ``execute`` step its notebook's lock, and debris
is only removed under the lock of the notebook it belongs to.
"""

from __future__ import annotations

import signal

if __name__ == "__main__":
    # Ctrl-C while the step is still importing: it ends as a SIGINT ends a program (make
    # says "Interrupt"), not with a traceback; nothing has started. main() takes over.
    signal.signal(signal.SIGINT, signal.SIG_DFL)

import contextlib
import datetime as _dt
import errno
import hashlib
import json
import os
import re
import shutil
import sys
import time
from pathlib import Path

from ..errors import NiteError
from . import paths
from .parameters import check_params, parse_params

__all__ = ["KERNEL_NAME", "parse_params", "execute", "phases",
           "longest_first", "read_verdict", "main"]

#: the standard kernelspec every Jupyter has; run from the venv it is the venv's ipykernel
KERNEL_NAME = "python3"
PROMOTE_PLAN = "PROMOTE.json"
LOCKS = paths.BUILD / "locks"
#: a prerequisite of the report: touched when it must be rendered again though nothing it is
#: made from changed (its recorded verdict is lost or not its own)
RENDER_STAMP = paths.BUILD / "render.stamp"


class Interrupted(KeyboardInterrupt):
    """SIGTERM or SIGINT arrived: stop, clean up, keep the last good outputs."""


def _on_signal(signum, frame):
    raise Interrupted(signal.Signals(signum).name)


@contextlib.contextmanager
def _signals_interrupt():
    """Within the block, SIGTERM (like SIGINT) raises :class:`Interrupted`."""
    import threading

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
    """Write ``path`` whole or not at all (a temporary file beside it, renamed; removed when
    the write fails, e.g. on a full disk)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _shown(path: Path) -> str:
    """``path`` relative to the checkout when it lies inside, else as it is."""
    try:
        return str(Path(path).relative_to(paths.ROOT))
    except ValueError:
        return str(path)


def _os_error_line(exc: OSError) -> str:
    """An ``OSError`` as one line with the fix (a full disk, an unwritable folder)."""
    where = _shown(Path(exc.filename)) if exc.filename else "a file of the build"
    what = exc.strerror or str(exc)
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return (f"no space left on the device while writing {where} ({what}): free some "
                "space (make clean removes the build's products; the report stays) and "
                "rerun; the last good outputs are kept")
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return (f"cannot write {where} ({what}): make it writable for this user (ls -ld "
                f"'{where}'; chown or chmod u+w it) and rerun; the last good outputs are kept")
    return f"{what}: {where}; the last good outputs are kept"


def _write_params(notebook: str, text_or_params, params_dir: Path = paths.PARAMS) -> Path:
    """Store a notebook's parameters (PARAMS text or a dict, checked against its
    parameters cell) in ``params_dir/<notebook>.json``, touching it only when they change."""
    paths.check_notebook(notebook)
    if isinstance(text_or_params, dict):
        params = check_params(notebook, text_or_params)
    else:
        params = parse_params(notebook, text_or_params or "")
    params_dir = paths.output_dir(params_dir, "parameters folder")
    params_dir.mkdir(parents=True, exist_ok=True)
    path = params_dir / f"{notebook}.json"
    body = json.dumps(params, sort_keys=True)
    if not path.exists() or path.read_text() != body:
        _write_atomic(path, body)
    return path


# ---- locks ----------------------------------------------------------------------------------

@contextlib.contextmanager
def _lock(lock: Path = paths.LOCK, wait: bool = True, what: str = "another build"):
    """Hold ``lock`` (a :class:`filelock.FileLock`) for the block; when another process
    holds it, wait, saying so in one line, or (``wait=False``) raise a NiteError."""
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
    """:func:`_lock` on one notebook's lock (``build/locks/<notebook>.lock``)."""
    paths.notebook_path(notebook)                       # the name check
    return _lock(LOCKS / f"{notebook}.lock", wait,
                      f"another build executing {notebook}")


# ---- debris ----------------------------------------------------------------------------------

def _debris(notebook: str) -> list[Path]:
    """Temporary files an interrupted step of ``notebook`` (or the report) left."""
    found = []
    for d, patterns in ((paths.EXECUTED, (f".{notebook}.*",)),
                        (paths.FIGURES, (".*.tmp", "*.tmp")),
                        (paths.RESULTS, (f".{notebook}.*.tmp", f"{notebook}.*tmp")),
                        (paths.PARAMS, (f".{notebook}.json.*.tmp",)),
                        (paths.MANIFESTS, (f".{notebook}.json.*.tmp",))):
        if d.is_dir():
            for pat in patterns:
                found += [p for p in d.glob(pat) if p.is_file()]
    return sorted(set(found))


def _clean_debris(names=None, say=print) -> list[str]:
    """Remove what interrupted steps of ``names`` left (their stages, temporary files),
    finishing a promotion a crash cut short; a notebook another build executes right now
    (its lock is held) is left alone. Returns (and says, in one line) what was done."""
    staged = sorted(p.name for p in paths.STAGING.iterdir() if p.is_dir()) \
        if paths.STAGING.is_dir() else []
    names = sorted(set(staged) | set(names if names is not None else paths.notebook_names()))
    done = []
    for name in names:
        if not paths.NOTEBOOK_NAME.fullmatch(name):
            continue
        try:
            with _notebook_lock(name, wait=False):
                stage = paths.STAGING / name
                if (stage / PROMOTE_PLAN).exists():
                    done.append(f"finished promoting {name} ({_finish_promotion(stage)} files)")
                elif stage.is_dir():
                    shutil.rmtree(stage, ignore_errors=True)
                    done.append(f"removed the unfinished run {_shown(stage)}")
                for p in _debris(name):
                    p.unlink(missing_ok=True)
                    done.append(f"removed {_shown(p)}")
        except NiteError:
            continue                                   # executing now, in another build
    if done:
        say("build: an interrupted build left debris: " + "; ".join(done))
    return done


# ---- moving files into place -------------------------------------------------------------------

def _move(src: Path, dest: Path) -> None:
    """Rename ``src`` to ``dest`` atomically (a copy next to ``dest`` first when they lie on
    different file systems)."""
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


def _promote(stage: Path, plan: list[tuple[Path, Path]]) -> None:
    """Move every staged file to its place. The plan is written first (atomically), so a
    crash half-way is finished by :func:`_clean_debris` on the next run: every staged file
    was complete before the first rename, so rolling forward is always safe."""
    _write_atomic(stage / PROMOTE_PLAN, json.dumps([[str(s), str(d)] for s, d in plan]))
    _finish_promotion(stage)


def _finish_promotion(stage: Path) -> int:
    plan = json.loads((stage / PROMOTE_PLAN).read_text())
    moved = 0
    for src, dest in plan:
        if Path(src).exists():
            _move(Path(src), Path(dest))
            moved += 1
    shutil.rmtree(stage, ignore_errors=True)
    return moved


def _staged_plan(stage: Path, executed: Path, results: Path, figures: Path,
                 manifest: Path | None = None):
    """What to move where: the figures, the results, the manifest (when given) and last
    the executed notebook (make's target)."""
    plan = []
    for sub, dest in (("figures", figures), ("results", results)):
        for f in sorted((stage / sub).glob("*")):
            if f.is_file() and not f.name.endswith(".tmp"):
                plan.append((f, dest / f.name))
    if manifest is not None:
        plan.append((stage / "manifest.json", manifest))
    plan.append((stage / executed.name, executed))
    return plan


# ---- what a notebook wrote: its manifest, verified before make trusts an output -----------------

def _manifest_path(notebook: str, out_dir: Path | None = None) -> Path:
    """``build/manifests/<nb>.json`` (beside ``out_dir``'s executed folder when given)."""
    base = paths.MANIFESTS if out_dir is None else Path(out_dir).parent / "manifests"
    return base / f"{notebook}.json"


def _write_manifest(stage: Path, notebook: str, plan) -> None:
    """Record each file the promotion will put in place, with its sha256, in the stage."""
    files = [{"path": _shown(dest), "sha256": _sha256(src), "bytes": src.stat().st_size}
             for src, dest in plan if src.name != "manifest.json"]
    _write_atomic(stage / "manifest.json", json.dumps(
        {"notebook": notebook, "files": files}, indent=1) + "\n")


def _parses(path: Path) -> bool:
    try:
        json.loads(path.read_bytes())
        return True
    except (OSError, ValueError):
        return False


def _output_problems(notebook: str) -> list[str]:
    """What is wrong with a notebook's last outputs, as short phrases (``reports/results/
    03_theorem.json is missing``): empty when its executed notebook, results and figures
    are as its manifest records them, or when it has never been executed."""
    executed = paths.EXECUTED / f"{notebook}.ipynb"
    mpath = _manifest_path(notebook)
    try:
        record = json.loads(mpath.read_bytes())
        files = [(Path(f["path"]), str(f["sha256"])) for f in record["files"]]
        if record.get("notebook") != notebook or not files:
            raise ValueError("not this notebook's")
    except FileNotFoundError:
        return [f"no record of what it wrote ({_shown(mpath)} is missing)"] \
            if executed.exists() else []
    except (OSError, ValueError, KeyError, TypeError):
        return [f"its record {_shown(mpath)} is corrupt"]
    problems = []
    for path, sha in files:
        if not path.is_absolute():
            path = paths.ROOT / path
        if not path.is_file():
            problems.append(f"{_shown(path)} is missing")
            continue
        try:
            same = _sha256(path) == sha
        except OSError as exc:
            problems.append(f"{_shown(path)} cannot be read ({exc.strerror})")
            continue
        if not same:
            corrupt = path.suffix in (".json", ".ipynb") and not _parses(path)
            problems.append(f"{_shown(path)} is "
                            + ("corrupt (not JSON)" if corrupt else "not what the build wrote"))
    return problems


def _verify_outputs(names, say=print) -> list[str]:
    """The notebooks whose outputs are missing or corrupt, with one line each saying what
    was found (the ``params`` step then has make re-execute them; nothing is deleted)."""
    redo = []
    for name in names:
        problems = _output_problems(name)
        if problems:
            say(f"build: {name}: {'; '.join(problems)[:400]}: re-executing it")
            redo.append(name)
    return redo


# ---- the verdict the report step recorded --------------------------------------------------------

def read_verdict() -> dict | None:
    """The verdict recorded with the report (``build/verdict.json``, written by the report
    step), if it belongs to the report as it is now.

    Returns
    -------
    dict or None
        ``{"rc": 0|1|2, "html": sha256, "line": text}``; None when there is none, it is
        unreadable, or the report changed since (its digest differs).
    """
    try:
        rec = json.loads(paths.VERDICT.read_bytes())
        rc = rec["rc"]
        if not isinstance(rc, int) or isinstance(rc, bool):
            return None
        if rec.get("html") != _sha256(paths.REPORT_HTML):
            return None
        return rec
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _verdict_step(section: str | None = None) -> int:
    """``make report``'s last recipe: the recorded verdict's exit status (and its line when
    it is a failure; the report step printed it when it rendered)."""
    rec = read_verdict()
    if rec is None:                           # the next build renders it (and checks) again
        print(f"build: {_shown(paths.REPORT_HTML)} has no recorded verdict of its checks: "
              "run make report again (it renders the report and its checks)", file=sys.stderr)
        return 2
    rc = min(int(rec["rc"]), 2) if rec["rc"] else 0
    if rc:
        print(str(rec.get("line") or f"the report's checks failed (exit {rc})"),
              file=sys.stderr)
    if rc == 0 and section:
        pf = paths.PARAMS / f"{paths.check_notebook(section)}.json"
        shown = " ".join(f"{k}={v!r}" for k, v in json.loads(pf.read_text()).items())
        print(f"section {section} ran with: {shown[:300] or 'its defaults'} (its checks "
              "show n/a; plain 'make report' restores the defaults)")
    return rc


# ---- the params step -----------------------------------------------------------------------------

def _prepare(section: str | None = None, section_params: str = "", say=print) -> list[Path]:
    """The ``params`` step: check the section asked for (NiteError when it is unknown or its
    parameters are bad), clean up, write every notebook's parameter file, and touch what
    must be remade (a notebook whose outputs are lost, the report whose verdict is)."""
    names = paths.notebook_names()
    if section is not None:
        if not section:
            raise NiteError(f"give NB=<notebook>, one of: {', '.join(names)}")
        section = paths.check_notebook(section)
        params = parse_params(section, section_params)
    missing = _missing_modules()
    if missing:
        raise NiteError(f"the environment lacks {', '.join(missing)} ({sys.executable}): "
                        "run make install (it reinstalls .venv from requirements.lock)")
    with _lock():
        _clean_debris(names, say=say)
        files = [_write_params(n, params if n == section else {}, paths.PARAMS) for n in names]
        # make has read its targets' times already, but not those of the files this step
        # makes: to re-execute or re-render, touch what the target depends on
        for name in _verify_outputs(names, say=say):
            os.utime(paths.PARAMS / f"{name}.json")
        if not RENDER_STAMP.exists():        # old, but not 0: make reads 0 as "no such file"
            RENDER_STAMP.touch()
            os.utime(RENDER_STAMP, (1e9, 1e9))
        if paths.REPORT_HTML.exists() and read_verdict() is None:
            say(f"build: {_shown(paths.REPORT_HTML)} has no recorded verdict of its checks "
                "(or changed since): rendering it again")
            os.utime(RENDER_STAMP)
    return files


# ---- the time split ------------------------------------------------------------------------------

def _epoch(iso) -> float | None:
    if not iso:
        return None
    t = _dt.datetime.fromisoformat(str(iso).replace("Z", "+00:00"))
    if t.tzinfo is None:                  # papermill writes UTC without a zone
        t = t.replace(tzinfo=_dt.UTC)
    return t.timestamp()


#: when this step's module was imported (the "startup" phase runs from here to papermill)
_IMPORTED = time.time()


def phases(nb, t_start: float, t_call: float, t_done: float) -> dict:
    """Where one notebook's execution spent its time, in seconds.

    * ``startup``: the step, from importing this module to calling papermill;
    * ``kernel_start``: papermill's call to the first cell starting (kernel launch and
      handshake);
    * ``imports``: the set-up cell, the first code cell after the parameters;
    * ``cells``: every other cell and the gaps between cells;
    * ``shutdown``: the last cell's end to papermill returning (kernel shutdown, writing).

    Papermill's per-cell ``metadata.papermill.start_time``/``duration`` are the source.

    Parameters
    ----------
    nb : nbformat.NotebookNode
        The executed notebook.
    t_start, t_call, t_done : float
        Epoch seconds: the process's start, the call to papermill, its return.

    Returns
    -------
    dict
        ``{"phases": {phase: seconds}, "total": seconds, "top_cells": [the slowest five
        cells: {"cell": index among all cells, "in": Jupyter's execution count,
        "seconds": s, "first_line": text}]}``.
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
        # the cell's first line that simulates, else the first that does something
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


# ---- executing one notebook ----------------------------------------------------------------------

def _kernels() -> list[int]:
    """This process's children that run ``ipykernel_launcher`` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) != os.getpid():
                continue
            if b"ipykernel_launcher" in (stat.parent / "cmdline").read_bytes():
                out.append(int(stat.parent.name))
        except (OSError, ValueError, IndexError):
            continue
    return out


def _stop_kernels() -> None:
    """Stop the kernels this process started, with their workers: jupyter starts each
    kernel in its own session, so its process group is the kernel and what it spawned."""
    kernels = _kernels()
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
    return {"TQDM_DISABLE": "1", "PYTHONHASHSEED": "0",
            "NITE_ROOT": str(paths.ROOT),
            "PYTHONPATH": os.pathsep.join([here] + [q for q in base.get("PYTHONPATH", "").split(
                os.pathsep) if q and q != here])}


def _rel(path: Path, start: Path) -> str:
    """``path`` relative to ``start`` when both lie in the checkout, else absolute."""
    root = paths.ROOT.resolve()
    if root in path.resolve().parents and root in start.resolve().parents:
        return os.path.relpath(path.resolve(), start.resolve())
    return str(path.resolve())


def execute(notebook: str, params: dict | None = None, out_dir: Path | None = None,
            results_dir=None, figures_dir=None, notebooks_dir=None, timeout=1800,
            quick: bool = False) -> Path:
    """Execute one notebook with papermill, staged: outputs reach their folders only if it
    succeeds.

    Parameters
    ----------
    notebook : str
        Its name (``"03_theorem"``).
    params : dict, optional
        Science parameters, checked against the parameters cell
        (:func:`~nite.pipeline.parameters.check_params`); ``quick`` may be given here too.
    out_dir, results_dir, figures_dir : path, optional
        Where the executed notebook, its results JSON and its figures go (default
        ``build/executed``, ``reports/results``, ``reports/figures``).
    notebooks_dir : path, optional
        Where the notebook is (default ``notebooks/``).
    timeout : float
        Seconds a cell may run.
    quick : bool
        The notebook's short test run.

    Returns
    -------
    Path
        The executed notebook.

    Raises
    ------
    NiteError
        Unknown notebook, bad parameters, or the notebook failed (naming the cell); the
        output folders are then as they were.
    Interrupted
        SIGINT or SIGTERM; kernels stopped, staging removed, outputs as they were.
    """
    try:
        import nbformat  # noqa: F401 - the step needs it (a missing one: one line)
        import papermill as pm
    except ImportError as exc:
        raise NiteError(_not_installed(exc)) from None

    nb_dir = Path(notebooks_dir or paths.NOTEBOOKS)
    src = paths.notebook_path(notebook, nb_dir)
    if not src.exists():
        paths.check_notebook(notebook, nb_dir)          # raises, listing the valid names
    p = dict(params or {})
    quick = bool(p.pop("quick", quick))
    run = check_params(notebook, p, nb_dir)
    executed = Path(out_dir or paths.EXECUTED) / f"{notebook}.ipynb"
    results = Path(results_dir or paths.RESULTS)
    figures = Path(figures_dir or paths.FIGURES)
    stage = (paths.STAGING if out_dir is None else executed.parent / ".staging") / notebook
    shutil.rmtree(stage, ignore_errors=True)
    for sub in ("results", "figures"):
        (stage / sub).mkdir(parents=True)
    run["results_dir"] = _rel(stage / "results", src.parent)
    run["figures_dir"] = _rel(stage / "figures", src.parent)
    if quick:
        run["quick"] = True
    staged_nb = stage / executed.name
    os.environ.update(_kernel_environ(os.environ))
    t_start, t_call = _IMPORTED, time.time()
    try:
        with _signals_interrupt():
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
        _stop_kernels()                   # whatever the kernel left (a sweep's workers)
    except Interrupted:
        _stop_kernels()
        shutil.rmtree(stage, ignore_errors=True)
        raise
    except Exception as exc:
        _stop_kernels()
        failed = paths.FAILED / notebook if out_dir is None else \
            executed.parent.parent / "failed" / notebook
        shutil.rmtree(failed, ignore_errors=True)
        if stage.exists():
            _move(stage, failed)
        if isinstance(exc, pm.PapermillExecutionError):
            where = (f"failed in cell {exc.cell_index} (In [{exc.exec_count}]): "
                     f"{exc.ename}: {str(exc.evalue)[:300]}")
        else:
            where = f"could not run: {type(exc).__name__}: {str(exc)[:300]}"
        raise NiteError(f"notebook {notebook} {where}  -- the partial run is in {failed}; "
                        "the last good outputs are untouched") from None
    t_done = time.time()
    try:
        with _signals_interrupt():
            _finish_stage(stage, staged_nb, notebook, t_start, t_call, t_done)
            plan = _staged_plan(stage, executed, results, figures,
                                _manifest_path(notebook, out_dir))
            _write_manifest(stage, notebook, plan)
    except BaseException as exc:          # a full disk, an interrupt: nothing was promoted
        shutil.rmtree(stage, ignore_errors=True)
        if isinstance(exc, OSError):
            raise NiteError(f"notebook {notebook} ran, but its outputs could not be written: "
                            f"{_os_error_line(exc)}") from None
        raise
    try:
        with _signals_interrupt():
            _promote(stage, plan)
    except OSError as exc:
        # the plan stays in the stage: the next build finishes the promotion
        raise NiteError(f"notebook {notebook} ran, but its outputs could not be put in "
                        f"place: {_os_error_line(exc)}") from None
    print(f"executed {notebook} in {t_done - t_call:.1f} s", file=sys.stderr)
    return executed


def _finish_stage(stage: Path, staged_nb: Path, notebook: str, t_start: float, t_call: float,
                  t_done: float) -> None:
    """The time split into the staged executed notebook and its provenance record."""
    import nbformat

    nb = nbformat.read(staged_nb, as_version=4)
    timing = phases(nb, t_start, t_call, t_done)
    nb.metadata.setdefault("nite", {}).update(timing)
    text = nbformat.writes(nb)
    _write_atomic(staged_nb, text if text.endswith("\n") else text + "\n")
    prov = stage / "results" / f"{notebook}.provenance.json"
    if prov.exists():                  # the time split beside the run's other provenance
        record = json.loads(prov.read_text())
        within = record.get("within_cells") or {}
        timing["phases"].update({k: within[k] for k in ("compile", "simulation", "plotting")
                                 if isinstance(within.get(k), (int, float))})
        record.update(timing)
        _write_atomic(prov, json.dumps(record, indent=2) + "\n")


#: what the notebooks need beyond the library (the ``notebooks`` extra)
NOTEBOOK_MODULES = ("papermill", "nbformat", "nbconvert", "ipykernel", "jupyter_client",
                    "filelock")


def _not_installed(exc: ImportError) -> str:
    name = getattr(exc, "name", None) or str(exc)
    return (f"the environment lacks {name} ({sys.executable}): run make install "
            "(it reinstalls .venv from requirements.lock)")


def _missing_modules(names=NOTEBOOK_MODULES) -> list[str]:
    """Which of ``names`` this interpreter cannot import (looked up, not imported)."""
    import importlib.util

    out = []
    for name in names:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            out.append(name)
    return out


def longest_first(names=None, results_dir: Path = paths.RESULTS) -> list[str]:
    """The notebooks in the order make should start them.

    The longest last run first (its provenance's ``total``), a notebook never run before
    ahead of all, ties by name: with ``-j2`` the two slots then finish together.

    Parameters
    ----------
    names : list of str, optional
        The notebooks (default: every section notebook).
    results_dir : Path
        Where their ``<nb>.provenance.json`` records lie.

    Returns
    -------
    list of str
        ``names`` in that order.
    """
    def last_total(name):
        try:
            return float(json.loads(
                (results_dir / f"{name}.provenance.json").read_text())["total"])
        except (OSError, ValueError, KeyError, TypeError):
            return float("inf")

    names = list(names if names is not None else paths.notebook_names())
    return sorted(names, key=lambda n: (-last_total(n), n))


def main(argv=None) -> int:
    """``python -m nite.pipeline.build params|execute NB|verdict|quick|order``.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default: the command line).

    Returns
    -------
    int
        0 done; for ``verdict`` the recorded verdict; 2 an error (one line); 130 stopped.
    """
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
        elif ns.cmd == "order":
            print(" ".join(longest_first()))
        return 0
    except KeyboardInterrupt as exc:       # Interrupted (SIGINT, SIGTERM) or a plain one
        print(f"build: stopped by {str(exc) or 'SIGINT'}; the last good outputs are kept",
              file=sys.stderr)
        return 130
    except (NiteError, OSError, ImportError) as exc:
        what = "build"
        if ns.cmd == "params":
            what = "make section" if section is not None else "make report"
        if isinstance(exc, OSError):
            line = _os_error_line(exc)
        elif isinstance(exc, ImportError):
            line = _not_installed(exc)
        else:
            line = str(exc)
        tail = "; nothing ran" if ns.cmd == "params" and section is not None else ""
        print(f"{what}: error: {line}{tail}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
