"""nite._exact: the steps before the kernel, exact or in 60 digits and rounded once."""

from __future__ import annotations

from fractions import Fraction

import mpmath
import numpy as np
import pytest
from scipy.linalg import expm as scipy_expm
from scipy.signal import cont2discrete

from nite import _exact, paper
from nite.expr import parse_rational


def _ulps(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.max(np.abs(a - b) / np.spacing(np.maximum(np.abs(a), np.abs(b)) + 1e-300))


def test_zoh_is_the_correctly_rounded_exponential():
    """Against an independent 100-digit exponential, every entry of Eq. 3's zero-order hold
    is the float64 nearest the true value (0 ulp); scipy's expm is within a few ulp."""
    R = paper.eq3().realization()
    B = np.hstack([R.Bv, R.Br, R.Bd, R.Bs])
    Ad, Bd = _exact.zoh(R.A, B, 1e-3)
    n, m = R.nx, B.shape[1]
    with mpmath.workdps(100):
        blk = mpmath.zeros(n + m, n + m)
        for i in range(n):
            for j in range(n):
                blk[i, j] = mpmath.mpf(float(R.A[i, j])) * mpmath.mpf(1e-3)
            for j in range(m):
                blk[i, n + j] = mpmath.mpf(float(B[i, j])) * mpmath.mpf(1e-3)
        E = mpmath.expm(blk)
        true = np.array([[float(_exact._as_fraction(E[i, j])) for j in range(n + m)]
                         for i in range(n)])
    assert np.array_equal(np.hstack([Ad, Bd]), true)
    block = np.zeros((n + m, n + m))
    block[:n, :n], block[:n, n:] = R.A, B
    assert _ulps(scipy_expm(block * 1e-3)[:n], true) <= 16


def test_tustin_is_exact_and_agrees_with_scipy():
    """Against the same formula in 80 digits, every entry is the nearest float64 (0 ulp);
    scipy's float64 solve is within 1e-10 relative (its Cd is 27 000 ulp off here: the
    cancellation in C (I - A dt/2)^-1 for the 30 kHz BLDC controller)."""
    import control

    s = control.ss(parse_rational("(4*s+1)/(s*(0.003*s+1)**2)").tf())
    A, B, C, D = (np.asarray(x, float) for x in (s.A, s.B, s.C, s.D))
    dt = 1 / 30000
    ours = _exact.tustin(A, B, C, D, dt)
    with mpmath.workdps(80):
        mA, mB, mC, mD = (mpmath.matrix(x.tolist()) for x in (A, B, C, D))
        h = mpmath.mpf(dt)
        eye = mpmath.eye(A.shape[0])
        M = (eye - mA * (h / 2)) ** -1
        ref = (M * (eye + mA * (h / 2)), M * mB * h, mC * M, mD + mC * M * mB * (h / 2))
        ref = [np.array([[float(_exact._as_fraction(x[i, j])) for j in range(x.cols)]
                         for i in range(x.rows)]) for x in ref]
    for a, b in zip(ours, ref, strict=True):
        assert np.array_equal(a, b)
    theirs = cont2discrete((A, B, C, D), dt, method="bilinear")[:4]
    for a, b in zip(ours, theirs, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=0)


def test_solve_is_exact_on_a_badly_scaled_system():
    """A system of condition number ~1e16 in float64: the exact solution of the given
    floats, rounded once (lstsq loses most digits of the small component)."""
    m = np.array([[1.0, 1.0], [1.0, 1.0 + 2.0**-50], [0.0, 1e-8]])
    x_true = np.array([3.0, -1e-7])
    rhs = m @ x_true
    got = _exact.solve(m, rhs)
    M = _exact.to_fractions(m)
    r = _exact.to_fractions(rhs)
    # the normal equations hold exactly at the unrounded solution; rounding is to nearest
    G = M.T @ M
    g = M.T @ r
    det = G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0]
    x0 = (g[0] * G[1, 1] - G[0, 1] * g[1]) / det
    x1 = (G[0, 0] * g[1] - G[1, 0] * g[0]) / det
    assert got[0] == float(x0) and got[1] == float(x1)


def test_solve_gives_the_minimum_norm_solution_when_rank_deficient():
    m = np.array([[1.0, 1.0], [2.0, 2.0]])
    got = _exact.solve(m, np.array([2.0, 4.0]))
    assert got.tolist() == [1.0, 1.0]


def test_poly_gcd_cancels_a_triple_root_exactly():
    q = parse_rational("(0.1*s+1)**3")
    num = _exact.poly_mul(q.qnum, parse_rational("s+4").qnum)
    den = _exact.poly_mul(q.qnum, parse_rational("s*(s+3)").qnum)
    n, d, g = _exact.poly_cancel(num, den)
    assert g == (Fraction(1), Fraction(30), Fraction(300), Fraction(1000))   # (s+10)^3
    k = Fraction(1, 1000)                                                    # 0.1**3
    assert n == (k, 4 * k) and d == (k, 3 * k, Fraction(0))


def test_q3_loop_cancels_to_five_states():
    """Eq. 3 with Q = 1/(0.1s+1)^3: the common triple pole of L = (C + W) P - Q cancels
    exactly, so H has 5 states on every machine (python-control's minreal kept 8 or 5
    depending on the last bit of one coefficient)."""
    assert paper.eq3_q3().H.nstates == 5
    assert paper.eq3().H.nstates == 4


def test_decimal_literals_are_exact():
    r = parse_rational("1/(0.1*s+1)**2")
    assert r.qden == (Fraction(1, 100), Fraction(1, 5), Fraction(1))
    assert r.den.tolist() == [0.01, 0.2, 1.0]
    assert parse_rational("0.1+0.2-0.3").is_zero


def test_coefficients_are_bounded():
    from nite.errors import ExpressionError

    with pytest.raises(ExpressionError, match="non-finite|200000 bits"):
        parse_rational("((1e40**32)**32)**32")


def test_concurrent_discretizations_do_not_share_precision():
    """Threads discretizing at once get the bits of a lone call (mpmath's global context
    would let one thread reset another's precision mid-exponential)."""
    from concurrent.futures import ThreadPoolExecutor

    R = paper.eq3_q3().realization()
    B = np.hstack([R.Bv, R.Br, R.Bd, R.Bs])
    alone = _exact.zoh(R.A, B, 2e-3)
    with ThreadPoolExecutor(4) as pool:
        outs = list(pool.map(lambda _: _exact.zoh(R.A, B, 2e-3), range(8)))
    for Ad, Bd in outs:
        assert np.array_equal(Ad, alone[0]) and np.array_equal(Bd, alone[1])


def test_poly_gcd_finds_a_planted_factor_and_proves_coprimality():
    """Random rational cofactors times a planted (s + 1/3)(s - 2/7)^2: the gcd is exactly
    the planted factor (monic); without it, the modular test proves them coprime."""
    import random

    rnd = random.Random(4)

    def rand_poly(deg):
        return tuple(Fraction(rnd.randint(1, 99), rnd.randint(1, 99)) for _ in range(deg + 1))

    planted = _exact.poly_mul((Fraction(1), Fraction(1, 3)),
                              _exact.poly_mul((Fraction(1), Fraction(-2, 7)),
                                              (Fraction(1), Fraction(-2, 7))))
    for _ in range(20):
        a, b = rand_poly(rnd.randint(1, 9)), rand_poly(rnd.randint(1, 9))
        assert _exact.poly_gcd(a, b) == (Fraction(1),)
        g = _exact.poly_gcd(_exact.poly_mul(a, planted), _exact.poly_mul(b, planted))
        assert g == planted


def test_a_large_coprime_cancellation_is_fast_enough_to_be_bounded():
    """24 terms of 36-digit decimals: the modular test answers 'coprime' at once (Euclid
    over the rationals did not finish in 60 s)."""
    import random

    rnd = random.Random(1)
    text = "+".join(f"{rnd.random():.34f}/(s+{rnd.random():.34f})" for _ in range(24))
    r = parse_rational(text).cancel()
    assert len(r.qden) == 25


@pytest.mark.parametrize("expr, fragment", [
    ("1e-99999999*s+1", "underflows to 0"),
    ("1e999999999999999999999999999999999999", "overflows a double"),
])
def test_a_literal_with_a_huge_exponent_is_refused_at_once(expr, fragment):
    """Fraction('1e-99999999') would compute 10**99999999 before any check; the double's
    range is checked first."""
    from nite.errors import ExpressionError

    with pytest.raises(ExpressionError, match=fragment):
        parse_rational(expr)
    assert parse_rational("0e99999999999999999999999999999999999999*s+1").degree == 0


@pytest.mark.parametrize("dt", [1e9, 1e300, float("inf")])
def test_a_step_too_coarse_for_the_exact_hold_is_refused(dt):
    from nite.errors import SimulationError

    with pytest.raises(SimulationError, match="dt = |dt must be a positive finite"):
        paper.eq3().realization().discretize(dt)


def test_a_loop_too_large_for_the_exact_steps_is_refused():
    from nite.errors import LoopError

    with pytest.raises(LoopError, match="above the 40"):
        _exact.zoh(np.eye(41) * -1.0, np.ones((41, 1)), 1e-3)


def test_gains_count_exact_zeros_only():
    """A pole at 1e-13 is not a pole at the origin (the dc gain is 1e13)."""
    from nite.gains import dc_gain, origin_poles

    r = parse_rational("1/(s**2+s+1e-13)")
    assert origin_poles(r) == 0 and dc_gain(r) == pytest.approx(1e13, rel=1e-12)
