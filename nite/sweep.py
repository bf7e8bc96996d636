"""One sweep function for grids of parameters and seeds: local processes or a Dask cluster.

``sweep(task, points)`` calls ``task(**point)`` for every point and returns the results in
order. By default it runs on a local process pool; given ``scheduler`` (an address such as
``"tcp://10.0.0.5:8786"``, or a ``dask.distributed.Client``) it runs on that cluster, through
the cluster's ``concurrent.futures`` executor: the same ``executor.map`` either way.

:func:`monte_carlo_point` is the task the validation sweeps use: the mean steady-state
error of Fig. 1 at one point, with its 95% interval, and the Theorem 1 prediction.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager

import numpy as np

from .errors import NiteError

__all__ = ["sweep", "monte_carlo_point", "grid", "max_deviation"]


def grid(**axes) -> list[dict]:
    """The Cartesian product of named axes as a list of dicts (last axis fastest)."""
    keys = list(axes)
    mesh = np.meshgrid(*[np.asarray(axes[k]) for k in keys], indexing="ij")
    return [{k: m.ravel()[i].item() for k, m in zip(keys, mesh, strict=True)}
            for i in range(mesh[0].size)]


@contextmanager
def _executor(scheduler, workers):
    if scheduler is None:
        with ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1) as ex:
            yield ex
        return
    try:
        from dask.distributed import Client
    except ImportError:  # pragma: no cover
        raise NiteError("a Dask scheduler was given but dask.distributed is not installed: "
                        "pip install 'dask[distributed]'") from None
    client = scheduler if isinstance(scheduler, Client) else Client(scheduler, timeout="30s")
    try:
        yield client.get_executor(pure=False)
    finally:
        if client is not scheduler:
            client.close()


def sweep(task, points, *, scheduler=None, workers: int | None = None) -> list:
    """Run ``task(**p)`` for each ``p`` in ``points``; results in the order of ``points``.

    ``task`` must be a module-level (picklable) function. ``scheduler`` None means local
    processes (``workers`` of them, default all cores).
    """
    points = list(points)
    if not callable(task):
        raise NiteError("sweep needs a callable task")
    with _executor(scheduler, workers) as ex:
        return list(ex.map(_call, [task] * len(points), points))


def _call(task, point):
    return task(**point)


def monte_carlo_point(system, *, r=1.0, d=0.0, sigma=0.0, noise="gaussian", runs=64,
                      seed=0, t_final=110.0, d_time=50.0, window_start=70.0, dt=1e-3,
                      noise_hold=1) -> dict:
    """Mean of r - y over [window_start, t_final] across ``runs`` seeded realizations of
    Fig. 1, with its 95% interval, next to the averaged-loop prediction.

    ``system`` is a DOBLoop or a continuous LoopRealization. Runs single-threaded: the
    sweep parallelises across points.
    """
    from .errors import DivergenceError
    from .mimo import averaged_steady_state
    from .simulation import simulate

    pred = averaged_steady_state(system, r, d, sigma, noise)
    out = {"r": r, "d": d, "sigma": sigma, "noise": noise, "runs": runs, "seed": seed,
           "dt": dt, "noise_hold": noise_hold, "predicted": pred.error.tolist(),
           "diverged": False}
    try:
        res = simulate(system, t_final, dt, r=r, d=d, d_time=d_time, sigma=sigma, noise=noise,
                       runs=runs, seed=seed, window=(window_start, t_final), keep=0,
                       noise_hold=noise_hold, threads=1)
    except DivergenceError as exc:   # outside the domain of attraction (unstable plants)
        nan = [float("nan")] * len(pred.error)
        return {**out, "mean_error": nan, "ci95": nan, "diverged": str(exc),
                "realization_steps": 0, "seconds": 0.0}
    half = 1.959963984540054 * res.stderr
    return {**out, "mean_error": res.mean_error.tolist(), "ci95": half.tolist(),
            "realization_steps": res.info["realization_steps"], "seconds": res.seconds}


def max_deviation(outs, channel: int = 0) -> dict:
    """The largest |simulated - predicted| over a sweep's points, where, and in units of
    the point's 95% half-width (points that diverged are skipped and counted)."""
    best, where, ratio = -1.0, None, float("nan")
    diverged = 0
    for o in outs:
        if o.get("diverged"):
            diverged += 1
            continue
        dev = abs(o["mean_error"][channel] - o["predicted"][channel])
        if dev > best:
            best, where = dev, {k: o[k] for k in ("d", "sigma", "noise_hold")}
            ci = o["ci95"][channel]
            ratio = dev / ci if ci > 0 else float("inf")
    return {"max_abs": best, "at": where, "in_ci95_units": ratio, "diverged": diverged}
