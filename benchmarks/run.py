"""`make bench`: nite's speed as ratios against baselines measured in this same process.

1. One realization of the Fig. 3 scenario (Eq. 3, sigma = 0.04, dt = 1e-3) against
   python-control's input_output_response on the same loop, noise samples and horizon.
2. Batched Monte Carlo throughput (1000 realizations x 150 s at dt = 1e-3, both cores)
   against the bound set by the random-number generator and the loop's arithmetic,
   both measured here; compile time reported apart.
3. The Theorem 1 curves: 10 000 (d, sigma) points, against a scalar brentq loop.
4. The validation sweep (Monte Carlo points of Fig. 9) through nite.sweep, on local
   processes and on a dask.distributed LocalCluster, against the same points run one after
   another in this process.

Writes reports/bench.json and prints a table. Timings are wall-clock medians.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import threading
import time

import numba
import numpy as np
from scipy.optimize import brentq

from nite import paper
from nite.averaging import h_gaussian
from nite.paths import BENCH_JSON
from nite.python_control_ref import python_control_response
from nite.simulation import NOISE_DTYPE, draw_noise, noise_stream, simulate
from nite.theory import theorem1


def timed(fn, repeat=3):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def bench_single(horizon=4.0, dt=1e-3, sigma=0.04):
    loop = paper.eq3()
    R = loop.realization()
    n = int(round(horizon / dt))
    T = np.arange(n) * dt
    # the exact noise samples nite draws for realization 0 (see simulation.noise_stream)
    noise = sigma * noise_stream(0, 0).standard_normal(n, dtype=NOISE_DTYPE).astype(float)
    ones, zeros = np.ones(n), np.zeros(n)
    kw = dict(r=1.0, d=0.0, record_every=1, seed=0)
    simulate(loop, horizon, dt, sigma=sigma, **kw)  # warm
    t_nite, res = timed(lambda: simulate(loop, horizon, dt, sigma=sigma, **kw), repeat=20)
    assert np.allclose(res.y.shape[-1], n)
    t_pc, y_pc = timed(lambda: python_control_response(R, T, ones, zeros, noise, max_step=dt),
                       repeat=1)
    nf = simulate(loop, horizon, dt, **kw)
    y_pc_nf = python_control_response(R, T, ones, zeros, zeros, max_step=dt)
    agree = float(np.max(np.abs(nf.y[0, 0] - y_pc_nf[0])))
    noisy_diff = float(np.max(np.abs(res.y[0, 0] - y_pc[0])))
    return {
        "horizon_s": horizon, "dt": dt, "steps": n,
        "nite_s": t_nite, "python_control_s": t_pc, "speedup": t_pc / t_nite,
        "goal_speedup": 1000.0, "noise_free_max_abs_dy": agree, "agreement_goal": 1e-3,
        "noisy_max_abs_dy": noisy_diff,
        "note": "python-control interpolates the held noise linearly between samples, "
                "nite holds it: noisy paths differ at the noise scale; noise-free must agree",
    }


_FIRST_CALL = (
    "import time; t = time.perf_counter(); from nite import paper, simulate; "
    "simulate(paper.eq3(), 1.0, 1e-3, sigma=0.04, runs=64, d=0.4, d_time=0.5); "
    "simulate(paper.eq3(), 1.0, 1e-3, sigma=0.04, averaged=True); "
    "print(time.perf_counter() - t)"
)


def first_call_seconds():
    """Import + first simulation in a fresh process: with an empty numba cache (compiles
    everything) and with the project's warm cache. Their difference is the compile time."""
    with tempfile.TemporaryDirectory() as empty:
        env = {**os.environ, "NUMBA_CACHE_DIR": empty}
        cold = float(subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, check=True,
                                    capture_output=True, text=True).stdout)
    warm = float(subprocess.run([sys.executable, "-c", _FIRST_CALL], check=True,
                                capture_output=True, text=True).stdout)
    return cold, warm


def rng_rate(threads, seconds=1.0):
    """Float32 normal draws per second on ``threads`` threads, in nite's chunk pattern."""
    count = [0] * threads

    def work(i):
        gens = [noise_stream(i, b) for b in range(64)]
        raw = np.empty((64, 4097, 1), dtype=NOISE_DTYPE)
        buf = np.empty((4097, 1, 64), dtype=NOISE_DTYPE)
        t_end = time.perf_counter() + seconds
        while time.perf_counter() < t_end:
            draw_noise(gens, 1, raw, buf, 4096)      # exactly what the simulator does
            count[i] += 64 * 4096

    ts = [threading.Thread(target=work, args=(i,)) for i in range(threads)]
    t = time.perf_counter()
    for th in ts:
        th.start()
    for th in ts:
        th.join()
    return sum(count) / (time.perf_counter() - t)


def bench_monte_carlo(runs=1000, horizon=150.0, dt=1e-3):
    loop = paper.eq3()
    kw = dict(d=0.4, d_time=50.0, sigma=0.04, runs=runs, keep=0, window=(100.0, horizon))
    compile_s, cached_s = first_call_seconds()
    simulate(loop, 1.0, dt, **{**kw, "runs": 64, "window": None, "d_time": 0.5})  # warm
    t_mc, res = timed(lambda: simulate(loop, horizon, dt, **kw), repeat=3)
    steps = res.info["realization_steps"]
    rate = steps / t_mc
    # kernel alone: the same loop with the noise path off (no draws, no transpose)
    t_k, _ = timed(lambda: simulate(loop, horizon, dt, **{**kw, "sigma": 0.0}), repeat=3)
    kernel_rate = steps / t_k
    ncores = os.cpu_count() or 1
    rng = rng_rate(ncores)
    bound = 1.0 / (1.0 / rng + 1.0 / kernel_rate)
    R = loop.realization().discretize(dt)
    nnz = sum(int(np.count_nonzero(m)) for m in (R.A, R.Bv, R.Bs, R.Cu, R.Dus, R.Cy))
    return {
        "runs": runs, "horizon_s": horizon, "dt": dt, "realization_steps": steps,
        "seconds": t_mc, "realization_steps_per_s": rate, "goal": 1e8,
        "mean_error": float(res.mean_error[0]), "stderr": float(res.stderr[0]),
        "first_call_s_empty_cache": compile_s, "first_call_s_warm_cache": cached_s,
        "compile_s": compile_s - cached_s, "threads": res.info["threads"],
        "kernel_only_steps_per_s": kernel_rate, "rng_draws_per_s": rng,
        "bound_steps_per_s": bound, "fraction_of_bound": rate / bound,
        "flops_per_step": 2 * nnz,
        "bound_note": "bound = 1/(1/rng + 1/kernel): both cores drawing float32 normals at "
                      "the measured rate plus the measured cost of the loop arithmetic",
    }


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


def main():
    out = {
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(),
                    "cores": os.cpu_count(), "numpy": np.__version__, "numba": numba.__version__},
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    out["single_realization"] = bench_single()
    out["monte_carlo"] = bench_monte_carlo()
    out["theorem_curves"] = bench_theorem()
    out["sweep"] = bench_sweep()
    BENCH_JSON.parent.mkdir(parents=True, exist_ok=True)
    BENCH_JSON.write_text(json.dumps(out, indent=2))
    s, m, t = out["single_realization"], out["monte_carlo"], out["theorem_curves"]
    print(f"1. one realization, {s['horizon_s']:g} s at dt={s['dt']:g}: "
          f"nite {s['nite_s']*1e3:.2f} ms,"
          f" python-control {s['python_control_s']:.2f} s -> {s['speedup']:.0f}x (goal >= 1000x);"
          f" noise-free max |dy| = {s['noise_free_max_abs_dy']:.2e} (goal < 1e-3)")
    print(f"2. Monte Carlo {m['runs']} x {m['horizon_s']:g} s: {m['seconds']:.2f} s, "
          f"{m['realization_steps_per_s']:.3g} realization-steps/s (goal >= 1e8); "
          f"bound {m['bound_steps_per_s']:.3g} (rng {m['rng_draws_per_s']:.3g}/s, kernel "
          f"{m['kernel_only_steps_per_s']:.3g}/s) -> {100*m['fraction_of_bound']:.0f}% of bound; "
          f"compile {m['compile_s']:.1f} s (first call {m['first_call_s_empty_cache']:.1f} s "
          f"with an empty numba cache, {m['first_call_s_warm_cache']:.1f} s warm)")
    print(f"3. Theorem 1, {t['points']} points: {t['seconds']*1e3:.1f} ms (goal <= 50 ms), "
          f"{t['speedup']:.0f}x a scalar brentq loop")
    w = out["sweep"]
    print(f"4. sweep of {w['points']} Monte Carlo points x {w['runs_per_point']} runs: serial "
          f"{w['serial_s']:.2f} s, local processes {w['local_processes_s']:.2f} s "
          f"({w['local_speedup']:.2f}x), Dask LocalCluster {w['dask_local_cluster_s']:.2f} s "
          f"({w['dask_speedup']:.2f}x)")
    print(f"written: {BENCH_JSON}")


if __name__ == "__main__":
    main()
