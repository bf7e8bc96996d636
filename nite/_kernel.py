"""The per-step loop of the simulator, compiled with numba (cached on disk).

One call advances a block of B realizations by a chunk of steps; the realization index is
the innermost loop everywhere, so LLVM vectorises across realizations. The noise is drawn
inside the loop, lane by lane, from the counter-based Philox4x32-10 stream of each
realization (:mod:`nite._philox`), or read from a buffer the caller filled (noise given by
the user). The call releases the GIL, so blocks run in parallel on threads. See
:mod:`nite.realization` for the form of the loop.

**Never stale.** Numba's on-disk cache keys a function on its own file's time stamp and size
only, and this kernel inlines code from :mod:`nite._hfun` and :mod:`nite._philox` (and reads
the codes of :mod:`nite.noise`): an edit there would leave the old machine code in use. So
the cache index of :func:`run_chunk` is stamped with a SHA-256 of all those sources (and
numba's version) instead (:func:`_stamp_cache`): any edit of any of them invalidates the
cached kernel and it is compiled again on first use, while an unchanged tree keeps loading
the cached code. (Setting ``NUMBA_CACHE_DIR`` per hash would work too but must happen before
numba is imported; putting every function in one file would merge three concepts.)

**The same bits on every CPU.** No ``fastmath``: reassociation lets LLVM reorder sums
differently for different vector widths (AVX2 or AVX-512), ``contract`` fuses a*b+c into an
FMA only where the CPU has one, and ``nsz``/``arcp`` change rounding; any of them can move a
result by an ulp, which next to the Hall sensor's edge thresholds can flip a branch and so a
locked regression value. Instead the matrix rows use an explicit fused multiply-add
(:func:`_fma`, LLVM's ``llvm.fma``: correctly rounded by definition, in hardware or
software) and the saturation is written with selects (which map to vector blends without
``nnan``/``nsz``). Every lane then does the same IEEE operations in the same order whatever
the vector width, and the noise uses only +, -, *, / and sqrt (:mod:`nite._philox`), so a
stochastic run is bit-identical on any x86-64 CPU. (The averaged loop's h calls libm's
``erfc``/``exp``, whose last bit may differ between libm builds; they are not in the noise
path.) Cost, measured on this machine (CPU time per thread, loaded): dropping the flags
alone took the loop from about 1.05e8 to 0.75e8 realization-steps/s; the explicit FMA and
the select-based saturation bring it back to about 1.0e8, so the net cost is within noise.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import NamedTuple

import llvmlite.ir
import numba
import numba.extending
import numpy as np

from ._hfun import nonlin_scalar
from ._philox import _log_open, _sincos_turn, philox4x32_10, uniform_pm1
from .noise import Noise

__all__ = ["run_chunk", "sparse_rows", "Plant", "Exogenous", "Config", "State", "GIVEN",
           "KERNEL_SOURCES", "source_hash"]

_GAUSSIAN = int(Noise.GAUSSIAN)
_UNIFORM = int(Noise.UNIFORM)
#: noise code of a noise the caller gives (read from ``State.given``), after the Noise kinds
GIVEN = max(int(k) for k in Noise) + 1
_DIVERGED = 1e12
_U = np.uint64
_MASK = _U(0xFFFFFFFF)
_S32 = _U(32)


class Plant(NamedTuple):
    """The discretized realization and what scales the noise (see realization.py)."""

    A: np.ndarray       # (nx, nx)
    Bv: np.ndarray      # (nx, nv)
    Bs: np.ndarray      # (nx, ny)
    Cu: np.ndarray      # (nv, nx)
    Dus: np.ndarray     # (nv, ny)
    Cy: np.ndarray      # (ny, nx)
    alpha: np.ndarray   # (nv,)
    beta: np.ndarray    # (nv,)
    kappa: np.ndarray   # (nv,) for the averaged h
    scale: np.ndarray   # (ny,) sigma (Gaussian) or sqrt(3) sigma (uniform on (-1, 1))
    # The same matrices as rows of nonzero terms over z = [x; v; s] (see :func:`sparse_rows`)
    y_ptr: np.ndarray   # (ny + 1,) int64: y_j = sum over terms y_ptr[j] .. y_ptr[j+1]-1
    y_col: np.ndarray   # (nnz,) int64 row of z
    y_val: np.ndarray   # (nnz,) coefficient
    u_ptr: np.ndarray   # u_c = wu_c + [Cu 0 Dus] z
    u_col: np.ndarray
    u_val: np.ndarray
    x_ptr: np.ndarray   # x_i <- wx_i + [A Bv Bs] z
    x_col: np.ndarray
    x_val: np.ndarray


class Exogenous(NamedTuple):
    """Piecewise-constant r and d on the step grid: segment starts and their terms."""

    seg_step: np.ndarray   # (nseg,) int64, first step of each segment
    wx_seg: np.ndarray     # (nseg, nx) Br r + Bd d
    wu_seg: np.ndarray     # (nseg, nv) Dur r
    r_seg: np.ndarray      # (nseg, ny)


class Config(NamedTuple):
    """Scalars of a run (values, not types: changing them never recompiles)."""

    nl_kind: int        # 0 sat (Fig. 1), 1 Gaussian h, 2 uniform h (Fig. 5)
    noise_code: int     # Noise.NONE/GAUSSIAN/UNIFORM, or GIVEN
    hold: int           # steps each noise sample is held
    sensor_reads: bool  # s = y + n (sampled controller) rather than n alone
    hall_edges: float   # Hall edges per revolution (0: no Hall sensor)
    dt: float
    win_start: int      # window [win_start, win_end) of the error average, in steps
    win_end: int
    rec_every: int
    key0: np.uint64     # Philox key: seed mod 2**32, seed >> 32
    key1: np.uint64


class State(NamedTuple):
    """Arrays of one block, carried across chunks (all (..., B) with lanes last)."""

    x: np.ndarray       # (nx, B) state
    acc: np.ndarray     # (ny, B) sum of r - y over the window
    hall: np.ndarray    # (3, ny, B) edge phase, ticks since the edge, last reading
    work: np.ndarray    # (2 (nx + nv + ny) + ny + nv, B) scratch: z twice, y, u
    zbuf: np.ndarray    # (4 n, B) standard draws ahead of the step loop
    runs: np.ndarray    # (B,) int64 realization index of each lane
    given: np.ndarray   # (n, ny, B) the caller's noise for this chunk (GIVEN only)
    rec_y: np.ndarray   # (nrec, ny, nk) recorded lanes 0..nk-1
    rec_u: np.ndarray   # (nrec, nv, nk)
    rec_v: np.ndarray   # (nrec, nv, nk)
    ymean: np.ndarray   # (nrec, ny) the block's mean of y at each recorded step
    ym2: np.ndarray     # (nrec, ny) the block's sum of squared deviations from it


@numba.extending.intrinsic
def _fma(typingctx, a, b, c):
    """a * b + c rounded once: LLVM's ``llvm.fma``, correctly rounded on every target (a
    hardware FMA where there is one, else a software one), so unlike ``fastmath``'s
    ``contract`` it gives the same bits on every CPU."""
    sig = numba.float64(numba.float64, numba.float64, numba.float64)

    def codegen(context, builder, signature, args):
        ty = args[0].type
        fn = builder.module.declare_intrinsic("llvm.fma", [ty],
                                              llvmlite.ir.FunctionType(ty, [ty, ty, ty]))
        return builder.call(fn, args)

    return sig, codegen


@numba.extending.intrinsic
def _prefer_wide_vectors(typingctx):
    """Mark the calling function ``"prefer-vector-width"="512"``: where the CPU has
    AVX-512, LLVM then vectorises its lane loops 8 doubles wide instead of the 4 it
    prefers on Xeons by default (a per-function LLVM attribute, so it touches nothing else
    in the process and is kept in the cached machine code; a CPU without AVX-512 is
    unaffected). The width changes how many lanes one instruction does, not any lane's
    operations, so the results are the same bits. llvmlite has no API for string attributes;
    the set is written directly (it is rendered verbatim into the function header)."""
    def codegen(context, builder, signature, args):
        set.add(builder.function.attributes, '"prefer-vector-width"="512"')
        return context.get_dummy_value()
    return numba.types.none(), codegen


def sparse_rows(*blocks):
    """The nonzero terms of the matrix ``[blocks...]`` (side by side), row by row.

    Returns ``(ptr, col, val)`` (CSR): row i's terms are ``col[ptr[i]:ptr[i+1]]`` (column
    index, increasing) and ``val[...]``; zeros (also -0.0) are left out, as the kernel has
    always skipped them, so each lane does the same fused multiply-adds in the same column
    order as a dense row would.
    """
    M = np.concatenate([np.asarray(b, dtype=float) for b in blocks], axis=1)
    ptr = [0]
    col, val = [], []
    for row in M:
        nz = np.flatnonzero(row != 0.0)
        col.extend(nz.tolist())
        val.extend(row[nz].tolist())
        ptr.append(len(col))
    return (np.array(ptr, dtype=np.int64), np.array(col, dtype=np.int64),
            np.array(val, dtype=np.float64))


@numba.njit(nogil=True, cache=True, inline="always")
def _row(out, i, w0, ptr, col, val, z):
    """out[i, :] = w0 + sum_t val[t] z[col[t], :] over row i's terms, one fused multiply-add
    per term in term order (as ``acc = fma(a, z, acc)`` from ``acc = w0``).

    The terms go in groups of up to four per pass over the lanes, so the accumulator is
    loaded and stored once per four terms instead of once per term; the lane loop is
    innermost and vectorises. The rounding sequence of each lane is unchanged.
    """
    B = out.shape[1]
    t = ptr[i]
    end = ptr[i + 1]
    n = min(end - t, 4)
    if n == 4:
        a0, a1, a2, a3 = val[t], val[t + 1], val[t + 2], val[t + 3]
        r0, r1, r2, r3 = col[t], col[t + 1], col[t + 2], col[t + 3]
        for b in range(B):
            out[i, b] = _fma(a3, z[r3, b], _fma(a2, z[r2, b], _fma(a1, z[r1, b],
                                                              _fma(a0, z[r0, b], w0))))
    elif n == 3:
        a0, a1, a2 = val[t], val[t + 1], val[t + 2]
        r0, r1, r2 = col[t], col[t + 1], col[t + 2]
        for b in range(B):
            out[i, b] = _fma(a2, z[r2, b], _fma(a1, z[r1, b], _fma(a0, z[r0, b], w0)))
    elif n == 2:
        a0, a1 = val[t], val[t + 1]
        r0, r1 = col[t], col[t + 1]
        for b in range(B):
            out[i, b] = _fma(a1, z[r1, b], _fma(a0, z[r0, b], w0))
    elif n == 1:
        a0 = val[t]
        r0 = col[t]
        for b in range(B):
            out[i, b] = _fma(a0, z[r0, b], w0)
    else:
        for b in range(B):
            out[i, b] = w0
    t += n
    while t < end:
        n = min(end - t, 4)
        if n == 4:
            a0, a1, a2, a3 = val[t], val[t + 1], val[t + 2], val[t + 3]
            r0, r1, r2, r3 = col[t], col[t + 1], col[t + 2], col[t + 3]
            for b in range(B):
                out[i, b] = _fma(a3, z[r3, b], _fma(a2, z[r2, b], _fma(a1, z[r1, b],
                                                             _fma(a0, z[r0, b], out[i, b]))))
        elif n == 3:
            a0, a1, a2 = val[t], val[t + 1], val[t + 2]
            r0, r1, r2 = col[t], col[t + 1], col[t + 2]
            for b in range(B):
                out[i, b] = _fma(a2, z[r2, b], _fma(a1, z[r1, b], _fma(a0, z[r0, b], out[i, b])))
        elif n == 2:
            a0, a1 = val[t], val[t + 1]
            r0, r1 = col[t], col[t + 1]
            for b in range(B):
                out[i, b] = _fma(a1, z[r1, b], _fma(a0, z[r0, b], out[i, b]))
        else:
            a0 = val[t]
            r0 = col[t]
            for b in range(B):
                out[i, b] = _fma(a0, z[r0, b], out[i, b])
        t += n


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _fill(zbuf, noise_code, c_first, runs, key0, key1):
    """zbuf[4 i + m, b] = standard draw 4 (c_first + i) + m of realization runs[b].

    A tight loop of its own (not inlined in the step loop), so it vectorises across lanes
    as well as the generator alone. For the Gaussian the work of a Philox call is split in
    lane loops of its own (the words; the radii of both Box-Muller pairs; their angles):
    each loop body is short enough for the CPU to overlap the long dependency chains of
    successive lanes (the whole call in one body is latency bound). Every lane computes
    the same operations on the same values as ``normal_pair``, so the same bits.
    """
    _prefer_wide_vectors()
    B = zbuf.shape[1]
    if noise_code == _GAUSSIAN:
        w = np.empty((4, B), dtype=np.uint64)
        rad = np.empty((2, B))
        for i in range(zbuf.shape[0] // 4):
            cc = _U(c_first + i)
            c0, c1 = cc & _MASK, cc >> _S32
            for b in range(B):
                ri = _U(runs[b])
                x0, x1, x2, x3 = philox4x32_10(c0, c1, ri & _MASK, ri >> _S32, key0, key1)
                w[0, b] = x0
                w[1, b] = x1
                w[2, b] = x2
                w[3, b] = x3
            for b in range(B):
                rad[0, b] = math.sqrt(-2.0 * _log_open(w[0, b]))
                rad[1, b] = math.sqrt(-2.0 * _log_open(w[2, b]))
            for b in range(B):
                s, c = _sincos_turn(w[1, b])
                zbuf[4 * i, b] = rad[0, b] * c
                zbuf[4 * i + 1, b] = rad[0, b] * s
            for b in range(B):
                s, c = _sincos_turn(w[3, b])
                zbuf[4 * i + 2, b] = rad[1, b] * c
                zbuf[4 * i + 3, b] = rad[1, b] * s
    else:
        for i in range(zbuf.shape[0] // 4):
            cc = _U(c_first + i)
            c0, c1 = cc & _MASK, cc >> _S32
            for b in range(B):
                ri = _U(runs[b])
                x0, x1, x2, x3 = philox4x32_10(c0, c1, ri & _MASK, ri >> _S32, key0, key1)
                zbuf[4 * i, b] = uniform_pm1(x0)
                zbuf[4 * i + 1, b] = uniform_pm1(x1)
                zbuf[4 * i + 2, b] = uniform_pm1(x2)
                zbuf[4 * i + 3, b] = uniform_pm1(x3)


@numba.njit(nogil=True, cache=True, error_model="numpy")
def run_chunk(P, E, cfg, st, k0, nsteps, nvalid):
    """Advance ``st.x`` (nx, B) by ``nsteps`` steps starting at global step ``k0``.

    ``nvalid`` lanes are real realizations (the rest pad a block); at each recorded step
    ``st.ymean``/``st.ym2`` get the block's mean of y and sum of squared deviations from it
    (two passes; blocks are combined by the caller). Returns the global step at which
    the state first left +-1e12 or became NaN, else -1. With ``cfg.noise_code == GIVEN``
    the noise of step k0 + kk is ``st.given[kk]`` as is; otherwise draw q = (k // hold) ny + j
    of each lane's stream, times ``P.scale[j]``.
    """
    _prefer_wide_vectors()
    x = st.x
    nx, B = x.shape
    nv = P.Cu.shape[0]
    ny = P.Cy.shape[0]
    nzr = nx + nv + ny
    work = st.work
    # z = [x; v; s], the sources of the rows' terms; the new state goes to zn first
    z = work[0:nzr]
    zn = work[nzr:2 * nzr]
    yb = work[2 * nzr:2 * nzr + ny]
    vb = work[nx:nx + nv]           # = z[nx:nx + nv]
    sb = work[nx + nv:nzr]          # = z[nx + nv:nzr]
    ub = work[2 * nzr + ny:2 * nzr + ny + nv]
    for i in range(nx):
        for b in range(B):
            z[i, b] = x[i, b]
    zbuf = st.zbuf
    nz = zbuf.shape[0]
    hall = st.hall
    seg_step = E.seg_step
    nseg = seg_step.shape[0]
    seg = 0
    while seg + 1 < nseg and k0 >= seg_step[seg + 1]:
        seg += 1
    rec_y, rec_u, rec_v = st.rec_y, st.rec_u, st.rec_v
    do_rec = rec_y.shape[0] > 0
    nrec_b = rec_y.shape[2]
    do_stats = st.ymean.shape[0] > 0
    code = cfg.noise_code
    hold = cfg.hold
    qbase = -nz                     # zbuf holds draws qbase .. qbase + nz - 1
    # k // hold, k % hold, k // rec_every, k % rec_every kept by counting (no division a step)
    hq, hr = k0 // hold, k0 % hold
    rq, rr = k0 // cfg.rec_every, k0 % cfg.rec_every
    for kk in range(nsteps):
        k = k0 + kk
        if kk > 0:
            hr += 1
            if hr == hold:
                hr = 0
                hq += 1
            rr += 1
            if rr == cfg.rec_every:
                rr = 0
                rq += 1
        while seg + 1 < nseg and k >= seg_step[seg + 1]:
            seg += 1
        # plant output y = Cy x
        for j in range(ny):
            _row(yb, j, 0.0, P.y_ptr, P.y_col, P.y_val, z)
        # what the controller receives: s = sensor(y) + n, or n alone
        for j in range(ny):
            if code == GIVEN:
                for b in range(B):
                    sb[j, b] = st.given[kk, j, b]
            elif code == _GAUSSIAN or code == _UNIFORM:
                q = hq * ny + j
                if q < qbase or q >= qbase + nz:
                    qbase = q - (q & 3)
                    _fill(zbuf, code, qbase >> 2, st.runs, cfg.key0, cfg.key1)
                m = q - qbase
                sj = P.scale[j]
                for b in range(B):
                    sb[j, b] = sj * zbuf[m, b]
            else:
                for b in range(B):
                    sb[j, b] = 0.0
            if cfg.hall_edges > 0:
                he, dt = cfg.hall_edges, cfg.dt
                scale = he / 60.0 * dt
                for b in range(B):
                    ph = hall[0, j, b] + yb[j, b] * scale
                    cnt = hall[1, j, b] + 1.0
                    if ph >= 1.0:
                        ph -= 1.0
                        hall[2, j, b] = 60.0 / (he * cnt * dt)
                        cnt = 0.0
                    elif ph <= -1.0:
                        ph += 1.0
                        hall[2, j, b] = -60.0 / (he * cnt * dt)
                        cnt = 0.0
                    hall[0, j, b] = ph
                    hall[1, j, b] = cnt
                    sb[j, b] += hall[2, j, b]
            elif cfg.sensor_reads:
                for b in range(B):
                    sb[j, b] += yb[j, b]
        # control u and actuator v
        for c in range(nv):
            _row(ub, c, E.wu_seg[seg, c], P.u_ptr, P.u_col, P.u_val, z)
            lo, hi, kap = P.alpha[c], P.beta[c], P.kappa[c]
            if cfg.nl_kind == 0:
                for b in range(B):   # sat; selects (not min/max) so NaN propagates
                    uu = ub[c, b]
                    t = lo if uu < lo else uu
                    vb[c, b] = hi if t > hi else t
            else:
                for b in range(B):
                    vb[c, b] = nonlin_scalar(cfg.nl_kind, ub[c, b], lo, hi, kap)
        # bookkeeping at time t_k, before the update
        if cfg.win_start <= k < cfg.win_end:
            for j in range(ny):
                rj = E.r_seg[seg, j]
                for b in range(B):
                    st.acc[j, b] += rj - yb[j, b]
        if rr == 0:
            ir = rq
            if do_rec:
                for b in range(nrec_b):
                    for j in range(ny):
                        rec_y[ir, j, b] = yb[j, b]
                    for c in range(nv):
                        rec_u[ir, c, b] = ub[c, b]
                        rec_v[ir, c, b] = vb[c, b]
            if do_stats:   # this block's mean and M2 (two-pass)
                for j in range(ny):
                    s1 = 0.0
                    for b in range(nvalid):
                        s1 += yb[j, b]
                    mb = s1 / nvalid
                    s2 = 0.0
                    for b in range(nvalid):
                        dev = yb[j, b] - mb
                        s2 += dev * dev
                    st.ymean[ir, j] = mb
                    st.ym2[ir, j] = s2
        # state update x <- A x + Bv v + Bs s + w
        for i in range(nx):
            _row(zn, i, E.wx_seg[seg, i], P.x_ptr, P.x_col, P.x_val, z)
        for i in range(nx):
            for b in range(B):
                z[i, b] = zn[i, b]
        if (kk & 127) == 127 or kk == nsteps - 1:
            bad = False
            for i in range(nx):
                for b in range(B):
                    val = z[i, b]
                    if not (abs(val) < _DIVERGED):
                        bad = True
            if bad:
                return k
    for i in range(nx):
        for b in range(B):
            x[i, b] = z[i, b]
    return -1


#: every source whose code ends up inside the compiled kernel
KERNEL_SOURCES = ("_kernel.py", "_hfun.py", "_philox.py", "noise.py")


def source_hash() -> str:
    """SHA-256 over the kernel's sources (and numba's version): the cache's key."""
    h = hashlib.sha256(numba.__version__.encode())
    here = Path(__file__).resolve().parent
    for name in KERNEL_SOURCES:
        h.update(name.encode() + b"\0" + (here / name).read_bytes())
    return h.hexdigest()


def _stamp_cache(dispatcher) -> None:
    """Key ``dispatcher``'s on-disk cache index on :func:`source_hash` (see module doc).

    If this numba's cache does not have the expected shape, caching is switched off for the
    kernel (it then compiles once per process) rather than risk a stale kernel.
    """
    cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    if cache_file is not None and hasattr(cache_file, "_source_stamp"):
        cache_file._source_stamp = ("nite-sources-sha256", source_hash())
    else:  # pragma: no cover - a numba with another cache layout
        from numba.core.caching import NullCache
        dispatcher._cache = NullCache()


_stamp_cache(run_chunk)
