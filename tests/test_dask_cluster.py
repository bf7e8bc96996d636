"""nite.sweep on Dask, the way a cluster is really used: a LocalCluster, and a `dask scheduler`
and `dask worker` processes started separately (the sweep given only the scheduler's
address), a worker killed mid-sweep, and a sweep interrupted by a signal.

Loopback only (127.0.0.1). Every process started here runs in its own session and is killed
with its group at the end, also when a test fails; every wait has a deadline. Skipped, with
the reason, when dask.distributed is not installed.
"""

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip(
    "dask.distributed", reason="the Dask tests need dask[distributed] (the notebooks' extra)")

from nite import paper  # noqa: E402
from nite.errors import NiteError  # noqa: E402
from nite.sweep import monte_carlo_point, sweep  # noqa: E402

# every test starts a Dask cluster (processes, a scheduler, workers): make test-all runs them
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("mean_error", "ci95", "predicted", "realization_steps", "diverged")


def _square(x):
    return x * x


def _same(a_outs, b_outs):
    """Bit-for-bit: the floats of every field compared with ==, point by point."""
    assert len(a_outs) == len(b_outs)
    for i, (a, b) in enumerate(zip(a_outs, b_outs, strict=True)):
        for f in FIELDS:
            assert a[f] == b[f], f"point {i}, {f}: {a[f]!r} != {b[f]!r}"


def _deadline_wait(predicate, timeout, what, poll=0.1):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll)


class _Cluster:
    """A `dask scheduler` and `dask worker` processes, each in its own process group."""

    def __init__(self, folder: Path, **env):
        self.folder = folder
        self.file = folder / "scheduler.json"
        self.procs: list[subprocess.Popen] = []
        self.workers: dict[str, subprocess.Popen] = {}     # name -> process
        self.env = {**os.environ, "PYTHONPATH": str(ROOT), "DASK_LOGGING__DISTRIBUTED": "warning",
                    **env}

    def _spawn(self, name, *args):
        log = open(self.folder / f"{name}.log", "w")
        p = subprocess.Popen([sys.executable, "-m", "dask", *args], stdout=log,
                             stderr=subprocess.STDOUT, cwd=self.folder, env=self.env,
                             start_new_session=True)
        log.close()
        self.procs.append(p)
        return p

    def log(self, name):
        path = self.folder / f"{name}.log"
        return path.read_text()[-1500:] if path.exists() else ""

    def start(self, n_workers: int, nanny: bool = False) -> str:
        """Start the scheduler and ``n_workers`` workers (with ``nanny``, each worker is a
        nanny process that restarts its worker process when it dies; ``pids`` are then
        the worker processes', the nannies' children)."""
        sched = self._spawn("scheduler", "scheduler", "--host", "127.0.0.1", "--port", "0",
                            "--no-dashboard", "--scheduler-file", str(self.file))

        def ready():
            if sched.poll() is not None:
                pytest.fail(f"dask scheduler exited: {self.log('scheduler')}")
            try:
                return "address" in json.loads(self.file.read_text())
            except (OSError, ValueError):
                return False

        _deadline_wait(ready, 90, "the scheduler file")
        self.address = json.loads(self.file.read_text())["address"]
        assert self.address.startswith("tcp://127.0.0.1:")
        for i in range(n_workers):
            name = f"w{i}"
            self.workers[name] = self._spawn(
                name, "worker", "--scheduler-file", str(self.file), "--nthreads", "1",
                "--nworkers", "1", "--nanny" if nanny else "--no-nanny", "--no-dashboard",
                "--host", "127.0.0.1",
                "--name", name, "--local-directory", str(self.folder / name),
                "--death-timeout", "60")
        with distributed.Client(self.address, timeout="60s", set_as_default=False) as c:
            try:
                c.wait_for_workers(n_workers, timeout=120)
            except TimeoutError:
                logs = " | ".join(self.log(n) for n in self.workers)
                pytest.fail(f"workers did not join: {logs}")
            self.pids = c.run(os.getpid)                     # worker address -> pid
        if not nanny:
            assert sorted(self.pids.values()) == sorted(p.pid for p in self.workers.values())
        return self.address

    def stop(self):
        """SIGTERM each group, a short grace, then SIGKILL: nothing here holds data."""
        for p in reversed(self.procs):
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        for p in self.procs:
            try:
                p.wait(timeout=3)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(timeout=15)


@pytest.fixture
def cluster(tmp_path):
    c = _Cluster(tmp_path)
    try:
        yield c
    finally:
        c.stop()


def _points(n, t_final=40.0, runs=8, dt=2e-3):
    kw = dict(system=paper.eq3(), runs=runs, t_final=t_final, d_time=0.25 * t_final,
              window_start=0.6 * t_final, dt=dt, sigma=0.04)
    return [dict(kw, d=-0.6 + 1.2 * i / max(n - 1, 1), seed=10 + i) for i in range(n)]


def test_same_code_on_a_dask_local_cluster():
    pts = _points(3)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, host="127.0.0.1") as lc, \
            distributed.Client(lc, set_as_default=False) as client:
        on_dask = sweep(monte_carlo_point, pts, scheduler=client)
        by_cluster = sweep(_square, [{"x": 3}], scheduler=lc)
        by_address = sweep(_square, [{"x": 4}], scheduler=lc.scheduler_address)
        assert client.status == "running"          # a Client given is left open
    local = sweep(monte_carlo_point, pts, workers=2)
    assert by_cluster == [9] and by_address == [16]
    _same(on_dask, local)                           # seeded: identical on either backend


def test_sweep_given_only_the_address_of_a_separately_started_cluster(cluster):
    address = cluster.start(n_workers=2)
    pids = sweep(os.getpid, [{}] * 6, scheduler=address)   # where did each task run?
    assert set(pids) <= set(cluster.pids.values()) and os.getpid() not in pids
    pts = _points(4)
    on_cluster = sweep(monte_carlo_point, pts, scheduler=address, progress=True)
    _same(on_cluster, sweep(monte_carlo_point, pts, workers=2))


def test_a_worker_killed_mid_sweep_changes_nothing(cluster):
    """SIGKILL one of two workers while it runs a point: the scheduler gives its tasks to
    the other worker, and the sweep's result is bit-for-bit the local one."""
    address = cluster.start(n_workers=2)
    # Long enough points that the kill lands inside one: calibrate the horizon on this
    # machine (each point ~2 s single-threaded; the load of the moment only lengthens it).
    probe = monte_carlo_point(**_points(1, t_final=20.0, runs=16, dt=1e-3)[0])
    rate = probe["realization_steps"] / max(probe["seconds"], 1e-9)
    t_final = float(min(max(round(2.0 * rate / 16 * 1e-3), 30), 3000))
    pts = _points(6, t_final=t_final, runs=16, dt=1e-3)
    local = sweep(monte_carlo_point, pts, workers=2)

    done, killed = threading.Event(), {}

    def kill_a_busy_worker():
        with distributed.Client(address, timeout="30s", set_as_default=False) as c:
            deadline = time.monotonic() + 120
            while not done.is_set() and time.monotonic() < deadline:
                busy = {w: [k for k in ks if str(k).startswith("sweep-")]
                        for w, ks in c.processing().items()}
                busy = {w: ks for w, ks in busy.items() if ks}
                if busy:
                    time.sleep(0.3)                # into the point, not at its start
                    victim = sorted(busy)[0]
                    keys = [k for k in c.processing().get(victim, ())
                            if str(k).startswith("sweep-")]
                    if keys and not done.is_set():
                        os.kill(cluster.pids[victim], signal.SIGKILL)
                        killed.update(worker=victim, keys=keys)
                        return
                time.sleep(0.05)

    killer = threading.Thread(target=kill_a_busy_worker, daemon=True)
    killer.start()
    try:
        on_cluster = sweep(monte_carlo_point, pts, scheduler=address)
    finally:
        done.set()
        killer.join(timeout=60)
    assert killed, "no worker was killed while it held a point: the points were too short"
    victim = next(p for p in cluster.workers.values() if p.pid == cluster.pids[killed["worker"]])
    assert victim.wait(timeout=30) == -signal.SIGKILL
    with distributed.Client(address, timeout="30s", set_as_default=False) as c:
        left = c.scheduler_info()["workers"]
        assert killed["worker"] not in left and len(left) == 1
        # the scheduler's own record: each key the victim held was released when the worker
        # was lost, and then computed, and put in memory, by the surviving worker
        (survivor,) = left
        for key in killed["keys"]:
            story = c.story(key)
            lost = [e for e in story if e[0] == "scheduler" and e[2:4] == ("processing", "released")
                    and str(e[5]).startswith("handle-worker-cleanup")]
            finished_on = {e[0] for e in story if e[0] != "scheduler"
                           and e[2:4] == ("executing", "memory")}
            assert lost, f"{key}: no release on the worker's loss in {story}"
            assert finished_on == {survivor}, f"{key} finished on {finished_on}"
    _same(on_cluster, local)
    print(f"killed {killed['worker']} holding {killed['keys']} of 6 points, "
          f"t_final = {t_final:g} s x 16 runs")


def _sweep_in_thread(*args, **kwargs):
    """``sweep(*args, **kwargs)`` in a daemon thread: a sweep that hangs fails the test
    (``join`` with a deadline) instead of hanging it. Returns (thread, outcome)."""
    outcome = {}

    def run():
        try:
            outcome["result"] = sweep(*args, **kwargs)
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            outcome["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, outcome


def _sweep_keys(c):
    return c.run_on_scheduler(lambda dask_scheduler: [str(k) for k in dask_scheduler.tasks
                                                      if str(k).startswith("sweep-")])


def test_a_sweep_whose_workers_all_die_fails_in_bounded_time(cluster, monkeypatch):
    """SIGKILL both workers (no nanny: nothing restarts them) while each holds a point. The
    sweep does not wait for workers that never come: after WORKERLESS_TIMEOUT_S (3 s here)
    of an empty cluster it raises, naming the scheduler, the workers lost and the points
    not computed, and its tasks are released on the scheduler. The same on a cluster that
    never had a worker."""
    monkeypatch.setattr("nite.sweep.WORKERLESS_TIMEOUT_S", 3)
    address = cluster.start(n_workers=2)

    def slow(i):
        time.sleep(120)
        return i

    thread, outcome = _sweep_in_thread(slow, [{"i": i} for i in range(4)], scheduler=address)
    with distributed.Client(address, timeout="30s", set_as_default=False) as c:
        def both_busy():
            return sum(any(str(k).startswith("sweep-") for k in ks)
                       for ks in c.processing().values()) == 2

        _deadline_wait(both_busy, 60, "both workers running a point")
        for pid in cluster.pids.values():
            os.kill(pid, signal.SIGKILL)
        thread.join(timeout=90)              # "raised, not hung": 3 s + a poll, in fact
        assert not thread.is_alive(), "the sweep hung after all its workers died"
        err = outcome.get("error")
        assert isinstance(err, NiteError), outcome
        msg = str(err)
        assert "\n" not in msg
        assert f"all 2 workers of the Dask cluster at {address} were lost" in msg, msg
        assert "none joined within 3 s; 4 of 4 points not computed (points[0], points[1], "\
               "points[2], points[3])" in msg, msg
        assert f"start workers (dask worker {address})" in msg, msg
        _deadline_wait(lambda: _sweep_keys(c) == [], 30, "the sweep's tasks to be released")

        thread, outcome = _sweep_in_thread(lambda x: x * x, [{"x": 2}], scheduler=address)
        thread.join(timeout=90)
        assert not thread.is_alive(), "a sweep on a cluster with no workers hung"
        assert isinstance(outcome.get("error"), NiteError), outcome
        assert f"the Dask cluster at {address} has no workers and none joined within 3 s; " \
               "1 of 1 points not computed (points[0])" in str(outcome["error"])


def test_with_a_nanny_a_lost_worker_is_replaced_and_its_point_resubmitted(tmp_path):
    """With a nanny, a worker that dies running a point is restarted and the scheduler
    resubmits the point: the sweep's result is complete. A point that kills every worker
    that runs it (more than the scheduler's allowed-failures, 1 here) is Dask's
    KilledWorker, raised as one line naming the point."""
    c = _Cluster(tmp_path, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="1")
    try:
        address = c.start(n_workers=1, nanny=True)
        marker = tmp_path / "killed-once"

        def dies_once(i):
            if i == 1 and not marker.exists():
                marker.write_text(str(os.getpid()))
                os.kill(os.getpid(), signal.SIGKILL)
            return i * i

        thread, outcome = _sweep_in_thread(dies_once, [{"i": i} for i in range(3)],
                                           scheduler=address)
        thread.join(timeout=120)
        assert not thread.is_alive(), "the sweep hung after its worker was restarted"
        assert outcome.get("result") == [0, 1, 4], outcome
        assert int(marker.read_text()) == next(iter(c.pids.values()))    # it really died

        def always_dies(i):
            os.kill(os.getpid(), signal.SIGKILL)

        thread, outcome = _sweep_in_thread(always_dies, [{"i": 0}, {"i": 1}],
                                           scheduler=address)
        thread.join(timeout=120)
        assert not thread.is_alive(), "the sweep hung on a point that kills its workers"
        err = outcome.get("error")
        assert isinstance(err, NiteError), outcome
        assert re.fullmatch(rf"points\[[01]\]: 2 workers of the Dask cluster at {address} "
                            r"died running it \(the last tcp://127\.0\.0\.1:\d+; .*", str(err)), err
    finally:
        c.stop()


_DASK_SCRIPT = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from nite.sweep import sweep

    def slow(i):
        end = time.monotonic() + 30
        while time.monotonic() < end and not Path(sys.argv[2]).exists():
            time.sleep(0.05)
        return i

    try:
        sweep(slow, [{"i": i} for i in range(4)], scheduler=sys.argv[1])
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(130)
""")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupted_dask_sweep_cancels_its_tasks_and_closes_its_client(cluster, tmp_path,
                                                                            signum):
    address = cluster.start(n_workers=1)
    script, stop = tmp_path / "dask_sweep.py", tmp_path / "stop"
    script.write_text(_DASK_SCRIPT)
    with distributed.Client(address, timeout="30s", set_as_default=False) as c:
        p = subprocess.Popen([sys.executable, str(script), address, str(stop)], cwd=tmp_path,
                             env=cluster.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, start_new_session=True)
        cluster.procs.append(p)

        def sweep_keys():
            return c.run_on_scheduler(
                lambda dask_scheduler: [str(k) for k in dask_scheduler.tasks
                                        if str(k).startswith("sweep-")])

        def clients():
            return c.run_on_scheduler(lambda dask_scheduler: sorted(dask_scheduler.clients))

        try:
            _deadline_wait(lambda: len(sweep_keys()) == 4 or p.poll() is not None, 90,
                           "the sweep's four tasks on the scheduler")
            assert p.poll() is None, p.stderr.read()[-800:]
            assert len(clients()) == 3                 # ours, the script's, fire-and-forget
            os.killpg(p.pid, signum)
            out, err = p.communicate(timeout=60)
            if signum == signal.SIGINT:
                assert p.returncode == 130 and "interrupted" in out, err[-800:]
            else:
                assert p.returncode == -signal.SIGTERM, err[-800:]
            _deadline_wait(lambda: sweep_keys() == [], 30, "the sweep's tasks to be released")
            _deadline_wait(lambda: clients() == sorted([c.id, "fire-and-forget"]), 30,
                           "the script's client to be closed")
        finally:
            stop.write_text("")                        # let the running task's thread end


def test_an_unreachable_scheduler_fails_in_bounded_time(monkeypatch):
    """The bound is Dask's own connect timeout, which the sweep passes (no clock is read)."""
    import dask.distributed

    timeouts = []

    class Spy(dask.distributed.Client):
        def __init__(self, *args, **kwargs):
            timeouts.append(kwargs.get("timeout"))
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(dask.distributed, "Client", Spy)
    monkeypatch.setattr("nite.sweep.CONNECT_TIMEOUT_S", 2)
    with pytest.raises(NiteError, match="no Dask scheduler answered at tcp://127.0.0.1:9 "
                                        "within 2 s"):
        sweep(_square, [{"x": 1}], scheduler="tcp://127.0.0.1:9")
    assert timeouts == ["2s"]
