"""Fixed-step simulation of Fig. 1 (stochastic) and Fig. 5 (averaged).

The linear part is discretized exactly by zero-order hold (:meth:`LoopRealization.discretize`);
the saturation step loop runs in :func:`nite._kernel.run_chunk` (numba). A batch of
independent realizations runs in blocks of 64 on threads, one block per thread at a time.

Randomness: realization ``i`` draws its noise from its own stream,
``PCG64(SeedSequence(seed, spawn_key=(i,)))``, so its path is the same whatever the number
of runs, the block size or the number of threads, and a rerun is bit-identical.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ._kernel import NOISE_CODES, run_chunk
from .errors import DivergenceError, NiteWarning, SimulationError
from .loop import DOBLoop
from .realization import LoopRealization

__all__ = ["simulate", "SimulationResult", "piecewise", "noise_stream", "draw_noise",
           "NOISE_MODELS"]

NOISE_MODELS = ("gaussian", "uniform", "none")
BLOCK = 64
CHUNK = 4096
# Noise draws are single precision (numpy's float32 ziggurat, 24-bit resolution): ~35% faster
# than float64 and far finer than any effect studied here; states and sums stay float64.
NOISE_DTYPE = np.float32


def piecewise(value, width: int, name: str, t_step: float | None = None):
    """A piecewise-constant signal as (times, values[nseg, width]).

    ``value`` is a number or a vector (constant from t = 0), or a list of ``(t, value)``
    pairs (value from t on). With ``t_step`` a number ``value`` becomes a step at t_step.
    """
    if isinstance(value, (list, tuple)) and value and isinstance(value[0], (list, tuple)):
        pairs = [(float(t), np.broadcast_to(np.asarray(v, float), (width,))) for t, v in value]
    else:
        try:
            v = np.broadcast_to(np.asarray(value, dtype=float), (width,))
        except ValueError:
            raise SimulationError(f"{name} must be a number, {width} numbers, or a list of "
                                  f"(time, value) pairs; got {value!r}") from None
        pairs = [(0.0, v)] if t_step is None else [(0.0, np.zeros(width)), (float(t_step), v)]
    pairs.sort(key=lambda p: p[0])
    if pairs[0][0] > 0:
        pairs.insert(0, (0.0, np.zeros(width)))
    times = np.array([p[0] for p in pairs])
    vals = np.array([p[1] for p in pairs], dtype=float)
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(vals))):
        raise SimulationError(f"{name} has a non-finite time or value: {value!r}")
    return times, vals


def draw_noise(gens, noise_code: int, raw: np.ndarray, buf: np.ndarray, rows: int):
    """Fill ``buf[:rows]`` (rows, ny, block) with the next raw draws of each realization's
    stream: standard normal (``noise_code`` 1) or U(0, 1) (2), drawn per realization into
    ``raw`` (block, rows, ny) and transposed so the kernel reads realizations innermost."""
    for b, g in enumerate(gens):
        out = raw[b, :rows]
        if noise_code == 1:
            g.standard_normal(out=out, dtype=NOISE_DTYPE)
        else:
            g.random(out=out, dtype=NOISE_DTYPE)
    buf[:rows] = raw[:, :rows].transpose(1, 2, 0)


def noise_stream(seed: int, realization: int) -> np.random.Generator:
    """The random stream of realization ``realization``: PCG64(SeedSequence(seed, (i,))).

    Noise step k of output j is draw ``k * ny + j`` of this stream (float32 standard normal
    for Gaussian noise, float32 U(0, 1) for uniform), scaled to the requested std. With a
    Hall sensor the stream first gives the initial edge phase of each output (float64).
    """
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(
        int(seed), spawn_key=(int(realization),))))


@dataclass
class SimulationResult:
    """A simulated response, in the spirit of python-control's ``TimeResponseData``.

    Arrays have explicit axes: ``y[run, output, time]``, ``u`` and ``v`` ``[run, actuator,
    time]`` for the ``keep`` recorded realizations; ``y_mean``/``y_std`` ``[output, time]``
    over all runs; ``error[run, output]`` is each realization's mean of r - y over the window.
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

    @property
    def mean_error(self) -> np.ndarray:
        """Mean of r - y over the window, averaged over runs, per output."""
        return self.error.mean(axis=0)

    @property
    def stderr(self) -> np.ndarray:
        """Standard error of :attr:`mean_error` over runs (NaN for a single run)."""
        if self.runs < 2:
            return np.full(self.error.shape[1], np.nan)
        return self.error.std(axis=0, ddof=1) / math.sqrt(self.runs)

    def ci95(self) -> np.ndarray:
        """95% interval of the mean error, ``[output, (lo, hi)]`` (normal approximation)."""
        half = 1.959963984540054 * self.stderr
        return np.stack([self.mean_error - half, self.mean_error + half], axis=-1)


def _realization(system, dt):
    if isinstance(system, DOBLoop):
        system = system.realization()
    if not isinstance(system, LoopRealization):
        raise SimulationError(f"simulate() takes a DOBLoop or a LoopRealization, got "
                              f"{type(system).__name__}")
    if dt is None:
        if system.dt is None:
            raise SimulationError("give dt: the loop is continuous and needs a step size")
        dt = system.dt
    cont_fast = system.fastest_pole() if system.dt is None else None
    disc = system.discretize(dt)
    if cont_fast is not None and cont_fast * dt > 0.2:
        warnings.warn(
            f"dt = {dt:g} s is not small against the loop's fastest pole ({cont_fast:.3g} rad/s; "
            f"dt * |lambda| = {cont_fast * dt:.2g}): the hold of v over a step distorts the "
            f"loop; use dt <= {0.02 / cont_fast:.2g}", NiteWarning, stacklevel=3)
    return system, disc, float(dt)


def simulate(system, t_final: float, dt: float | None = None, *, r=1.0, d=0.0,
             d_time: float | None = None, noise: str = "gaussian", sigma=0.0, runs: int = 1,
             seed: int = 0, window=None, averaged: bool = False, averaged_noise: str | None = None,
             record_every: int | None = None, keep: int | None = None,
             noise_hold: int = 1, threads: int | None = None,
             x0=None) -> SimulationResult:
    """Simulate Fig. 1 (or, with ``averaged=True``, Fig. 5) on a fixed step.

    Parameters
    ----------
    system : DOBLoop or LoopRealization
    t_final, dt : horizon and step (s). A sampled loop (BLDC) fixes its own dt.
    r, d : reference and input disturbance: a number or vector (from t = 0), or a list of
        ``(t, value)`` pairs; with ``d_time`` a number d becomes a step at ``d_time``.
    noise, sigma : ``"gaussian"``, ``"uniform"`` or ``"none"``; std per measured output.
    runs, seed : independent realizations and the seed of their streams.
    window : ``(t0, t1)`` over which each run's mean of r - y is taken (default: the last
        third of the horizon).
    averaged : simulate Fig. 5 instead: v = h(u; kappa) with no noise (one deterministic
        run); ``averaged_noise`` chooses the h (default: ``noise``).
    record_every, keep : record every k-th step (default: about 3000 points) for the first
        ``keep`` runs (default: min(runs, 8)); ``y_mean`` covers all runs.
    noise_hold : hold each noise sample for this many steps (1 = white at the step rate).
    threads : worker threads (default: all cores).
    x0 : initial state of the (discretized) realization, default zeros; an operating point
        comes from :meth:`LoopRealization.equilibrium`.
    """
    cont, disc, dt = _realization(system, dt)
    if not (np.isfinite(t_final) and t_final > 0):
        raise SimulationError(f"t_final must be positive and finite, got {t_final!r}")
    nsteps = int(round(t_final / dt))
    if nsteps < 1:
        raise SimulationError(f"t_final = {t_final:g} s is shorter than one step dt = {dt:g} s")
    if nsteps > 2_000_000_000:
        raise SimulationError(f"{nsteps} steps is too many: raise dt or shorten t_final")
    runs = int(runs)
    if runs < 1:
        raise SimulationError(f"runs must be >= 1, got {runs}")
    if noise not in NOISE_MODELS:
        raise SimulationError(f"unknown noise {noise!r}: choose one of {', '.join(NOISE_MODELS)}")
    noise_hold = int(noise_hold)
    if noise_hold < 1:
        raise SimulationError(f"noise_hold must be a whole number of steps >= 1, got {noise_hold}")
    ny, nv, nx = disc.ny, disc.nv, disc.nx
    sig = np.asarray(sigma, dtype=float)
    try:
        sig = np.broadcast_to(sig, (ny,)).copy()
    except ValueError:
        raise SimulationError(f"sigma needs one value or {ny} (one per output), got {sigma!r}") \
            from None
    if not np.all(np.isfinite(sig)) or np.any(sig < 0):
        raise SimulationError(f"sigma must be finite and >= 0 (a standard deviation), "
                              f"got {sigma!r}")
    kappa = disc.kappa(sig)
    if averaged:
        h_noise = averaged_noise or (noise if noise != "none" else "gaussian")
        if h_noise not in ("gaussian", "uniform"):
            raise SimulationError(f"averaged_noise must be gaussian or uniform, got {h_noise!r}")
        if disc.sensor is not None:
            raise SimulationError("the averaged loop needs an additive noise model; a Hall "
                                  "sensor has none: simulate the stochastic loop instead")
        nl_kind = 1 if h_noise == "gaussian" else 2
        noise_code, runs = 0, 1
    else:
        nl_kind = 0
        noise_code = NOISE_CODES[noise] if np.any(sig > 0) else 0
    # exogenous segments, on the step grid
    rt, rv = piecewise(r, ny, "r")
    dtimes, dv = piecewise(d, nv, "d", d_time)
    times = np.unique(np.concatenate([rt, dtimes]))
    seg_step = np.unique(np.round(times / dt).astype(np.int64))
    seg_t = seg_step * dt
    r_seg = rv[np.searchsorted(rt, seg_t + 0.5 * dt, side="right") - 1]
    d_seg = dv[np.searchsorted(dtimes, seg_t + 0.5 * dt, side="right") - 1]
    wx_seg = np.ascontiguousarray(r_seg @ disc.Br.T + d_seg @ disc.Bd.T)
    wu_seg = np.ascontiguousarray(r_seg @ disc.Dur.T)
    # window
    if window is None:
        window = (2.0 * t_final / 3.0, t_final)
    elif np.isscalar(window):
        window = (float(window), t_final)
    t0, t1 = float(window[0]), float(window[1] if window[1] is not None else t_final)
    if not (0 <= t0 < t1 <= t_final + 1e-12):
        raise SimulationError(f"window {window!r} must satisfy 0 <= t0 < t1 <= t_final "
                              f"({t_final:g})")
    win_start, win_end = int(math.ceil(t0 / dt - 1e-9)), min(int(round(t1 / dt)), nsteps)
    if win_end <= win_start:
        raise SimulationError(f"window {window!r} holds no step of dt = {dt:g}")
    # recording
    if record_every is None:
        record_every = max(1, nsteps // 3000)
    record_every = int(record_every)
    keep = min(runs, 8) if keep is None else min(int(keep), runs)
    nrec = (nsteps - 1) // record_every + 1
    x_init = np.zeros(nx) if x0 is None else np.asarray(x0, float).ravel()
    if x_init.shape != (nx,):
        raise SimulationError(f"x0 needs {nx} entries, got {x_init.shape}")
    hall_edges = float(disc.sensor.edges_per_rev) if disc.sensor is not None else 0.0
    sensor_reads = bool(np.any(disc.Cs != 0))
    mats = [np.ascontiguousarray(m) for m in (disc.A, disc.Bv, disc.Bs, disc.Cu, disc.Dus,
                                              disc.Cy)]
    nblocks = (runs + BLOCK - 1) // BLOCK
    chunk = CHUNK - CHUNK % noise_hold if noise_hold <= CHUNK else noise_hold

    def run_block(bi):
        first = bi * BLOCK
        width = min(BLOCK, runs - first)
        x = np.repeat(x_init[:, None], width, axis=1)
        acc = np.zeros((ny, width))
        work = np.empty((2 * ny + 2 * nv + nx, width))
        hall = np.zeros((3, ny, width))
        hall[2] = (disc.Cy @ x_init)[:, None]   # the sensor's last reading: the initial speed
        nk = min(keep - first, width) if first < keep else 0
        rec_y = np.zeros((nrec if nk else 0, ny, nk))
        rec_u = np.zeros((nrec if nk else 0, nv, nk))
        rec_v = np.zeros((nrec if nk else 0, nv, nk))
        ysum = np.zeros((nrec, ny))
        ysq = np.zeros((nrec, ny))
        gens = ([noise_stream(seed, first + b) for b in range(width)]
                if noise_code or hall_edges else [])
        if hall_edges:  # the rotor's Hall phase at t = 0 is unknown: uniform, per run
            hall[0] = np.array([g.random(ny) for g in gens]).T
            # ticks since the last edge, consistent with that phase at the initial speed
            edges_per_step = np.abs(hall[2]) * hall_edges / 60.0 * dt
            hall[1] = np.where(edges_per_step > 0, np.floor(hall[0] / np.where(
                edges_per_step > 0, edges_per_step, 1.0)), 0.0)
        rows_max = chunk // noise_hold + 1
        raw = np.empty((width, rows_max, ny), dtype=NOISE_DTYPE)
        buf = np.zeros((rows_max, ny, width), dtype=NOISE_DTYPE)
        k = 0
        while k < nsteps:
            n = min(chunk, nsteps - k)
            rows = (k + n - 1) // noise_hold - k // noise_hold + 1
            if noise_code:
                draw_noise(gens, noise_code, raw, buf, rows)
            bad = run_chunk(x, *mats, disc.alpha, disc.beta, nl_kind, kappa,
                            seg_step, wx_seg, wu_seg, r_seg,
                            buf, noise_code, sig, noise_hold,
                            sensor_reads, hall_edges, hall, dt,
                            k, n, win_start, win_end, acc, width,
                            record_every, rec_y, rec_u, rec_v, ysum, ysq, work)
            if bad >= 0:
                return ("diverged", bad)
            k += n
        return acc, rec_y, rec_u, rec_v, ysum, ysq

    t_start = time.perf_counter()
    nthreads = threads or os.cpu_count() or 1
    if nblocks == 1 or nthreads == 1:
        outs = [run_block(b) for b in range(nblocks)]
    else:
        with ThreadPoolExecutor(max_workers=min(nthreads, nblocks)) as pool:
            outs = list(pool.map(run_block, range(nblocks)))
    seconds = time.perf_counter() - t_start
    for o in outs:
        if isinstance(o[0], str):
            raise DivergenceError(
                f"the simulated state diverged (|x| > 1e12 or NaN) by t = {o[1] * dt:.6g} s: "
                "the loop is unstable for these inputs (check Assumption 1, the limits and "
                "the disturbance), or dt is too coarse"
            )
    error = np.concatenate([o[0].T for o in outs], axis=0) / (win_end - win_start)
    rec = [o for o in outs if o[1].shape[2]]
    y = np.concatenate([o[1] for o in rec], axis=2).transpose(2, 1, 0) if rec else np.zeros(
        (0, ny, nrec))
    u = np.concatenate([o[2] for o in rec], axis=2).transpose(2, 1, 0) if rec else np.zeros(
        (0, nv, nrec))
    v = np.concatenate([o[3] for o in rec], axis=2).transpose(2, 1, 0) if rec else np.zeros(
        (0, nv, nrec))
    ysum = sum(o[4] for o in outs)
    ysq = sum(o[5] for o in outs)
    y_mean = (ysum / runs).T
    y_std = np.sqrt(np.maximum(ysq / runs - (ysum / runs) ** 2, 0.0)).T
    t = np.arange(nrec) * record_every * dt
    rec_steps = np.arange(nrec) * record_every
    idx_r = np.searchsorted(seg_step, rec_steps, side="right") - 1
    return SimulationResult(
        t=t, y=y, u=u, v=v, r=r_seg[idx_r].T, d=d_seg[idx_r].T, y_mean=y_mean, y_std=y_std,
        error=error, window=(win_start * dt, win_end * dt), dt=dt, runs=runs, seed=int(seed),
        noise="none" if averaged else noise, sigma=sig, kappa=kappa, averaged=averaged,
        seconds=seconds,
        info={"nsteps": nsteps, "blocks": nblocks, "threads": min(nthreads, nblocks),
              "realization_steps": nsteps * runs, "record_every": record_every},
    )
