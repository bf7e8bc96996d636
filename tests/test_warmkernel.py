"""nite.pipeline.warmkernel: kernels forked from a warmed zygote compute what cold kernels
compute, see their launcher's environment, and leave no process behind."""

import contextlib
import json
import os
import signal
import sys
import time

import nbformat
import pytest
from procs import first_child, gone

from nite.pipeline import build
from nite.pipeline.kernelclient import HandshakeKernelManager
from nite.pipeline.warmkernel import ENV, Zygote

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the zygote forks and reads /proc")

PROBE = ("import gc, os, sys, json\nimport numpy as np\n"
         "print(json.dumps({'pid': os.getpid(), 'ppid': os.getppid(), 'cwd': os.getcwd(),"
         " 'hash': hash('nite'), 'marker': os.environ.get('NITE_TEST_MARKER'),"
         " 'path': sys.path[:4], 'sum': float(np.sum(np.arange(10) ** 0.5)),"
         " 'numba_loaded': 'nite.simulation' in sys.modules,"
         " 'frame_eval': os.environ.get('PYDEVD_USE_FRAME_EVAL'),"
         " 'hist': get_ipython().history_manager.hist_file,"
         " 'frozen': gc.get_freeze_count()}))")


@pytest.fixture(autouse=True)
def _jupyter_path_restored(monkeypatch):
    """ensure_kernel puts its folder first on JUPYTER_PATH: undone after each test."""
    monkeypatch.setenv("JUPYTER_PATH", os.environ.get("JUPYTER_PATH", ""))


def _run_probe(tmp_path, name):
    import papermill as pm

    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell(PROBE)]
    src = tmp_path / f"{name}.ipynb"
    nbformat.write(nb, src)
    out = pm.execute_notebook(str(src), str(tmp_path / f"{name}.out.ipynb"),
                              kernel_name=build.ensure_kernel(tmp_path / "jupyter"),
                              cwd=str(tmp_path), progress_bar=False, log_output=False,
                              shutdown_kernel="immediate",
                              kernel_manager_class=HandshakeKernelManager)   # as the build
    return json.loads(out.cells[0].outputs[0]["text"])


def test_a_forked_kernel_computes_and_sees_what_a_cold_kernel_does(tmp_path, monkeypatch):
    # the kernels' start-up environment, as the build gives it to both kinds (PYTHONPATH...)
    for k, v in build._zygote_environ(dict(os.environ)).items():
        monkeypatch.setenv(k, v)
    monkeypatch.setenv("NITE_TEST_MARKER", "cold")
    monkeypatch.delenv(ENV, raising=False)
    cold = _run_probe(tmp_path, "cold")
    assert cold["numba_loaded"] is False and cold["ppid"] == os.getpid()
    assert cold["frozen"] == 0
    env = build._zygote_environ(dict(os.environ))
    with Zygote(env) as z:
        assert os.environ[ENV] == z.address
        monkeypatch.setenv("NITE_TEST_MARKER", "warm")     # the launcher's env, not the zygote's
        warm = _run_probe(tmp_path, "warm")
        zygote = z.proc.pid
        assert warm["ppid"] == zygote and warm["numba_loaded"] is True   # a fork, warmed
        assert warm["marker"] == "warm"
        same = ("cwd", "hash", "path", "sum", "frame_eval", "hist")
        assert [warm[k] for k in same] == [cold[k] for k in same]
        # what the zygote's import of the debugger set, the kernel has, as a cold one has
        assert warm["frame_eval"] == "NO" and warm["hist"] == ":memory:"
        # the zygote's objects are out of the kernel's garbage collector's way
        assert warm["frozen"] > 100_000
        assert gone(warm["pid"]), "the kernel outlived its shutdown"
    assert ENV not in os.environ and gone(zygote), "the zygote outlived the block"


def test_a_killed_launcher_takes_its_forked_kernel_with_it(tmp_path):
    """Jupyter kills the process it started (the launcher); the zygote then kills the
    kernel's process group."""
    import subprocess

    conn = tmp_path / "kernel.json"
    with Zygote(build._zygote_environ(dict(os.environ))) as z:
        launcher = subprocess.Popen([sys.executable, "-m", "nite.pipeline.warmkernel", "-f",
                                     str(conn)], env=os.environ.copy(), cwd=tmp_path,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            kernel = first_child(z.proc.pid)
            assert kernel is not None, "the zygote forked no kernel"
            launcher.send_signal(signal.SIGKILL)
            launcher.wait(10)
            assert gone(kernel), "the forked kernel outlived its launcher"
        finally:              # a failure must not leave a kernel (a cold one, say) running
            launcher.kill()
            launcher.wait(10)


def test_without_a_zygote_the_launcher_is_ipykernel(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    name = build.ensure_kernel(tmp_path / "jupyter")
    spec = json.loads((tmp_path / "jupyter" / "kernels" / name / "kernel.json").read_text())
    assert spec["argv"][:3] == [sys.executable, "-m", "nite.pipeline.warmkernel"]
    monkeypatch.setenv("NITE_TEST_MARKER", "plain")
    out = _run_probe(tmp_path, "plain")
    assert out["ppid"] == os.getpid() and out["marker"] == "plain"   # exec'd, not forked


def test_an_interrupt_reaches_a_forked_kernel(tmp_path):
    """Jupyter interrupts a kernel with SIGINT to the process it started: the launcher
    passes it on, and the running cell stops with KeyboardInterrupt."""
    from jupyter_client.manager import KernelManager

    with Zygote(build._zygote_environ(dict(os.environ))):
        km = KernelManager(kernel_name=build.ensure_kernel(tmp_path / "jupyter"))
        km.start_kernel(cwd=str(tmp_path))
        kc = km.client()
        kc.start_channels()
        try:
            kc.wait_for_ready(timeout=60)
            msg_id = kc.execute("import time; time.sleep(60)")
            time.sleep(1.0)
            km.interrupt_kernel()
            reply = kc.get_shell_msg(timeout=30)
            while reply["parent_header"].get("msg_id") != msg_id:   # kernel_info's reply
                reply = kc.get_shell_msg(timeout=30)
            assert reply["content"]["status"] == "error"
            assert reply["content"]["ename"] == "KeyboardInterrupt"
        finally:
            kc.stop_channels()
            km.shutdown_kernel(now=True)


def test_a_kernel_ends_when_the_process_that_started_it_dies(tmp_path):
    """A cold ipykernel ends when its parent (Jupyter's process) dies; a forked one too:
    its launcher notices the parent gone and ends, and the zygote kills the kernel."""
    import subprocess

    conn = tmp_path / "kernel.json"
    parent_code = ("import subprocess, sys, time\n"
                   "p = subprocess.Popen([sys.executable, '-m', 'nite.pipeline.warmkernel', '-f',"
                   f" {str(conn)!r}], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)\n"
                   "print(p.pid, flush=True)\np.wait()")
    with Zygote(build._zygote_environ(dict(os.environ))) as z:
        parent = subprocess.Popen([sys.executable, "-c", parent_code], env=os.environ.copy(),
                                  cwd=tmp_path, stdout=subprocess.PIPE, text=True)
        launcher = int(parent.stdout.readline())
        try:
            kernel = first_child(z.proc.pid)
            assert kernel is not None, "the zygote forked no kernel"
            parent.kill()
            parent.wait(10)
            assert gone(launcher), "the launcher outlived the process that started it"
            assert gone(kernel), "the forked kernel outlived the process that started it"
        finally:              # a failure must not leave the launcher (or its kernel) running
            parent.kill()
            parent.wait(10)
            with contextlib.suppress(ProcessLookupError):
                os.kill(launcher, signal.SIGKILL)


def test_a_zygote_stopped_during_its_warm_up_ends_at_once_without_debris():
    """A build that will run no notebook stops the zygote it started speculatively within
    its first second: SIGTERM then ends it at once (killed by the signal, exit -15), not
    after the seconds of warm-up (a zygote that had finished warming up exits 0)."""
    z = Zygote(build._zygote_environ(build._clean_env()))
    with z:
        assert os.environ.get(ENV) == z.address
    assert z.proc.returncode == -signal.SIGTERM
    assert ENV not in os.environ and not os.path.exists(os.path.dirname(z.address))


KERNEL_INIT = """
import importlib, json, os, sys, tempfile, threading
from nite.pipeline import warmkernel
for name in warmkernel.PRELOAD:
    importlib.import_module(name)
warmkernel._warm_kernel_imports()
log = sys.modules["_pydev_bundle.pydev_log"]._LoggingGlobals
state = {"threads": threading.active_count(), "trace": sys.gettrace() is not None,
         "log_initialised": log._debug_stream_initialized,
         "imported_env": warmkernel._IMPORTED_ENV}
from jupyter_client import write_connection_file
cf, _ = write_connection_file(tempfile.mktemp(suffix=".json"))
before = set(sys.modules)
out = os.fdopen(os.dup(1), "w")
from ipykernel import kernelapp
app = kernelapp.IPKernelApp.instance()
app.initialize(["-f", cf, "--HistoryManager.hist_file=:memory:"])
state["new"] = sorted(set(sys.modules) - before)
out.write("STATE:" + json.dumps(state))
out.close()
os.unlink(cf)
os._exit(0)
"""


def test_the_zygote_imports_what_a_kernel_start_imports_and_stays_single_threaded(tmp_path):
    """After the zygote's imports a kernel's initialisation imports nothing more (before:
    148 modules, debugpy's among them, 0.3 s of CPU); they start no thread, set no trace
    function, print nothing, and leave pydevd's log stream for the kernel to open."""
    import subprocess

    env = {k: v for k, v in os.environ.items() if k != "PYDEVD_USE_FRAME_EVAL"}
    done = subprocess.run([sys.executable, "-c", KERNEL_INIT], env=env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    state = json.loads(done.stdout.split("STATE:", 1)[1])
    assert state["new"] == [], f"a kernel's start still imports {state['new']}"
    assert state["threads"] == 1 and state["trace"] is False
    assert state["log_initialised"] is False
    assert state["imported_env"] == {"PYDEVD_USE_FRAME_EVAL": "NO"}
    assert "Debugger warning" not in done.stderr


def test_the_matplotlib_warm_up_leaves_no_style_and_no_figure():
    """The zygote draws a figure in the notebooks' style to fill matplotlib's caches: the
    style is undone and pyplot knows no figure (a notebook that sets no style, or counts
    its figures, finds matplotlib as a cold kernel does)."""
    import matplotlib
    import matplotlib.pyplot as plt

    from nite.pipeline import warmkernel

    before = dict(matplotlib.rcParams)
    figures = plt.get_fignums()
    warmkernel._warm_matplotlib()
    assert dict(matplotlib.rcParams) == before
    assert plt.get_fignums() == figures


def test_a_zygote_whose_build_is_gone_before_it_listens_ends_quietly(tmp_path):
    """The build stopped (its end of the pipe closed) before the zygote could say it
    listens: the zygote ends with status 0 and no traceback, not a BrokenPipeError."""
    import subprocess

    r, w = os.pipe()
    os.close(r)
    try:
        proc = subprocess.run([sys.executable, "-m", "nite.pipeline.warmkernel", "serve",
                               str(tmp_path / "sock")], stdout=w, stderr=subprocess.PIPE,
                              text=True, timeout=120)
    finally:
        os.close(w)
    assert (proc.returncode, proc.stderr) == (0, "")


def test_the_nbformat_warm_up_compiles_the_validator_the_execute_step_uses(monkeypatch):
    """After ``_warm_nbformat`` (in the zygote, so in every execute step forked from it),
    papermill's save of a notebook and the build's read of one compile no schema."""
    import fastjsonschema
    import nbformat.validator

    from nite.pipeline import paths, warmkernel

    monkeypatch.setattr(nbformat.validator, "validators", {})     # as in a fresh process
    warmkernel._warm_nbformat()
    compiled = []
    real = fastjsonschema.compile
    monkeypatch.setattr(fastjsonschema, "compile",
                        lambda *a, **k: compiled.append(1) or real(*a, **k))
    nb = nbformat.read(paths.NOTEBOOKS / "01_motivation.ipynb", as_version=4)
    nbformat.writes(nb)                          # papermill's write_ipynb validates
    nbformat.validate(nb)
    assert compiled == []
    monkeypatch.setattr(nbformat.validator, "validators", {})     # and the check can fail
    nbformat.validate(nb)
    assert compiled == [1]


def test_the_report_step_runs_through_the_launcher_with_and_without_a_zygote():
    """``python -m nite.pipeline.warmkernel report ARGS`` (the Makefile's report rule) is
    ``python -m nite.pipeline.report ARGS``: forked by the zygote when there is one (cold,
    from the files, before the zygote has read them), itself otherwise."""
    import subprocess

    cmd = [sys.executable, "-m", "nite.pipeline.warmkernel", "report", "--help"]
    env = {k: v for k, v in os.environ.items() if k != ENV}
    cold = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert cold.returncode == 0 and "--watch" in cold.stdout
    with Zygote(build._zygote_environ(build._clean_env())):
        warm = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert warm.returncode == 0 and warm.stdout == cold.stdout


def test_a_report_module_edited_after_the_zygote_read_it_runs_the_report_cold(monkeypatch):
    from nite.pipeline import warmkernel
    monkeypatch.setattr(warmkernel, "_REPORT_DIGESTS", {})
    assert not warmkernel._report_current()              # not read yet: cold
    warmkernel._warm_report()
    assert warmkernel._report_current()
    monkeypatch.setitem(warmkernel._REPORT_DIGESTS, "nite.pipeline.report", "0" * 64)
    assert not warmkernel._report_current()              # the file differs now: cold
