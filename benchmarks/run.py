"""`make bench`: nite's speed as ratios against baselines measured in this same process.

1. One realization of the Fig. 3 scenario (Eq. 3, sigma = 0.04, dt = 1e-3) against
   python-control running *the same algorithm*: the ZOH-discretized loop as a discrete-time
   ``nlsys`` with the saturation inside, ``input_output_response`` on the step grid, fed the
   identical noise samples (nite's user-noise path); the trajectories must agree to 1e-12.
   Per-step ratios for one realization and for batched runs. Apart, labelled as a different
   algorithm: the continuous loop integrated by RK45 (what a python-control user would
   first write).
2. Throughput against runs (1, 64, 1024, 16384) and horizon, with the peak memory of each;
   the batched rate against the arithmetic bound (RNG and kernel measured alone).
3. The Theorem 1 curves: 10 000 (d, sigma) points, against a scalar brentq loop.
4. The sweep (benchmarks/sweep_bench.py when present) and the CLI start-up
   (benchmarks/startup.py when present).

Writes reports/bench.json and prints a table. Timings are wall-clock medians; on a shared
machine they are noisy (other processes take the cores): rerun on a quiet one.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import tracemalloc
from pathlib import Path

import numba
import numpy as np
from scipy.optimize import brentq

from nite import paper
from nite._kernel import _fill
from nite._python_control_ref import python_control_discrete_response, python_control_response
from nite.averaging import h_gaussian
from nite.noise import Noise
from nite.simulation import noise_samples, simulate
from nite.theory import theorem1

try:
    from nite.pipeline.paths import BENCH_JSON
except ImportError:  # the pipeline before its move into nite/pipeline
    from nite.paths import BENCH_JSON

sys.path.insert(0, str(Path(__file__).resolve().parent))


def timed(fn, repeat=3):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


EQ3 = dict(d=0.4, d_time=50.0, sigma=0.04)


def bench_single(horizon=150.0, pc_horizon=20.0, rk_horizon=4.0, dt=1e-3, quick=False):
    """One realization: nite (cached realization, no threads) against python-control's
    discrete loop on the same noise, per step; RK45 apart."""
    if quick:
        horizon, pc_horizon, rk_horizon = 20.0, 2.0, 1.0
    loop = paper.eq3()
    D = loop.realization().discretize(dt)
    n = int(round(horizon / dt))
    kw = dict(window=(2 * horizon / 3, horizon), keep=1, **{**EQ3, "d_time": horizon / 3})
    simulate(loop, horizon, dt, **kw)                                  # warm
    t_nite, res = timed(lambda: simulate(loop, horizon, dt, **kw), repeat=5 if quick else 20)
    # python-control, the same discrete loop, the same noise samples (run 0's stream)
    m = int(round(pc_horizon / dt))
    noise = noise_samples(0, 0, m, sigma=EQ3["sigma"])
    k = np.arange(m)
    dist = np.where(k * dt >= pc_horizon / 3, EQ3["d"], 0.0)
    # timed as nite is (the median of several runs), so one stall does not set the ratio
    t_pc, y_pc = timed(lambda: python_control_discrete_response(D, m, np.ones(m), dist, noise),
                       repeat=3)
    same = simulate(loop, pc_horizon, dt, noise=noise, d=EQ3["d"], d_time=pc_horizon / 3,
                    record_every=1)
    agree = float(np.max(np.abs(same.y[0, 0] - y_pc[0])))
    assert agree < 1e-12, f"python-control and nite disagree by {agree:g}"
    seeded = simulate(loop, pc_horizon, dt, d=EQ3["d"], sigma=EQ3["sigma"], seed=0,
                      d_time=pc_horizon / 3, record_every=1)
    assert np.array_equal(seeded.y, same.y), "the documented stream is not what nite draws"
    pc_step = t_pc / m
    nite_step = t_nite / n
    # RK45 (a different algorithm: continuous time, adaptive, noise interpolated linearly)
    r_n = int(round(rk_horizon / dt))
    T = np.arange(r_n) * dt
    t_rk, _ = timed(lambda: python_control_response(loop.realization(), T, np.ones(r_n),
                                                    np.zeros(r_n), noise[0, :r_n],
                                                    max_step=dt), repeat=1)
    return {
        "horizon_s": horizon, "dt": dt, "steps": n, "nite_s": t_nite,
        "nite_ns_per_step": nite_step * 1e9,
        "python_control_discrete_horizon_s": pc_horizon,
        "python_control_discrete_s": t_pc, "python_control_us_per_step": pc_step * 1e6,
        "ratio_per_step_one_realization": pc_step / nite_step,
        "goal_ratio_one_realization": 300.0,
        "max_abs_dy_same_noise": agree, "agreement_goal": 1e-12,
        "rk45_different_algorithm": {
            "horizon_s": rk_horizon, "seconds": t_rk, "us_per_step": t_rk / r_n * 1e6,
            "ratio_per_step": (t_rk / r_n) / nite_step,
            "note": "different algorithm (adaptive RK45 on the continuous loop, noise "
                    "interpolated linearly): what a python-control user would first write"},
    }


_FIRST_CALL = (
    "import time; t = time.perf_counter(); from nite import paper, simulate; "
    "simulate(paper.eq3(), 1.0, 1e-3, sigma=0.04, runs=64, d=0.4, d_time=0.5); "
    "simulate(paper.eq3(), 1.0, 1e-3, sigma=0.04, averaged=True); "
    "print(time.perf_counter() - t)"
)


def first_call_seconds():
    """Import + first simulation in a fresh process, twice on one new, empty numba cache
    (and kernel folder): the first compiles everything, the second loads what the first
    cached. Their difference is the compile time."""
    with tempfile.TemporaryDirectory() as empty:
        env = {**os.environ, "NUMBA_CACHE_DIR": empty}
        cold, warm = (float(subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env,
                                           check=True, capture_output=True,
                                           text=True).stdout) for _ in range(2))
    return cold, warm


def rng_rate(threads, seconds=1.0):
    """Standard normals per second on ``threads`` threads, drawn by the kernel's own
    generator (``nite._kernel._fill``: Philox4x32-10 + Box-Muller, 64 lanes, the kernel's
    256-draw buffer), alone."""
    count = [0] * threads
    runs = np.arange(64, dtype=np.int64)
    gauss = int(Noise.GAUSSIAN)
    _fill(np.empty((256, 64)), gauss, 0, runs, np.uint64(0), np.uint64(0))   # compiled

    def work(i):
        buf = np.empty((256, 64))
        t_end = time.perf_counter() + seconds
        c = 0
        while time.perf_counter() < t_end:
            for _ in range(16):
                _fill(buf, gauss, c, runs, np.uint64(i), np.uint64(0))
                c += 64
            count[i] += 16 * buf.size

    ts = [threading.Thread(target=work, args=(i,)) for i in range(threads)]
    t = time.perf_counter()
    for th in ts:
        th.start()
    for th in ts:
        th.join()
    return sum(count) / (time.perf_counter() - t)


def bench_monte_carlo(runs=1024, horizon=150.0, dt=1e-3, quick=False):
    """Batched rate (Eq. 3, both cores) against the bound set by the generator and the loop
    arithmetic measured alone; compile time apart."""
    if quick:
        runs, horizon = 128, 15.0
    loop = paper.eq3()
    kw = dict(runs=runs, keep=0, window=(2 * horizon / 3, horizon),
              **{**EQ3, "d_time": horizon / 3})
    compile_s, cached_s = first_call_seconds()
    simulate(loop, 1.0, dt, **{**kw, "runs": 64, "window": None, "d_time": 0.5})  # warm
    t_mc, res = timed(lambda: simulate(loop, horizon, dt, **kw), repeat=3)
    steps = res.info["realization_steps"]
    rate = steps / t_mc
    t_k, _ = timed(lambda: simulate(loop, horizon, dt, **{**kw, "sigma": 0.0}), repeat=3)
    kernel_rate = steps / t_k
    ncores = os.cpu_count() or 1
    rng = rng_rate(ncores)
    bound = 1.0 / (1.0 / rng + 1.0 / kernel_rate)
    return {
        "runs": runs, "horizon_s": horizon, "dt": dt, "realization_steps": steps,
        "seconds": t_mc, "realization_steps_per_s": rate, "goal": 2.5e8,
        "mean_error": float(res.mean_error[0]), "stderr": float(res.stderr[0]),
        "first_call_s_empty_cache": compile_s, "first_call_s_warm_cache": cached_s,
        "compile_s": compile_s - cached_s, "threads": res.info["threads"],
        "kernel_only_steps_per_s": kernel_rate, "rng_normals_per_s": rng,
        "bound_steps_per_s": bound, "fraction_of_bound": rate / bound,
        "bound_note": "bound = 1/(1/rng + 1/kernel): the time of the kernel's generator "
                      "alone on all cores (one normal per realization-step for Eq. 3) plus "
                      "that of the loop arithmetic alone (sigma = 0), both measured here; "
                      "the two run one after the other in each thread, but a fraction above "
                      "100 % is possible where the CPU overlaps one with the other",
    }


def bench_scaling(quick=False):
    """Throughput and peak memory against runs and horizon (Eq. 3, all cores, keep=0)."""
    loop = paper.eq3()
    plan = [(1, 15.0), (1, 150.0), (64, 15.0), (64, 150.0), (1024, 15.0), (1024, 150.0),
            (16384, 15.0)]
    if quick:
        plan = [(1, 15.0), (64, 15.0), (1024, 1.5), (16384, 0.15)]
    rows = []
    for runs, horizon in plan:
        kw = dict(runs=runs, keep=0, window=(2 * horizon / 3, horizon),
                  **{**EQ3, "d_time": horizon / 3})
        simulate(loop, min(horizon, 1.0), 1e-3, **{**kw, "runs": min(runs, 64),
                                                  "window": None, "d_time": 0.1})
        t, res = timed(lambda kw=kw, horizon=horizon: simulate(loop, horizon, 1e-3, **kw),
                       repeat=3)
        tracemalloc.start()
        simulate(loop, horizon, 1e-3, **kw)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        rows.append({"runs": runs, "horizon_s": horizon,
                     "realization_steps_per_s": res.info["realization_steps"] / t,
                     "seconds": t, "peak_traced_bytes": peak})
    return rows


def bench_theorem(npts=100):
    loop = paper.eq3()
    d = np.linspace(-0.95, 0.95, npts)[:, None]
    s = np.linspace(0.0, 0.06, npts)[None, :]
    theorem1(loop, 1.0, d, s)
    t_vec, ss = timed(lambda: theorem1(loop, 1.0, d, s), repeat=5)
    kappa = loop.noise_gain * np.broadcast_to(s, (npts, npts)).ravel()
    dd = np.broadcast_to(d, (npts, npts)).ravel()
    sub = slice(0, 1000)

    def scalar():
        out = []
        for di, ki in zip(dd[sub], kappa[sub], strict=True):
            u = brentq(lambda x, di=di, ki=ki: float(h_gaussian(x, -1, 1, ki)) + di,
                       -60, 60, xtol=1e-13)
            out.append((u + di) / 4.0)
        return np.array(out)

    t_sc, e_sc = timed(scalar, repeat=1)
    t_sc *= dd.size / 1000
    assert np.allclose(e_sc, ss.e_ss.ravel()[sub], atol=1e-10)
    return {"points": int(dd.size), "seconds": t_vec, "goal_s": 0.05,
            "scalar_brentq_s_extrapolated": t_sc, "speedup": t_sc / t_vec}


def bench_sweep(npoints=12, runs=64):
    from dask.distributed import Client, LocalCluster

    from nite.sweep import monte_carlo_point, sweep

    loop = paper.eq3()
    pts = [dict(system=loop, d=dv, sigma=0.04, runs=runs, seed=i, t_final=110.0, d_time=50.0,
                window_start=70.0, dt=1e-3) for i, dv in enumerate(np.linspace(-0.8, 0.8, npoints))]
    monte_carlo_point(**{**pts[0], "runs": 1, "t_final": 80.0})   # warm this process
    t0 = time.perf_counter()
    serial = [monte_carlo_point(**p) for p in pts]
    t_serial = time.perf_counter() - t0
    t0 = time.perf_counter()
    local = sweep(monte_carlo_point, pts)
    t_local = time.perf_counter() - t0
    with LocalCluster(n_workers=os.cpu_count() or 1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        sweep(monte_carlo_point, pts[:2], scheduler=client)          # warm the workers
        t0 = time.perf_counter()
        on_dask = sweep(monte_carlo_point, pts, scheduler=client)
        t_dask = time.perf_counter() - t0
    assert [o["mean_error"] for o in local] == [o["mean_error"] for o in serial]
    assert [o["mean_error"] for o in on_dask] == [o["mean_error"] for o in serial]
    steps = sum(o["realization_steps"] for o in serial)
    return {"points": npoints, "runs_per_point": runs, "realization_steps": steps,
            "serial_s": t_serial, "local_processes_s": t_local, "dask_local_cluster_s": t_dask,
            "local_speedup": t_serial / t_local, "dask_speedup": t_serial / t_dask,
            "points_per_s_local": npoints / t_local, "points_per_s_dask": npoints / t_dask,
            "realization_steps_per_s_local": steps / t_local,
            "note": "local processes include pool start-up (workers import nite and load the "
                    "numba cache); the Dask workers are warmed first"}


def _optional(name):
    """run() of benchmarks/<name>.py if that benchmark exists (written by others)."""
    try:
        mod = __import__(name)
    except ImportError:
        return None
    return mod.run()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="small sizes, a smoke test (written to a temporary file, not "
                         "reports/bench.json)")
    args = ap.parse_args(argv)
    target = BENCH_JSON if not args.quick else Path(tempfile.gettempdir()) / "nite-bench-quick.json"
    out = {
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(),
                    "cores": os.cpu_count(), "numpy": np.__version__, "numba": numba.__version__,
                    "load_average_at_start": os.getloadavg()},
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "note": "wall-clock timings; noisy when other processes share the cores",
    }
    def stage(text):
        print(f"bench: {text} ...", file=sys.stderr, flush=True)

    stage("1/5 one realization against python-control (RK45 included: about 2 minutes)")
    out["single_realization"] = s = bench_single(quick=args.quick)
    stage("2/5 Monte Carlo, the generator and the loop alone, compile time")
    out["monte_carlo"] = m = bench_monte_carlo(quick=args.quick)
    m["ratio_per_step_batched"] = (s["python_control_us_per_step"] * 1e-6
                                   * m["realization_steps_per_s"])
    stage("   scaling against runs and horizon")
    out["scaling"] = bench_scaling(quick=args.quick)
    stage("3/5 Theorem 1 curves")
    out["theorem_curves"] = t = bench_theorem()
    stage("4/5 the sweep: serial, local pool, Dask (about 1 minute)")
    sweep_res = _optional("sweep_bench")
    out["sweep"] = sweep_res if sweep_res is not None else bench_sweep()
    stage("5/5 start-up of the command line")
    start = _optional("startup")
    if start is not None:
        out["startup"] = start
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(json.dumps(out, indent=2))
    rk = s["rk45_different_algorithm"]
    print(f"1. one realization, {s['horizon_s']:g} s at dt={s['dt']:g}: nite "
          f"{s['nite_s']*1e3:.2f} ms ({s['nite_ns_per_step']:.0f} ns/step); python-control, "
          f"the same discrete loop and noise: {s['python_control_us_per_step']:.1f} us/step "
          f"-> {s['ratio_per_step_one_realization']:.0f}x per step (goal >= 300x); "
          f"trajectories agree to {s['max_abs_dy_same_noise']:.1e} (goal < 1e-12)")
    print(f"   different algorithm (RK45, continuous loop; what a python-control user would "
          f"first write): {rk['us_per_step']:.0f} us/step -> {rk['ratio_per_step']:.0f}x")
    print(f"2. Monte Carlo {m['runs']} x {m['horizon_s']:g} s: {m['seconds']:.2f} s, "
          f"{m['realization_steps_per_s']:.3g} realization-steps/s (goal >= 2.5e8) = "
          f"{m['ratio_per_step_batched']:.0f}x python-control's discrete loop per "
          f"realization-step; bound {m['bound_steps_per_s']:.3g} (rng "
          f"{m['rng_normals_per_s']:.3g}/s, kernel {m['kernel_only_steps_per_s']:.3g}/s) -> "
          f"{100*m['fraction_of_bound']:.0f}% of bound; compile {m['compile_s']:.1f} s "
          f"(first call {m['first_call_s_empty_cache']:.1f} s empty cache, "
          f"{m['first_call_s_warm_cache']:.1f} s warm)")
    for row in out["scaling"]:
        print(f"   runs {row['runs']:>6} x {row['horizon_s']:>6g} s: "
              f"{row['realization_steps_per_s']:.3g} realization-steps/s, peak Python heap "
              f"(tracemalloc) {row['peak_traced_bytes'] / 2**20:.2f} MiB")
    print(f"3. Theorem 1, {t['points']} points: {t['seconds']*1e3:.1f} ms (goal <= 50 ms), "
          f"{t['speedup']:.0f}x a scalar brentq loop")
    sw = out["sweep"]
    print(f"4. sweep, {sw.get('points')} points x {sw.get('runs_per_point')} runs: serial "
          f"{sw['serial']['seconds']:.2f} s ({sw['serial']['ns_per_realization_step']:.1f} "
          f"ns per realization-step)")
    for name in ("local", "dask_local_cluster", "dask_external_cluster"):
        b = sw.get(name)
        if isinstance(b, dict):
            print(f"   {name.replace('_', ' ')}"
                  f"{' (' + b['kind'] + ')' if 'kind' in b else ''}: {b['seconds']:.2f} s, "
                  f"{b['speedup_over_serial']:.2f}x serial on {b['workers']} workers "
                  f"(efficiency {b['efficiency']:.2f}; scaling constant "
                  f"{b['ns_per_realization_step_per_worker']:.1f} ns per realization-step "
                  f"per worker); identical to serial: "
                  f"{sw.get('identical_to_serial', {}).get(name)}")
    if sw.get("startup"):
        print("   start-up, apart: " + ", ".join(f"{k} {v:.2f} s"
                                               for k, v in sw["startup"].items()))
    if "startup" in out:
        st = out["startup"]
        print("5. start-up: " + ", ".join(f"{k} {v:.3f} s" for k, v in st["seconds"].items())
              + "; against import numpy: " + ", ".join(
                  f"{k} {v:.2f}x (goal <= {st['goals'][k]:g}x)" for k, v in st["ratios"].items()))
    print(f"written: {target}   (load average at start: "
          f"{out['machine']['load_average_at_start'][0]:.1f})")


if __name__ == "__main__":
    main()
