"""The build's Python steps, ``python -m nite.pipeline.build STEP``: make decides which run,
and none of them runs make.

``params``, first, every time: checks the section asked for (``make section`` passes NB and
PARAMS as data, in ``NITE_NB``/``NITE_PARAMS``), removes what an interrupted build left,
writes each ``build/params/NB.json`` atomically and only when it changes (so make re-executes
exactly what changed), touches it when the notebook's outputs are missing or corrupt (against
its manifest), and touches ``build/render.stamp`` when the report's verdict is not its own.
``execute NB``: papermill's stock ``execute_notebook`` on the standard ``python3`` kernel.
``verdict``, the last recipe of ``make report``/``make section``: exits with the status the
report step recorded (``build/verdict.json``), printing its line when it is a failure.

Hand-written, as papermill has no transaction and jupyter_client stops a kernel but not its
workers: the notebook writes into ``build/staging/NB/``, and only a run that succeeds is
promoted, by renames, into ``reports/`` and last ``build/executed/NB.ipynb`` (make's
target); a failed run goes to ``build/failed/NB/``; SIGINT/SIGTERM stop the kernel's process
group and remove the stage. Builds in one checkout are serialised with :mod:`filelock`:
``params`` holds the build lock, each ``execute`` its notebook's, and debris is removed only
under the lock of the notebook it belongs to.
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
import logging
import os
import re
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

from ..errors import NiteError, missing_package, write_failure
from . import paths
from .parameters import check_params, parse_params

__all__ = ["KERNEL_NAME", "parse_params", "execute", "phases", "longest_first", "stopped_by",
           "read_verdict", "main"]

#: the standard kernelspec every Jupyter has; run from the venv it is the venv's ipykernel
KERNEL_NAME = "python3"
#: what the notebooks need beyond the library (the ``notebooks`` extra)
NOTEBOOK_MODULES = ("papermill", "nbformat", "nbconvert", "ipykernel", "jupyter_client",
                    "filelock")
PROMOTE_PLAN = "PROMOTE.json"
#: when this module was imported: the "startup" phase runs from here to papermill's call
_IMPORTED = time.time()


def _on_signal(signum, frame):
    raise KeyboardInterrupt(signal.Signals(signum).name)


def stopped_by(exc: KeyboardInterrupt) -> signal.Signals:
    """The signal a KeyboardInterrupt stands for: the one :func:`_signals_interrupt` named,
    else SIGINT (Python's own)."""
    return signal.Signals[str(exc)] if str(exc) in ("SIGINT", "SIGTERM") else signal.SIGINT


@contextlib.contextmanager
def _signals_interrupt():
    """Within the block SIGTERM, like SIGINT, raises KeyboardInterrupt (naming the signal) so
    that the step stops and cleans up (signals reach only the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _shown(path: Path) -> str:
    """``path`` relative to the checkout when it lies inside, else as it is."""
    with contextlib.suppress(ValueError):
        return str(Path(path).relative_to(paths.ROOT))
    return str(path)


def _line(exc: BaseException) -> str:
    """An error as one line; a missing package or a failed write names its fix."""
    known = exc if isinstance(exc, NiteError) else missing_package(exc) or write_failure(exc)
    return str(known or exc)


@contextlib.contextmanager
def _lock(notebook: str | None = None, wait: bool = True):
    """Hold the build lock, or ``notebook``'s (a :class:`filelock.FileLock`); when another
    process holds it, wait, saying so in one line, or (``wait=False``) raise a NiteError."""
    from filelock import FileLock, Timeout

    lock = paths.LOCKS / f"{paths.notebook_path(notebook).stem}.lock" if notebook else paths.LOCK
    what = f"another build executing {notebook}" if notebook else "another build"
    lock.parent.mkdir(parents=True, exist_ok=True)
    fl = FileLock(lock)
    try:
        held = fl.acquire(timeout=0)
    except Timeout:
        if not wait:
            raise NiteError(f"{what} is running in this checkout ({_shown(lock)} is held): "
                            "wait for it to finish") from None
        print(f"build: waiting for {what} to finish", file=sys.stderr, flush=True)
        held = fl.acquire()
    with held:                                  # released on the way out
        yield


def _clean_debris(names=None, say=print) -> list[str]:
    """Under each notebook's lock (one another build executes now is skipped): finish a cut
    short promotion, remove an unfinished stage and temporary files; say so in one line."""
    staged = {p.name for p in paths.STAGING.glob("*")}
    done = []
    for name in sorted(staged | set(paths.notebook_names() if names is None else names)):
        try:
            with _lock(name, wait=False):
                stage = paths.STAGING / name
                if (stage / PROMOTE_PLAN).exists():
                    done.append(f"finished promoting {name} ({_roll_forward(stage)} files)")
                elif stage.is_dir():
                    shutil.rmtree(stage, ignore_errors=True)
                    done.append(f"removed the unfinished run {_shown(stage)}")
                # temporary names: .<target>.<pid>.tmp, .<target>.tmp, and a figure's
                # .<figure>.tmp.<png|svg|json> (a figure's name is not its notebook's)
                for d in (paths.EXECUTED, paths.RESULTS, paths.PARAMS, paths.MANIFESTS,
                          paths.FIGURES):
                    globs = (".*.tmp", ".*.tmp.*") if d == paths.FIGURES else (f".{name}.*tmp",)
                    for p in sorted({q for g in globs for q in d.glob(g) if q.is_file()}):
                        p.unlink(missing_ok=True)
                        done.append(f"removed {_shown(p)}")
        except NiteError:           # executing now, in another build (or not a notebook's name)
            continue
    if done:
        say("build: an interrupted build left debris: " + "; ".join(done))
    return done


def _plan(stage: Path, notebook: str, executed: Path, results: Path, figures: Path,
          manifest: Path) -> None:
    """Write into the stage its manifest (each destination, the sha256 of what lands there)
    and the plan: figures, results, the manifest, last the executed notebook (make's target)."""
    pairs = [(f, dest / f.name) for sub, dest in (("figures", figures), ("results", results))
             for f in sorted((stage / sub).glob("*")) if f.is_file()]
    pairs.append((stage / executed.name, executed))
    files = [{"path": _shown(d), "sha256": hashlib.sha256(s.read_bytes()).hexdigest(),
              "bytes": s.stat().st_size} for s, d in pairs]
    paths.write_atomic(stage / "manifest.json",
                       json.dumps({"notebook": notebook, "files": files}, indent=1) + "\n")
    pairs.insert(-1, (stage / "manifest.json", manifest))
    paths.write_atomic(stage / PROMOTE_PLAN, json.dumps([[str(s), str(d)] for s, d in pairs]))


def _roll_forward(stage: Path) -> int:
    """Move the staged files as planned, by renames (across file systems shutil copies; a
    copy cut short shows in the manifest's check), and remove the stage. A crash half-way is
    finished by the next build: every staged file was complete before the first move."""
    moved = 0
    for src, dest in json.loads((stage / PROMOTE_PLAN).read_text()):
        if Path(dest).is_dir() and not Path(dest).is_symlink():   # move would go inside it
            raise IsADirectoryError(errno.EISDIR, "is a folder", dest)
        if Path(src).exists():
            Path(dest).parent.mkdir(parents=True, exist_ok=True)
            shutil.move(src, dest)
            moved += 1
    shutil.rmtree(stage, ignore_errors=True)
    return moved


def _output_problems(notebook: str) -> list[str]:
    """What is wrong with a notebook's last outputs, as short phrases; empty when they are as
    its manifest records them, or when it has never been executed."""
    mpath = paths.MANIFESTS / f"{notebook}.json"
    try:
        record = json.loads(paths.read_file(mpath, 1 << 24))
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
            data = paths.read_file(path)
            if hashlib.sha256(data).hexdigest() != sha:
                if path.suffix in (".json", ".ipynb"):
                    json.loads(data)
                problems.append(f"{_shown(path)} is not what the build wrote")
        except ValueError:
            problems.append(f"{_shown(path)} is corrupt (not JSON)")
        except FileNotFoundError:
            problems.append(f"{_shown(path)} is missing")
        except OSError as exc:
            problems.append(f"{_shown(path)} cannot be read ({exc.strerror})")
    return problems


def _prepare(section: str | None = None, section_params: str = "", say=print) -> None:
    """The ``params`` step: check the section (a NiteError when unknown or its parameters are
    bad), clean up, write the parameter files, touch what must be remade."""
    names = paths.notebook_names()
    if section is not None:
        if not section:
            raise NiteError(f"give NB=<notebook>, one of: {', '.join(names)}")
        section = paths.check_notebook(section)
        section_params = parse_params(section, section_params)
    for name in NOTEBOOK_MODULES:                 # looked up, not imported (it is quicker)
        with contextlib.suppress(ImportError, ValueError):
            if importlib.util.find_spec(name):
                continue
        raise missing_package(ModuleNotFoundError(name=name))
    with _lock():
        # a promotion a crash cut short, finished now, lands outputs the report has not shown
        # (one another build holds is left to it, and its stage stays)
        plans = [p.parent for p in paths.STAGING.glob(f"*/{PROMOTE_PLAN}")]
        _clean_debris(names, say=say)
        # a killed report step's temporary report and browser profile, though nothing renders
        gone = [f"{len(g)} in {_shown(Path(folder))}" for folder, prefix in (
            (paths.REPORT_HTML.parent, f".{paths.REPORT_HTML.stem}."),
            (tempfile.gettempdir(), "nite-chromium-")) if (g := paths.remove_dead(folder, prefix))]
        if gone:
            say(f"build: removed what a killed report step left ({', '.join(gone)})")
        finished = any(not stage.exists() for stage in plans)
        params_dir = paths.output_dir(paths.PARAMS, "parameters folder")
        for name in names:
            path = params_dir / f"{name}.json"
            # the section's parameters are checked against its cell here; every other cell
            # when its notebook runs (importing papermill is most of this step's time)
            body = json.dumps(check_params(name, section_params) if name == section else {},
                              sort_keys=True)
            same = False
            with contextlib.suppress(OSError, UnicodeDecodeError):
                same = paths.read_file(path, 1 << 20).decode() == body
            if not same:                           # also a FIFO or a folder there: replaced
                paths.write_atomic(path, body)
            # make has read its targets' times already, but not those of the files this
            # step makes: to re-execute or re-render, touch what the target depends on
            problems = _output_problems(name)
            if problems:
                say(f"build: {name}: {'; '.join(problems)[:400]}: re-executing it")
                os.utime(path)
        stamp = paths.RENDER_STAMP
        if not stamp.exists():               # old, but not 0: make reads 0 as "no such file"
            stamp.touch()
            os.utime(stamp, (1e9, 1e9))
        if paths.REPORT_HTML.exists() and (finished or read_verdict() is None):
            say(f"build: {_shown(paths.REPORT_HTML)} " + (
                "does not show the outputs just put in place: rendering it again" if finished
                else "has no recorded verdict of its checks (or changed since): rendering it "
                "again"))
            os.utime(stamp)


def read_verdict() -> dict | None:
    """The verdict the report step recorded (``build/verdict.json``: rc, the sha256 of the
    report and its PDF, its line, their checksum), or None when there is none, it is
    unreadable, the report or the PDF changed since (a digest differs), or the record was
    edited (its checksum differs)."""
    try:
        rec = json.loads(paths.read_file(paths.VERDICT, 1 << 16))
        digests = paths.report_digests()
        ok = (type(rec["rc"]) is int and rec["rc"] in (0, 1, 2)
              and isinstance(rec["line"], str) and "\n" not in rec["line"]
              and {k: rec[k] for k in ("html", "pdf")} == digests
              and rec["checksum"] == paths.verdict_checksum(rec["rc"], rec["line"], digests))
        return rec if ok else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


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
        print(f"section {section} ran with: {shown[:300]} (its checks show n/a; plain "
              "'make report' restores the defaults)" if shown else
              f"section {section} ran with its defaults (its checks apply)")
    return rc


def _epoch(iso) -> float | None:
    if iso:                                 # papermill's times are UTC, with or without a Z
        t = _dt.datetime.fromisoformat(str(iso))
        return (t if t.tzinfo else t.replace(tzinfo=_dt.UTC)).timestamp()


def phases(nb, t_start: float, t_call: float, t_done: float) -> dict:
    """Where one execution spent its time, in seconds, from papermill's per-cell times and
    the epoch times of this module's import, the call to papermill and its return: phases
    ``startup``, ``kernel_start``, ``imports`` (the set-up cell), ``cells`` (the others and the
    gaps) and ``shutdown``; the ``total``; the five slowest ``top_cells``."""
    code = [(i, c, c.metadata.get("papermill", {})) for i, c in enumerate(nb.cells)
            if c.cell_type == "code"]
    starts = [t for t in (_epoch(m.get("start_time")) for *_, m in code) if t]
    ends = [t for t in (_epoch(m.get("end_time")) for *_, m in code) if t]
    first, last = (starts[0], ends[-1]) if starts and ends else (t_call, t_call)
    setup = next((i for i, c, _ in code if not ({"parameters", "injected-parameters"}
                                                 & set(c.metadata.get("tags", [])))), None)
    timed = []
    for i, c, m in code:
        src = c.source.strip().splitlines()
        # the cell's first line that simulates, else the first that does something
        doing = [ln for ln in src if ln.strip() and not ln.lstrip().startswith(
            ("import ", "from ", "#", "%"))]
        sims = [ln for ln in doing if re.search(r"\b(simulate|sweep|monte_carlo_point)\(", ln)]
        timed.append((float(m.get("duration") or 0.0), i, (sims or doing or src or [""])[0][:60],
                      c.get("execution_count")))
    imports = sum(d for d, i, *_ in timed if i == setup)
    split = {"startup": t_call - t_start, "kernel_start": first - t_call, "imports": imports,
             "cells": last - first - imports, "shutdown": t_done - last}
    top = [{"cell": i, "seconds": round(d, 3), "first_line": line, "in": n}
           for d, i, line, n in sorted(timed, key=lambda t: (-t[0], t[1]))[:5]]
    return {"phases": {k: round(v, 3) for k, v in split.items()},
            "total": round(t_done - t_start, 3), "top_cells": top}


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


def execute(notebook: str, params: dict | None = None, out_dir: Path | None = None,
            results_dir=None, figures_dir=None, notebooks_dir=None, timeout=1800,
            quick: bool = False) -> Path:
    """Execute ``notebooks_dir/<notebook>.ipynb`` with papermill, staged: the executed
    notebook (returned), its results and figures reach ``out_dir``, ``results_dir`` and
    ``figures_dir`` (default ``build/executed``, ``reports/``) only if it succeeds. ``params``
    are checked against its parameters cell and may hold ``quick``. A failure is a one-line
    NiteError naming the cell (the partial run kept in the failed folder); SIGINT or SIGTERM
    stop the kernels, remove the stage and raise KeyboardInterrupt."""
    import nbformat
    import papermill as pm

    src = paths.notebook_path(notebook, notebooks_dir)
    if not src.exists():
        paths.check_notebook(notebook, notebooks_dir)   # raises, listing the valid names
    p = dict(params or {})
    quick = bool(p.pop("quick", quick))
    run = check_params(notebook, p, notebooks_dir)
    executed = Path(out_dir or paths.EXECUTED) / f"{notebook}.ipynb"
    base = Path(out_dir).parent if out_dir else paths.BUILD   # its own build folder, or build/
    stage, failed = base / "staging" / notebook, base / "failed" / notebook
    manifest = base / "manifests" / f"{notebook}.json"
    shutil.rmtree(stage, ignore_errors=True)
    for sub in ("results", "figures"):
        (stage / sub).mkdir(parents=True)
        # relative to the notebook, as a user's own run would give them
        run[f"{sub}_dir"] = os.path.relpath((stage / sub).resolve(), src.parent.resolve())
    if quick:
        run["quick"] = True
    staged_nb = stage / executed.name
    # for the kernels: no progress bars (tqdm's own switch), fixed hashing, the project root,
    # and this checkout first on PYTHONPATH
    here = str(paths.PACKAGE.parents[1])
    rest = [q for q in os.environ.get("PYTHONPATH", "").split(os.pathsep) if q and q != here]
    os.environ.update(TQDM_DISABLE="1", PYTHONHASHSEED="0", NITE_ROOT=str(paths.ROOT),
                      PYTHONPATH=os.pathsep.join([here, *rest]))
    t_call = time.time()
    with _signals_interrupt():
        try:
            try:
                pm.execute_notebook(str(src), str(staged_nb), parameters=run,
                                    kernel_name=KERNEL_NAME, cwd=str(src.parent),
                                    progress_bar=False, log_output=False,
                                    execution_timeout=timeout,
                                    # all is written: a graceful shutdown only waits; and the
                                    # interrupt before the stop, which ipykernel logs, unlogged
                                    shutdown_kernel="immediate",
                                    extra_arguments=["--IPKernelApp.log_level=CRITICAL"])
            finally:
                _stop_kernels()             # and whatever they left (a sweep's workers)
        except KeyboardInterrupt:
            shutil.rmtree(stage, ignore_errors=True)
            # the process ends here: nbclient's pending task dies with the kernel, which
            # asyncio would log as a traceback ("Task exception was never retrieved")
            logging.getLogger("asyncio").setLevel(logging.CRITICAL)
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
            paths.write_atomic(staged_nb, nbformat.writes(nb).rstrip("\n") + "\n")
            prov = stage / "results" / f"{notebook}.provenance.json"
            if prov.exists():              # the time split beside the run's other provenance
                record = json.loads(prov.read_text())
                within = record.get("within_cells") or {}
                timing["phases"].update({k: v for k in ("compile", "simulation", "plotting")
                                         if isinstance(v := within.get(k), (int, float))})
                paths.write_atomic(prov, json.dumps(record | timing, indent=2) + "\n")
            _plan(stage, notebook, executed, Path(results_dir or paths.RESULTS),
                  Path(figures_dir or paths.FIGURES), manifest)
            _roll_forward(stage)
        except BaseException as exc:      # a full disk, an interrupt
            planned = (stage / PROMOTE_PLAN).exists()
            if not planned:                 # nothing was promoted; else the next build ends it
                shutil.rmtree(stage, ignore_errors=True)
            if not isinstance(exc, OSError):
                raise
            how = ("put in place (the next build finishes it)" if planned else
                   "written (the last good outputs are kept)")
            raise NiteError(f"notebook {notebook} ran, but its outputs could not be {how}: "
                            f"{_line(exc)}") from None
    shutil.rmtree(failed, ignore_errors=True)      # an earlier failure's partial run: stale
    print(f"executed {notebook} in {t_done - t_call:.1f} s", file=sys.stderr)
    return executed


def longest_first(names=None, results_dir: Path = paths.RESULTS) -> list[str]:
    """``names`` (default every section notebook) in the order make should start them: the
    longest last run first (its ``<nb>.provenance.json``'s ``total`` in ``results_dir``), one
    never run ahead of all, ties by name; with ``-j2`` the two slots then finish together."""
    def last_total(name):
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            return float(json.loads((results_dir / f"{name}.provenance.json").read_text())["total"])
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
            params = json.loads(paths.read_file(pf, 1 << 20) or b"{}") if pf.exists() else {}
            with _lock(ns.notebook):
                execute(ns.notebook, params)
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
    except KeyboardInterrupt as exc:       # SIGINT or SIGTERM
        print(f"build: stopped by {str(exc) or 'SIGINT'}; the last good outputs are kept",
              file=sys.stderr)
        return 130
    except (NiteError, OSError, ImportError) as exc:
        in_section = ns.cmd == "params" and section is not None
        who = "build" if ns.cmd != "params" else "make section" if in_section else "make report"
        print(f"{who}: error: {_line(exc)}{'; nothing ran' if in_section else ''}",
              file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
