"""Fixed-step simulation of Fig. 1 (stochastic) and Fig. 5 (averaged).

The linear part is discretized exactly by zero-order hold (:meth:`LoopRealization.discretize`,
cached per loop and step); the saturation step loop runs in a numba kernel generated for the
loop's structure (:func:`nite._kernel.kernel_for`: compiled once per structure, cached on
disk). A batch of independent realizations runs in blocks of 64 lanes on threads; a single
block runs in the calling thread.

**Randomness.** Realization ``i`` draws its noise from its own counter-based Philox4x32-10
stream, a pure function of ``(seed, i)`` (:mod:`nite._philox` documents it), generated inside
the compiled loop: its path is the same whatever the number of runs, the block size or the
number of threads, and a rerun is bit-identical. The noise of output ``j`` at step ``k`` is
standard draw ``(k // noise_hold) * ny + j``, times sigma (Gaussian) or sqrt(3) sigma
(uniform on (-1, 1)). :func:`noise_samples` returns exactly that noise, computed by an
independent numpy code path.

**Noise you give.** ``noise`` may also be the noise itself, in output units, added to the
measurement as is (``sigma`` then stays 0):

* an array ``(runs, ny, nsteps)``, or ``(ny, nsteps)`` for one run: sample ``[i, j, k]`` is
  the noise of run ``i``, output ``j`` at step ``k`` (time ``k dt``); e.g. a recorded sensor
  trace minus its mean;
* a callable ``noise(run, k0, n) -> array (ny, n)``: the noise of run ``run`` (0-based) at
  steps ``k0 .. k0+n-1``; it is called in increasing ``k0`` for each run, from worker threads
  when there are more than 64 runs (so it must be thread-safe), and only the chunk asked for
  is held in memory.

**Memory.** Statistics stream: each block's window errors and its mean and spread of y at
each recorded step are folded, in block order, into running means and sums of squared
deviations (Chan, Golub & LeVeque's pairwise update), so the result is independent of the
thread count and memory does not grow with the number of runs, except ``error`` (8 bytes
per run and output). Only the ``keep`` recorded runs keep trajectories; a recording that
cannot fit is refused before anything runs, with the estimate.
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
import threading
import time
import warnings
import weakref
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .errors import DivergenceError, NiteError, NiteTypeError, NiteWarning, SimulationError
from .loop import DOBLoop
from .noise import Noise, noise_kind
from .realization import LoopRealization
from .stats import ci95
from .validate import finite_array, flag, integer, number, show

if TYPE_CHECKING:    # for the annotations only: the kernel loads when a simulation runs
    from ._kernel import Config, Exogenous, Plant, State

__all__ = ["simulate", "SimulationResult", "piecewise", "noise_samples", "NOISE_MODELS",
           "memory_estimate", "warm_up", "check_work", "MAX_WORK"]

NOISE_MODELS = tuple(k.label for k in Noise)
#: realizations per kernel call (lanes)
BLOCK = 64
#: a block of at least PAD_FROM runs is padded to a multiple of LANE_MULTIPLE lanes (see
#: :func:`_lanes`)
LANE_MULTIPLE = 16
PAD_FROM = 4
#: steps per kernel call with the noise drawn inside (progress and Ctrl-C granularity)
CHUNK = 1 << 15
#: steps per kernel call with noise the caller gives (the chunk buffer is held per thread)
CHUNK_GIVEN = 4096
_SQRT3 = math.sqrt(3.0)
#: standard draws generated ahead of the step loop, per lane (a multiple of 4)
_ZBUF = 256
_DRAWN = (int(Noise.GAUSSIAN), int(Noise.UNIFORM))
_MAX_SEGMENTS = 100_000
_MAX_SEED = 2 ** 64 - 1
#: the most steps one call simulates, over all its runs: a request beyond it (a typo of
#: ``runs=1000000``) is refused at once rather than left running for an hour: it is a
#: minute or less of the paper's loops on one core. The largest calls here are far below
#: it: the BLDC emulation's 32 runs of 1.05e6 steps (3.4e7), and make bench's Monte Carlo
#: of 1024 runs of 1.5e5 steps (1.5e8)
MAX_WORK = 10 ** 10


def _physical_memory() -> int:
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return 8 << 30


#: a request needing more than this is refused up front (half the machine's memory)
MEMORY_LIMIT = _physical_memory() // 2


def _pairs(value, width: int, name: str):
    out = []
    if len(value) > _MAX_SEGMENTS:
        raise NiteError(f"{name} has {len(value)} (time, value) pairs; at most "
                        f"{_MAX_SEGMENTS} are allowed: resample the signal")
    for i, item in enumerate(value):
        if not isinstance(item, (list, tuple)) or len(item) != 2:
            raise NiteError(f"{name}[{i}] must be a (time, value) pair, got {show(item)}")
        t = number(f"{name}[{i}] time", item[0], minimum=0.0,
                   fix="times are seconds from t = 0")
        try:
            v = np.broadcast_to(finite_array(f"{name}[{i}] value", item[1]), (width,))
        except NiteError:
            raise
        except ValueError:
            raise NiteError(f"{name}[{i}] value must be one number or {width}, got "
                            f"{show(item[1])}") from None
        out.append((t, v))
    times = [p[0] for p in out]
    if len(set(times)) != len(times):
        raise NiteError(f"{name} gives two values for the same time: give each time once")
    return out


#: the largest |r| or |d| simulate takes: the tracking error's sum of squares over the runs
#: and steps must stay within 64-bit floats (1.8e308)
LARGEST_SIGNAL = 1e150


def piecewise(value, width: int, name: str, t_step: float | None = None):
    """A piecewise-constant signal as (times, values[nseg, width]).

    ``value`` is a number or a vector (constant from t = 0), or a list of ``(t, value)``
    pairs (value from t on, t >= 0; zero before the first). With ``t_step`` a number
    ``value`` becomes a step at ``t_step``.

    Parameters
    ----------
    value : float, array_like or list of (float, value) pairs
        The signal.
    width : int
        Channels: a number is repeated over them.
    name : str
        The signal's name, for the message (``"r"``, ``"d"``).
    t_step : float, optional
        The time of a step to a number ``value``.

    Returns
    -------
    times : numpy.ndarray
        The start of each segment, from 0.
    values : numpy.ndarray
        ``(nseg, width)``: the value on each segment.

    Raises
    ------
    NiteError, NiteTypeError
        A value or time that is not a finite number, a negative or repeated time, a vector
        of the wrong length, ``t_step`` together with a list of pairs, a value beyond
        :data:`LARGEST_SIGNAL`.
    """
    if isinstance(value, (list, tuple)) and value and isinstance(value[0], (list, tuple)):
        if t_step is not None:
            raise NiteError(f"{name} is a list of (time, value) pairs, which sets its own "
                            f"times: leave {name}_time unset")
        pairs = _pairs(value, width, name)
    else:
        if isinstance(value, (str, bytes)) or isinstance(value, (bool, np.bool_)):
            raise NiteTypeError(f"{name} must be a number, {width} numbers, or a list of "
                                f"(time, value) pairs; got {show(value)}")
        try:
            v = np.broadcast_to(finite_array(name, value), (width,))
        except NiteTypeError:
            raise NiteTypeError(f"{name} must be a number, {width} numbers, or a list of "
                                f"(time, value) pairs; got {show(value)}") from None
        except ValueError as exc:
            if isinstance(exc, NiteError):
                raise
            raise NiteError(f"{name} must be one number or {width} (one per channel), got "
                            f"{show(value)}") from None
        if t_step is None:
            pairs = [(0.0, v)]
        else:
            pairs = [(0.0, np.zeros(width)), (float(t_step), v)]
    pairs.sort(key=lambda p: p[0])
    if pairs[0][0] > 0:
        pairs.insert(0, (0.0, np.zeros(width)))
    times = np.array([p[0] for p in pairs])
    vals = np.array([p[1] for p in pairs], dtype=float)
    _within_largest(name, vals)
    return times, vals


def _within_largest(name: str, values, error=NiteError) -> None:
    """Raise ``error`` naming the largest of ``values`` if it is beyond
    :data:`LARGEST_SIGNAL`."""
    values = np.asarray(values, dtype=float).ravel()
    if values.size and np.abs(values).max() > LARGEST_SIGNAL:
        worst = float(values[np.argmax(np.abs(values))])
        raise error(f"{name} = {show(worst)} is beyond +-{LARGEST_SIGNAL:g}, "
                    "where the error's sum of squares leaves 64-bit floats: express the "
                    "loop in other units")


def noise_samples(seed: int, realization: int, nsteps: int, ny: int = 1,
                  noise: str = "gaussian", sigma=1.0, noise_hold: int = 1) -> np.ndarray:
    """The noise ``simulate`` adds to run ``realization`` (seed ``seed``): ``(ny, nsteps)``.

    Computed with numpy from the documented Philox stream (:mod:`nite._philox`), apart from
    the compiled kernel, so it proves what the kernel draws: passing it back as
    ``simulate(..., noise=<this array>)`` reproduces the seeded run bit for bit.

    Parameters
    ----------
    seed, realization : int
        The run's seed (0 .. 2**64-1) and its index (>= 0), as in :func:`simulate`.
    nsteps, ny : int
        Steps (>= 1) and measured outputs (>= 1).
    noise : "gaussian" or "uniform"
        The kind of noise.
    sigma : float or sequence
        Std per output (1 by default: the standard draws; :func:`simulate`'s default is 0,
        no noise).
    noise_hold : int
        Steps each sample is held, as in :func:`simulate`.

    Returns
    -------
    numpy.ndarray
        ``(ny, nsteps)`` float64, in output units.

    Raises
    ------
    NiteError
        An argument of the wrong type or value, or more samples than memory allows.
    """
    seed = integer("seed", seed, minimum=0, maximum=_MAX_SEED)
    realization = integer("realization", realization, minimum=0)
    nsteps = integer("nsteps", nsteps, minimum=1)
    ny = integer("ny", ny, minimum=1)
    noise_hold = integer("noise_hold", noise_hold, minimum=1)
    kind = noise_kind(noise, allow_none=False)
    sig = _sigma(sigma, ny)
    if 4 * nsteps * ny * 8 > MEMORY_LIMIT:     # the draws, their words and the result
        raise SimulationError(
            f"{nsteps} x {ny} noise samples need about {4 * nsteps * ny * 8 / 2**30:.1f} GiB, "
            f"more than the {MEMORY_LIMIT / 2**30:.0f} GiB allowed: ask for fewer steps")
    rows = (nsteps - 1) // noise_hold + 1
    from . import _philox

    draw = _philox.standard_normals if kind is Noise.GAUSSIAN else _philox.standard_uniforms
    z = draw(seed, realization, rows * ny).reshape(rows, ny)
    scale = sig if kind is Noise.GAUSSIAN else sig * _SQRT3
    z = z[np.arange(nsteps) // noise_hold]          # (nsteps, ny)
    return np.ascontiguousarray((scale * z).T)


def _sigma(sigma, ny):
    try:
        sig = np.broadcast_to(finite_array("sigma", sigma), (ny,)).copy()
    except NiteTypeError:
        raise
    except ValueError as exc:
        if isinstance(exc, NiteError) and "finite" in str(exc):
            raise SimulationError("sigma must be finite and >= 0 (a standard deviation), "
                                  f"got {show(sigma)}") from None
        raise SimulationError(f"sigma needs one value or {ny} (one per output), got "
                              f"{show(sigma)}") from None
    if np.any(sig < 0):
        raise SimulationError(f"sigma must be finite and >= 0 (a standard deviation), "
                              f"got {show(sigma)}")
    _within_largest("sigma", sig, SimulationError)
    return sig


@dataclass
class SimulationResult:
    """A simulated response, in the spirit of python-control's ``TimeResponseData``.

    Arrays have explicit axes: ``y[run, output, time]``, ``u`` and ``v`` ``[run, actuator,
    time]`` for the ``keep`` recorded realizations; ``y_mean``/``y_std`` ``[output, time]``
    over all runs; ``error[run, output]`` is each realization's mean of r - y over the window.
    :meth:`to_response` gives python-control's own object.
    """

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    v: np.ndarray
    r: np.ndarray
    d: np.ndarray
    y_mean: np.ndarray
    y_std: np.ndarray
    error: np.ndarray
    window: tuple
    dt: float
    runs: int
    seed: int
    noise: str
    sigma: np.ndarray
    kappa: np.ndarray
    averaged: bool
    seconds: float
    info: dict = field(default_factory=dict)
    #: streamed (mean, sum of squared deviations) of ``error`` over runs, per output
    error_stats: tuple | None = None

    @property
    def mean_error(self) -> np.ndarray:
        """Mean of r - y over the window, averaged over runs, per output."""
        if self.error_stats is not None:
            return self.error_stats[0]
        return self.error.mean(axis=0)

    @property
    def stderr(self) -> np.ndarray:
        """Standard error of :attr:`mean_error` over runs (NaN for a single run)."""
        if self.runs < 2:
            return np.full(self.error.shape[1], np.nan)
        if self.error_stats is not None:
            return np.sqrt(self.error_stats[1] / (self.runs - 1) / self.runs)
        return self.error.std(axis=0, ddof=1) / math.sqrt(self.runs)

    def ci95(self) -> np.ndarray:
        """95% interval of the mean error, ``[output, (lo, hi)]`` (normal approximation).

        Returns
        -------
        numpy.ndarray
            ``(ny, 2)``: lower and upper ends per output (NaN for a single run).
        """
        return ci95(self.mean_error, self.stderr)

    def to_response(self):
        """The recorded runs as python-control's ``TimeResponseData``.

        It holds the kept runs only: the first ``keep`` realizations (``simulate``'s
        ``keep``, by default at most 8), not all ``runs``; the statistics over every run
        stay on this result (``y_mean``, ``y_std``, ``error``, :attr:`mean_error`).

        Outputs are ``y`` then ``u`` then ``v`` (labels ``y[0]``, ``u[0]``, ``v[0]``, ...),
        inputs ``r`` then ``d``, in python-control's ``[signal, trace, time]`` order with one
        trace per recorded run, so ``control.time_response_plot`` and ``.to_pandas()`` work.

        Returns
        -------
        control.TimeResponseData
            ``keep`` traces of ``ny + 2 nv`` outputs and ``ny + nv`` inputs.

        Raises
        ------
        NiteError
            No run was recorded (``keep=0``).
        """
        import control

        nk = self.y.shape[0]
        if nk == 0:
            raise NiteError("no run was recorded: simulate with keep >= 1 to get a response")
        ny, nv = self.y.shape[1], self.u.shape[1]
        outputs = np.concatenate([self.y, self.u, self.v], axis=1).transpose(1, 0, 2)
        inputs = np.broadcast_to(np.concatenate([self.r, self.d], axis=0)[:, None, :],
                                 (ny + nv, nk, self.t.size)).copy()
        return control.TimeResponseData(
            self.t, outputs, inputs=inputs, multi_trace=True,
            output_labels=[f"y[{i}]" for i in range(ny)] + [f"u[{i}]" for i in range(nv)]
            + [f"v[{i}]" for i in range(nv)],
            input_labels=[f"r[{i}]" for i in range(ny)] + [f"d[{i}]" for i in range(nv)],
            trace_labels=[f"run {i}" for i in range(nk)], trace_types=["forced"] * nk,
            title="nite simulation" + (" (averaged, Fig. 5)" if self.averaged else ""),
            sysname="nite")


# ------------------------------------------------------------------ realization cache

_LOOP_CACHE: dict = {}      # id(DOBLoop) -> (weakref, LoopRealization)
_DISC_CACHE: dict = {}      # (fingerprint, dt) -> discretized realization
_CACHE_MAX = 64


def _fingerprint(R: LoopRealization) -> str:
    h = hashlib.sha1()
    for key in ("A", "Bv", "Br", "Bd", "Bs", "Cu", "Dur", "Dus", "Cy", "Cs", "alpha", "beta"):
        a = np.ascontiguousarray(getattr(R, key))
        h.update(repr(a.shape).encode() + a.tobytes())
    h.update(repr((R.dt, R.sensor)).encode())
    return h.hexdigest()


def _continuous(system) -> LoopRealization:
    if isinstance(system, DOBLoop):
        hit = _LOOP_CACHE.get(id(system))
        if hit is not None and hit[0]() is system:
            return hit[1]
        R = system.realization()
        if len(_LOOP_CACHE) >= _CACHE_MAX:
            _LOOP_CACHE.pop(next(iter(_LOOP_CACHE)))
        _LOOP_CACHE[id(system)] = (weakref.ref(system), R)
        return R
    if isinstance(system, LoopRealization):
        return system
    raise NiteTypeError(f"simulate() takes a DOBLoop or a LoopRealization, got "
                        f"{type(system).__name__}")


def _realization(system, dt):
    system = _continuous(system)
    if dt is None:
        if system.dt is None:
            raise SimulationError("give dt: the loop is continuous and needs a step size")
        dt = system.dt
    dt = number("dt", dt, positive=True, fix="dt must be a positive step in seconds")
    key = (_fingerprint(system), dt)
    disc = _DISC_CACHE.get(key)
    if disc is None:
        disc = system.discretize(dt)
        if len(_DISC_CACHE) >= _CACHE_MAX:
            _DISC_CACHE.pop(next(iter(_DISC_CACHE)))
        _DISC_CACHE[key] = disc
    cont_fast = system.fastest_pole() if system.dt is None else None
    if cont_fast is not None and cont_fast * dt > 0.2:
        # stacklevel=1: one location, so the default filter prints each message once
        warnings.warn(
            f"dt = {dt:g} s is not small against the loop's fastest pole ({cont_fast:.3g} rad/s; "
            f"dt * |lambda| = {cont_fast * dt:.2g}): the hold of v over a step distorts the "
            f"loop; use dt <= {0.02 / cont_fast:.2g}", NiteWarning, stacklevel=1)
    return system, disc, dt


# ------------------------------------------------------------------ plan


@dataclass
class _Plan:
    disc: LoopRealization
    dt: float
    nsteps: int
    runs: int
    seed: int
    plant: Plant
    exo: Exogenous
    cfg: Config
    x_init: np.ndarray
    keep: int
    nrec: int
    record_every: int
    win: tuple
    chunk: int
    given: object          # None, an array (runs, ny, nsteps) or a callable
    noise_label: str
    sigma: np.ndarray
    kappa: np.ndarray
    averaged: bool
    seg_step: np.ndarray
    r_seg: np.ndarray
    d_seg: np.ndarray
    kernel: object = None  # the compiled step loop of this structure (kernel_for)


def memory_estimate(nrec: int, keep: int, ny: int, nv: int, nx: int, runs: int,
                    workers: int, chunk_given: int = 0) -> int:
    """Bytes a simulation holds: recorded trajectories, per-block statistics in flight,
    per-run errors, per-thread buffers.

    Parameters
    ----------
    nrec : int
        Recorded points per run.
    keep : int
        Recorded runs.
    ny, nv, nx : int
        Outputs, actuators and states of the realization.
    runs : int
        Realizations.
    workers : int
        Threads running blocks.
    chunk_given : int
        Steps of given noise held per block (0 for drawn noise).

    Returns
    -------
    int
        The estimate, in bytes.
    """
    rec = keep * nrec * (ny + 2 * nv) * 8
    # x, acc, hall (3 ny), the kernel's work (see State), the noise buffer and the lane indices
    per_block = (nrec * ny * 2 * 8
                 + (nx + 4 * ny + 2 * ny + 3 * nv + 2 * nx + _zbuf_rows(ny) + 1) * BLOCK * 8)
    per_block += chunk_given * ny * BLOCK * 8
    return rec + 3 * workers * per_block + runs * ny * 8 * 2


def _zbuf_rows(ny: int) -> int:
    """Rows of the noise buffer: _ZBUF, or more so that a step's ny draws always fit."""
    return max(_ZBUF, 4 * ((ny + 3 + 3) // 4))


def _window(window, t_final, dt, nsteps):
    if window is None:
        t0, t1 = 2.0 * t_final / 3.0, t_final
    elif isinstance(window, (list, tuple, np.ndarray)):
        if len(window) != 2:
            raise SimulationError(f"window must be (t0, t1) in seconds (or t0 alone for "
                                  f"(t0, t_final)), got {show(window)}")
        t0 = number("window t0", window[0])
        t1 = t_final if window[1] is None else number("window t1", window[1])
    else:
        t0, t1 = number("window", window, fix="give t0 or (t0, t1) in seconds"), t_final
    if not (0 <= t0 < t1 <= t_final + 1e-12):
        raise SimulationError(f"window {show(window)} must satisfy 0 <= t0 < t1 <= t_final "
                              f"({t_final:g})")
    win_start, win_end = int(math.ceil(t0 / dt - 1e-9)), min(int(round(t1 / dt)), nsteps)
    if win_end <= win_start:
        raise SimulationError(f"window {show(window)} holds no step of dt = {dt:g}")
    return win_start, win_end


def _given_noise(noise, runs, ny, nsteps):
    """Validate noise the caller gives: an array (runs, ny, nsteps) / (ny, nsteps) or a
    callable; returns the array (float64) or the callable."""
    if isinstance(noise, type):
        raise NiteTypeError(f"noise must be gaussian, uniform, none, an array of samples "
                            f"or a callable noise(run, k0, n), got the class {noise.__name__}")
    if callable(noise):
        return noise
    try:
        arr = np.asarray(noise) if not isinstance(noise, np.ndarray) else noise
    except ValueError:   # a ragged list
        raise SimulationError(f"noise array must have shape (runs, ny, nsteps) = "
                              f"{(runs, ny, nsteps)}: its rows have different lengths") from None
    if arr.dtype == object or arr.dtype.kind not in "iuf":
        raise NiteTypeError(f"noise must be gaussian, uniform, none, an array of samples "
                            f"or a callable, got {show(noise)}")
    want = (runs, ny, nsteps)
    if arr.ndim == 2 and runs == 1:
        arr = arr[None]
    if arr.shape != want:
        raise SimulationError(f"noise array must have shape (runs, ny, nsteps) = {want}"
                              + (f" or (ny, nsteps) = {want[1:]}" if runs == 1 else "")
                              + f", got {arr.shape}")
    arr = np.asarray(arr, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise SimulationError("noise array must be finite (no NaN or inf)")
    return arr


def _nonzero(d) -> bool:
    """Whether a disturbance given as a number or a vector is non-zero (pairs count as
    non-zero: they say when they act themselves)."""
    try:
        return bool(np.any(np.asarray(d, dtype=float) != 0))
    except (TypeError, ValueError):
        return True


def check_work(runs: int, nsteps: int) -> None:
    """Refuse a call of more than :data:`MAX_WORK` steps over all its runs.

    Parameters
    ----------
    runs, nsteps : int
        The realizations and the steps of each.

    Raises
    ------
    SimulationError
        ``runs * nsteps`` exceeds :data:`MAX_WORK`; the message names the fix.
    """
    if runs * nsteps > MAX_WORK:
        raise SimulationError(f"{runs} runs of {nsteps} steps is {runs * nsteps:.3g} steps in "
                              f"all, too many for one call (at most {MAX_WORK:.0e}): lower runs "
                              "or t_final, raise dt, or split the runs over several seeds")


def _plan(system, t_final, dt, r, d, d_time, noise, sigma, runs, seed, window, averaged,
          averaged_noise, record_every, keep, noise_hold, threads, x0):
    from ._kernel import GIVEN, Config, Exogenous, Plant, kernel_for, sparse_rows

    cont, disc, dt = _realization(system, dt)
    t_final = number("t_final", t_final, positive=True,
                     fix="t_final must be a positive horizon in seconds")
    nsteps = int(round(t_final / dt))
    if nsteps < 1:
        raise SimulationError(f"t_final = {t_final:g} s is shorter than one step dt = {dt:g} s")
    if nsteps > 2_000_000_000:
        raise SimulationError(f"{nsteps:.3g} steps is too many (at most 2e9): raise dt or "
                              "shorten t_final")
    runs = integer("runs", runs, minimum=1, fix="runs counts realizations")
    check_work(runs, nsteps)
    seed = integer("seed", seed, minimum=0, maximum=_MAX_SEED,
                   fix="a seed is a whole number 0 .. 2**64-1")
    noise_hold = integer("noise_hold", noise_hold, minimum=1,
                         fix="noise_hold is a whole number of steps >= 1")
    noise_hold = min(noise_hold, 2 ** 62)   # >= nsteps all hold one sample; the kernel's int64
    averaged = flag("averaged", averaged)
    if threads is not None:
        threads = integer("threads", threads, minimum=1,
                          fix="threads is a whole number >= 1, or None for all cores")
    if d_time is not None:
        d_time = number("d_time", d_time, minimum=0.0,
                        fix="the disturbance steps on at d_time >= 0 s; leave it unset "
                            "(or 0) for a disturbance from t = 0")
        if d_time >= t_final and _nonzero(d):
            raise SimulationError(f"d_time = {d_time:g} s is not before t_final = {t_final:g} "
                                  "s: the disturbance would never act; lower d_time or raise "
                                  "t_final")
    ny, nv, nx = disc.ny, disc.nv, disc.nx
    given = None
    if isinstance(noise, (str, Noise)):
        kind = noise_kind(noise)
        noise_label = kind.label
    else:
        if averaged:
            raise SimulationError("the averaged loop (Fig. 5) has no noise: give noise as "
                                  "gaussian or uniform, or simulate the stochastic loop")
        if noise_hold != 1:
            raise SimulationError("noise_hold applies to drawn noise; hold the samples in "
                                  "the noise you give instead (noise_hold=1)")
        if np.any(_sigma(sigma, ny) != 0):
            raise SimulationError("give either sigma (nite draws the noise) or the noise "
                                  "itself, not both: leave sigma=0 with a noise array")
        given = _given_noise(noise, runs, ny, nsteps)
        kind = Noise.NONE
        noise_label = "given"
    sig = _sigma(sigma, ny)
    kappa = disc.kappa(sig)
    if averaged:
        h_noise = averaged_noise or (kind.label if kind is not Noise.NONE else "gaussian")
        h_kind = noise_kind(h_noise, name="averaged_noise", allow_none=False)
        if disc.sensor is not None:
            raise SimulationError("the averaged loop needs an additive noise model; a Hall "
                                  "sensor has none: simulate the stochastic loop instead")
        nl_kind = 1 if h_kind is Noise.GAUSSIAN else 2
        code, runs = int(Noise.NONE), 1
    else:
        nl_kind = 0
        code = GIVEN if given is not None else (int(kind) if np.any(sig > 0) else 0)
    # exogenous segments, on the step grid
    rt, rv = piecewise(r, ny, "r")
    dtimes, dv = piecewise(d, nv, "d", d_time)
    times = np.unique(np.concatenate([rt, dtimes]))
    seg_step = np.unique(np.round(times / dt).astype(np.int64))
    seg_t = seg_step * dt
    r_seg = rv[np.searchsorted(rt, seg_t + 0.5 * dt, side="right") - 1]
    d_seg = dv[np.searchsorted(dtimes, seg_t + 0.5 * dt, side="right") - 1]
    exo = Exogenous(seg_step, np.ascontiguousarray(r_seg @ disc.Br.T + d_seg @ disc.Bd.T),
                    np.ascontiguousarray(r_seg @ disc.Dur.T), np.ascontiguousarray(r_seg))
    win = _window(window, t_final, dt, nsteps)
    if record_every is None:
        record_every = max(1, nsteps // 3000)
    record_every = integer("record_every", record_every, minimum=1,
                           fix="record every k-th step, k >= 1")
    keep = min(runs, 8) if keep is None else min(
        integer("keep", keep, minimum=0, fix="keep counts recorded runs"), runs)
    nrec = (nsteps - 1) // record_every + 1
    if x0 is None:
        x_init = np.zeros(nx)
    else:
        x_init = finite_array("x0", x0, fix=f"x0 is the {nx} initial states").ravel()
        if x_init.shape != (nx,):
            raise SimulationError(f"x0 needs {nx} entries, got {x_init.size}")
    scale = sig if kind is not Noise.UNIFORM else sig * _SQRT3
    plant = Plant(*(np.ascontiguousarray(m) for m in (disc.A, disc.Bv, disc.Bs, disc.Cu,
                                                      disc.Dus, disc.Cy)),
                  np.ascontiguousarray(disc.alpha), np.ascontiguousarray(disc.beta),
                  np.ascontiguousarray(kappa), np.ascontiguousarray(scale),
                  *sparse_rows(disc.Cy), *sparse_rows(disc.Cu, np.zeros((nv, nv)), disc.Dus),
                  *sparse_rows(disc.A, disc.Bv, disc.Bs))
    cfg = Config(nl_kind, code, noise_hold, bool(np.any(disc.Cs != 0)),
                 float(disc.sensor.edges_per_rev) if disc.sensor is not None else 0.0, dt,
                 win[0], win[1], record_every, np.uint64(seed & 0xFFFFFFFF),
                 np.uint64(seed >> 32))
    chunk = CHUNK_GIVEN if given is not None else CHUNK
    workers = min(threads or os.cpu_count() or 1, (runs + BLOCK - 1) // BLOCK)
    need = memory_estimate(nrec, keep, ny, nv, nx, runs, workers,
                           chunk if given is not None else 0)
    if need > MEMORY_LIMIT:
        recorded = memory_estimate(nrec, keep, ny, nv, nx, 0, 0)
        fix = ("raise record_every or lower keep" if recorded > need / 2 else
               "lower runs (each run keeps its error statistics), or split them over calls")
        raise SimulationError(
            f"this simulation needs about {need / 2**30:.1f} GiB ({runs} runs, recording "
            f"{keep} runs x {nrec} points), more than the {MEMORY_LIMIT / 2**30:.0f} GiB "
            f"allowed: {fix}")
    return _Plan(disc, dt, nsteps, runs, seed, plant, exo, cfg, x_init, keep, nrec,
                 record_every, win, chunk, given, "none" if averaged else noise_label, sig,
                 kappa, averaged, seg_step, r_seg, d_seg, kernel_for(plant, cfg)), workers


# ------------------------------------------------------------------ run


class _Progress:
    def __init__(self, progress, total):
        self.total, self.done, self.lock = total, 0, threading.Lock()
        self.bar, self.fn = None, None
        from .progress import bar_wanted

        if bar_wanted(progress):
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="step", unit_scale=True, file=sys.stderr,
                            desc="simulate", leave=False)
        elif callable(progress):
            self.fn = progress
        elif progress not in (None, False, True):
            raise NiteTypeError(f"progress must be True, False or a callable(done, total), "
                                f"got {show(progress)}")

    def add(self, n):
        if self.bar is None and self.fn is None:
            return
        with self.lock:
            self.done += n
            if self.bar is not None:
                self.bar.update(n)
            else:
                self.fn(self.done, self.total)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _lanes(width: int) -> int:
    """Lanes of a kernel call for ``width`` runs: ``width`` itself below :data:`PAD_FROM`,
    else rounded up to a multiple of :data:`LANE_MULTIPLE`.

    LLVM vectorises the kernel's lane loops 8 doubles wide, some of them two vectors at a
    time, and does the lanes left over one by one: a step of a whole block of 8 runs of the
    Hall-sensor loop (Eq. 16) cost 800 ns, of 16 runs 360 ns; of 4 runs of Eq. (3) 220 ns,
    of 16 runs 180 ns (2-core AVX-512 Xeon). The lanes added repeat the block's first run
    exactly (its state, its noise stream, its Hall phase) and are never read: a lane's
    result does not depend on the lanes beside it (``tests/test_kernel_identity.py``), and
    a copy diverges only where its original does.
    """
    if width < PAD_FROM:
        return width
    return -(-width // LANE_MULTIPLE) * LANE_MULTIPLE


def _block_state(p: _Plan, first: int, width: int) -> State:
    """The kernel's state for runs ``first .. first + width - 1`` at t = 0, in
    :func:`_lanes` lanes (those past ``width`` repeat run ``first``)."""
    from . import _philox
    from ._kernel import State

    ny, nv = p.disc.ny, p.disc.nv
    lanes = _lanes(width)
    x = np.repeat(p.x_init[:, None], lanes, axis=1)
    hall = np.zeros((3, ny, lanes))
    hall[2] = (p.disc.Cy @ p.x_init)[:, None]   # the sensor's last reading: the initial speed
    if p.cfg.hall_edges:   # the rotor's Hall phase at t = 0 is unknown: uniform, per run
        hall[0] = np.array([_philox.setup_uniforms(p.seed, first + (b if b < width else 0), ny)
                            for b in range(lanes)]).T
        # ticks since the last edge, consistent with that phase at the initial speed
        per_step = np.abs(hall[2]) * p.cfg.hall_edges / 60.0 * p.dt
        hall[1] = np.where(per_step > 0, np.floor(hall[0] / np.where(per_step > 0, per_step,
                                                                     1.0)), 0.0)
    nk = min(p.keep - first, width) if first < p.keep else 0
    rec = [np.zeros((p.nrec if nk else 0, m, nk)) for m in (ny, nv, nv)]
    given_buf = np.zeros((p.chunk if p.given is not None else 0, ny, lanes))
    zbuf = np.empty((_zbuf_rows(ny) if p.cfg.noise_code in _DRAWN else 4, lanes))
    work = np.empty((2 * ny + 3 * nv + 2 * p.disc.nx, lanes))
    runs = np.full(lanes, first, dtype=np.int64)
    runs[:width] = np.arange(first, first + width)
    return State(x, np.zeros((ny, lanes)), hall, work, zbuf, runs, given_buf, *rec,
                 np.zeros((p.nrec, ny)), np.zeros((p.nrec, ny)))


def _prepare_kernel(p: _Plan, progress) -> None:
    """Compile (or load) the step kernel before the run starts, so a progress bar measures
    the run alone; say so in one line on stderr when it compiles (once per loop structure)
    and someone is watching: ``progress`` asked for, or an interactive terminal."""
    from ._kernel import is_cached, kernel_dir

    if p.kernel.dispatcher.signatures:
        return                                   # compiled or loaded in this process
    if not is_cached(p.kernel):
        from .progress import bar_wanted, bars_disabled

        if bar_wanted(progress) or (progress is None and not bars_disabled()
                                    and sys.stderr.isatty()):
            print(f"nite: compiling the simulator for this loop's structure (once; about "
                  f"5-15 s; cached in {kernel_dir()})", file=sys.stderr, flush=True)
    p.kernel(p.plant, p.exo, p.cfg, _block_state(p, 0, 1), 0, 0, 1)   # zero steps


def _run_block(p: _Plan, bi: int, stop, prog):
    """Run block ``bi``; returns (errors (ny, w), ymean, ym2, recordings) or ("diverged", k)."""
    first = bi * BLOCK
    width = min(BLOCK, p.runs - first)
    st = _block_state(p, first, width)
    ny, given_buf, rec = p.disc.ny, st.given, [st.rec_y, st.rec_u, st.rec_v]
    k = 0
    while k < p.nsteps:
        if stop.is_set():
            return None
        n = min(p.chunk, p.nsteps - k)
        if p.given is not None:
            if callable(p.given):
                for b in range(width):
                    given_buf[:n, :, b] = finite_array(
                        f"noise({first + b}, {k}, {n})", p.given(first + b, k, n), (ny, n),
                        fix="the noise callable returns an array (ny, n)").T
            else:
                given_buf[:n, :, :width] = p.given[first:first + width, :, k:k + n].transpose(
                    2, 1, 0)
            given_buf[:n, :, width:] = given_buf[:n, :, :1]      # the padding lanes
        bad = p.kernel(p.plant, p.exo, p.cfg, st, k, n, width)
        if bad >= 0:
            return ("diverged", bad)
        prog.add(n * width)
        k += n
    return st.acc[:, :width] / (p.win[1] - p.win[0]), st.ymean, st.ym2, rec, width


class _Fold:
    """Chan's pairwise update of (count, mean, M2), applied block after block in order."""

    def __init__(self, shape):
        self.n, self.mean, self.m2 = 0, np.zeros(shape), np.zeros(shape)

    def add(self, n, mean, m2):
        tot = self.n + n
        with np.errstate(over="ignore", invalid="ignore"):    # checked by simulate
            delta = mean - self.mean
            self.mean = self.mean + delta * (n / tot)
            self.m2 = self.m2 + m2 + delta * delta * (self.n * n / tot)
        self.n = tot


def _execute(p: _Plan, workers: int, progress):
    ny = p.disc.ny
    nblocks = (p.runs + BLOCK - 1) // BLOCK
    error = np.empty((p.runs, ny))
    recs = []
    fold_err, fold_y = _Fold(ny), _Fold((p.nrec, ny))
    stop = threading.Event()
    _prepare_kernel(p, progress)
    prog = _Progress(progress, p.nsteps * p.runs)
    state = {"next": 0, "fold": 0, "pending": {}, "diverged": None, "error": None}
    cond = threading.Condition()

    def fold(bi, out):
        err, ymean, ym2, rec, width = out
        error[bi * BLOCK:bi * BLOCK + width] = err.T
        with np.errstate(over="ignore", invalid="ignore"):        # checked by simulate
            mean = err.mean(axis=1)
            m2 = ((err - mean[:, None]) ** 2).sum(axis=1)
        fold_err.add(width, mean, m2)
        fold_y.add(width, ymean, ym2)
        if rec[0].shape[2]:
            recs.append(rec)

    def worker():
        while True:
            with cond:
                while (state["next"] < nblocks and state["next"] >= state["fold"] + 2 * workers
                       and not stop.is_set()):
                    cond.wait()
                if state["next"] >= nblocks or stop.is_set():
                    return
                bi = state["next"]
                state["next"] += 1
            try:
                out = _run_block(p, bi, stop, prog)
            except BaseException as exc:   # a user's noise callable may raise anything
                with cond:
                    state["error"] = state["error"] or exc
                    stop.set()
                    cond.notify_all()
                return
            with cond:
                if out is None:
                    return
                if isinstance(out[0], str):
                    k = out[1]
                    state["diverged"] = k if state["diverged"] is None else min(
                        state["diverged"], k)
                    stop.set()
                else:
                    state["pending"][bi] = out
                    while state["fold"] in state["pending"]:
                        fold(state["fold"], state["pending"].pop(state["fold"]))
                        state["fold"] += 1
                cond.notify_all()

    try:
        if workers <= 1:
            worker()
        else:
            pool = [threading.Thread(target=worker, daemon=True) for _ in range(workers)]
            for th in pool:
                th.start()
            try:
                for th in pool:
                    while th.is_alive():
                        th.join(0.2)
            except BaseException:
                stop.set()
                with cond:
                    cond.notify_all()
                for th in pool:
                    th.join()
                raise
    finally:
        prog.close()
    if state["error"] is not None:
        raise state["error"]
    if state["diverged"] is not None:
        raise DivergenceError(
            f"the simulated state diverged (|x| > 1e12 or NaN) by t = "
            f"{state['diverged'] * p.dt:.6g} s: the loop is unstable for these inputs (check "
            "Assumption 1, the limits and the disturbance), or dt is too coarse")
    return error, fold_err, fold_y, recs


#: simulate's arguments that _plan takes, in its order
_PLAN_ARGS = ("system", "t_final", "dt", "r", "d", "d_time", "noise", "sigma", "runs", "seed",
              "window", "averaged", "averaged_noise", "record_every", "keep", "noise_hold",
              "threads", "x0")


def warm_up(system, t_final: float, dt: float | None = None, **kw) -> bool:
    """Load the compiled step kernel ``simulate(system, t_final, dt, **kw)`` would use, if
    numba's disk cache holds it -- never compile it -- by running that (short) simulation.

    For a process that forks others (the build's warm kernels): they find the kernel in
    memory instead of each loading it again.

    Parameters
    ----------
    system, t_final, dt, **kw
        As for :func:`simulate`.

    Returns
    -------
    bool
        Whether the kernel was cached (and is now loaded).

    Raises
    ------
    NiteError
        As :func:`simulate` does for these arguments.
    """
    import inspect

    from ._kernel import is_cached

    # simulate's own signature gives the defaults (one place for them)
    bound = inspect.signature(simulate).bind(system, t_final, dt, **kw)
    bound.apply_defaults()
    a = bound.arguments
    p, _ = _plan(*(a[k] for k in _PLAN_ARGS))

    if not is_cached(p.kernel):
        return False
    simulate(system, t_final, dt, **kw)
    return True


def simulate(system, t_final: float, dt: float | None = None, *, r=1.0, d=0.0,
             d_time: float | None = None, noise="gaussian", sigma=0.0, runs: int = 1,
             seed: int = 0, window=None, averaged: bool = False, averaged_noise: str | None = None,
             record_every: int | None = None, keep: int | None = None,
             noise_hold: int = 1, threads: int | None = None,
             x0=None, progress=None) -> SimulationResult:
    """Simulate Fig. 1 (or, with ``averaged=True``, Fig. 5) on a fixed step.

    Parameters
    ----------
    system : DOBLoop or LoopRealization
        The loop (a DOBLoop is realized continuously, Fig. 1) or any realization.
    t_final, dt : float
        Horizon and step (s), both > 0. A sampled loop (BLDC) fixes its own dt.
    r, d : number, vector or list of (t, value) pairs
        Reference and input disturbance: constant from t = 0, or the value from each
        t >= 0 on.
    d_time : float, optional
        With a number ``d``, the time of its step (>= 0 s; a negative d_time is refused
        rather than silently dropping the disturbance).
    noise : "gaussian", "uniform", "none", an array or a callable
        The kind of noise nite draws (std ``sigma`` per output), or the noise itself, in
        output units: an array ``(runs, ny, nsteps)`` (``(ny, nsteps)`` for one run) or a
        callable ``noise(run, k0, n) -> (ny, n)`` (see the module docstring).
    sigma : float or sequence
        Std per measured output of the drawn noise (0 with a given noise).
    runs, seed : int
        Independent realizations (>= 1) and the seed of their streams (0 .. 2**64-1).
    window : (t0, t1), t0, or None
        Span over which each run's mean of r - y is taken (default: the last third).
    averaged : bool
        Simulate Fig. 5 instead: v = h(u; kappa) with no noise (one deterministic run).
    averaged_noise : {"gaussian", "uniform"}, optional
        With ``averaged``, the distribution whose h (Eq. 4) replaces the saturation
        (default: ``noise``).
    record_every, keep : int
        Record every k-th step (default: about 3000 points) for the first ``keep`` runs
        (default: min(runs, 8)); ``y_mean``/``y_std`` cover all runs.
    noise_hold : int
        Hold each drawn noise sample for this many steps (1 = white at the step rate).
    threads : int or None
        Worker threads (default: all cores); one block of 64 runs uses the calling thread.
    x0 : array, optional
        Initial state of the (discretized) realization, default zeros; an operating point
        comes from :meth:`LoopRealization.equilibrium`.
    progress : bool or callable, optional
        True shows a progress bar on stderr (tqdm); a callable gets ``(done, total)``
        realization-steps after each chunk.

    Returns
    -------
    SimulationResult
        The recorded runs, the mean and spread of y over all runs, and each run's mean
        error over ``window``.

    Raises
    ------
    NiteError, NiteTypeError
        An argument of the wrong type or value; the message names it and the fix.
    SimulationError
        A request that cannot be run (more than 2e9 steps per run or :data:`MAX_WORK` in
        all, a recording that does not fit).
    DivergenceError
        The state left every bound.

    Examples
    --------
    Fig. 1 for Eq. (3) with d = 0.4 from 50 s and sigma_n = 0.04: the mean steady-state
    error over 64 realizations sits near Theorem 1's prediction, -0.4506. Each run's noise
    is a pure function of ``(seed, run)``, so the numbers are the same on any machine.

    >>> from nite import paper, simulate
    >>> res = simulate(paper.eq3(), 110, 1e-3, d=0.4, d_time=50, sigma=0.04, runs=64,
    ...                seed=11, window=(70, 110))
    >>> res.y.shape            # 8 recorded runs, 1 output, every 36th step
    (8, 1, 3056)
    >>> round(float(res.mean_error[0]), 2)
    -0.45
    """
    p, workers = _plan(system, t_final, dt, r, d, d_time, noise, sigma, runs, seed, window,
                       averaged, averaged_noise, record_every, keep, noise_hold, threads, x0)
    from . import timing

    t_start = time.perf_counter()
    with timing.timed("simulation"):   # the provenance's split (numba compiling apart)
        error, fold_err, fold_y, recs = _execute(p, workers, progress)
    seconds = time.perf_counter() - t_start
    if not (np.isfinite(error).all() and np.isfinite(fold_err.m2).all()):
        raise SimulationError(
            "the tracking error's statistics overflowed 64-bit floats (a mean or a sum of "
            f"squares of r - y beyond 1.8e308; r = {show(r)}, d = {show(d)}): express the "
            "loop in units where r, d and the noise are below about 1e150")
    ny, nv = p.disc.ny, p.disc.nv

    def stack(i, m):
        if not recs:
            return np.zeros((0, m, p.nrec))
        return np.concatenate([rc[i] for rc in recs], axis=2).transpose(2, 1, 0)

    rec_steps = np.arange(p.nrec) * p.record_every
    idx_r = np.searchsorted(p.seg_step, rec_steps, side="right") - 1
    return SimulationResult(
        t=rec_steps * p.dt, y=stack(0, ny), u=stack(1, nv), v=stack(2, nv),
        r=p.r_seg[idx_r].T, d=p.d_seg[idx_r].T,
        y_mean=fold_y.mean.T.copy(), y_std=np.sqrt(fold_y.m2 / p.runs).T.copy(),
        error=error, window=(p.win[0] * p.dt, p.win[1] * p.dt), dt=p.dt, runs=p.runs,
        seed=p.seed, noise=p.noise_label, sigma=p.sigma, kappa=p.kappa, averaged=p.averaged,
        seconds=seconds,
        info={"nsteps": p.nsteps, "blocks": (p.runs + BLOCK - 1) // BLOCK,
              "threads": workers, "realization_steps": p.nsteps * p.runs,
              "record_every": p.record_every, "generator": "philox4x32-10"},
        error_stats=(fold_err.mean, fold_err.m2),
    )
