"""The per-step loop of the simulator: numba code generated for each loop structure.

One call advances a block of B realizations by a chunk of steps. The step of a lane -- the
plant output, the measurement, the control, the actuator, the state update -- is one loop
over the lanes, with every quantity in registers and every nonzero coefficient a scalar, so
LLVM vectorises it across realizations (8 lanes a vector with AVX-512) and nothing but the
arithmetic runs in it. That needs the loop's nonzero pattern in the code, so the kernel is
generated from it (:func:`kernel_source`) per :class:`Structure` -- the pattern and the
run's features (noise drawn, given or none; what the controller senses; sat or h) -- and
compiled once by numba (:func:`kernel_for`); the coefficients, r, d, sigma, dt and the
seed stay run-time values, so changing them compiles nothing. The noise is drawn from the
counter-based Philox4x32-10 stream of each realization (:mod:`nite._philox`) by
:func:`_fill`, a lane-vectorised loop of its own, 256 draws ahead, or read from a buffer
the caller filled (noise given by the user). The call releases the GIL, so blocks run in
parallel on threads. See :mod:`nite.realization` for the form of the loop.

The generated step does a loop's nonzero terms in one pass over the lanes, where the
generic kernel makes each matrix row its own pass (about 20 lane loops a step for Eq. 3);
``make bench`` measures what that is worth.

**Cached, never stale.** The generated source is written once, atomically, as
``nite_kernel_<hash>.py`` in :func:`kernel_dir` (beside the package when it is writable,
where numba's own cache goes), and numba caches its machine code beside it. Numba keys a cached
function on its file's time stamp and size only, while the kernel inlines code from this
module, :mod:`nite._hfun`, :mod:`nite._libm` and :mod:`nite._philox` (and reads the codes of
:mod:`nite.noise`): so the hash in the file name covers the generated text and a SHA-256 of
all those sources and numba's version (:func:`source_hash`), and the cache index is stamped
with it (:func:`_stamp_cache`). Any edit of any of them gives new kernels, compiled on first
use, while an unchanged tree keeps loading the cached code.

**The same bits on every CPU.** No ``fastmath``: reassociation lets LLVM reorder sums
differently for different vector widths (AVX2 or AVX-512), ``contract`` fuses a*b+c into an
FMA only where the CPU has one, and ``nsz``/``arcp`` change rounding; any of them can move a
result by an ulp, which next to the Hall sensor's edge thresholds can flip a branch and so a
locked regression value. Instead the matrix rows use an explicit fused multiply-add
(:func:`_fma`, LLVM's ``llvm.fma``: correctly rounded by definition, in hardware or
software) and the saturation is written with selects (which map to vector blends without
``nnan``/``nsz``). Every lane then does the same IEEE operations in the same order whatever
the vector width, and the noise uses only +, -, *, / and sqrt (:mod:`nite._philox`), so a
stochastic run is bit-identical on any x86-64 CPU. The averaged loop's h takes ``erfc`` and
``exp`` from :mod:`nite._libm`, made of the same exact operations (glibc's pick an FMA or a
non-FMA variant by CPU and moved its last bits without FMA/AVX2). Dropping the flags alone
slows the loop; the explicit FMA and the select-based saturation win most of it back
(``make bench`` reports the realization-steps per second).
"""

from __future__ import annotations

import atexit
import hashlib
import importlib.util
import math
import os
import pickle
import shutil
import sys
import tempfile
import threading
import warnings
from pathlib import Path
from typing import NamedTuple

import llvmlite.ir
import numba
import numba.extending
import numpy as np

from ._philox import _log_open, _sincos_turn, philox4x32_10, uniform_pm1
from .noise import Noise

__all__ = ["kernel_for", "kernel_source", "kernel_dir", "is_cached", "structure", "Structure",
           "sparse_rows", "Plant", "Exogenous", "Config", "State", "GIVEN", "KERNEL_SOURCES",
           "source_hash"]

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
    work: np.ndarray    # (2 ny + 3 nv + 2 nx, B) y, u, v of the step (for the window and the
                        # records); the row-by-row kernel's z = [x; v; s] and new x after them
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
    (Used by the row-by-row kernel only, for loops too large to unroll.)
    """
    B = out.shape[1]
    t = ptr[i]
    end = ptr[i + 1]
    for b in range(B):           # acc = w0: fma(a, z, w0) and fma(a, z, acc) are the same bits
        out[i, b] = w0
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


# ------------------------------------------------------------------ the generated step loop


class Structure(NamedTuple):
    """What a generated kernel is specialised on: the loop's sparsity and its features.

    The coefficients (and r, d, sigma, dt, the seed, the window...) stay run-time values, so
    a change of gains or of a noise level never compiles anything; a new loop structure
    compiles once and is cached on disk.
    """

    nx: int
    nv: int
    ny: int
    y_cols: tuple   # per output j: the columns (of z = [x; v; s]) of its terms, in order
    u_cols: tuple
    x_cols: tuple
    noise: str      # "none", "drawn" (Philox, in the loop) or "given" (st.given)
    sensor: str     # "noise" (s = n), "reads" (s = y + n) or "hall" (s = n + Hall speed)
    nl_kind: int    # 0 sat (Fig. 1), 1 Gaussian h, 2 uniform h (Fig. 5)
    fused: bool = True   # False: a loop too large to unroll (see FUSED_MAX_TERMS)

    @property
    def terms(self) -> int:
        return sum(len(c) for rows in (self.y_cols, self.u_cols, self.x_cols) for c in rows)


def _cols(ptr, col):
    return tuple(tuple(int(c) for c in col[ptr[i]:ptr[i + 1]]) for i in range(len(ptr) - 1))


#: the most nonzero terms a loop may have for its step to be unrolled into one lane loop.
#: LLVM's time to compile the unrolled step grows faster than its length (Eq. 3 has 29
#: terms, a dense 20-state loop 460); above this a loop runs the row-by-row kernel, whose
#: source does not depend on the pattern (one compile per feature set, whatever the loop's
#: size), and which is slower per step.
FUSED_MAX_TERMS = 160
#: the most states + actuators + outputs for the unrolled step (its source also has lines
#: per signal, so hundreds of all-zero states compile slowly too)
FUSED_MAX_SIGNALS = 64


def structure(P: Plant, cfg: Config) -> Structure:
    """The :class:`Structure` of a run: its loop's nonzero pattern and its features.

    A loop with more than :data:`FUSED_MAX_TERMS` nonzero terms or more than
    :data:`FUSED_MAX_SIGNALS` states, actuators and outputs gets the row-by-row structure
    (``fused=False``, no pattern: its kernel reads the pattern at run time).
    """
    code = int(cfg.noise_code)
    noise = ("given" if code == GIVEN else "drawn" if code in (_GAUSSIAN, _UNIFORM)
             else "none")
    sensor = "hall" if cfg.hall_edges > 0 else "reads" if cfg.sensor_reads else "noise"
    if (P.y_col.size + P.u_col.size + P.x_col.size > FUSED_MAX_TERMS
            or P.A.shape[0] + P.Cu.shape[0] + P.Cy.shape[0] > FUSED_MAX_SIGNALS):
        return Structure(0, 0, 0, (), (), (), noise, sensor, int(cfg.nl_kind), fused=False)
    return Structure(P.A.shape[0], P.Cu.shape[0], P.Cy.shape[0], _cols(P.y_ptr, P.y_col),
                     _cols(P.u_ptr, P.u_col), _cols(P.x_ptr, P.x_col), noise, sensor,
                     int(cfg.nl_kind))


def _chain(out, first, coef, cols, names):
    """``out = first``, then one fused multiply-add per term in term order (the coefficient
    of term t is the hoisted scalar ``{coef}_{t}``)."""
    lines = [f"{out} = {first}"]
    for t, c in enumerate(cols):
        lines.append(f"{out} = _fma({coef}_{t}, {names[c]}, {out})")
    return lines


def kernel_source(S: Structure) -> str:
    """The Python source of the step kernel ``run_chunk`` for the structure ``S``.

    One lane loop per step does the whole step of a lane -- y = Cy x, the measurement s,
    u = wu + Cu x + Dus s, v = sat(u) (or h), x <- wx + A x + Bv v + Bs s -- with every
    quantity in registers and every nonzero coefficient a hoisted scalar, so LLVM vectorises
    it across the lanes (8 doubles a vector with AVX-512) with nothing but the arithmetic in
    the loop. Each sum is the fused multiply-add chain ``acc = fma(a_t, z_t, acc)`` from
    ``acc = w0`` over the row's nonzero terms in column order, the order the generic loop
    of earlier versions used, so every lane computes the same bits (tests/test_kernel_identity).
    A structure with ``fused=False`` (a loop too large to unroll, see :func:`structure`) gets
    the row-by-row step of :func:`_rows` instead, with the same chains.

    Only integers of the pattern and fixed names reach the text: nothing a user types.
    """
    L = []   # (indent, text)

    def emit(indent, *texts):
        L.extend((indent, t) for t in texts)

    emit(0, '"""nite\'s step kernel for one loop structure; generated by nite._kernel '
            '(do not edit).', "", f"{S!r}", '"""', "",
         "import numba", "import numpy as np", "",
         "from nite._kernel import _DIVERGED, _fill, _fma, _prefer_wide_vectors, _row",
         "from nite._hfun import nonlin_scalar", "", "",
         '@numba.njit(nogil=True, cache=True, error_model="numpy")',
         "def run_chunk(P, E, cfg, st, k0, nsteps, nvalid):")
    emit(1, *_PREAMBLE.strip("\n").splitlines())
    (_fused if S.fused else _rows)(S, emit)
    emit(2, *_STEP_TAIL.strip("\n").splitlines())
    if not S.fused:
        emit(1, "for i in range(nx):", "    for b in range(B):", "        x[i, b] = xs[i, b]")
    emit(1, "return -1")
    return "\n".join("    " * i + t if t else "" for i, t in L) + "\n"


def _fused(S: Structure, emit) -> None:
    """The step unrolled: one lane loop, every quantity a local, every coefficient a scalar."""
    nx, nv, ny = S.nx, S.nv, S.ny
    names = ([f"x{i}" for i in range(nx)] + [f"v{c}" for c in range(nv)]
             + [f"s{j}" for j in range(ny)])

    def body(indent, store):
        x_used = sorted({c for rows in (S.y_cols, S.u_cols, S.x_cols) for r in rows for c in r
                         if c < nx})
        emit(indent, *(f"x{i} = x[{i}, b]" for i in x_used))
        for j in range(ny):
            emit(indent, *_chain(f"y{j}", "0.0", f"cy{j}", S.y_cols[j], names))
            if store:
                emit(indent, f"yb[{j}, b] = y{j}")
        for j in range(ny):
            if S.noise == "drawn":
                emit(indent, f"s{j} = sc{j} * zbuf[m{j}, b]")
            elif S.noise == "given":
                emit(indent, f"s{j} = given[kk, {j}, b]")
            else:
                emit(indent, f"s{j} = 0.0")
            if S.sensor == "hall":
                emit(indent, *_HALL.format(y=f"y{j}", j=j, s=f"s{j}").strip("\n").splitlines())
            elif S.sensor == "reads":
                emit(indent, f"s{j} = s{j} + y{j}")
        for c in range(nv):
            emit(indent, *_chain(f"u{c}", f"wu{c}", f"cu{c}", S.u_cols[c], names))
            if S.nl_kind == 0:   # selects (not min/max) so NaN propagates
                emit(indent, f"t = lo{c} if u{c} < lo{c} else u{c}",
                     f"v{c} = hi{c} if t > hi{c} else t")
            else:
                emit(indent, f"v{c} = nonlin_scalar({S.nl_kind}, u{c}, lo{c}, hi{c}, ka{c})")
            if store:
                emit(indent, f"ub[{c}, b] = u{c}", f"vb[{c}, b] = v{c}")
        for i in range(nx):
            emit(indent, *_chain(f"n{i}", f"wx{i}", f"cx{i}", S.x_cols[i], names))
        emit(indent, *(f"x[{i}, b] = n{i}" for i in range(nx)))

    emit(1, "xs = x")
    # every coefficient a scalar of its own, read once (loop-invariant, in registers)
    for name, val, ptr, rows in (("cy", "P.y_val", "P.y_ptr", S.y_cols),
                                 ("cu", "P.u_val", "P.u_ptr", S.u_cols),
                                 ("cx", "P.x_val", "P.x_ptr", S.x_cols)):
        for i, cols in enumerate(rows):
            emit(1, *(f"{name}{i}_{t} = {val}[{ptr}[{i}] + {t}]" for t in range(len(cols))))
    emit(1, *(f"sc{j} = P.scale[{j}]" for j in range(ny)))
    for c in range(nv):
        emit(1, f"lo{c} = P.alpha[{c}]", f"hi{c} = P.beta[{c}]", f"ka{c} = P.kappa[{c}]")
    emit(1, "for kk in range(nsteps):")
    emit(2, *_STEP_HEAD.strip("\n").splitlines())
    emit(2, *(f"wx{i} = E.wx_seg[seg, {i}]" for i in range(nx)))
    emit(2, *(f"wu{c} = E.wu_seg[seg, {c}]" for c in range(nv)))
    if S.noise == "drawn":   # every draw of this step in the buffer, then its rows
        emit(2, f"q = hq * {ny}",
             f"if q < qbase or q + {ny - 1} >= qbase + nz:",
             "    qbase = q - (q & 3)",
             "    _fill(zbuf, code, qbase >> 2, st.runs, cfg.key0, cfg.key1)",
             *(f"m{j} = q + {j} - qbase" for j in range(ny)))
    emit(2, "inwin = cfg.win_start <= k < cfg.win_end",
         "if inwin or rr == 0:   # y, u and v are kept for the window and the recording")
    emit(3, "for b in range(B):")
    body(4, True)
    emit(2, "else:")
    emit(3, "for b in range(B):")
    body(4, False)


def _rows(S: Structure, emit) -> None:
    """The step row by row, for loops too large to unroll: each row passes over the lanes
    four terms at a time (:func:`_row`, the pattern read at run time), the state kept in
    z = [x; v; s]. The same fused multiply-add chains in the same order, so the same bits as
    :func:`_fused`."""
    emit(1, *_ROWS_PREAMBLE.strip("\n").splitlines())
    emit(1, "for kk in range(nsteps):")
    emit(2, *_STEP_HEAD.strip("\n").splitlines())
    if S.noise == "drawn":
        emit(2, "q = hq * ny",
             "if q < qbase or q + ny - 1 >= qbase + nz:",
             "    qbase = q - (q & 3)",
             "    _fill(zbuf, code, qbase >> 2, st.runs, cfg.key0, cfg.key1)")
    emit(2, *_rows_pass("yb", "0.0", "j", "ny", "y"))
    emit(2, "for j in range(ny):")
    if S.noise == "drawn":
        emit(3, "m = q + j - qbase", "sj = P.scale[j]")
    emit(3, "for b in range(B):")
    emit(4, {"drawn": "sv = sj * zbuf[m, b]", "given": "sv = given[kk, j, b]",
             "none": "sv = 0.0"}[S.noise])
    if S.sensor == "hall":
        emit(4, *_HALL.format(y="yb[j, b]", j="j", s="sv").strip("\n").splitlines())
    elif S.sensor == "reads":
        emit(4, "sv = sv + yb[j, b]")
    emit(4, "z[nx + nv + j, b] = sv")
    emit(2, *_rows_pass("ub", "E.wu_seg[seg, c]", "c", "nv", "u"))
    emit(2, "for c in range(nv):",
         "    lo_, hi_, ka_ = P.alpha[c], P.beta[c], P.kappa[c]",
         "    for b in range(B):",
         "        uu = ub[c, b]")
    if S.nl_kind == 0:   # selects (not min/max) so NaN propagates
        emit(4, "t = lo_ if uu < lo_ else uu", "vv = hi_ if t > hi_ else t")
    else:
        emit(4, f"vv = nonlin_scalar({S.nl_kind}, uu, lo_, hi_, ka_)")
    emit(4, "vb[c, b] = vv", "z[nx + c, b] = vv")
    emit(2, *_rows_pass("zn", "E.wx_seg[seg, i]", "i", "nx", "x"))
    emit(2, "for i in range(nx):", "    for b in range(B):", "        z[i, b] = zn[i, b]",
         "inwin = cfg.win_start <= k < cfg.win_end")


def _rows_pass(out, first, i, n, name):
    """Rows ``i`` < ``n`` of matrix ``name`` (CSR in ``P``) into ``out``: :func:`_row`."""
    return [f"for {i} in range({n}):",
            f"    _row({out}, {i}, {first}, P.{name}_ptr, P.{name}_col, P.{name}_val, z)"]


# the Hall sensor of output {j}: the edge phase advances with the speed {y}; at an edge the
# reading becomes 60 / (edges * ticks * dt) rpm (Eq. 16 reading), held until the next one
_HALL = """
ph = hall[0, {j}, b] + {y} * hscale
cnt = hall[1, {j}, b] + 1.0
hr2 = hall[2, {j}, b]
if ph >= 1.0:
    ph -= 1.0
    hr2 = 60.0 / (he * cnt * dt)
    cnt = 0.0
elif ph <= -1.0:
    ph += 1.0
    hr2 = -60.0 / (he * cnt * dt)
    cnt = 0.0
hall[0, {j}, b] = ph
hall[1, {j}, b] = cnt
hall[2, {j}, b] = hr2
{s} = {s} + hr2
"""

# the row-by-row kernel's work rows: z = [x; v; s] and the new state
_ROWS_PREAMBLE = """
nx = x.shape[0]
nzr = nx + nv + ny
z = work[ny + 2 * nv:ny + 2 * nv + nzr]
zn = work[ny + 2 * nv + nzr:ny + 2 * nv + nzr + nx]
xs = z[0:nx]
for i in range(nx):
    for b in range(B):
        z[i, b] = x[i, b]
"""

# the kernel's set-up, before the step loop (one indent level in)
_PREAMBLE = """
_prefer_wide_vectors()
x = st.x
B = x.shape[1]
ny = P.Cy.shape[0]
nv = P.Cu.shape[0]
work = st.work
yb = work[0:ny]
ub = work[ny:ny + nv]
vb = work[ny + nv:ny + 2 * nv]
zbuf = st.zbuf
nz = zbuf.shape[0]
hall = st.hall
given = st.given
acc = st.acc
he = cfg.hall_edges
dt = cfg.dt
hscale = he / 60.0 * dt
code = cfg.noise_code
hold = cfg.hold
seg_step = E.seg_step
nseg = seg_step.shape[0]
seg = 0
while seg + 1 < nseg and k0 >= seg_step[seg + 1]:
    seg += 1
rec_y, rec_u, rec_v = st.rec_y, st.rec_u, st.rec_v
do_rec = rec_y.shape[0] > 0
nrec_b = rec_y.shape[2]
do_stats = st.ymean.shape[0] > 0
qbase = -nz                     # zbuf holds draws qbase .. qbase + nz - 1
# k // hold, k % hold, k // rec_every, k % rec_every kept by counting (no division a step)
hq, hr = k0 // hold, k0 % hold
rq, rr = k0 // cfg.rec_every, k0 % cfg.rec_every
"""

# the start of a step (two indent levels in)
_STEP_HEAD = """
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
"""

# after the lanes' step: the window's sum, the recording, the divergence check
_STEP_TAIL = """
if inwin:
    for j in range(ny):
        rj = E.r_seg[seg, j]
        for b in range(B):
            acc[j, b] += rj - yb[j, b]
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
if (kk & 127) == 127 or kk == nsteps - 1:
    bad = False
    for i in range(xs.shape[0]):
        for b in range(B):
            if not (abs(xs[i, b]) < _DIVERGED):
                bad = True
    if bad:
        return k
"""


#: every source whose code ends up inside the compiled kernel
KERNEL_SOURCES = ("_kernel.py", "_hfun.py", "_libm.py", "_philox.py", "noise.py")


def source_hash() -> str:
    """SHA-256 over the kernel's sources (and numba's version): the cache's key."""
    h = hashlib.sha256(numba.__version__.encode())
    here = Path(__file__).resolve().parent
    for name in KERNEL_SOURCES:
        h.update(name.encode() + b"\0" + (here / name).read_bytes())
    return h.hexdigest()


#: :func:`source_hash` of the sources this process imported, taken once at import: a kernel
#: compiled here is compiled from them, whatever happens to the files afterwards (a hash
#: read later would file code of the old sources under the edited sources' name)
SOURCE_HASH = source_hash()


def _stamp_cache(dispatcher, stamp: str | None = None) -> None:
    """Key ``dispatcher``'s on-disk cache index on ``stamp`` (default :func:`source_hash`;
    see the module doc) instead of its file's time stamp and size.

    If this numba's cache does not have the expected shape, caching is switched off for the
    function (it then compiles once per process) rather than risk a stale kernel.
    """
    cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    if cache_file is not None and hasattr(cache_file, "_source_stamp"):
        cache_file._source_stamp = ("nite-sources-sha256", stamp or SOURCE_HASH)
    else:  # pragma: no cover - a numba with another cache layout
        from numba.core.caching import NullCache
        dispatcher._cache = NullCache()


_stamp_cache(_fill)   # it inlines nite._philox: keyed on every kernel source too

# ------------------------------------------------------------------ loading a generated kernel

_KERNELS: dict = {}
_KERNELS_LOCK = threading.Lock()


def _writable(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(d, os.W_OK | os.X_OK)


def kernel_dir() -> Path:
    """Where the generated kernels' sources (and so numba's cache of them) are kept.

    Numba's own order: under ``NUMBA_CACHE_DIR`` when it is set (``nite-kernels``), else
    beside the package (``nite/__pycache__/kernels``) when that is writable, else the
    user's cache (``$XDG_CACHE_HOME`` or ``~/.cache``, ``nite/kernels``); a private
    temporary folder of this process when none of them can be written (the kernel is then
    compiled once per process).
    """
    here = Path(__file__).resolve().parent
    candidates = [here / "__pycache__" / "kernels"]
    if numba.config.CACHE_DIR:
        candidates.insert(0, Path(numba.config.CACHE_DIR) / "nite-kernels")
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    candidates.append(Path(base) / "nite" / "kernels")
    for d in candidates:
        if _writable(d):
            return d
    global _PRIVATE_DIR
    if _PRIVATE_DIR is None:
        _PRIVATE_DIR = Path(tempfile.mkdtemp(prefix="nite-kernels-"))
        atexit.register(shutil.rmtree, _PRIVATE_DIR, True)
    return _PRIVATE_DIR


_PRIVATE_DIR: Path | None = None


def kernel_for(P: Plant, cfg: Config):
    """The compiled step kernel ``run_chunk(P, E, cfg, st, k0, nsteps, nvalid)`` for this
    plant's structure and this run's features (see :func:`kernel_source`).

    Generated once per structure, written to :func:`kernel_dir` as ``nite_kernel_<hash>.py``
    (atomically; the hash covers the structure and :func:`source_hash`, so an edit of any
    kernel source gives new kernels) and compiled by numba, which caches the machine code
    beside it; later calls and later processes load it. Thread-safe.

    ``run_chunk`` advances ``st.x`` (nx, B) by ``nsteps`` steps starting at global step
    ``k0``; ``nvalid`` lanes are real realizations (the rest pad a block). At each recorded
    step ``st.ymean``/``st.ym2`` get the block's mean of y and sum of squared deviations from
    it (two passes). It returns the global step at which the state first left +-1e12 or
    became NaN, else -1. The noise of step ``k`` is ``st.given[k - k0]`` as is (given noise),
    or draw ``(k // hold) ny + j`` of each lane's stream times ``P.scale[j]``.

    Parameters
    ----------
    P : Plant
        The discretized loop (its nonzero pattern decides the structure).
    cfg : Config
        The run's scalars (its noise, sensor and nonlinearity decide the features).

    Returns
    -------
    callable
        ``run_chunk``; the numba dispatcher is its ``dispatcher`` attribute. Its first call
        compiles it, or loads it from numba's disk cache; an unreadable cache is compiled
        again, with a RuntimeWarning.

    Raises
    ------
    OSError
        The kernel folder cannot be written after all (it was tested writable).
    """
    S = structure(P, cfg)
    hit = _KERNELS.get(S)
    if hit is not None:
        return hit
    with _KERNELS_LOCK:
        hit = _KERNELS.get(S)
        if hit is None:
            hit = _KERNELS[S] = _load(S)
    return hit


def is_cached(dispatcher) -> bool:
    """Whether numba's disk cache holds machine code for ``dispatcher`` (a kernel of
    :func:`kernel_for`) under the current sources: its first call then only loads it."""
    dispatcher = getattr(dispatcher, "dispatcher", dispatcher)
    try:
        return bool(dispatcher._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - a numba with another cache layout: say no
        return False


def _load(S: Structure):
    src = kernel_source(S)
    digest = hashlib.sha256((SOURCE_HASH + "\0" + src).encode()).hexdigest()
    name = f"nite_kernel_{digest[:20]}"
    d = kernel_dir()
    path = d / f"{name}.py"
    data = src.encode("utf-8")
    if not (path.is_file() and path.read_bytes() == data):
        fd, tmp = tempfile.mkstemp(dir=d, prefix=f".{name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    # registered before it runs: numba's cache finds a compiled function's module by name
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _stamp_cache(module.run_chunk, digest)
    return _Recovering(module.run_chunk)


class _Recovering:
    """A kernel whose first call, if numba's cache of it is unreadable (a truncated or
    corrupt file: the load raises), forgets that cache and compiles it again, once."""

    __slots__ = ("dispatcher", "__weakref__")

    def __init__(self, dispatcher):
        self.dispatcher = dispatcher

    @property
    def stats(self):
        return self.dispatcher.stats

    def __call__(self, *args):
        try:
            return self.dispatcher(*args)
        except (EOFError, OSError, ValueError, TypeError, AttributeError, ImportError,
                pickle.UnpicklingError) as exc:
            if self.dispatcher.signatures:     # it runs: this is not about its cache
                raise
            cache = self.dispatcher._cache
            try:
                cache.flush()
            except Exception:  # noqa: BLE001 - cannot even clear it: compile uncached
                from numba.core.caching import NullCache
                self.dispatcher._cache = NullCache()
            warnings.warn(f"nite: numba's cache of a simulation kernel could not be read "
                          f"({type(exc).__name__}); compiling it again", RuntimeWarning,
                          stacklevel=2)
            return self.dispatcher(*args)
