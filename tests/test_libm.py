"""nite._libm: the kernel's exp and erfc, made of IEEE-exact operations only.

Their constants are recomputed here (:func:`libm_constants`, mpmath at 40 digits: the
generator of the hex literals in nite/_libm.py), and their error is measured in ulp against
mpmath at 50 digits and against the standard library (glibc's libm) on dense grids over the
whole range the kernel uses: exp on [-745.2, 0] (and up to overflow), erfc over the reals
from the approach to 2 to the underflow to 0, with the piece boundaries of erfc and their
neighbouring doubles. The bounds are the measured maxima rounded up (stated per test).
"""

from __future__ import annotations

import math
import re

import mpmath
import numba
import numpy as np
import pytest

from nite import _libm

#: max error (ulp) against the exact value (mpmath, 50 digits) on the grids below: measured
#: 0.83 (exp, at -80.73) and 1.58 (erfc, at 16.88) on glibc 2.36, numba 0.68; glibc's own
#: math.erfc measured 2.20 on the same grid, math.exp 0.50
EXP_ULP = 1.0
ERFC_ULP = 2.0


def libm_constants():
    """Every constant of nite._libm, recomputed: Cody-Waite's ln2 split and Chebyshev fits
    (mpmath.chebyfit, near-minimax) of r coth(r/2), erf(x)/x and erfcx on their pieces."""
    ctx = mpmath.MPContext()
    ctx.dps = 40
    mpf = ctx.mpf
    out = {}
    ln2 = ctx.log(2)
    l1 = ctx.floor(ln2 * 2**40) / 2**40     # 40 significant bits: k LN2_HI exact, |k| < 2**13
    out["LN2_HI"] = float(l1)
    out["LN2_LO"] = float(ln2 - l1)
    out["INV_LN2"] = float(1 / ln2)

    def q(s):       # (r coth(r/2) - 2) / r^2 with s = r^2, on |r| <= 0.36
        if s == 0:
            return mpf(1) / 6
        r = ctx.sqrt(s)
        return (r * ctx.coth(r / 2) - 2) / s
    out["EXP_Q"] = tuple(float(c) for c in ctx.chebyfit(q, [0, mpf("0.36") ** 2], 5))

    def erf_x(s):   # erf(x)/x with s = x^2, on |x| <= 1/4
        if s == 0:
            return 2 / ctx.sqrt(ctx.pi)
        x = ctx.sqrt(s)
        return ctx.erf(x) / x
    out["ERF_P"] = tuple(float(c) for c in ctx.chebyfit(erf_x, [0, mpf(1) / 16], 8))

    def row(coeffs):        # c_n .. c_1, then c_0 as a sum of two doubles
        hi = float(coeffs[-1])
        return tuple(float(c) for c in coeffs[:-1]) + (hi, float(coeffs[-1] - hi))

    def erfcx(x):
        return ctx.erfc(x) * ctx.exp(x * x)
    rows = []
    for i in range(15):     # erfcx on [0.25 + i/4, 0.5 + i/4] in x - mid
        mid = mpf("0.375") + mpf(i) / 4
        rows.append(row(ctx.chebyfit(lambda v, mid=mid: erfcx(v + mid),
                                     [mpf("-0.125"), mpf("0.125")], 12)))
    out["ERFCX_X"] = tuple(rows)
    rows = []
    for i in range(4):      # x erfcx(x) for s = 1/x^2 in [i/64, (i+1)/64] (x <= 28), in s - mid
        mid = mpf(2 * i + 1) / 128
        lo = max(mpf(i) / 64, 1 / mpf(28) ** 2)

        def f(v, mid=mid):
            x = 1 / ctx.sqrt(v + mid)
            return erfcx(x) * x
        rows.append(row(ctx.chebyfit(f, [lo - mid, mpf(i + 1) / 64 - mid], 9)))
    out["ERFCX_S"] = tuple(rows)
    return out


def test_constants_are_the_generator_s():
    for name, want in libm_constants().items():
        got = getattr(_libm, "_" + name)
        got = np.asarray(got, dtype=float)
        want = np.asarray(want, dtype=float)
        assert got.shape == want.shape, name
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64)), name
    assert float(_libm._LN2_HI).hex().endswith("000p-1")     # 13 trailing zero bits


def _ulp_errors(fn, xs, exact):
    """|fn(x) - exact(x)| in ulp of the exact value (the subnormal ulp below 2**-1022)."""
    ctx = mpmath.MPContext()
    ctx.dps = 50
    out = np.empty(len(xs))
    for n, x in enumerate(xs):
        t = exact(ctx, ctx.mpf(float(x)))
        d = float(t)
        ulp = math.ulp(d) if abs(t) >= abs(d) else math.ulp(math.nextafter(d, 0.0))
        ulp = max(ulp, 5e-324)
        out[n] = float(abs(ctx.mpf(fn(float(x))) - t) / ulp)
    return out


def _ulp_vs(fn, ref, xs):
    got = np.array([fn(float(x)) for x in xs])
    want = np.array([ref(float(x)) for x in xs])
    return np.abs(got - want) / np.maximum(np.spacing(np.abs(want)), 5e-324)


rng = np.random.default_rng(20240611)
EXP_X = np.concatenate([
    np.linspace(-745.2, 0.0, 6001), rng.uniform(-745.2, 0.0, 6000),
    rng.uniform(-1.0, 1.0, 2000), -np.geomspace(1e-300, 1.0, 500),
    rng.uniform(-745.2, -708.0, 1500),                    # subnormal results
    np.linspace(0.0, 709.78, 1001), [709.782712893384, -745.1332191019411,
                                     -745.1332191019412, -708.3964185322641]])
ERFC_X = np.concatenate([
    np.linspace(-6.5, 27.5, 8001), rng.uniform(-6.5, 28.0, 6000),
    rng.uniform(-0.5, 0.5, 1500), rng.uniform(26.0, 27.3, 1000),
    np.geomspace(1e-300, 0.5, 300), -np.geomspace(1e-300, 0.5, 300)])
_EDGES = np.concatenate([0.5 + 0.25 * np.arange(15), 1 / np.sqrt(np.arange(1, 4) / 64.0),
                         [6.0, 27.5, 1 / np.sqrt(1 / 64.0)]])
_EDGES = np.concatenate([_EDGES, -_EDGES])
ERFC_X = np.concatenate([ERFC_X, _EDGES, np.nextafter(_EDGES, np.inf),
                         np.nextafter(_EDGES, -np.inf)])


def test_exp_against_mpmath():
    err = _ulp_errors(_libm.exp, EXP_X, lambda ctx, x: ctx.exp(x))
    assert err.max() <= EXP_ULP, (err.max(), EXP_X[err.argmax()])


def test_erfc_against_mpmath():
    err = _ulp_errors(_libm.erfc, ERFC_X, lambda ctx, x: ctx.erfc(x))
    assert err.max() <= ERFC_ULP, (err.max(), ERFC_X[err.argmax()])


def test_against_the_standard_library():
    """Within our bound plus glibc's own (measured: 1.0 ulp from math.exp, 2.0 from
    math.erfc; glibc's error on these grids is 0.50 and 2.20 ulp)."""
    assert _ulp_vs(_libm.exp, math.exp, EXP_X).max() <= EXP_ULP + 1
    assert _ulp_vs(_libm.erfc, math.erfc, ERFC_X).max() <= ERFC_ULP + 3


@pytest.mark.parametrize("x, want", [
    (0.0, 1.0), (-0.0, 1.0), (-np.inf, 0.0), (np.inf, np.inf), (-746.0, 0.0), (-800.0, 0.0),
    (-1e308, 0.0), (710.0, np.inf), (1e308, np.inf), (-745.0, 5e-324),
    (709.782712893384, math.exp(709.782712893384))])
def test_exp_special_values(x, want):
    assert _libm.exp(x) == want


@pytest.mark.parametrize("x, want", [
    (0.0, 1.0), (-0.0, 1.0), (np.inf, 0.0), (-np.inf, 2.0), (27.5, 0.0), (1e300, 0.0),
    (-6.0, 2.0), (-1e300, 2.0), (5e-324, 1.0), (1e-17, 1.0)])
def test_erfc_special_values(x, want):
    assert _libm.erfc(x) == want


def test_nan():
    assert math.isnan(_libm.exp(math.nan)) and math.isnan(_libm.erfc(math.nan))


def test_no_libm_calls_in_the_compiled_code():
    """What the compiled exp and erfc call: no libm (exp, erfc, ldexp, ...) and no fused
    multiply-add; the only external declarations are numba's runtime and the Python C API
    (of the wrapper) and exact LLVM intrinsics (fabs, integer min)."""
    wrapper = numba.njit(lambda x: _libm.erfc(x) + _libm.exp(x))   # compiled here, uncached
    wrapper(0.7)
    ir = "".join(wrapper.inspect_llvm().values())
    assert "_libm4erfc" in ir and "_libm3exp" in ir
    declared = set(re.findall(r"^declare [^@]*@([\w.$]+)", ir, flags=re.M))
    foreign = {d for d in declared
               if not re.match(r"(Py|_Py|numba_|NRT_|llvm\.(fabs|smin|smax)\.)", d)}
    assert not foreign, foreign
    assert "llvm.fma" not in ir and "fmuladd" not in ir
