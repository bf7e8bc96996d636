"""Warm kernels for the build: one process imports the science once, each kernel is a fork.

Every notebook of ``make report`` runs in a fresh kernel, and each fresh kernel used to pay
the same start-up again: Python and ipykernel, numpy and matplotlib, python-control (whose
``scipy.signal`` rewrites about 800 docstrings on import), numba loading the compiled
simulation kernel from its cache -- about 3 s of CPU a notebook, a third of a build's CPU
once the simulations are fast. Here a *zygote* process pays it once and forks a kernel per
notebook; a fork shares the loaded modules and the compiled kernel, copy on write.

The zygote forks its first kernels as soon as it has imported what every kernel imports
(:data:`PRELOAD`, :data:`KERNEL_PRELOAD`); the rest of its warm-up (:data:`LATER`:
nbformat's validator, matplotlib's first figure, Eq. 3's simulators, the report step's
modules) follows in the quiet moments after, for the kernels forked later. The build's
other steps are forks too: each notebook's ``execute`` step, and the report step (``python
-m nite.pipeline.warmkernel report``, the Makefile's report rule), which runs cold from the
files when a report module changed since the zygote read it.

How it fits Jupyter, unchanged
------------------------------
The project's kernelspec runs ``python -m nite.pipeline.warmkernel -f {connection_file}``
(:func:`launch`). Without a zygote (``make lab``, the tests, a single ``execute``) that
command *becomes* the usual ``ipykernel_launcher`` (``os.execv``): nothing differs. When
the build driver has started a zygote (:class:`Zygote`; its socket is named in
``NITE_ZYGOTE``), the launcher instead sends the zygote its arguments, environment, working
folder and standard streams; the zygote forks, and the child -- with exactly that
environment, folder and streams -- runs ipykernel. The launcher stays the process Jupyter
knows: it forwards every signal Jupyter sends (an interrupt is SIGINT) to the kernel and
exits with the kernel's exit status (an interrupt, SIGINT, is passed on after 0.1 s, so that
the SIGINT Jupyter sends just before its SIGKILL at shutdown dies with the launcher).

Nothing is left behind
----------------------
* the launcher killed (Jupyter's shutdown, ``_stop_kernels``): its socket closes and the
  zygote kills the kernel's process group (the kernel and anything it started);
* the zygote stopped or killed: its kernels die with it (``PR_SET_PDEATHSIG``), and the
  zygote dies with the build driver that started it.

Besides the notebooks' imports the zygote makes what ipykernel's own start makes on first
use (its debugger's debugpy, ``pdb``, IPython's history: :data:`KERNEL_PRELOAD`), fills
matplotlib's mathtext and font caches with a throw-away figure, and freezes its objects out
of the garbage collector's way (``gc.freeze``), so that a kernel neither walks nor copies them.

A kernel forked from the zygote computes what a fresh one computes: the same interpreter,
hash seed (``PYTHONHASHSEED=0``), environment and modules; only their import is shared.
``tests/test_warmkernel.py`` checks that a forked kernel sees what a cold one sees
(working folder, hash seed, ``sys.path``, a numpy sum, the settings pydevd and
IPython's history take from the environment); ``make check`` compares every
recorded number with the references (within their tolerances). No build compares its
figures with a cold build's (``NITE_WARM_KERNEL=0``) byte for byte: run both to see it.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import sys
import time

__all__ = ["ENV", "PRELOAD", "KERNEL_PRELOAD", "launch", "Zygote", "serve"]

#: the environment variable naming the zygote's socket
ENV = "NITE_ZYGOTE"

#: what the zygote imports before forking kernels: what the notebooks import
PRELOAD = ("numpy", "matplotlib", "matplotlib.pyplot", "IPython.display", "ipykernel.kernelapp",
           "matplotlib_inline.backend_inline", "scipy.optimize", "scipy.special", "control",
           "cvxpy", "nite", "nite.paper", "nite.simulation", "nite.theory", "nite.stability",
           "nite.sweep", "nite.plotting", "nite.mimo", "nite.guidelines", "nite.local",
           "nite.pipeline.results", "nite.pipeline.figures", "nite.pipeline.parameters",
           "nbformat", "papermill", "nite.pipeline.build", "nite.pipeline.kernelclient")

#: what ipykernel's own start-up (``IPKernelApp.initialize``) imports on first use, which the
#: zygote imports too (measured: 0.30 s of CPU of a forked kernel's 0.33 s initialisation):
#: the debugger (``ipykernel.debugger`` loads debugpy and its vendored pydevd, 120 modules),
#: ``pdb`` and IPython's debugger, IPython's history (``sqlite3``) and completer, ipykernel's
#: I/O set-up (``faulthandler``) and the rest. Importing them starts no thread and sets no
#: trace function; what they change beyond their own modules is the same in a cold kernel
#: (``sys.breakpointhook``) or is carried over to each kernel (:func:`_warm_kernel_imports`).
KERNEL_PRELOAD = ("ipykernel.debugger", "pdb", "IPython.core.debugger",
                  "IPython.core.completerlib", "IPython.core.oinspect",
                  "IPython.extensions.storemagic", "IPython.utils.wildcard",
                  "tornado.platform.asyncio", "sqlite3", "psutil", "faulthandler", "pwd",
                  "resource")

#: the environment variables the zygote's imports set (pydevd sets
#: ``PYDEVD_USE_FRAME_EVAL=NO`` when it is not set): each kernel gets them, as a cold kernel
#: gets them from its own imports, unless its launcher's environment names them
_IMPORTED_ENV: dict = {}

_FORWARDED = (signal.SIGINT, signal.SIGTERM, signal.SIGQUIT, signal.SIGHUP, signal.SIGUSR1,
              signal.SIGUSR2)
_MAX_REQUEST = 1 << 20


# ---- the launcher: what Jupyter starts -----------------------------------------------------

def _cold(mode: str, argv: list[str]):
    """What runs without a zygote: this process becomes ipykernel (``mode="kernel"``) or
    the report step (``mode="report"``), or returns None for the caller to run the build
    step itself."""
    if mode == "kernel":
        os.execv(sys.executable, [sys.executable, "-m", "ipykernel_launcher", *argv])
    if mode == "report":
        os.execv(sys.executable, [sys.executable, "-m", "nite.pipeline.report", *argv])
    return None


def launch(argv: list[str], mode: str = "kernel", cold: bool = True):
    """Run a kernel for Jupyter with ``argv`` (``-f connection_file ...``), or with
    ``mode="execute"`` the build's ``execute NB`` step, forked by the zygote named in
    ``NITE_ZYGOTE`` when there is one; else a kernel is ``ipykernel_launcher`` itself.

    Returns
    -------
    int or None
        The exit status of what ran in the zygote; None when there is no zygote and
        ``mode="execute"``, or ``cold=False`` (the caller runs the step itself). Without a
        zygote (and with ``cold``) a kernel launcher becomes ipykernel, a report step the
        report, and does not return.
    """
    address = os.environ.get(ENV)
    conn = None
    if address:
        with contextlib.suppress(OSError):
            conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            conn.connect(address)
    if conn is None:
        return _cold(mode, argv) if cold else None
    parent = os.getppid()
    request = json.dumps({"argv": argv, "env": dict(os.environ), "cwd": os.getcwd(),
                          "mode": mode}).encode()
    buf = bytearray()

    def read_line():
        """The zygote's next line; None when it is gone or when Jupyter (this process's
        parent) is: then this process ends, and with it, by the zygote, the kernel -- as a
        cold ipykernel ends when its parent does."""
        while b"\n" not in buf:
            try:
                chunk = conn.recv(4096)
            except (TimeoutError, InterruptedError):
                if os.getppid() != parent:
                    return None
                continue
            if not chunk:
                return None
            buf.extend(chunk)
        i = buf.index(b"\n")
        line = bytes(buf[:i])
        del buf[:i + 1]
        return line

    try:
        socket.send_fds(conn, [len(request).to_bytes(4, "big") + request], [0, 1, 2])
        conn.settimeout(1.0)
        answer = json.loads(read_line() or b"{}")
    except (OSError, ValueError):
        answer = {}
    if "pid" not in answer:
        conn.close()
        if os.getppid() != parent:
            return 1
        # the zygote refused or is going away: cold
        return _cold(mode, argv) if cold else None
    pid = int(answer["pid"])

    def forward(signum, frame):
        with contextlib.suppress(OSError):
            os.kill(pid, signum)

    def interrupt_soon(signum, frame):
        # Jupyter's shutdown sends SIGINT and then SIGKILL: a cold kernel dies before it
        # sees the first. Passed on at once, the interrupt would reach this kernel before
        # the zygote has noticed the kill (and ipykernel logs "KeyboardInterrupt caught").
        # A real interrupt is passed on 0.1 s later.
        signal.setitimer(signal.ITIMER_REAL, 0.1)

    for s in _FORWARDED:
        signal.signal(s, forward)
    signal.signal(signal.SIGINT, interrupt_soon)
    signal.signal(signal.SIGALRM, lambda signum, frame: forward(signal.SIGINT, frame))
    try:
        return int(json.loads(read_line() or b"{}")["status"])
    except (OSError, ValueError, KeyError, TypeError):
        return 1                  # the zygote or Jupyter went away: so did the kernel


# ---- the zygote ----------------------------------------------------------------------------

def _die_with_parent() -> None:
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG


def _warm_imports() -> None:
    """Import :data:`PRELOAD` and :data:`KERNEL_PRELOAD`: what every notebook's kernel and
    build step import. The first kernels are forked once this is done."""
    import importlib

    for name in PRELOAD:
        with contextlib.suppress(ImportError):
            if name in _REPORT_MODULES:
                _import_read(name)
            else:
                importlib.import_module(name)
    _warm_kernel_imports()


def _warm_simulation() -> None:
    """Load the compiled simulation kernels the notebooks use most (Eq. 3: noise-free,
    noisy, averaged), when numba's cache holds them, so that forked kernels find them in
    memory. Nothing is compiled here: compiling is the first simulating notebook's (most
    notebooks of a test build never simulate, and would wait)."""
    from nite import paper
    from nite.simulation import warm_up

    loop = paper.eq3()
    for kw in ({}, {"sigma": 0.04, "runs": 2, "threads": 1}, {"sigma": 0.04, "averaged": True}):
        warm_up(loop, 0.01, 1e-3, **kw)


#: the report step's own modules (what editing re-renders, REPORT_SRC in the Makefile) and
#: the digests of their files when the zygote read them
_REPORT_MODULES = ("nite.pipeline.reference", "nite.pipeline.build", "nite.pipeline.report")
_REPORT_DIGESTS: dict[str, str] = {}


def _file_digest(path) -> str:
    import hashlib

    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _warm_report() -> None:
    """Import the report step (``make``'s ``reports/report.html`` rule, run through
    ``python -m nite.pipeline.warmkernel report``): forked from here it starts with its
    modules in memory (0.7 s of imports after the last notebook). Each module's file is
    read before it is imported: see :func:`_report_current`."""
    for name in _REPORT_MODULES:
        if name not in _REPORT_DIGESTS and not _import_read(name):
            return
    import bs4  # noqa: F401
    import pypdf  # noqa: F401


def _import_read(name: str) -> bool:
    """Import the report module ``name``, its file's digest read just before
    (:data:`_REPORT_DIGESTS`); False when it has no file."""
    import importlib
    import importlib.util

    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:
        return False
    _REPORT_DIGESTS[name] = _file_digest(spec.origin)
    importlib.import_module(name)
    return True


def _report_current() -> bool:
    """Whether the report modules this process holds are the files as they are now (an
    edit during the build runs the report step cold, from the edited files)."""
    try:
        return bool(_REPORT_DIGESTS) and all(
            name in sys.modules and _file_digest(sys.modules[name].__file__) == digest
            for name, digest in _REPORT_DIGESTS.items())
    except OSError:
        return False


def _freeze() -> None:
    """What the zygote holds lives as long as it: out of the cyclic collector's way (its
    garbage collected first). A full collection in a kernel otherwise walks -- and, writing
    their headers, copies out of the pages shared with the zygote -- the zygote's 260 000
    objects: 0.25 s of CPU each time (07_mimo's kernel runs one; 0.05 s frozen)."""
    import gc

    gc.collect()
    gc.freeze()


#: what the zygote does once the first kernels are forked, one step at a time while no
#: request waits: each step is a head start for the kernels forked after it, not a need
#: (the first two notebooks, 06 and 07, simulate other loops than Eq. 3 and draw their
#: figures well after their start: about 1.5 s of warm-up they no longer wait for)
LATER = ("_warm_nbformat", "_warm_matplotlib", "_warm_simulation", "_warm_report", "_freeze")
#: seconds without a request before the zygote takes the next LATER step (a build step
#: forked now asks for its kernel within a few tenths of a second)
QUIET = 0.5


def _warm_kernel_imports() -> None:
    """Import :data:`KERNEL_PRELOAD`, leaving the process as a cold kernel would find it.

    pydevd, on import, warns on ``sys.stderr`` that Python uses frozen modules: in a cold
    kernel that goes to ipykernel's captured stderr before any cell (Jupyter shows it to no
    notebook); here it is swallowed, and pydevd's log stream, which the warning initialised,
    is reset so that its next message goes to the kernel's ``sys.stderr`` as in a cold
    kernel. The environment variables the imports set are kept in :data:`_IMPORTED_ENV`.
    """
    import importlib
    import io

    before = dict(os.environ)
    swallowed = io.StringIO()
    with contextlib.redirect_stderr(swallowed):
        for name in KERNEL_PRELOAD:
            with contextlib.suppress(ImportError):
                importlib.import_module(name)
    log = sys.modules.get("_pydev_bundle.pydev_log")
    constants = sys.modules.get("_pydevd_bundle.pydevd_constants")
    holder = getattr(log, "_LoggingGlobals", None)
    if holder is not None and getattr(holder, "_debug_stream", None) is swallowed:
        holder._debug_stream = getattr(constants, "NULL", None)
        holder._debug_stream_filename = None
        holder._debug_stream_initialized = False
    _IMPORTED_ENV.update({k: v for k, v in os.environ.items() if before.get(k) != v})


def _warm_nbformat() -> None:
    """Compile nbformat's schema validator: fastjsonschema generates and compiles it on a
    process's first validation (0.07 s), which each notebook's execute step paid (papermill
    validates the notebook on every save)."""
    import nbformat

    nbformat.validate(nbformat.v4.new_notebook())


def _warm_matplotlib() -> None:
    """Draw one throw-away figure in the notebooks' style, to PNG and SVG, with mathtext:
    matplotlib builds its mathtext parser (a pyparsing grammar) and looks its fonts up on
    first use, which each notebook's first figure paid (0.1 s of CPU). Made with the
    object API (no pyplot: no figure number, no backend state), under ``rc_context`` (the
    style is undone): the caches it fills hold parsed grammar and fonts, not figures."""
    import io

    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from nite import plotting

    with matplotlib.rc_context():
        plotting.style()
        fig = Figure(figsize=(4, 3))
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        ax.plot([0.0, 1.0, 2.0], [1.0, 3.0, 2.0], label=r"$\sigma = 0.04$, $e_\infty$")
        ax.set_xlabel(r"time $t$ [s]")
        ax.set_ylabel(r"$|u(t)| \leq \bar{u}$")
        ax.legend()
        ax.set_title("warm-up")
        fig.suptitle(r"$\hat{d}$ and $\omega$")
        for fmt in ("png", "svg"):
            fig.savefig(io.BytesIO(), format=fmt, bbox_inches="tight")


def _read_request(conn: socket.socket):
    conn.settimeout(10)
    head, fds, _, _ = socket.recv_fds(conn, 4, 3)
    if len(head) < 4 or len(fds) != 3:
        raise ValueError("malformed request")
    size = int.from_bytes(head[:4], "big")
    if size > _MAX_REQUEST:
        raise ValueError("request too large")
    body = b""
    while len(body) < size:
        chunk = conn.recv(size - len(body))
        if not chunk:
            raise ValueError("truncated request")
        body += chunk
    conn.settimeout(None)
    return json.loads(body), fds


def _become_kernel(request: dict, fds: list[int]) -> int:
    """In the forked child: take the launcher's streams, folder and environment, run
    ipykernel (or the build's ``execute`` step, or the report step); return its exit
    status."""
    os.setpgid(0, 0)               # its own group: the kernel and what it starts
    _die_with_parent()
    for s in (*_FORWARDED, signal.SIGCHLD, signal.SIGPIPE):
        signal.signal(s, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for i, fd in enumerate(fds):
        os.dup2(fd, i)
        os.close(fd)
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    argv = list(request["argv"])
    if request.get("mode") == "report":
        if not _report_current():
            _cold("report", argv)        # its sources changed since the zygote read them
        sys.argv = [sys.argv[0], *argv]

        def run():
            from . import report
            return report.main(argv)
        return _exit_status(run)
    if request.get("mode") == "execute":
        sys.argv = [sys.argv[0], "execute", *argv]

        def run():
            from . import build
            return build.main(["execute", *argv])
        return _exit_status(run)
    for k, v in _IMPORTED_ENV.items():   # what a cold kernel's own imports would have set
        os.environ.setdefault(k, v)
    if request["env"].get("JPY_PARENT_PID"):
        # ipykernel read JPY_PARENT_PID when the zygote imported it: name the parent here
        # (the zygote, with which the kernel dies) as a cold kernel names Jupyter
        argv.append(f"--IPKernelApp.parent_handle={os.getppid()}")
    sys.argv = [sys.argv[0], *argv]

    def run():
        from ipykernel import kernelapp
        kernelapp.launch_new_instance(argv=argv)
        return 0
    return _exit_status(run)


def _exit_status(run) -> int:
    """``run()``'s exit status: its return value, a ``SystemExit``'s code, or 1 for a crash
    (its traceback printed), as the process it stands for would exit."""
    try:
        return run()
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:           # noqa: BLE001 - a crash is its exit status
        import traceback
        traceback.print_exc()
        return 1


def serve(address: str) -> None:
    """The zygote's loop (``python -m nite.pipeline.warmkernel serve ADDRESS``): warm up,
    listen on ``address``, fork one kernel per request, report each one's exit status to
    its launcher, kill a kernel whose launcher went away. SIGTERM ends it, killing its
    kernels. Single-threaded, so that every fork is of a process with one thread."""
    import threading

    _die_with_parent()
    if sys.path and sys.path[0] == os.getcwd():      # as ipykernel_launcher does
        del sys.path[0]
    stopping = []
    # SIGTERM during the warm-up ends the zygote at once (it has no kernels yet: a build
    # that runs no notebook, or is stopped in its first seconds, does not wait for it)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(address)
    listener.bind(address)
    listener.listen(16)              # launchers arriving during the warm-up wait in line
    try:
        print("listening", flush=True)
    except BrokenPipeError:          # the build stopped before it could read this: so do we
        listener.close()
        os._exit(0)
    def step(fn) -> None:
        try:
            fn()
        except Exception as exc:     # noqa: BLE001 - the kernels will do it for themselves
            print(f"build: the warm kernel's warm-up failed in {fn.__name__} "
                  f"({type(exc).__name__}: {str(exc)[:200]}); its kernels do it on their "
                  "own", file=sys.stderr)

    step(_warm_imports)
    step(_freeze)
    signal.signal(signal.SIGTERM, lambda s, f: stopping.append(s))
    later = [globals()[name] for name in LATER]
    quiet_since = time.monotonic()
    kernels: dict[int, socket.socket] = {}          # pid -> its launcher's connection
    try:
        while not stopping:
            conns = list(kernels.values())
            if later and time.monotonic() - quiet_since >= QUIET:
                step(later.pop(0))
                continue
            with contextlib.suppress(InterruptedError):
                ready, _, _ = select.select([listener, *conns], [], [],
                                            QUIET / 5 if later else 0.2)
                if listener in ready:
                    quiet_since = time.monotonic()
                for r in ready:
                    if r is listener:
                        conn, _ = listener.accept()
                        try:
                            request, fds = _read_request(conn)
                        except (OSError, ValueError):
                            conn.close()
                            continue
                        if threading.active_count() != 1:     # never fork a threaded process
                            for fd in fds:
                                os.close(fd)
                            conn.sendall(b'{"error": "zygote has threads"}\n')
                            conn.close()
                            continue
                        pid = os.fork()
                        if pid == 0:                          # the kernel
                            listener.close()
                            for c in (conn, *conns):
                                c.close()
                            code = _become_kernel(request, fds)
                            with contextlib.suppress(Exception):
                                sys.stdout.flush()
                                sys.stderr.flush()
                            os._exit(code)
                        for fd in fds:
                            os.close(fd)
                        kernels[pid] = conn
                        conn.sendall(json.dumps({"pid": pid}).encode() + b"\n")
                    elif not r.recv(1):          # its launcher is gone: so is the kernel
                        pid = next(p for p, c in kernels.items() if c is r)
                        with contextlib.suppress(OSError):
                            os.killpg(pid, signal.SIGKILL)
            while kernels:                        # report the kernels that ended
                try:
                    pid, status = os.waitpid(-1, os.WNOHANG)
                except ChildProcessError:
                    break
                if pid == 0:
                    break
                conn = kernels.pop(pid, None)
                if conn is not None:
                    with contextlib.suppress(OSError):
                        conn.sendall(json.dumps(
                            {"status": os.waitstatus_to_exitcode(status)}).encode() + b"\n")
                    conn.close()
    finally:
        listener.close()
        with contextlib.suppress(OSError):
            os.unlink(address)
        for pid in kernels:
            with contextlib.suppress(OSError):
                os.killpg(pid, signal.SIGKILL)
        for pid in kernels:
            with contextlib.suppress(ChildProcessError, OSError):
                os.waitpid(pid, 0)


class Zygote:
    """A zygote for the block: started (and warmed) on entry, its socket named in
    ``os.environ[ENV]`` for the kernels started meanwhile, stopped on exit with its kernels.

    Parameters
    ----------
    env : dict
        The environment of the kernels it will fork (the one their imports should see:
        ``PYTHONPATH``, ``PYTHONHASHSEED``, ``MPLBACKEND``...).
    timeout : float
        Seconds to wait for it to listen (it warms up afterwards: kernels asked for
        meanwhile wait for the warm-up); past them, or if it fails, the build runs on cold
        kernels, saying so.
    """

    def __init__(self, env: dict, timeout: float = 20.0):
        self.env, self.timeout = env, timeout
        self.proc = None
        self.address = None

    def __enter__(self):
        import subprocess

        from . import paths

        self._dir = str(paths.scratch_dir("zygote"))
        self.address = os.path.join(self._dir, "sock")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "nite.pipeline.warmkernel", "serve", self.address],
            env=self.env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True,
            start_new_session=True)
        ready, _, _ = select.select([self.proc.stdout], [], [], self.timeout)
        if ready and self.proc.stdout.readline().strip() == "listening":
            os.environ[ENV] = self.address
        else:
            print("build: the warm kernel did not start; the notebooks start cold kernels",
                  file=sys.stderr)
            self._stop()
        return self

    def _stop(self) -> None:
        import shutil
        import subprocess

        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        if self.proc is not None and self.proc.stdout is not None:
            self.proc.stdout.close()
        shutil.rmtree(self._dir, ignore_errors=True)

    def __exit__(self, *exc):
        if os.environ.get(ENV) == self.address:
            del os.environ[ENV]
        self._stop()
        return False


if __name__ == "__main__":  # pragma: no cover - run as a process
    if sys.argv[1:2] == ["serve"]:
        serve(sys.argv[2])
    elif sys.argv[1:2] == ["report"]:
        raise SystemExit(launch(sys.argv[2:], mode="report"))
    else:
        raise SystemExit(launch(sys.argv[1:]))
