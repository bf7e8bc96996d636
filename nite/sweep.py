"""One sweep function for grids of parameters and seeds: local processes or a Dask cluster.

``sweep(task, points)`` calls ``task(**point)`` for every point and returns the results in
the order of ``points``. By default it runs on a local process pool (or, for a task marked
``releases_gil`` such as :func:`monte_carlo_point`, on threads of this process, which
share its loaded numba kernel instead of each loading it again); given ``scheduler`` (an
address such as ``"tcp://10.0.0.5:8786"``, a ``dask.distributed.Client``, or a cluster
object) it runs on that Dask cluster. A worker lost mid-sweep costs time, not results: Dask
recomputes its tasks elsewhere (or on the worker its nanny restarts), and since every point
is seeded the result is identical, bit for bit, to the local one. A cluster left with no
worker at all for ``WORKERLESS_TIMEOUT_S`` (120 s) fails the sweep with a NiteError naming
the scheduler's address, how many workers were lost and which points were not computed; a
point that kills every worker that runs it (Dask's ``KilledWorker``) is one naming the point.

Progress and interruption
-------------------------
``progress=True`` draws a tqdm bar on stderr (points done of points). With tqdm's own
``TQDM_DISABLE=1`` (set by the report build) the bar is off: the executed notebooks are part
of the report, and a bar's timings would make a rerun's output differ.

A sweep interrupted by SIGINT (Ctrl-C, a notebook's "interrupt kernel") or SIGTERM leaves no
worker processes behind. Locally, the pending points are cancelled and every worker process
is terminated (then killed if it lingers) before the signal takes its usual effect
(``KeyboardInterrupt``; SIGTERM's previous handler, by default termination). Workers ignore
SIGINT, so a Ctrl-C sent to the whole terminal group is handled once, by the parent; on
Linux they also die with the parent if it is killed outright (``PR_SET_PDEATHSIG``). On Dask
the sweep's futures are cancelled and a client the sweep opened is closed; the cluster's
workers are the cluster's and stay (a task already running finishes on its thread, its
result discarded).

:func:`monte_carlo_point` is the task the validation sweeps use: the mean steady-state
error of Fig. 1 at one point, with its 95% interval, and the averaged-loop (Theorem 1)
prediction.
"""

from __future__ import annotations

import inspect
import itertools
import os
import pickle
import re
import signal
import sys
import threading
import time
import uuid
from collections.abc import Iterable, Mapping
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, ThreadPoolExecutor, wait
from contextlib import contextmanager, nullcontext

import numpy as np

from . import validate
from .errors import NiteError, NiteTypeError
from .stats import ci95_halfwidth

__all__ = ["sweep", "monte_carlo_point", "grid", "max_deviation", "progress_enabled"]

#: a sweep of more points than this is refused (a runaway generator, not a study)
MAX_POINTS = 1_000_000
#: at most this many local worker processes
MAX_WORKERS = 256
#: seconds to wait for a Dask scheduler to answer
CONNECT_TIMEOUT_S = 30
#: seconds a Dask sweep waits with no worker in the cluster (all lost, none joined) before
#: it fails; a nanny restarts a lost worker within seconds, an adaptive cluster starts one
WORKERLESS_TIMEOUT_S = 120
#: seconds between looks at a Dask cluster's workers while waiting for results
_POLL_S = 1.0
#: seconds a terminated local worker gets to exit before it is killed
_GRACE_S = 5.0

_ADDRESS = re.compile(
    r"(?:(?:tcp|tls|ws|wss|ucx)://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9][A-Za-z0-9.\-]*):\d{1,5}"
    r"|inproc://[A-Za-z0-9.\-/]+")


# --- the grid of points ------------------------------------------------------------------

def grid(**axes) -> list[dict]:
    """The Cartesian product of named axes, as a list of dicts (last axis fastest).

    Parameters
    ----------
    **axes : sequences (lists, tuples, 1-D arrays) or single values
        ``grid(d=[0.1, 0.4], sigma=[0.01, 0.02])`` gives four points. A single value is
        an axis of one point. numpy scalars become Python numbers.

    Returns
    -------
    list of dict
        One dict per point, keys in the order of ``axes``.

    Raises
    ------
    NiteError
        An axis is empty or has more than one dimension, or the product has more than
        ``MAX_POINTS`` points.
    """
    values = []
    for name, axis in axes.items():
        if isinstance(axis, np.ndarray):
            if axis.ndim > 1:
                raise NiteError(f"grid axis {name} must be one-dimensional, got shape "
                                f"{axis.shape}; flatten it or give one axis per dimension")
            axis = axis.tolist()
        elif isinstance(axis, (str, bytes, Mapping)) or not isinstance(axis, Iterable):
            axis = [axis]
        axis = [a.item() if isinstance(a, np.generic) else a for a in axis]
        if not axis:
            raise NiteError(f"grid axis {name} is empty; give it at least one value")
        values.append(axis)
    if int(np.prod([len(a) for a in values], dtype=float)) > MAX_POINTS:
        raise NiteError(f"the grid has more than {MAX_POINTS} points; sweep fewer values")
    keys = list(axes)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*values)]


# --- the sweep ---------------------------------------------------------------------------

def progress_enabled(progress) -> bool:
    """Whether ``sweep(..., progress=progress)`` draws a bar.

    Parameters
    ----------
    progress : bool
        The ``progress`` argument of :func:`sweep`.

    Returns
    -------
    bool
        ``progress`` is True and tqdm's ``TQDM_DISABLE`` is not set (the report build sets
        it, since its output must be reproducible).

    Raises
    ------
    NiteTypeError
        ``progress`` is not a bool.
    """
    from .progress import bar_wanted

    return bar_wanted(validate.flag("progress", progress))


def sweep(task, points, *, scheduler=None, workers: int | None = None,
          progress: bool = False) -> list:
    """Run ``task(**p)`` for each ``p`` in ``points``; results in the order of ``points``.

    Parameters
    ----------
    task : callable
        For the local pool, a module-level (picklable) function; Dask also takes closures.
        A task whose ``releases_gil`` attribute is True (its time is in code that releases
        the GIL) runs locally on threads of this process rather than on processes.
        A task may carry a ``check_point(**p)`` attribute that raises a NiteError for a bad
        point (:func:`monte_carlo_point` does): every point is checked in this process
        before any worker starts.
    points : iterable of dict
        Keyword arguments, one dict per call (e.g. from :func:`grid`).
    scheduler : None, str, dask.distributed.Client, or a Dask cluster
        None runs on local processes. A scheduler address (``"tcp://host:8786"``) or a
        cluster (``LocalCluster``, anything with ``scheduler_address``) gets a client of
        its own, closed at the end; a Client is used as it is and left open.
    workers : int, optional
        Local processes (default: the cores this process may use, at most one per point).
        Local pool only: a Dask cluster is sized by its own workers.
    progress : bool
        Draw a progress bar on stderr, unless ``TQDM_DISABLE`` is set (:func:`progress_enabled`).

    Returns
    -------
    list
        ``[task(**p) for p in points]``, computed in parallel.

    Raises
    ------
    NiteTypeError
        ``points`` is not an iterable of dicts, a point does not fit ``task``'s signature,
        ``task`` cannot be sent to local workers, or a keyword has the wrong type.
    NiteError
        A point fails ``task.check_point`` (the message names its index), ``workers`` is
        given with a Dask scheduler, the scheduler address is malformed or unreachable, or
        dask.distributed is not installed; on Dask, the cluster had no worker for
        ``WORKERLESS_TIMEOUT_S``, the scheduler stopped answering or cancelled the tasks,
        or a point's workers died running it (``KilledWorker``).
    Exception
        The first error a task raised (the other points are cancelled).
    KeyboardInterrupt
        On SIGINT, after the workers are stopped (see the module notes).

    Examples
    --------
    Eq. (4)'s h(u; kappa) (Fig. 6) on a small grid, on two local processes; the results
    come back in the order of the points, whatever finishes first.

    >>> from nite.averaging import h_gaussian
    >>> from nite.sweep import grid, sweep
    >>> points = grid(u=[0.5, 1.0], kappa=[0.0, 0.5], alpha=-1.0, beta=1.0)
    >>> len(points), points[1]
    (4, {'u': 0.5, 'kappa': 0.5, 'alpha': -1.0, 'beta': 1.0})
    >>> [round(float(h), 4) for h in sweep(h_gaussian, points, workers=2)]
    [0.5, 0.4585, 1.0, 0.8005]
    """
    if not callable(task):
        raise NiteTypeError(f"sweep needs a callable task, got {validate.show(task)}")
    points = _points(task, points)
    show_bar = progress_enabled(progress)
    if scheduler is not None and workers is not None:
        raise NiteError("workers applies to the local pool only; size a Dask cluster with its "
                        "own workers (or drop scheduler)")
    if scheduler is None and workers is not None:
        workers = validate.integer("workers", workers, minimum=1, maximum=MAX_WORKERS)
    if not points:
        return []
    with _sigterm_raises(), _bar(show_bar, len(points), getattr(task, "__name__", "sweep")) as bar:
        if scheduler is None and getattr(task, "releases_gil", False) is True:
            return _run_threads(task, points, workers, bar)
        if scheduler is None:
            return _run_local(task, points, workers, bar)
        return _run_dask(task, points, scheduler, bar)


def _points(task, points) -> list[dict]:
    if isinstance(points, (str, bytes, Mapping)) or not isinstance(points, Iterable):
        raise NiteTypeError(f"points must be a list of dicts of keyword arguments (e.g. from "
                            f"nite.sweep.grid), got {validate.show(points)}")
    points = list(itertools.islice(points, MAX_POINTS + 1))
    if len(points) > MAX_POINTS:
        raise NiteError(f"more than {MAX_POINTS} points; sweep fewer")
    try:
        signature = inspect.signature(task)
    except (TypeError, ValueError):     # some builtins have none
        signature = None
    check = getattr(task, "check_point", None)
    for i, p in enumerate(points):
        if not isinstance(p, Mapping) or not all(isinstance(k, str) for k in p):
            raise NiteTypeError(f"points[{i}] must be a dict of keyword arguments, got "
                                f"{validate.show(p)}")
        if signature is not None:
            try:
                signature.bind(**p)
            except TypeError as exc:
                raise NiteTypeError(f"points[{i}] does not fit {_name(task)}: {exc}") from None
        if callable(check):
            try:
                check(**p)
            except NiteError as exc:
                raise type(exc)(f"points[{i}]: {exc}") from None
    return [dict(p) for p in points]


def _name(task) -> str:
    return getattr(task, "__qualname__", None) or type(task).__name__


def _call(task, point):
    return task(**point)


@contextmanager
def _bar(show: bool, total: int, desc: str):
    if not show:
        yield None
        return
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm comes with the notebooks' extra
        raise NiteError("progress=True needs tqdm: pip install tqdm (or pass "
                        "progress=False)") from None
    bar = tqdm(total=total, desc=desc, unit="point", file=sys.stderr, disable=False,
               dynamic_ncols=True)
    try:
        yield bar
    finally:
        bar.close()


class _Terminated(BaseException):
    """SIGTERM arrived during a sweep; raised in the main thread so the cleanup runs.
    A BaseException, so ``except Exception`` in a task's caller cannot swallow it."""


@contextmanager
def _sigterm_raises():
    """During the sweep, SIGTERM raises :class:`_Terminated` (so the pool is stopped on the
    way out); afterwards it gets what it would have got: the previous handler, or the
    default action (the process ends by the signal). Only in the main thread, and only
    where SIGTERM is not ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)
    if previous is None or previous == signal.SIG_IGN:
        yield
        return

    def handler(signum, frame):
        raise _Terminated(signum)

    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    except _Terminated:
        signal.signal(signal.SIGTERM, previous)
        if callable(previous):
            previous(signal.SIGTERM, None)
        else:
            signal.raise_signal(signal.SIGTERM)
        raise SystemExit(128 + signal.SIGTERM) from None   # a handler that did not exit
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def _signals_held():
    """Hold SIGINT and SIGTERM while workers are being stopped (delivered right after)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


# --- local processes ---------------------------------------------------------------------

def _default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _worker_init(parent: int) -> None:
    """In each local worker: the parent alone handles Ctrl-C; SIGTERM ends the worker; the
    worker dies with its parent (Linux), so a parent killed outright leaves no orphan."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - no prctl
            pass
    if os.getppid() != parent:      # the parent died before the line above took effect
        os._exit(1)


def _collect(pool, task, points, bar) -> list:
    """Submit every point to ``pool``; the results in order, the first error raised now."""
    futures = [pool.submit(_call, task, p) for p in points]
    pending = set(futures)
    while pending:
        done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
        for f in done:
            f.result()            # the first error a task raised, now
        if bar is not None and done:
            bar.update(len(done))
    return [f.result() for f in futures]


def _run_threads(task, points, workers, bar) -> list:
    """The points on threads of this process, for a task that spends its time in code that
    releases the GIL (``task.releases_gil is True``: :func:`monte_carlo_point`, whose
    simulation is a ``nogil`` numba kernel). No process starts, nothing is pickled, and the
    compiled kernel this process has already loaded serves every point, where each new
    worker process would load it again. Every point is seeded,
    so the results are those of the process pool, bit for bit. On an interrupt the points
    not started are cancelled; the ones running finish their point (no process is left)."""
    n = min(workers or _default_workers(), len(points))
    pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="nite-sweep")
    try:
        results = _collect(pool, task, points, bar)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return results


def _run_local(task, points, workers, bar) -> list:
    try:
        pickle.dumps(task)
    except (pickle.PicklingError, AttributeError, TypeError):
        raise NiteTypeError(f"task {_name(task)} cannot be sent to worker processes: make it "
                            "a module-level function (closures and lambdas run on Dask "
                            "only)") from None
    n = min(workers or _default_workers(), len(points))
    pool = ProcessPoolExecutor(max_workers=n, initializer=_worker_init,
                               initargs=(os.getpid(),))
    try:
        results = _collect(pool, task, points, bar)
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)
    return results


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started, terminate the workers (kill any that linger), reap."""
    with _signals_held():
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(_GRACE_S)
            if p.is_alive():  # pragma: no cover - SIGTERM is not blocked in workers
                p.kill()
                p.join(_GRACE_S)


# --- Dask --------------------------------------------------------------------------------

@contextmanager
def _dask_client(scheduler):
    try:
        from dask.distributed import Client
    except ImportError:  # pragma: no cover
        raise NiteError("a Dask scheduler was given but dask.distributed is not installed: "
                        "pip install 'dask[distributed]' (or leave scheduler=None)") from None
    if isinstance(scheduler, Client):
        with nullcontext(scheduler) as client:
            yield client
        return
    address = getattr(scheduler, "scheduler_address", scheduler)
    if not isinstance(address, str) or len(address) > 300 or not _ADDRESS.fullmatch(address):
        raise NiteError(f"scheduler must be a Dask scheduler address like "
                        f"'tcp://127.0.0.1:8786' (or a Client, or None), got "
                        f"{validate.show(scheduler)}")
    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise NiteError(f"no Dask scheduler answered at {address} within {CONNECT_TIMEOUT_S} s "
                        f"({type(exc).__name__}); start one (dask scheduler) or fix the "
                        "address") from None
    try:
        yield client
    finally:
        with _signals_held():
            client.close()


def _run_dask(task, points, scheduler, bar) -> list:
    with _dask_client(scheduler) as client:
        token = uuid.uuid4().hex[:8]
        keys = [f"sweep-{getattr(task, '__name__', 'task')}-{token}-{i}"
                for i in range(len(points))]
        futures = client.map(_call, [task] * len(points), points, key=keys)
        try:
            _wait_dask(client, futures, bar)
            return client.gather(futures)
        except BaseException:
            with _signals_held():
                client.cancel(futures)
            raise


def _wait_dask(client, futures, bar) -> None:
    """Wait for ``futures`` (one per point, in order) with Dask's ``as_completed``, raising
    the first error a task raised; and raise a NiteError when the cluster has had no worker
    (``client.scheduler_info()``) for :data:`WORKERLESS_TIMEOUT_S` (all of them lost, or
    none ever joined), naming the scheduler's address, how many workers it had and the
    points not computed.

    A worker lost while others remain (or replaced: a nanny restarts its worker) costs
    nothing here: the scheduler itself resubmits the tasks it held, up to its
    ``distributed.scheduler.allowed-failures``; a point that more workers than that died
    running is Dask's ``KilledWorker``, raised as a NiteError naming the point.
    (``distributed.wait(timeout=)`` would do for the waiting, but it waits through the
    process's default client, and the sweep's own client is not made the default.)"""
    from dask.distributed import as_completed

    index = {f.key: i for i, f in enumerate(futures)}
    address = client.scheduler.address
    most = _worker_count(client, address)
    workerless_since = None if most else time.monotonic()
    next_look = time.monotonic() + _POLL_S
    ac = as_completed(futures, loop=client.loop)
    while not ac.is_empty():
        done = ac.next_batch(block=False)
        for f in done:
            if f.cancelled():      # not by us: the scheduler dropped them (a restart)
                raise NiteError(f"the Dask scheduler at {address} cancelled the sweep's "
                                "tasks (restarted?); rerun the sweep")
            if f.status == "error":
                _raise_task_error(f, index[f.key], address)
        if bar is not None and done:
            bar.update(len(done))
        if ac.is_empty():
            return
        if not done:
            time.sleep(0.1)        # as as_completed's own blocking wait polls
        if time.monotonic() < next_look:
            continue
        next_look = time.monotonic() + _POLL_S
        workers = _worker_count(client, address)
        most = max(most, workers)
        if workers:
            workerless_since = None
        elif workerless_since is None:
            workerless_since = time.monotonic()
        elif time.monotonic() - workerless_since >= WORKERLESS_TIMEOUT_S:
            lost = sorted(index[f.key] for f in futures if not f.done())
            shown = ", ".join(f"points[{i}]" for i in lost[:8]) + (", ..." if len(lost) > 8
                                                                   else "")
            had = (f"all {most} workers of the Dask cluster at {address} were lost"
                   if most else f"the Dask cluster at {address} has no workers")
            raise NiteError(f"{had} and none joined within {WORKERLESS_TIMEOUT_S:g} s; "
                            f"{len(lost)} of {len(futures)} points not computed ({shown}): "
                            f"start workers (dask worker {address}) and rerun, or run "
                            "locally (scheduler=None)")


def _worker_count(client, address) -> int:
    try:
        return len(client.scheduler_info(n_workers=-1)["workers"])
    except (OSError, TimeoutError) as exc:
        raise NiteError(f"the Dask scheduler at {address} stopped answering "
                        f"({type(exc).__name__}); restart it and rerun the sweep") from None


def _raise_task_error(future, i: int, address: str):
    """The error of point ``i``'s task: Dask's KilledWorker (the point's workers died) as a
    NiteError naming the point, anything else as the task raised it."""
    from dask.distributed import KilledWorker

    exc = future.exception()
    if isinstance(exc, KilledWorker):
        raise NiteError(f"points[{i}]: {exc.allowed_failures + 1} workers of the Dask cluster "
                        f"at {address} died running it (the last {exc.last_worker.address}; "
                        "out of memory, or a crash in the task?): run that point locally "
                        "(scheduler=None) to see why, and see the workers' logs") from None
    future.result()            # the first error a task raised, now


# --- the validation sweeps' task ---------------------------------------------------------

def _check_monte_carlo(system, r, d, sigma, noise, runs, seed, t_final, d_time, window_start,
                       dt, noise_hold) -> None:
    from .loop import DOBLoop
    from .noise import noise_kind
    from .realization import LoopRealization

    if not isinstance(system, (DOBLoop, LoopRealization)):
        raise NiteTypeError(f"system must be a DOBLoop or a continuous LoopRealization, got "
                            f"{validate.show(system)}")
    validate.finite_array("r", r)
    validate.finite_array("d", d)
    if np.any(validate.finite_array("sigma", sigma) < 0):
        raise NiteError("sigma must be >= 0 (a noise standard deviation)")
    noise_kind(noise)
    validate.integer("runs", runs, minimum=1)
    validate.integer("seed", seed, minimum=0)
    t_final = validate.number("t_final", t_final, positive=True)
    if d_time is not None:
        validate.number("d_time", d_time, minimum=0.0)
    window_start = validate.number("window_start", window_start, minimum=0.0)
    if window_start >= t_final:
        raise NiteError(f"window_start must be < t_final = {t_final:g}, got {window_start:g}")
    dt = validate.number("dt", dt, positive=True)
    validate.integer("noise_hold", noise_hold, minimum=1)
    from .simulation import check_work

    check_work(runs, int(round(t_final / dt)))      # every point, before the sweep starts


def monte_carlo_point(system, *, r=1.0, d=0.0, sigma=0.0, noise="gaussian", runs=64,
                      seed=0, t_final=110.0, d_time=50.0, window_start=70.0, dt=1e-3,
                      noise_hold=1) -> dict:
    """Mean of r - y over [window_start, t_final] across ``runs`` seeded realizations of
    Fig. 1, with its 95% interval, next to the averaged-loop prediction (Theorem 1,
    Eqs. 11-13; per channel for a MIMO loop).

    Runs single-threaded (``simulate(..., threads=1, keep=0)``): the sweep parallelises
    across points. The result depends only on the arguments (``seed`` fixes every noise
    stream), so it is the same on any worker.

    Parameters
    ----------
    system : DOBLoop or LoopRealization
        The loop (a continuous realization with additive noise).
    r, d : float or array
        Reference, and the input disturbance stepped in at ``d_time``.
    sigma : float or array
        Noise standard deviation per measured output (>= 0).
    noise : {"gaussian", "uniform", "none"}
    runs, seed : int
        Realizations (>= 1) and the seed of their streams (>= 0).
    t_final, d_time, window_start, dt : float
        Horizon, disturbance time, start of the averaging window, step (s).
    noise_hold : int
        Steps each noise sample is held (1 = white at the step rate).

    Returns
    -------
    dict
        The arguments (but ``system``), ``predicted`` (list, per channel), ``mean_error``
        and ``ci95`` (lists: mean of r - y and its 95% half-width), ``diverged`` (False, or
        the divergence message with NaN estimates), ``realization_steps``, ``seconds``.

    Raises
    ------
    NiteError, NiteTypeError
        A bad argument (checked before any simulation), or the averaged loop has no steady
        state (``AssumptionError``).
    """
    _check_monte_carlo(system, r, d, sigma, noise, runs, seed, t_final, d_time, window_start,
                       dt, noise_hold)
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
    return {**out, "mean_error": np.asarray(res.mean_error, float).tolist(),
            "ci95": ci95_halfwidth(res.stderr).tolist(),
            "realization_steps": int(res.info["realization_steps"]),
            "seconds": float(res.seconds)}


def _check_monte_carlo_point(*args, **kwargs) -> None:
    bound = inspect.signature(monte_carlo_point).bind(*args, **kwargs)
    bound.apply_defaults()
    _check_monte_carlo(**bound.arguments)


monte_carlo_point.check_point = _check_monte_carlo_point
#: its time is the nogil simulation kernel: a local sweep runs it on threads (_run_threads)
monte_carlo_point.releases_gil = True


def max_deviation(outs, channel: int = 0) -> dict:
    """The largest |simulated - predicted| over a sweep's points, where, and in units of
    the point's 95% half-width; points that diverged are skipped and counted.

    Parameters
    ----------
    outs : list of dict
        :func:`monte_carlo_point` results.
    channel : int
        The output channel compared (0 for a SISO loop).

    Returns
    -------
    dict
        ``max_abs`` (NaN when no point could be compared), ``at`` (the point's d, sigma
        and noise_hold, or None), ``in_ci95_units``, ``diverged`` (count).

    Raises
    ------
    NiteError
        ``channel`` is not a channel of the results.
    """
    channel = validate.integer("channel", channel, minimum=0)
    best, where, ratio = -1.0, None, float("nan")
    diverged = 0
    for o in outs:
        if o.get("diverged"):
            diverged += 1
            continue
        if channel >= len(o["mean_error"]):
            raise NiteError(f"channel must be < {len(o['mean_error'])} (the loop's outputs), "
                            f"got {channel}")
        dev = abs(o["mean_error"][channel] - o["predicted"][channel])
        if dev > best:
            best, where = dev, {k: o[k] for k in ("d", "sigma", "noise_hold")}
            ci = o["ci95"][channel]
            ratio = dev / ci if ci > 0 else float("inf")
    return {"max_abs": best if where is not None else float("nan"), "at": where,
            "in_ci95_units": ratio, "diverged": diverged}
