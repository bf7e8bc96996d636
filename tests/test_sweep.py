"""nite.sweep: the grid, the local pool (order, validation, progress, interrupts), and the
validation sweeps' task. The Dask cluster tests are in test_dask_cluster.py."""

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from nite import paper
from nite.errors import NiteError, NiteTypeError
from nite.stats import Z95
from nite.sweep import grid, max_deviation, monte_carlo_point, progress_enabled, sweep

ROOT = Path(__file__).resolve().parents[1]
PROC = Path("/proc")
needs_proc = pytest.mark.skipif(not (PROC / "self" / "stat").exists(),
                                reason="the interrupt tests read worker processes from /proc")


def _square(x, y=0):
    return x * x + y


def _fail_on_two(x):
    if x == 2:
        raise ArithmeticError("point two fails")
    return x


# --- grid --------------------------------------------------------------------------------

def test_grid_is_the_cartesian_product():
    g = grid(d=[0.1, 0.4], sigma=[0.01, 0.02, 0.04])
    assert len(g) == 6 and g[0] == {"d": 0.1, "sigma": 0.01} and g[-1] == {"d": 0.4, "sigma": 0.04}
    assert g[1] == {"d": 0.1, "sigma": 0.02}          # last axis fastest


def test_grid_takes_arrays_and_single_values_as_python_numbers():
    g = grid(d=np.array([0.1, 0.4]), noise="uniform", hold=np.int64(3))
    assert g == [{"d": 0.1, "noise": "uniform", "hold": 3},
                 {"d": 0.4, "noise": "uniform", "hold": 3}]
    assert type(g[0]["d"]) is float and type(g[0]["hold"]) is int


@pytest.mark.parametrize("axes, match", [
    (dict(d=[]), "grid axis d is empty"),
    (dict(d=np.zeros((2, 2))), "one-dimensional"),
    (dict(a=range(1001), b=range(1001)), "more than 1000000 points"),
])
def test_grid_refuses_empty_flat_or_huge_axes(axes, match):
    with pytest.raises(NiteError, match=match):
        grid(**axes)


# --- the local pool ----------------------------------------------------------------------

def test_local_processes_keep_order():
    assert sweep(_square, [{"x": i} for i in range(7)], workers=2) == [i * i for i in range(7)]
    assert sweep(_square, ({"x": i, "y": 1} for i in range(3))) == [1, 2, 5]   # a generator
    assert sweep(_square, []) == []


def _no_workers(monkeypatch):
    """Make starting a pool of processes or threads, or a Dask client, fail the test: what
    is refused is refused before any worker starts (no clock is read)."""
    class Refuse:
        def __init__(self, *args, **kwargs):
            raise AssertionError("a pool or a cluster was started before the arguments were "
                                 "checked")

    for name in ("ProcessPoolExecutor", "ThreadPoolExecutor"):
        monkeypatch.setattr(f"nite.sweep.{name}", Refuse)
    try:
        import dask.distributed
    except ImportError:                 # make test-oldest installs no Dask: none can start
        return
    monkeypatch.setattr(dask.distributed, "Client", Refuse)


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(task=3, points=[{}]), NiteTypeError, "callable task"),
    (dict(points="x=1"), NiteTypeError, "points must be a list of dicts"),
    (dict(points={"x": 1}), NiteTypeError, "points must be a list of dicts"),
    (dict(points=7), NiteTypeError, "points must be a list of dicts"),
    (dict(points=[{"x": 1}, [("x", 2)]]), NiteTypeError, r"points\[1\] must be a dict"),
    (dict(points=[{"x": 1}, {"x": 2, "z": 2}]), NiteTypeError,
     r"points\[1\] does not fit _square: got an unexpected keyword argument 'z'"),
    (dict(points=[{"y": 2}]), NiteTypeError, r"points\[0\] does not fit _square: missing"),
    (dict(workers=0), NiteError, "workers must be >= 1"),
    (dict(workers=True), NiteTypeError, "workers must be a whole number"),
    (dict(workers=10**6), NiteError, "workers must be <= 256"),
    (dict(progress="yes"), NiteTypeError, "progress must be True or False"),
    (dict(scheduler="tcp://127.0.0.1:8786", workers=2), NiteError,
     "workers applies to the local pool only"),
    (dict(task=lambda x: x), NiteTypeError, "cannot be sent to worker processes"),
])
def test_bad_sweep_arguments_fail_in_one_line_before_any_worker_starts(kwargs, error, match,
                                                                         monkeypatch):
    args = {"task": _square, "points": [{"x": 1}], **kwargs}
    _no_workers(monkeypatch)
    with pytest.raises(error, match=match) as info:
        sweep(args.pop("task"), args.pop("points"), **args)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("scheduler", ["../data/reference", "tcp://host", "$(rm -rf x):1",
                                       "tcp://a b:80", 8786, "x" * 500 + ":1"])
def test_a_malformed_scheduler_address_is_refused_without_connecting(scheduler):
    pytest.importorskip("dask.distributed")
    with pytest.raises(NiteError, match="scheduler must be a Dask scheduler address") as info:
        sweep(_square, [{"x": 1}], scheduler=scheduler)
    assert len(str(info.value)) < 200                  # the value is not echoed at length


def _live_children() -> set:
    me, alive = os.getpid(), set()
    for stat in PROC.glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == me and fields[0] != "Z":
            alive.add(int(stat.parent.name))
    return alive


@needs_proc
def test_a_task_error_reaches_the_caller_and_no_worker_is_left():
    before = _live_children()
    with pytest.raises(ArithmeticError, match="point two fails"):
        sweep(_fail_on_two, [{"x": i} for i in range(6)], workers=2)
    assert _live_children() <= before


def test_a_sweep_from_a_thread_and_the_sigterm_handler_restored():
    """Signal handlers can only be set in the main thread: from another thread the sweep
    runs without them; in the main thread SIGTERM's handler is the same after the sweep."""
    import threading

    before = signal.getsignal(signal.SIGTERM)
    out = []
    t = threading.Thread(target=lambda: out.append(sweep(_square, [{"x": 2}], workers=1)))
    t.start()
    t.join(timeout=60)
    assert out == [[4]]
    assert sweep(_square, [{"x": 3}], workers=1) == [9]
    assert signal.getsignal(signal.SIGTERM) is before


def test_progress_bar_on_stderr_and_off_with_tqdm_disable(capsys, monkeypatch):
    monkeypatch.delenv("TQDM_DISABLE", raising=False)
    assert sweep(_square, [{"x": i} for i in range(5)], workers=1, progress=True) == \
        [0, 1, 4, 9, 16]
    err = capsys.readouterr().err
    assert "5/5" in err and "point" in err
    monkeypatch.setenv("TQDM_DISABLE", "1")
    assert progress_enabled(True) is False and progress_enabled(False) is False
    sweep(_square, [{"x": i} for i in range(5)], workers=1, progress=True)
    assert capsys.readouterr().err == ""


# --- interrupts: a sweep in a subprocess, stopped by a signal ----------------------------

_SCRIPT = textwrap.dedent("""
    import os, signal, sys, time
    from pathlib import Path
    from nite.sweep import sweep

    MARKS = Path(sys.argv[1])
    MODE = sys.argv[2]

    def slow(i):
        (MARKS / f"{os.getpid()}").write_text(str(i))
        time.sleep(120)
        return i

    def live_children():
        me, alive = os.getpid(), []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == me and fields[0] != "Z":
                alive.append(int(stat.parent.name))
        return alive

    if MODE == "term-handler":
        def on_term(signum, frame):
            print(f"handler ran; live children: {len(live_children())}", flush=True)
            sys.exit(3)
        signal.signal(signal.SIGTERM, on_term)
    try:
        sweep(slow, [{"i": i} for i in range(6)], workers=2)
    except KeyboardInterrupt:
        print(f"interrupted; live children: {len(live_children())}", flush=True)
        sys.exit(130)
""")


def _starttime(pid: int):
    """The process's start time (from /proc), or None once it is gone or a zombie."""
    try:
        fields = (PROC / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return None if fields[0] == "Z" else fields[19]


@pytest.fixture
def sweep_process(tmp_path):
    """Start the script above in its own process group; kill the group at the end."""
    procs = []

    def start(mode):
        marks = tmp_path / "marks"
        marks.mkdir()
        script = tmp_path / "sweep_script.py"
        script.write_text(_SCRIPT)
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        p = subprocess.Popen([sys.executable, str(script), str(marks), mode], cwd=tmp_path,
                             env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
        procs.append(p)
        deadline = time.monotonic() + 90
        while len(list(marks.iterdir())) < 2:        # both workers are inside a task
            if p.poll() is not None or time.monotonic() > deadline:
                out, err = p.communicate(timeout=10)
                pytest.fail(f"the sweep did not start two tasks (rc {p.returncode}): {err[-800:]}")
            time.sleep(0.1)
        workers = {int(m.name): _starttime(int(m.name)) for m in marks.iterdir()}
        assert all(workers.values()), "the workers should be running"
        return p, workers

    yield start
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)


def _survivors(workers: dict, within: float = 10.0) -> list:
    deadline = time.monotonic() + within
    while True:
        alive = [pid for pid, t in workers.items() if _starttime(pid) == t]
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.1)


@pytest.mark.slow     # a sweep in a subprocess, stopped by a signal
@needs_proc
def test_ctrl_c_to_the_terminal_group_stops_the_workers(sweep_process):
    """SIGINT to the whole process group, as Ctrl-C sends it: the workers ignore it, the
    parent gets KeyboardInterrupt only after it has stopped and reaped every worker."""
    p, workers = sweep_process("plain")
    os.killpg(p.pid, signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, err[-800:]
    assert "interrupted; live children: 0" in out
    assert _survivors(workers) == []


@pytest.mark.slow     # a sweep in a subprocess, stopped by a signal
@needs_proc
def test_sigterm_stops_the_workers_then_terminates_the_process(sweep_process):
    p, workers = sweep_process("plain")
    os.kill(p.pid, signal.SIGTERM)                   # the parent only, as `kill PID` does
    p.communicate(timeout=60)
    assert p.returncode == -signal.SIGTERM           # SIGTERM's default action, after cleanup
    assert _survivors(workers) == []


@pytest.mark.slow     # a sweep in a subprocess, stopped by a signal
@needs_proc
def test_sigterm_reaches_the_previous_handler_after_the_workers_are_gone(sweep_process):
    p, workers = sweep_process("term-handler")
    os.kill(p.pid, signal.SIGTERM)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 3, err[-800:]
    assert "handler ran; live children: 0" in out
    assert _survivors(workers) == []


@pytest.mark.slow     # a sweep in a subprocess, stopped by a signal
@needs_proc
def test_workers_die_with_a_parent_killed_outright(sweep_process):
    """SIGKILL cannot be caught: the workers' parent-death signal ends them (Linux)."""
    if not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux-only")
    p, workers = sweep_process("plain")
    os.kill(p.pid, signal.SIGKILL)
    p.communicate(timeout=60)
    assert _survivors(workers) == []


# --- the validation sweeps' task ---------------------------------------------------------

def test_monte_carlo_point_brackets_the_prediction():
    """Eq. 3 at d = 0.4, sigma = 0.04: the 95% interval (widened by the O(dt) bias
    allowance 4 dt) contains Theorem 1's -0.4506."""
    out = monte_carlo_point(paper.eq3(), d=0.4, sigma=0.04, runs=64, seed=3, dt=5e-4,
                            t_final=90.0, d_time=40.0, window_start=60.0)
    assert out["predicted"][0] == pytest.approx(-0.4506, abs=5e-5)
    assert abs(out["mean_error"][0] - out["predicted"][0]) < out["ci95"][0] + 4 * 5e-4
    assert out["realization_steps"] == 64 * 180_000 and out["diverged"] is False


def test_monte_carlo_interval_is_the_shared_95_percent_interval():
    """ci95 is nite.stats' Z95 times the standard error of the run means (here recomputed
    from the simulator's own result for the same seeded runs)."""
    from nite.simulation import simulate

    kw = dict(d=0.4, sigma=0.04, runs=8, seed=5, t_final=30.0, d_time=10.0, dt=2e-3)
    out = monte_carlo_point(paper.eq3(), window_start=20.0, **kw)
    res = simulate(paper.eq3(), 30.0, 2e-3, d=0.4, d_time=10.0, sigma=0.04, runs=8, seed=5,
                   window=(20.0, 30.0), keep=0, threads=1)
    assert out["mean_error"] == np.asarray(res.mean_error).tolist()
    assert out["ci95"][0] == pytest.approx(Z95 * float(np.ravel(res.stderr)[0]), rel=1e-15)


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(system="eq3"), NiteTypeError, "system must be a DOBLoop"),
    (dict(runs=0), NiteError, "runs must be >= 1"),
    (dict(runs=2.5), NiteTypeError, "runs must be a whole number"),
    (dict(seed=-1), NiteError, "seed must be >= 0"),
    (dict(sigma=-0.01), NiteError, "sigma must be >= 0"),
    (dict(sigma=float("nan")), NiteError, "sigma must be finite"),
    (dict(noise="pink"), NiteError, "noise must be one of"),
    (dict(t_final=0.0), NiteError, "t_final must be > 0"),
    (dict(window_start=200.0), NiteError, "window_start must be < t_final"),
    (dict(dt=True), NiteTypeError, "dt must be a number"),
    (dict(noise_hold=0), NiteError, "noise_hold must be >= 1"),
])
def test_monte_carlo_point_checks_its_arguments(kwargs, error, match):
    args = {"system": paper.eq3(), **kwargs}
    with pytest.raises(error, match=match):
        monte_carlo_point(args.pop("system"), **args)


def test_a_bad_point_is_named_by_index_before_any_worker_starts(monkeypatch):
    pts = [dict(system=paper.eq3(), d=0.4), dict(system=paper.eq3(), d=0.4, runs=0)]
    _no_workers(monkeypatch)
    with pytest.raises(NiteError, match=r"points\[1\]: runs must be >= 1"):
        sweep(monte_carlo_point, pts)
    too_many = [dict(system=paper.eq3(), d=0.4, runs=10**6)]     # 1.1e11 steps a point
    with pytest.raises(NiteError, match=r"points\[0\]: 1000000 runs of 110000 steps is "
                                        r"1\.1e\+11 steps in all, too many"):
        sweep(monte_carlo_point, too_many)


def test_max_deviation_finds_the_worst_point_and_counts_divergence():
    outs = [{"d": 0.1, "sigma": 0.01, "noise_hold": 1, "mean_error": [0.10], "predicted": [0.11],
             "ci95": [0.02], "diverged": False},
            {"d": 0.4, "sigma": 0.04, "noise_hold": 1, "mean_error": [0.50], "predicted": [0.45],
             "ci95": [0.025], "diverged": False},
            {"d": 0.9, "sigma": 0.04, "noise_hold": 1, "mean_error": [math.nan],
             "predicted": [0.9], "ci95": [math.nan], "diverged": "left every bound"}]
    dev = max_deviation(outs)
    assert dev["max_abs"] == pytest.approx(0.05, abs=1e-12)
    assert dev["at"] == {"d": 0.4, "sigma": 0.04, "noise_hold": 1}
    assert dev["in_ci95_units"] == pytest.approx(2.0, abs=1e-9) and dev["diverged"] == 1
    none = max_deviation(outs[2:])
    assert math.isnan(none["max_abs"]) and none["at"] is None and none["diverged"] == 1
    with pytest.raises(NiteError, match="channel must be < 1"):
        max_deviation(outs, channel=1)


# --- monte_carlo_point on threads ---------------------------------------------------------

@needs_proc
def test_monte_carlo_sweep_runs_on_threads_with_the_process_pools_results(monkeypatch):
    """monte_carlo_point releases the GIL (nogil kernel): the local sweep runs it on threads
    of this process, starting no worker process, with the results of the process pool (the
    task marked otherwise) and of plain calls, bit for bit (every point is seeded)."""
    import nite.sweep as sw

    assert monte_carlo_point.releases_gil is True
    kw = dict(system=paper.eq3(), sigma=0.04, runs=4, t_final=12.0, d_time=4.0,
              window_start=8.0, dt=2e-3)
    pts = [dict(kw, d=d, seed=11 + i) for i, d in enumerate((-0.4, 0.0, 0.4))]
    seen = []
    real_threads = sw._run_threads
    monkeypatch.setattr(sw, "_run_threads",
                        lambda *a: seen.append(_live_children()) or real_threads(*a))
    before = _live_children()
    on_threads = sweep(monte_carlo_point, pts, workers=2)
    assert len(seen) == 1 and _live_children() <= before       # no process was started

    def same(outs):
        return [{k: v for k, v in o.items() if k != "seconds"} for o in outs]

    monkeypatch.setattr(monte_carlo_point, "releases_gil", False)
    on_processes = sweep(monte_carlo_point, pts, workers=2)
    assert len(seen) == 1                                       # this one used processes
    assert same(on_threads) == same(on_processes) == same(monte_carlo_point(**p) for p in pts)
