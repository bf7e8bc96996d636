"""Philox4x32-10, the counter-based generator of the simulator's noise (numba and numpy).

Philox4x32-10 (Salmon, Moraes, Dror & Shaw, "Parallel random numbers: as easy as 1, 2, 3",
SC'11; the Random123 library) maps a 128-bit counter and a 64-bit key to 128 random bits by
ten rounds of two 32x32 -> 64-bit multiplies and xors. Being a pure function of
(counter, key) it needs no state: every realization lane of the kernel computes its own
numbers from (seed, realization index, draw index), so a realization's noise is the same
whatever the block size, the thread count or the number of runs.

**The documented stream.** Realization ``i`` with seed ``seed`` (0 <= seed < 2**64) uses the
key ``(seed mod 2**32, seed >> 32)``. Its ``c``-th block of four 32-bit words is
``philox(counter=(c mod 2**32, c >> 32, i mod 2**32, i >> 32), key)``. Standard draw
``q`` (``q = 4 c + m``) is

* Gaussian: Box-Muller on the word pairs (x0, x1) -> draws 4c, 4c+1 and (x2, x3) -> 4c+2,
  4c+3: ``R = sqrt(-2 log u)`` with ``u = (2 x_even + 1) / 2**33`` in (0, 1) and
  ``theta = 2 pi (x_odd + 1/2) / 2**32``; draw 4c+2k is ``R cos theta``, 4c+2k+1 is
  ``R sin theta``;
* uniform on (-1, 1): ``(x_m + 1/2) / 2**31 - 1`` (scaled by sqrt(3) sigma it has std sigma).

Counters with ``c >> 32 == 0xFFFFFFFF`` are reserved for per-realization set-up draws (the
Hall sensor's initial phase), so they never overlap the noise.

**Why Box-Muller** (not the inverse normal CDF): it is an exact transform (no approximation
of the quantile function), needs no branches (so it vectorises across lanes) and turns
one Philox call into four normals. Its tails are cut where ``u`` is smallest,
``R <= sqrt(66 log 2) = 6.76``: P(|Z| > 6.76) = 1.4e-11, far below anything simulated here.

**Deterministic on every CPU.** ``log``, ``sin`` and ``cos`` are evaluated here with
polynomials in +, -, *, / and sqrt only (IEEE-754 correctly rounded operations, no fused
multiply-add, no reassociation), with the range reduction done on the integer words. libm or
a vector math library would pick CPU-dependent code paths (FMA or not, vector or scalar for a
block's remainder lanes) and could change the last bit of a draw with the block size or the
machine; these cannot. The numpy functions below do the same operations in the same order,
so they reproduce the kernel's draws bit for bit (tested).
"""

from __future__ import annotations

import math

import llvmlite.ir
import numba
import numba.extending
import numpy as np

from . import timing

timing.listen_to_numba()   # before anything of nite compiles (the provenance's split)

__all__ = ["philox4x32_10", "philox_np", "normal_pair", "uniform_pm1", "standard_normals",
           "standard_uniforms", "setup_uniforms", "fill_normals", "SETUP_HI"]

_U = np.uint64
_MASK = _U(0xFFFFFFFF)
_M0, _M1 = _U(0xD2511F53), _U(0xCD9E8D57)
_W0, _W1 = _U(0x9E3779B9), _U(0xBB67AE85)
_S32 = _U(32)
SETUP_HI = 0xFFFFFFFF   #: counter word 1 reserved for set-up draws

# log(m) = 2 s (1 + s^2/3 + s^4/5 + ...), s = (m - 1)/(m + 1), |s| <= 0.1716: 10 terms leave
# a relative error below 3e-17.
_LOG_C = tuple(1.0 / (2 * k + 1) for k in range(9, -1, -1))
# sin and cos on [0, pi/4] by Taylor series to psi^15 and psi^16 (errors < 5e-17)
_SIN_C = tuple((-1.0) ** k / math.factorial(2 * k + 1) for k in range(7, -1, -1))
_COS_C = tuple((-1.0) ** k / math.factorial(2 * k) for k in range(8, -1, -1))
_LN2 = math.log(2.0)
_SQRT2 = math.sqrt(2.0)
_QUARTER_PI_STEP = (math.pi / 4.0) / 2.0 ** 29
_INV_2_31 = 2.0 ** -31
_MANT = np.int64((1 << 52) - 1)
_ONE_EXP = np.int64(1023 << 52)

jit = numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")


@numba.extending.intrinsic
def _f2i(typingctx, x):
    """The IEEE-754 bits of a float64 as int64 (a bitcast: no arithmetic)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvmlite.ir.IntType(64))
    return numba.int64(numba.float64), codegen


@numba.extending.intrinsic
def _i2f(typingctx, x):
    """The float64 whose IEEE-754 bits are the int64 ``x`` (a bitcast)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvmlite.ir.DoubleType())
    return numba.float64(numba.int64), codegen


@jit
def _round(c0, c1, c2, c3, k0, k1):
    p0 = _M0 * c0
    p1 = _M1 * c2
    hi0, lo0 = p0 >> _S32, p0 & _MASK
    hi1, lo1 = p1 >> _S32, p1 & _MASK
    return hi1 ^ c1 ^ k0, lo1, hi0 ^ c3 ^ k1, lo0


@jit
def philox4x32_10(c0, c1, c2, c3, k0, k1):
    """Philox4x32-10 of the counter (c0..c3) under the key (k0, k1): four 32-bit words.

    All arguments and results are ``uint64`` holding 32-bit values.
    """
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    for _ in range(9):
        k0 = (k0 + _W0) & _MASK
        k1 = (k1 + _W1) & _MASK
        c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    return c0, c1, c2, c3


@jit
def _log_open(x):
    """log u for u = (2 x + 1) / 2**33, x a 32-bit word (uint64); only +,-,*,/."""
    w = np.float64(np.int64(x)) * 2.0 + 1.0     # 2x + 1: odd, 1 .. 2**33 - 1, exact
    bits = _f2i(w)
    e = np.float64((bits >> 52) - 1023)         # w = m 2**e, m in [1, 2): exact
    m = _i2f((bits & _MANT) | _ONE_EXP)
    big = m > _SQRT2
    m = m * 0.5 if big else m
    ef = e + (1.0 if big else 0.0) - 33.0
    s = (m - 1.0) / (m + 1.0)
    s2 = s * s
    p = _LOG_C[0]
    for c in _LOG_C[1:]:
        p = p * s2 + c
    return ef * _LN2 + 2.0 * s * p


@jit
def _sincos_turn(x):
    """(sin theta, cos theta) for theta = 2 pi (x + 1/2) / 2**32 (x a 32-bit word)."""
    o = x >> _U(29)                     # octant 0..7
    r = x & _U(0x1FFFFFFF)
    odd = (o & _U(1)) != _U(0)
    rr = _U(0x1FFFFFFF) - r if odd else r
    psi = (np.float64(rr) + 0.5) * _QUARTER_PI_STEP      # (0, pi/4)
    q = psi * psi
    sp = _SIN_C[0]
    for c in _SIN_C[1:]:
        sp = sp * q + c
    sp = sp * psi
    cp = _COS_C[0]
    for c in _COS_C[1:]:
        cp = cp * q + c
    ss = -sp if odd else sp
    k = ((o + _U(1)) >> _U(1)) & _U(3)
    if (k & _U(1)) != _U(0):
        s_, c_ = cp, -ss
    else:
        s_, c_ = ss, cp
    if (k & _U(2)) != _U(0):
        s_, c_ = -s_, -c_
    return s_, c_


@jit
def normal_pair(xa, xb):
    """Box-Muller: two standard normals (R cos theta, R sin theta) from two 32-bit words."""
    rad = math.sqrt(-2.0 * _log_open(xa))
    s, c = _sincos_turn(xb)
    return rad * c, rad * s


@jit
def uniform_pm1(x):
    """A uniform draw on (-1, 1) from a 32-bit word: (x + 1/2) / 2**31 - 1 (exact)."""
    return (np.float64(x) + 0.5) * _INV_2_31 - 1.0


def _key(seed: int):
    seed = int(seed)
    return _U(seed & 0xFFFFFFFF), _U(seed >> 32)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def fill_normals(k0, k1, run0, c0, out):
    """out[m, b] = standard draw 4 (c0 + m // 4) + m % 4 of realization run0 + b (Gaussian).

    ``out`` is (4 n, B) float64; the lane index is innermost, as in the kernel.
    """
    ncall, B = out.shape[0] // 4, out.shape[1]
    for c in range(ncall):
        cc = _U(c0 + c)
        for b in range(B):
            ri = _U(run0 + b)
            x0, x1, x2, x3 = philox4x32_10(cc & _MASK, cc >> _S32, ri & _MASK, ri >> _S32,
                                           k0, k1)
            z0, z1 = normal_pair(x0, x1)
            z2, z3 = normal_pair(x2, x3)
            out[4 * c, b] = z0
            out[4 * c + 1, b] = z1
            out[4 * c + 2, b] = z2
            out[4 * c + 3, b] = z3


# ---------------------------------------------------------------- numpy reference


def philox_np(ctr, key) -> np.ndarray:
    """Philox4x32-10 in plain numpy: ``ctr[..., 4]``, ``key[..., 2]`` -> ``[..., 4]`` uint32.

    Written from the Random123 specification independently of the numba code above (the
    tests check both against Random123's published known-answer vectors and each other).
    """
    # np.uint64 constants throughout: numpy 1.x promotes a 0-d uint64 array plus a Python
    # int to float64 (value-based casting), and ``&`` then fails
    ctr = np.asarray(ctr, dtype=np.uint64) & _MASK
    key = np.asarray(key, dtype=np.uint64) & _MASK
    c = [ctr[..., i].copy() for i in range(4)]
    k0, k1 = key[..., 0].copy(), key[..., 1].copy()
    for rnd in range(10):
        if rnd:
            k0 = (k0 + _W0) & _MASK
            k1 = (k1 + _W1) & _MASK
        p0 = c[0] * _M0
        p1 = c[2] * _M1
        c = [(p1 >> _S32) ^ c[1] ^ k0, p1 & _MASK,
             (p0 >> _S32) ^ c[3] ^ k1, p0 & _MASK]
    return np.stack(c, axis=-1).astype(np.uint32)


def _words(seed: int, realization: int, first_call: int, ncalls: int, hi=None) -> np.ndarray:
    c = np.arange(first_call, first_call + ncalls, dtype=np.uint64)
    i = int(realization)
    ctr = np.stack([c & _MASK, c >> _S32 if hi is None else
                    np.full_like(c, hi), np.full_like(c, i & 0xFFFFFFFF),
                    np.full_like(c, i >> 32)], axis=-1)
    k0, k1 = _key(seed)
    return philox_np(ctr, np.array([k0, k1], dtype=np.uint64)).astype(np.uint64)


def _log_open_np(x):
    w = x.astype(np.int64).astype(np.float64) * 2.0 + 1.0
    bits = w.view(np.int64)
    e = ((bits >> 52) - 1023).astype(np.float64)
    m = ((bits & _MANT) | _ONE_EXP).view(np.float64)
    big = m > _SQRT2
    m = np.where(big, m * 0.5, m)
    ef = e + np.where(big, 1.0, 0.0) - 33.0
    s = (m - 1.0) / (m + 1.0)
    s2 = s * s
    p = np.full_like(s, _LOG_C[0])
    for c in _LOG_C[1:]:
        p = p * s2 + c
    return ef * _LN2 + 2.0 * s * p


def _sincos_turn_np(x):
    o = x >> np.uint64(29)
    r = x & np.uint64(0x1FFFFFFF)
    odd = (o & np.uint64(1)) != 0
    rr = np.where(odd, np.uint64(0x1FFFFFFF) - r, r)
    psi = (rr.astype(np.float64) + 0.5) * _QUARTER_PI_STEP
    q = psi * psi
    sp = np.full_like(psi, _SIN_C[0])
    for c in _SIN_C[1:]:
        sp = sp * q + c
    sp = sp * psi
    cp = np.full_like(psi, _COS_C[0])
    for c in _COS_C[1:]:
        cp = cp * q + c
    ss = np.where(odd, -sp, sp)
    k = ((o + np.uint64(1)) >> np.uint64(1)) & np.uint64(3)
    swap = (k & np.uint64(1)) != 0
    s_, c_ = np.where(swap, cp, ss), np.where(swap, -ss, cp)
    neg = (k & np.uint64(2)) != 0
    return np.where(neg, -s_, s_), np.where(neg, -c_, c_)


def standard_normals(seed: int, realization: int, count: int, start: int = 0) -> np.ndarray:
    """Standard draws ``start .. start+count-1`` of the documented Gaussian stream (numpy)."""
    c0, c1 = start // 4, (start + count + 3) // 4
    x = _words(seed, realization, c0, c1 - c0)
    rad = np.sqrt(-2.0 * _log_open_np(x[:, 0::2]))
    s, c = _sincos_turn_np(x[:, 1::2])
    z = np.empty((c1 - c0, 4))
    z[:, 0::2] = rad * c
    z[:, 1::2] = rad * s
    return z.ravel()[start - 4 * c0:start - 4 * c0 + count]


def standard_uniforms(seed: int, realization: int, count: int, start: int = 0) -> np.ndarray:
    """Draws ``start .. start+count-1`` of the documented uniform stream on (-1, 1)."""
    c0, c1 = start // 4, (start + count + 3) // 4
    x = _words(seed, realization, c0, c1 - c0)
    u = (x.astype(np.float64) + 0.5) * _INV_2_31 - 1.0
    return u.ravel()[start - 4 * c0:start - 4 * c0 + count]


def setup_uniforms(seed: int, realization: int, count: int) -> np.ndarray:
    """``count`` U(0, 1) set-up draws of a realization (counter word 1 = SETUP_HI)."""
    x = _words(seed, realization, 0, (count + 3) // 4, hi=SETUP_HI)
    return ((x.astype(np.float64) + 0.5) * 2.0 ** -32).ravel()[:count]
