"""The validation sweep's cost: points x runs of ``monte_carlo_point`` on Eq. (3), through
``nite.sweep`` on the local process pool, a Dask ``LocalCluster``, and a ``dask scheduler``
with ``dask worker`` processes started separately (loopback), against the same points run
one after another in this process, all measured in one run.

Warm against warm: the serial baseline and every backend run with nite imported and the
simulation kernel compiled or loaded in every process that computes. The local pool forks
its workers from this (warmed) process on each sweep, so its timing includes starting the
pool; the Dask workers exist before the timing starts (a cluster is started once and used
for many sweeps) and are warmed by a small sweep first. What is not in the timed figures is
reported beside them: the cost of starting a local pool (a sweep of empty tasks) and of
starting each cluster.

The scaling constant is the wall time per realization-step per worker,
``seconds * workers / realization_steps``: constant when a backend scales perfectly, and
comparable with the serial run's seconds per realization-step (efficiency = serial
constant / backend constant = speedup / workers).

``run()`` returns the numbers as a dict (``benchmarks/run.py`` puts them in
``reports/bench.json``); ``python benchmarks/sweep_bench.py`` prints them. Timings are single
wall-clock measurements on a shared machine: read them with the load average beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nite import paper
from nite.sweep import monte_carlo_point, sweep

__all__ = ["run"]

_FIELDS = ("mean_error", "ci95", "predicted", "realization_steps")


def _noop(i):
    return i


def _points(npoints, runs, t_final, dt):
    loop = paper.eq3()
    return [dict(system=loop, d=float(dv), sigma=0.04, runs=runs, seed=i, t_final=t_final,
                 d_time=t_final * 50 / 110, window_start=t_final * 70 / 110, dt=dt)
            for i, dv in enumerate(np.linspace(-0.8, 0.8, npoints))]


def _identical(a, b) -> bool:
    return all(x[f] == y[f] for x, y in zip(a, b, strict=True) for f in _FIELDS)


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def _backend(seconds, workers, steps, t_serial):
    return {"seconds": seconds, "workers": workers, "speedup_over_serial": t_serial / seconds,
            "efficiency": t_serial / seconds / workers,
            "ns_per_realization_step_per_worker": 1e9 * seconds * workers / steps,
            "realization_steps_per_s": steps / seconds}


class _ExternalCluster:
    """``dask scheduler`` + ``dask worker`` processes on 127.0.0.1, each in its own session."""

    def __init__(self, n_workers):
        self.n, self.procs = n_workers, []
        self.dir = tempfile.TemporaryDirectory(prefix="nite-sweep-bench-")

    def _spawn(self, *args):
        p = subprocess.Popen([sys.executable, "-m", "dask", *args], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, cwd=self.dir.name,
                             start_new_session=True)
        self.procs.append(p)
        return p

    def __enter__(self):
        from dask.distributed import Client

        sched_file = Path(self.dir.name) / "scheduler.json"
        sched = self._spawn("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                            "--scheduler-file", str(sched_file))
        deadline = time.monotonic() + 120
        while True:
            try:
                self.address = json.loads(sched_file.read_text())["address"]
                break
            except (OSError, ValueError, KeyError):
                if sched.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("dask scheduler did not start") from None
                time.sleep(0.1)
        for i in range(self.n):
            self._spawn("worker", "--scheduler-file", str(sched_file), "--nthreads", "1",
                        "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1",
                        "--name", f"w{i}", "--local-directory", str(Path(self.dir.name) / f"w{i}"),
                        "--death-timeout", "60")
        with Client(self.address, timeout="60s", set_as_default=False) as c:
            c.wait_for_workers(self.n, timeout=120)
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        for p in self.procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(timeout=15)
        self.dir.cleanup()


def run(npoints: int = 12, runs: int = 64, t_final: float = 110.0, dt: float = 1e-3,
        workers: int | None = None, external: bool = True) -> dict:
    """Time one sweep of ``npoints`` x ``runs`` on every backend, warm against warm.

    Parameters
    ----------
    npoints, runs : points of the sweep (d from -0.8 to 0.8 at sigma = 0.04) and seeded runs
        per point.
    t_final, dt : horizon and step of each run (window and disturbance time scale with it).
    workers : processes / Dask workers (default: the cores this process may use).
    external : also time a separately started ``dask scheduler`` + ``dask worker`` cluster.

    Returns
    -------
    dict
        Per backend: seconds, speedup over serial, efficiency, the scaling constant
        (ns per realization-step per worker); start-up costs apart; whether every backend
        returned bit-for-bit the serial result; the load average before and after.
    """
    workers = workers or len(os.sched_getaffinity(0))
    pts = _points(npoints, runs, t_final, dt)
    load_before = os.getloadavg()
    monte_carlo_point(**{**pts[0], "runs": 2, "t_final": 2.0, "d_time": 1.0,
                         "window_start": 1.5})                        # warm this process
    t_serial, serial = _timed(lambda: [monte_carlo_point(**p) for p in pts])
    steps = sum(o["realization_steps"] for o in serial)
    out = {"points": npoints, "runs_per_point": runs, "t_final_s": t_final, "dt": dt,
           "realization_steps": steps, "workers": workers,
           "serial": {"seconds": t_serial,
                      "ns_per_realization_step": 1e9 * t_serial / steps},
           "startup": {}, "identical_to_serial": {}}

    t_pool, _ = _timed(lambda: sweep(_noop, [{"i": i} for i in range(workers)],
                                     workers=workers))
    out["startup"]["local_pool_s"] = t_pool
    t_local, local = _timed(lambda: sweep(monte_carlo_point, pts, workers=workers))
    # a task whose kernel releases the GIL runs on threads of this process (nite.sweep)
    kind = "threads" if getattr(monte_carlo_point, "releases_gil", False) else "processes"
    out["local"] = {**_backend(t_local, workers, steps, t_serial), "kind": kind}
    out["identical_to_serial"]["local"] = _identical(local, serial)

    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        out["dask_skipped"] = "dask.distributed is not installed"
        return out
    warm = [{**p, "runs": 2, "t_final": 2.0, "d_time": 1.0, "window_start": 1.5}
            for p in pts[:workers]]
    t0 = time.perf_counter()
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None, host="127.0.0.1") as cluster, \
            Client(cluster, set_as_default=False) as client:
        client.wait_for_workers(workers, timeout=120)
        out["startup"]["dask_local_cluster_s"] = time.perf_counter() - t0
        sweep(monte_carlo_point, warm, scheduler=client)
        t_dask, on_dask = _timed(lambda: sweep(monte_carlo_point, pts, scheduler=client))
    out["dask_local_cluster"] = _backend(t_dask, workers, steps, t_serial)
    out["identical_to_serial"]["dask_local_cluster"] = _identical(on_dask, serial)

    if external:
        t0 = time.perf_counter()
        with _ExternalCluster(workers) as ext:
            out["startup"]["dask_external_cluster_s"] = time.perf_counter() - t0
            with Client(ext.address, timeout="60s", set_as_default=False) as client:
                sweep(monte_carlo_point, warm, scheduler=client)
            # given only the address, as a user of a shared cluster would: the sweep opens
            # and closes its own client, inside the timing
            t_ext, on_ext = _timed(lambda: sweep(monte_carlo_point, pts, scheduler=ext.address))
        out["dask_external_cluster"] = _backend(t_ext, workers, steps, t_serial)
        out["identical_to_serial"]["dask_external_cluster"] = _identical(on_ext, serial)
    out["load_average_before_after"] = [load_before[0], os.getloadavg()[0]]
    out["note"] = ("warm against warm: local workers are forked from the warmed parent on each "
                   "sweep (pool start included); Dask workers exist and are warmed before "
                   "timing (cluster start reported apart). Single wall-clock runs on a shared "
                   "machine.")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=12)
    ap.add_argument("--runs", type=int, default=64)
    ap.add_argument("--t-final", type=float, default=110.0)
    ap.add_argument("--no-external", action="store_true",
                    help="skip the separately started dask scheduler/worker cluster")
    a = ap.parse_args(argv)
    out = run(a.points, a.runs, a.t_final, external=not a.no_external)
    print(json.dumps(out, indent=2))
    s = out["serial"]
    print(f"sweep {out['points']} points x {out['runs_per_point']} runs "
          f"({out['realization_steps']:.3g} realization-steps), {out['workers']} workers; "
          f"serial {s['seconds']:.2f} s ({s['ns_per_realization_step']:.1f} ns/step)")
    for name in ("local", "dask_local_cluster", "dask_external_cluster"):
        if name in out:
            b = out[name]
            print(f"  {name:22s} {b['seconds']:7.2f} s  {b['speedup_over_serial']:5.2f}x serial  "
                  f"efficiency {b['efficiency']:.2f}  "
                  f"{b['ns_per_realization_step_per_worker']:.1f} ns/step/worker  "
                  f"identical: {out['identical_to_serial'][name]}")
    print(f"  start-up (not in the timings): {out['startup']}; load average "
          f"{out.get('load_average_before_after')}")


if __name__ == "__main__":
    main()
