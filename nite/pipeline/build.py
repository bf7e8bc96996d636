"""Executing the notebooks: papermill on the project's own kernel, staged, locked, timed.

``make report`` and ``make section`` call this module's driver (``python -m
nite.pipeline.build report|section``), which

1. takes the build lock (:data:`~nite.pipeline.paths.LOCK`, ``fcntl.flock``): a second build
   in the same checkout waits, saying for whom; the kernel releases the lock when the
   holder dies, however it dies, so a lock is never stale;
2. removes what an interrupted build left (temporary files, ``.running`` notebooks, staging
   folders) and finishes a promotion a crash cut short, and says so;
3. writes each notebook's parameters to ``build/params/<nb>.json`` (touched only when they
   change: make re-executes exactly what changed) — for ``section`` the ``NB`` and
   ``PARAMS`` make passed as data in the environment (``NITE_NB``, ``NITE_PARAMS``), checked
   by :func:`nite.pipeline.parameters.parse_params`;
4. starts a warm zygote (:mod:`nite.pipeline.warmkernel`) at once, and stops it (and the
   watcher below) again when a dry run of make finds no notebook to execute: the
   notebooks' kernels are forks of one process that has imported the science and loaded
   the compiled simulation kernel once. Beside it a watcher (``python -m
   nite.pipeline.report --watch``) renders each executed notebook's share of the report's
   HTML into ``build/html/`` as soon as it appears. ``NITE_WARM_KERNEL=0`` starts neither
   (cold kernels; the report step renders what no stored part covers);
   ``NITE_REPORT_PARTS=0`` starts the zygote but no watcher;
5. runs ``make reports/report.html`` in a clean environment (no command-line variables
   reach it) in its own process group, and on SIGINT/SIGTERM stops it, the notebooks'
   kernels and their workers, and cleans up. Make starts the notebooks longest last run
   first (:func:`longest_first`), so that with ``-j2`` both slots finish together.

``python -m nite.pipeline.build execute NB`` (what make runs per notebook) executes
``notebooks/NB.ipynb`` with papermill; the notebook writes its figures and results into
``build/staging/NB/``, and only when it has succeeded are they promoted, file by file with
atomic renames, into ``reports/figures``, ``reports/results`` and ``build/executed``. A
failed notebook leaves those folders exactly as they were (its partial run goes to
``build/failed/NB/``). The executed notebook carries the time split of its run in
``metadata.nite.phases`` (see :func:`phases`).

The kernel is always this interpreter: a kernelspec ``nite-venv`` pointing at
``sys.executable`` is written under ``build/jupyter`` and put first on ``JUPYTER_PATH``, so
whatever kernels the machine has registered, the notebooks run on the project's environment
(and import this checkout's ``nite``).
"""

from __future__ import annotations

import signal

if __name__ == "__main__":
    # Ctrl-C while the driver is still importing: it ends as a SIGINT ends a program (make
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
import subprocess
import sys
import time
from pathlib import Path

from ..errors import NiteError
from . import paths
from .parameters import check_params, parse_params

__all__ = ["KERNEL_NAME", "ensure_kernel", "parse_params", "write_params", "execute",
           "build_lock", "clean_debris", "stop_orphaned_build", "phases", "digest",
           "longest_first", "execution_seconds", "manifest_path", "output_problems",
           "verify_outputs", "read_verdict", "render_step", "missing_modules",
           "os_error_line", "main"]

KERNEL_NAME = "nite-venv"
JUPYTER_DIR = paths.JUPYTER
PROMOTE_PLAN = "PROMOTE.json"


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


def ensure_kernel(jupyter_dir: Path = JUPYTER_DIR) -> str:
    """Write the ``nite-venv`` kernelspec for this interpreter and put it first on the path."""
    kdir = jupyter_dir / "kernels" / KERNEL_NAME
    kdir.mkdir(parents=True, exist_ok=True)
    # nite.pipeline.warmkernel is ipykernel_launcher itself (it execs it) unless the build
    # driver runs a warm zygote, which then forks the kernel
    spec = {"argv": [sys.executable, "-m", "nite.pipeline.warmkernel", "-f",
                     "{connection_file}", "--IPKernelApp.log_level=ERROR"],
            "display_name": "nite (project venv)", "language": "python",
            "env": {"PYTHONHASHSEED": "0"}}
    path = kdir / "kernel.json"
    text = json.dumps(spec, indent=1)
    if not path.exists() or path.read_text() != text:
        _write_atomic(path, text)
    os.environ["JUPYTER_PATH"] = os.pathsep.join(
        [str(jupyter_dir)] + [p for p in os.environ.get("JUPYTER_PATH", "").split(os.pathsep)
                              if p and p != str(jupyter_dir)])
    return KERNEL_NAME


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


def os_error_line(exc: OSError) -> str:
    """An ``OSError`` as one line with the fix: a full disk, a folder or file this user may
    not write, a read-only file system."""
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


def write_params(notebook: str, text_or_params, params_dir: Path = paths.PARAMS) -> Path:
    """Store ``notebook``'s parameters (PARAMS text or a dict, checked) in
    ``params_dir/<notebook>.json``, touching the file only when they change."""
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


# ---- moving files into place --------------------------------------------------------------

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
    crash half-way is finished by :func:`clean_debris` on the next run: every staged file
    was complete before the first rename, so rolling forward is always safe. The executed
    notebook (make's target) is the last file moved."""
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
    """What to move where: the figures, the results, the manifest (when given: written
    into the stage by :func:`_write_manifest`) and last the executed notebook."""
    plan = []
    for sub, dest in (("figures", figures), ("results", results)):
        for f in sorted((stage / sub).glob("*")):
            if f.is_file() and not f.name.endswith(".tmp"):
                plan.append((f, dest / f.name))
    if manifest is not None:
        plan.append((stage / "manifest.json", manifest))
    plan.append((stage / executed.name, executed))
    return plan


# ---- what a notebook wrote: its manifest, verified before make trusts an output --------------

def manifest_path(notebook: str, out_dir: Path | None = None) -> Path:
    """``build/manifests/<nb>.json`` (beside ``out_dir``'s executed folder when given)."""
    base = paths.MANIFESTS if out_dir is None else Path(out_dir).parent / "manifests"
    return base / f"{notebook}.json"


def _write_manifest(stage: Path, notebook: str, plan) -> None:
    """Record each file the promotion will put in place, with its sha256, in the stage
    (promoted with them, atomically, before the executed notebook)."""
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


def output_problems(notebook: str) -> list[str]:
    """What is wrong with ``notebook``'s last outputs (the default folders): empty when its
    executed notebook, results and figures are all there as its manifest records them, or
    when it has never been executed (make executes it anyway).

    Each problem is a short phrase: ``reports/results/03_theorem.json is missing``,
    ``build/executed/03_theorem.ipynb is corrupt (not JSON)``, ``reports/figures/fig09.json
    is not what the build wrote``, ``no record of what it wrote``.
    """
    executed = paths.EXECUTED / f"{notebook}.ipynb"
    mpath = manifest_path(notebook)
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


def _make_stale(path: Path) -> None:
    """Make ``path`` older than anything (make then remakes it); its content stays."""
    with contextlib.suppress(FileNotFoundError):
        os.utime(path, ns=(0, 0))


def verify_outputs(names, say=print) -> list[str]:
    """Before make decides what is up to date: every notebook whose outputs are missing or
    corrupt (:func:`output_problems`) is made to re-execute (its executed notebook made
    stale; nothing is deleted), with one line each saying what was found. Returns those
    notebooks."""
    redo = []
    for name in names:
        problems = output_problems(name)
        if problems:
            _make_stale(paths.EXECUTED / f"{name}.ipynb")
            say(f"build: {name}: {'; '.join(problems)[:400]}: re-executing it")
            redo.append(name)
    return redo


# ---- the verdict: the report's checks, recorded with the report ------------------------------

def read_verdict() -> dict | None:
    """The recorded verdict (``build/verdict.json``) if it belongs to the report as it is
    now (its digest matches), else None."""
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


def _record_verdict(rc: int) -> None:
    """After the report step: its exit status beside the report's digest (removed instead
    when the step was stopped, so that the next build renders again)."""
    paths.VERDICT.parent.mkdir(parents=True, exist_ok=True)
    if rc >= 128 or not paths.REPORT_HTML.exists():
        paths.VERDICT.unlink(missing_ok=True)
        return
    _write_atomic(paths.VERDICT, json.dumps({
        "rc": rc, "html": _sha256(paths.REPORT_HTML),
        "run": os.environ.get(_RUN_ENV, ""),
        "written": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")}) + "\n")


#: the build run's id, in the environment of the inner make (the report step records it)
_RUN_ENV = "NITE_BUILD_RUN"


def render_step(argv) -> int:
    """``make``'s report rule: the report step (forked from the warm zygote when there is
    one, else in this process), its exit status recorded as the report's verdict."""
    from .warmkernel import launch

    rc = launch(list(argv), mode="report", cold=False)
    if rc is None:
        from . import report

        rc = report.main(list(argv))
    _record_verdict(int(rc))
    return int(rc)


# ---- the lock and the debris -----------------------------------------------------------

@contextlib.contextmanager
def build_lock(lock: Path = paths.LOCK, wait: bool = True):
    """Hold the build lock for the block (``fcntl.flock``; released by the kernel when this
    process ends, so it is never stale). A second build waits, saying which process it
    waits for; with ``wait=False`` it raises instead.

    Raises
    ------
    NiteError
        ``wait=False`` and another build holds the lock.
    """
    import fcntl

    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except PermissionError as exc:
        owner = ""
        with contextlib.suppress(OSError, KeyError, ImportError):
            import pwd

            owner = f", owned by {pwd.getpwuid(lock.stat().st_uid).pw_name}"
        raise NiteError(f"cannot open the build lock {_shown(lock)} ({exc.strerror}{owner}): "
                        f"remove it (rm -f '{_shown(lock)}') or build as its owner") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            if not wait:
                raise NiteError(f"another build (pid {holder}) is running in this checkout: "
                                "wait for it to finish") from None
            print(f"build: waiting for another build (pid {holder}) to finish",
                  file=sys.stderr, flush=True)
            fcntl.flock(fd, fcntl.LOCK_EX)
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        os.close(fd)


def _debris() -> list[Path]:
    found = []
    for d, patterns in ((paths.EXECUTED, (".*.running.ipynb", ".*.tmp")),
                        (paths.REPORTS, (".*.tmp*", "*.tmp")),
                        (paths.FIGURES, (".*.tmp", "*.tmp")),
                        (paths.RESULTS, (".*.tmp", "*.tmp")),
                        (paths.PARAMS, (".*.tmp",)),
                        (paths.MANIFESTS, (".*.tmp",)),
                        (paths.BUILD, (".verdict.json.*.tmp",))):
        if d.is_dir():
            for pat in patterns:
                found += [p for p in d.glob(pat) if p.is_file()]
    return sorted(set(found))


def clean_debris(say=print) -> list[str]:
    """Remove what an interrupted build left behind, finishing a cut-short promotion; call
    it holding the lock. Returns (and says) what it did."""
    done = []
    if paths.STAGING.is_dir():
        for stage in sorted(p for p in paths.STAGING.iterdir() if p.is_dir()):
            if (stage / PROMOTE_PLAN).exists():
                n = _finish_promotion(stage)
                done.append(f"finished promoting {stage.name} ({n} files)")
            else:
                shutil.rmtree(stage, ignore_errors=True)
                done.append(f"removed the unfinished run {stage.relative_to(paths.ROOT)}")
    for p in _debris():
        p.unlink(missing_ok=True)
        done.append(f"removed {p.relative_to(paths.ROOT)}")
    if done:
        say("build: an interrupted build left debris: " + "; ".join(done))
    return done


# ---- the time split ----------------------------------------------------------------------

def _epoch(iso) -> float | None:
    if not iso:
        return None
    t = _dt.datetime.fromisoformat(str(iso).replace("Z", "+00:00"))
    if t.tzinfo is None:                  # papermill writes UTC without a zone
        t = t.replace(tzinfo=_dt.UTC)
    return t.timestamp()


def _process_start() -> float:
    """When this process started (Linux: /proc; elsewhere: when this module was imported)."""
    try:
        ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        btime = next(int(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                     if line.startswith("btime"))
        return btime + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return _IMPORTED


_IMPORTED = time.time()


def _step_start() -> float:
    """When this build step started: this process's start, or, for a step forked by the
    warm zygote, that of the ``build execute`` process make started (``NITE_PROCESS_START``,
    set by it)."""
    try:
        return float(os.environ["NITE_PROCESS_START"])
    except (KeyError, ValueError):
        return _process_start()


def phases(nb, t_start: float, t_call: float, t_done: float) -> dict:
    """Where one notebook's execution spent its time, in seconds.

    * ``startup``: the build process, from its start to calling papermill (Python and the
      imports of papermill/nbformat);
    * ``kernel_start``: papermill's call to the first cell starting (kernel launch and
      handshake);
    * ``imports``: the set-up cell, the first code cell after the parameters (the
      notebook's imports and set-up, and whatever else it runs: in some notebooks the first
      simulations; numba loads or compiles a kernel on first use, in whichever cell calls
      the simulator first);
    * ``cells``: every other cell and the gaps between cells;
    * ``shutdown``: the last cell's end to papermill returning (kernel shutdown, writing).

    ``kernel_start + imports + cells + shutdown`` is the step's execution, papermill's call
    to its return (what the build prints as "executed NB in ... s").

    Papermill's per-cell ``metadata.papermill.start_time``/``duration`` are the source.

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
        # the cell's first line that simulates, else the first that does something (not
        # an import or a comment)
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


# ---- executing one notebook ----------------------------------------------------------------

def _children(pid: int) -> list[int]:
    """The direct children of ``pid`` (Linux /proc; empty elsewhere)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _kernels() -> list[int]:
    """The kernels this process started: children running ``ipykernel_launcher``, or the
    kernelspec's launcher (``nite.pipeline.warmkernel``), which stops its forked kernel when
    it is stopped (it forwards SIGTERM; killed, the zygote kills the kernel's group)."""
    out = []
    for child in _children(os.getpid()):
        try:
            cmd = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"ipykernel_launcher" in cmd or b"nite.pipeline.warmkernel\0-f" in cmd:
            out.append(child)
    return out


def _stop_kernels() -> None:
    """Stop the kernels this process started, with their workers: jupyter starts each
    kernel in its own session, so its process group is the kernel and what it spawned.
    Other children of this process are left alone."""
    kernels = _kernels()
    if not kernels:
        return
    for child in kernels:
        with contextlib.suppress(OSError):
            os.killpg(child, signal.SIGTERM)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and any(Path(f"/proc/{k}").exists() for k in kernels):
        time.sleep(0.1)
        for k in kernels:
            with contextlib.suppress(ChildProcessError, OSError):
                os.waitpid(k, os.WNOHANG)
    for child in kernels:
        with contextlib.suppress(OSError):
            os.killpg(child, signal.SIGKILL)


def _kernel_environ(base) -> dict:
    """What :func:`execute` adds to ``base`` for its kernels: batch mode (no interactive
    widgets), the project root, and this checkout first on ``PYTHONPATH``."""
    here = str(paths.PACKAGE.parents[1])
    return {"NITE_BATCH": "1", "NITE_ROOT": str(paths.ROOT),
            "PYTHONPATH": os.pathsep.join([here] + [q for q in base.get("PYTHONPATH", "").split(
                os.pathsep) if q and q != here])}


def _zygote_environ(base) -> dict:
    """The environment of a kernel as Jupyter would start it for :func:`execute`: ``base``
    with :func:`_kernel_environ`, the kernelspec's ``PYTHONHASHSEED`` and ipykernel's
    matplotlib backend (both read when the zygote imports, before any kernel exists)."""
    env = {**base, **_kernel_environ(base), "PYTHONHASHSEED": "0"}
    env.setdefault("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    return env


def _rel(path: Path, start: Path) -> str:
    """``path`` relative to ``start`` when both lie in the checkout (a recorded path then
    does not depend on where the checkout is), else absolute."""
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

        from .kernelclient import HandshakeKernelManager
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
    kernel = ensure_kernel()
    os.environ.update(_kernel_environ(os.environ))
    t_start, t_call = _step_start(), time.time()
    try:
        with _signals_interrupt():
            pm.execute_notebook(str(src), str(staged_nb), parameters=run, kernel_name=kernel,
                                cwd=str(src.parent), progress_bar=False, log_output=False,
                                execution_timeout=timeout,
                                # ready at the kernel's handshake, not after 0.2 s of silence
                                kernel_manager_class=HandshakeKernelManager,
                                # every cell has run and the notebook is written: a
                                # graceful shutdown only waits (about 3 s a notebook here)
                                shutdown_kernel="immediate")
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
                                manifest_path(notebook, out_dir))
            _write_manifest(stage, notebook, plan)
    except BaseException as exc:          # a full disk, an interrupt: nothing was promoted
        shutil.rmtree(stage, ignore_errors=True)
        if isinstance(exc, OSError):
            raise NiteError(f"notebook {notebook} ran, but its outputs could not be written: "
                            f"{os_error_line(exc)}") from None
        raise
    try:
        with _signals_interrupt():
            _promote(stage, plan)
    except OSError as exc:
        # the plan stays in the stage: the next build finishes the promotion (every file
        # in it is complete), once the folder can be written
        raise NiteError(f"notebook {notebook} ran, but its outputs could not be put in "
                        f"place: {os_error_line(exc)}") from None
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
NOTEBOOK_MODULES = ("papermill", "nbformat", "nbconvert", "ipykernel", "jupyter_client")


def _not_installed(exc: ImportError) -> str:
    name = getattr(exc, "name", None) or str(exc)
    return (f"the environment lacks {name} ({sys.executable}): run make install "
            "(it reinstalls .venv from requirements.lock)")


def missing_modules(names=NOTEBOOK_MODULES) -> list[str]:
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


# ---- the driver: make report / make section -----------------------------------------------

def _clean_env() -> dict:
    """The environment without make's command-line variables (``MAKEFLAGS`` carries them
    into sub-makes) and without NB/PARAMS."""
    drop = {"MAKEFLAGS", "MFLAGS", "MAKEOVERRIDES", "MAKELEVEL", "MAKE_TERMOUT",
            "MAKE_TERMERR", "NB", "PARAMS", "NITE_NB", "NITE_PARAMS"}
    return {k: v for k, v in os.environ.items() if k not in drop}


#: the process group of the running inner make, so that a build whose driver died without
#: cleaning up (SIGKILL, the OOM killer, a closed terminal) can be stopped by the next one
_GROUP_FILE = paths.BUILD / "build.pgid"


def _group_members(pgid: int) -> list[int]:
    """Live processes of process group ``pgid`` that belong to a nite build (make, the
    pipeline's modules, a kernel): a recycled group id of someone else's is left alone."""
    out = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            stat = (proc / "stat").read_text()
            cmd = (proc / "cmdline").read_bytes()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[-1].split()
        if len(fields) > 2 and fields[2] == str(pgid) and (
                b"nite.pipeline" in cmd or b"ipykernel" in cmd or cmd.startswith(b"make")
                or b"/make\0" in cmd):
            out.append(int(proc.name))
    return out


def stop_orphaned_build(say=print) -> bool:
    """Stop the inner build of a driver that died without cleaning up (call it holding the
    lock: no live driver owns that build then). Returns whether there was one."""
    try:
        pgid = int(_GROUP_FILE.read_text())
    except (OSError, ValueError):
        return False
    members = _group_members(pgid)
    if members:
        say(f"build: stopping a build whose driver died (process group {pgid}, "
            f"{len(members)} processes)")
        for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
            with contextlib.suppress(OSError):
                os.killpg(pgid, sig)
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and _group_members(pgid):
                time.sleep(0.1)
            if not _group_members(pgid):
                break
    _GROUP_FILE.unlink(missing_ok=True)
    return bool(members)


def _run_make(target: str, jobs: int, make_vars: list[str]) -> int:
    """``make target`` in its own process group; SIGINT/SIGTERM stop the whole group."""
    cmd = [os.environ.get("NITE_MAKE", "make"), "--no-print-directory", f"-j{jobs}",
           "-C", str(paths.ROOT), *make_vars, target]
    got = []

    def forward(signum, frame):
        got.append(signum)
        with contextlib.suppress(OSError):
            os.killpg(proc.pid, signal.SIGTERM)

    old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        proc = subprocess.Popen(cmd, env=_clean_env(), start_new_session=True)
        _GROUP_FILE.write_text(str(proc.pid))
        while True:
            try:
                rc = proc.wait()
                break
            except InterruptedError:   # pragma: no cover - PEP 475 retries for us
                continue
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _GROUP_FILE.unlink(missing_ok=True)
    if got:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:            # the group's last members exiting
            try:
                os.killpg(proc.pid, 0)
            except OSError:
                break
            time.sleep(0.1)
        with contextlib.suppress(OSError):
            os.killpg(proc.pid, signal.SIGKILL)
        clean_debris(say=lambda m: print(m, file=sys.stderr))
        name = signal.Signals(got[0]).name
        print(f"build: stopped by {name}; the last good outputs are kept", file=sys.stderr)
        return 128 + got[0]
    return rc


def _restore_params(before: dict) -> None:
    """After a failed build, put back the parameters of every notebook that did not run to
    the end (its executed notebook is older than its parameters), so the next build does
    not re-execute a notebook whose last good outputs are still in place."""
    for name, (body, mtime) in before.items():
        pf = paths.PARAMS / f"{name}.json"
        done = paths.EXECUTED / f"{name}.ipynb"
        if pf.exists() and pf.read_bytes() != body and (
                not done.exists() or done.stat().st_mtime_ns < pf.stat().st_mtime_ns):
            tmp = pf.with_name(f".{pf.name}.{os.getpid()}.tmp")
            tmp.write_bytes(body)
            os.utime(tmp, ns=(mtime, mtime))
            tmp.replace(pf)


def _notebooks_to_run(make_vars: list[str]) -> int:
    """How many notebooks ``make reports/report.html`` would execute (``make -n``; 1 when
    that cannot be told).

    When the environment's stamp (``STAMP=`` in ``make_vars``) lies in a ``.venv`` that
    links to another checkout's environment, the dry run is told not to remake it
    (``make -o``): its recipe only says it will not re-install from here and leaves the stamp
    as it is, so the real make executes nothing on its account, but a dry run, which cannot
    know that, listed every notebook (every build said it was executing all of them)."""
    old = []
    for var in make_vars:
        name, _, value = var.partition("=")
        if name == "STAMP" and value:
            stamp = Path(value) if Path(value).is_absolute() else paths.ROOT / value
            if stamp.parent.is_symlink():
                old = ["-o", value]
    cmd = [os.environ.get("NITE_MAKE", "make"), "--no-print-directory", "-n", "-C",
           str(paths.ROOT), *old, *make_vars, "reports/report.html"]
    try:
        out = subprocess.run(cmd, env=_clean_env(), capture_output=True, text=True,
                             timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        return 1
    return out.count("nite.pipeline.build execute")


def _warm_wanted() -> bool:
    """Whether builds fork their kernels from a warm zygote (``NITE_WARM_KERNEL`` not 0)."""
    return os.environ.get("NITE_WARM_KERNEL", "1") != "0"


def _warm_kernels() -> contextlib.ExitStack:
    """A warm zygote (:mod:`nite.pipeline.warmkernel`) for the notebooks make will run, and
    beside it the report's parts rendered as they finish (:func:`_report_parts`), unless
    ``NITE_WARM_KERNEL`` is ``0``: started at once, before the build has found out whether
    it will run any notebook (the zygote's warm-up, about 4 s, is the first notebooks'
    wait; the dry run of make that answers takes a quarter of a second). The caller closes
    the stack when no notebook will run, and in any case after make."""
    stack = contextlib.ExitStack()
    if _warm_wanted():
        from .warmkernel import Zygote

        stack.enter_context(Zygote(_zygote_environ(_clean_env())))
        stack.enter_context(_report_parts())
    return stack


#: report.WATCH_ENV (not imported: the report module's imports would delay the driver)
_WATCH_ENV = "NITE_REPORT_WATCHER"


@contextlib.contextmanager
def _report_parts():
    """The report's parts rendered while the notebooks run (``nite.pipeline.report
    --watch``: each executed notebook's share of the HTML as soon as it is there; the
    report step then finds them ready); stopped on exit. ``NITE_REPORT_PARTS=0``: not."""
    if os.environ.get("NITE_REPORT_PARTS") == "0":
        yield
        return
    proc = subprocess.Popen([sys.executable, "-m", "nite.pipeline.report", "--watch"],
                            env=_clean_env(), stdin=subprocess.DEVNULL, cwd=str(paths.ROOT),
                            start_new_session=True)
    os.environ[_WATCH_ENV] = str(proc.pid)        # what the report step waits for
    try:
        yield
    finally:
        del os.environ[_WATCH_ENV]
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _drive(cmd: str, jobs: int, make_vars: list[str]) -> int:
    names = paths.notebook_names()
    section = None
    if cmd == "section":
        nb = os.environ.get("NITE_NB", "")
        if not nb:
            raise NiteError(f"give NB=<notebook>, one of: {', '.join(names)}")
        section = paths.check_notebook(nb)
        params = parse_params(section, os.environ.get("NITE_PARAMS", ""))
    missing = missing_modules()
    if missing:
        raise NiteError(f"the environment lacks {', '.join(missing)} ({sys.executable}): "
                        "run make install (it reinstalls .venv from requirements.lock)")
    say = lambda m: print(m, file=sys.stderr)          # noqa: E731
    with build_lock():
        stop_orphaned_build(say=say)
        with _warm_kernels() as zygote:
            clean_debris(say=say)
            before = {}
            for name in names:                  # everything else runs with its defaults
                pf = paths.PARAMS / f"{name}.json"
                if pf.exists():
                    before[name] = (pf.read_bytes(), pf.stat().st_mtime_ns)
                write_params(name, params if name == section else {})
            verify_outputs(names, say=say)
            if paths.REPORT_HTML.exists() and read_verdict() is None:
                say(f"build: {_shown(paths.REPORT_HTML)} has no recorded verdict of its "
                    "checks (or changed since): rendering it again")
                _make_stale(paths.REPORT_HTML)
            run_id = f"{os.getpid()}-{time.time_ns()}"
            os.environ[_RUN_ENV] = run_id
            to_run = _notebooks_to_run(make_vars)
            if to_run:
                print(f"build: executing {to_run} notebook{'s' * (to_run > 1)}, {jobs} at a "
                      "time (a first build in a fresh checkout also compiles the "
                      "simulators: minutes)", file=sys.stderr)
            elif _warm_wanted():
                zygote.close()
            _ran[0] = True
            rc = _run_make("reports/report.html", jobs, make_vars)
            os.environ.pop(_RUN_ENV, None)
        if rc != 0:
            _restore_params(before)
        rc = _verdict(rc, run_id)
    if rc == 0 and section:
        shown = " ".join(f"{k}={v!r}" for k, v in params.items()) or "its defaults"
        print(f"section {section} ran with: {shown[:300]} (its checks show n/a; plain "
              "'make report' restores the defaults)")
    return rc


def _verdict(make_rc: int, run_id: str) -> int:
    """The build's exit status: the report step's verdict when it ran in this build (0 all
    pass, 1 a check failed or is missing, 2 an error), else, when make had nothing to do,
    the verdict recorded with the report as it is (a failure stays a failure until a
    build makes it pass); 2 when a notebook failed; a signal's 128 + n as it is."""
    if make_rc >= 128:
        return make_rc
    rec = read_verdict()
    if rec is not None and rec.get("run") == run_id:
        return min(int(rec["rc"]), 2) if rec["rc"] else 0
    if make_rc != 0:
        return 2                              # a notebook (or the set-up) failed
    if rec is None:
        print(f"build: {_shown(paths.REPORT_HTML)} has no recorded verdict: run make report "
              "again (it renders the report and its checks)", file=sys.stderr)
        return 2
    if rec["rc"]:
        print(f"build: nothing changed since {_shown(paths.REPORT_HTML)} was rendered "
              f"({rec.get('written', '?')}), and its checks failed then (exit {rec['rc']}): "
              "make check lists them; make report exits non-zero until they pass",
              file=sys.stderr)
        return min(int(rec["rc"]), 2)
    return 0


def execution_seconds(prov: dict) -> float:
    """A notebook's execution from its provenance record (``<nb>.provenance.json``), as the
    build printed it ("executed NB in ... s"): its ``total`` less the wait before it started
    (``phases["startup"]``, which only the first notebooks of a build have).

    Raises
    ------
    KeyError, TypeError, ValueError, AttributeError
        The record holds no such numbers.
    """
    return float(prov["total"]) - float((prov.get("phases") or {}).get("startup", 0.0))


def longest_first(names=None, results_dir: Path = paths.RESULTS) -> list[str]:
    """The notebooks in the order make should start them: the longest last run first (its
    :func:`execution_seconds`), a notebook never run before ahead of all, ties by name.
    With ``-j2`` the two slots then finish together instead of one waiting for a long
    notebook started last (longest processing time first)."""
    def last_total(name):
        try:
            return execution_seconds(json.loads(
                (results_dir / f"{name}.provenance.json").read_text()))
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return float("inf")

    names = list(names if names is not None else paths.notebook_names())
    return sorted(names, key=lambda n: (-last_total(n), n))


def digest(root: Path = paths.REPORTS) -> dict[str, str]:
    """``{relative path: sha256}`` of every file under ``root`` (to compare two builds)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def main(argv=None) -> int:
    import argparse

    # from here on Ctrl-C is Python's KeyboardInterrupt, caught below: one line, exit 130
    signal.signal(signal.SIGINT, signal.default_int_handler)

    ap = argparse.ArgumentParser(prog="python -m nite.pipeline.build")
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("execute", help="execute one notebook (what make runs)")
    e.add_argument("notebook")
    e.add_argument("--quick", action="store_true")
    for name in ("report", "section"):
        d = sub.add_parser(name, help=f"make {name}: lock, clean up, run make")
        d.add_argument("-j", "--jobs", type=int, default=os.cpu_count() or 1)
        d.add_argument("make_vars", nargs="*", help="BIN=... STAMP=... for the inner make")
    q = sub.add_parser("quick", help="every notebook in quick mode into a build/ folder")
    q.add_argument("folder", nargs="?", default=str(paths.BUILD / "quick"))
    sub.add_parser("order", help="the notebooks, longest last run first (for make)")
    r = sub.add_parser("render", help="the report step (what make runs), its verdict recorded")
    r.add_argument("report_args", nargs=argparse.REMAINDER)
    g = sub.add_parser("digest", help="sha256 of every file under reports/ (JSON)")
    g.add_argument("--against", default=None, help="a digest file: list what differs")
    ns = ap.parse_args(argv)
    try:
        if ns.cmd == "execute":
            paths.check_notebook(ns.notebook)
            if os.environ.get("NITE_ZYGOTE") and not os.environ.get("NITE_IN_ZYGOTE"):
                # the step itself runs in a fork of the warm zygote (papermill imported)
                from .warmkernel import launch

                os.environ["NITE_IN_ZYGOTE"] = "1"
                os.environ.setdefault("NITE_PROCESS_START", repr(_process_start()))
                rc = launch([ns.notebook, *(["--quick"] if ns.quick else [])], mode="execute")
                del os.environ["NITE_IN_ZYGOTE"]
                if rc is not None:
                    return rc
            pf = paths.PARAMS / f"{ns.notebook}.json"
            params = json.loads(pf.read_text() or "{}") if pf.exists() else {}
            execute(ns.notebook, params, quick=ns.quick)
            return 0
        if ns.cmd == "quick":
            out = paths.output_dir(ns.folder, "quick build folder")
            with build_lock():
                for name in paths.notebook_names():
                    execute(name, quick=True, out_dir=out / "executed",
                            results_dir=out / "results", figures_dir=out / "figures")
            return 0
        if ns.cmd == "order":
            print(" ".join(longest_first()))
            return 0
        if ns.cmd == "render":
            return render_step(ns.report_args)
        if ns.cmd == "digest":
            now = digest()
            if ns.against is None:
                print(json.dumps(now, indent=1, sort_keys=True))
                return 0
            then = json.loads(Path(ns.against).read_text())
            differ = sorted(k for k in set(now) | set(then) if now.get(k) != then.get(k))
            for k in differ:
                print(f"differs: {k}")
            print(f"digest: {len(now) - len([k for k in differ if k in now])} of {len(now)} "
                  "files identical")
            return 1 if differ else 0
        vars_ok = [v for v in ns.make_vars if v.split("=", 1)[0] in ("BIN", "STAMP")]
        return _drive(ns.cmd, max(1, ns.jobs), vars_ok)
    except KeyboardInterrupt as exc:       # Interrupted (SIGINT, SIGTERM) or a plain one
        print(f"build: stopped by {str(exc) or 'SIGINT'}; the last good outputs are kept",
              file=sys.stderr)
        return 130
    except (NiteError, OSError, ImportError) as exc:
        what = f"make {ns.cmd}" if ns.cmd in ("report", "section") else "build"
        if isinstance(exc, OSError):
            line = os_error_line(exc)
        elif isinstance(exc, ImportError):
            line = _not_installed(exc)
        else:
            line = str(exc)
        tail = "; nothing ran" if ns.cmd == "section" and not _ran[0] else ""
        print(f"{what}: error: {line}{tail}", file=sys.stderr)
        return 2
    return 0


#: whether the driver has started make (a section's error then is not "nothing ran")
_ran = [False]


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
