"""Exact and extended-precision arithmetic for every number computed before the kernel.

Why this module exists: ``scipy.linalg.expm``, ``numpy.linalg.lstsq``, ``solve`` and even
``numpy.convolve`` run on BLAS/LAPACK kernels that OpenBLAS picks by CPU (and by
``OPENBLAS_CORETYPE``). Their results differ in the last bits from one CPU to another; a
one-ulp change of one entry of a discretized loop moves every Monte Carlo run that follows
it, and a one-ulp change of a polynomial coefficient can decide whether a pole cancels a
zero. So every number that reaches the simulator or a verdict is computed here from the
bits of its float64 inputs alone, by one of two routes:

* **exactly**, with :class:`fractions.Fraction`, where the formula is rational: polynomial
  products, sums and greatest common divisors (cancellation of common factors), the Tustin
  map, linear solves;
* **in 60-digit arithmetic** (mpmath), where it is not: the matrix exponential of the
  zero-order hold.

and is rounded to float64 once, to nearest. The result is then the same on every machine
(the 60-digit result is within 1e-50 of the true value, so it rounds to the correctly
rounded float64 except in cases of probability about 1e-34 per entry).

Every function takes and returns float64 numpy arrays (or tuples of Fractions for the
polynomial helpers); nothing here is on a hot path: it runs once per loop and step.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

__all__ = ["DIGITS", "expm", "zoh", "tustin", "solve", "to_fractions", "round_array",
           "poly_mul", "poly_add", "poly_trim", "poly_gcd", "poly_divexact", "poly_cancel"]

#: decimal digits of the working precision for the matrix exponential
DIGITS = 60

#: a coefficient of more bits than this is refused (a hostile expression cannot make the
#: exact arithmetic slow: 40-character literals to the 32nd power stay far below it)
MAX_BITS = 200_000


# ---- conversions --------------------------------------------------------------------
def to_fractions(a) -> np.ndarray:
    """An object array of the exact values of the float64 entries of ``a``."""
    a = np.asarray(a, dtype=float)
    out = np.empty(a.shape, dtype=object)
    for idx, x in np.ndenumerate(a):
        out[idx] = Fraction(float(x))
    return out


def round_array(q) -> np.ndarray:
    """Round an array of Fractions (or mpmath numbers) to float64, each to nearest, once."""
    q = np.asarray(q, dtype=object)
    out = np.empty(q.shape, dtype=float)
    for idx, x in np.ndenumerate(q):
        out[idx] = float(_as_fraction(x))
    return out


def _as_fraction(x) -> Fraction:
    if isinstance(x, Fraction):
        return x
    if isinstance(x, int):
        return Fraction(x)
    sign, man, exp, _ = x._mpf_   # an mpmath mpf: exactly (-1)**sign * man * 2**exp
    if not man and exp:
        raise ValueError(f"not a finite number: {x}")
    value = Fraction(int(man)) * (Fraction(2) ** int(exp))
    return -value if sign else value


def _mat_mul(a, b):
    n, k = a.shape
    m = b.shape[1]
    out = np.empty((n, m), dtype=object)
    for i in range(n):
        for j in range(m):
            acc = Fraction(0)
            for p in range(k):
                if a[i, p] and b[p, j]:
                    acc += a[i, p] * b[p, j]
            out[i, j] = acc
    return out


def _solve_exact(a, b):
    """Gauss-Jordan elimination in Fractions: ``a x = b`` for a square, nonsingular ``a``."""
    n = a.shape[0]
    m = np.concatenate([a, b], axis=1).astype(object)
    for col in range(n):
        piv = next((r for r in range(col, n) if m[r, col] != 0), None)
        if piv is None:
            raise np.linalg.LinAlgError("singular matrix")
        if piv != col:
            m[[col, piv]] = m[[piv, col]]
        inv = 1 / m[col, col]
        m[col] = [x * inv for x in m[col]]
        for r in range(n):
            if r != col and m[r, col] != 0:
                f = m[r, col]
                m[r] = [x - f * y for x, y in zip(m[r], m[col])]
    return m[:, n:]


# ---- discretization -----------------------------------------------------------------
def _context():
    """A private mpmath context at :data:`DIGITS` digits. mpmath's global ``mp`` (and its
    ``workdps``) is one object for every thread: two threads discretizing at once (a sweep
    on local threads) reset each other's precision, and one of them then computed its
    exponential at 15 digits. A context per call shares nothing."""
    from mpmath.ctx_mp import MPContext

    ctx = MPContext()
    ctx.dps = DIGITS
    return ctx


def expm(a) -> np.ndarray:
    """exp(a) for a float64 square matrix, computed in :data:`DIGITS` digits and rounded.

    Parameters
    ----------
    a : array_like, shape (n, n)
        A real matrix (float64).

    Returns
    -------
    numpy.ndarray
        exp(a) rounded to float64 entry by entry: the same bits on every machine.
    """
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    if n == 0:
        return np.zeros((0, 0))
    mp = _context()
    m = mp.matrix([[mp.mpf(float(x)) for x in row] for row in a])
    e = mp.expm(m)
    return round_array(np.array([[e[i, j] for j in range(n)] for i in range(n)], dtype=object))


def zoh(a, b, dt: float):
    """Zero-order-hold discretization: ``exp([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]``
    (what ``scipy.signal.cont2discrete(..., method="zoh")`` computes), through :func:`expm`.

    The product ``[[A, B], [0, 0]] * dt`` is formed exactly before the exponential.

    Parameters
    ----------
    a : array_like, shape (n, n)
    b : array_like, shape (n, m)
    dt : float
        The step.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        Ad (n, n) and Bd (n, m).
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    n, m = a.shape[0], b.shape[1]
    if n == 0:
        return np.zeros((0, 0)), np.zeros((0, m))
    mp = _context()
    h = mp.mpf(float(dt))
    block = mp.zeros(n + m, n + m)
    for i in range(n):
        for j in range(n):
            block[i, j] = mp.mpf(float(a[i, j])) * h
        for j in range(m):
            block[i, n + j] = mp.mpf(float(b[i, j])) * h
    e = mp.expm(block)
    full = round_array(np.array([[e[i, j] for j in range(n + m)] for i in range(n)],
                                dtype=object))
    return full[:, :n], full[:, n:]


def tustin(a, b, c, d, dt: float):
    """Tustin (bilinear) discretization of (A, B, C, D) at step ``dt``, exactly.

    With ``M = (I - A dt/2)^-1``: ``Ad = M (I + A dt/2)``, ``Bd = M B dt``, ``Cd = C M``,
    ``Dd = D + C M B dt/2`` (``scipy.signal.cont2discrete``'s "bilinear" with alpha = 1/2,
    the same state coordinates), computed in Fractions and rounded once.

    Returns
    -------
    tuple of numpy.ndarray
        (Ad, Bd, Cd, Dd).
    """
    A, B, C, D = (to_fractions(np.atleast_2d(x)) for x in (a, b, c, d))
    n = np.asarray(a).shape[0]
    if n == 0:
        return (np.zeros((0, 0)), np.zeros((0, B.shape[1])), np.zeros((C.shape[0], 0)),
                round_array(D))
    h = Fraction(float(dt))
    eye = np.array([[Fraction(int(i == j)) for j in range(n)] for i in range(n)], dtype=object)
    left = eye - A * (h / 2)
    M = _solve_exact(left, eye)
    Ad = _mat_mul(M, eye + A * (h / 2))
    Bd = _mat_mul(M, B) * h
    Cd = _mat_mul(C, M)
    Dd = D + _mat_mul(Cd, B) * (h / 2)
    return tuple(round_array(x) for x in (Ad, Bd, Cd, Dd))


# ---- linear solves ------------------------------------------------------------------
def solve(m, rhs) -> np.ndarray:
    """The least-squares solution of ``m x = rhs`` for a matrix of full column rank, exactly.

    The normal equations ``m' m x = m' rhs`` are solved in Fractions (exact, so their
    conditioning costs nothing) and the solution rounded once: the same bits on every
    machine, and accurate to the last bit for the given float64 ``m`` and ``rhs`` however
    badly the system is scaled (the BLDC loop's equilibrium matrix has a condition number
    of 1e12 in float64, where ``lstsq`` lost up to 86 % of its small components).

    Raises
    ------
    numpy.linalg.LinAlgError
        ``m`` does not have full column rank (exactly).
    """
    M = to_fractions(np.atleast_2d(m))
    r = to_fractions(np.asarray(rhs, dtype=float).reshape(-1, 1))
    Mt = M.T
    G, g = _mat_mul(Mt, M), _mat_mul(Mt, r)
    try:
        x = _solve_exact(G, g)
    except np.linalg.LinAlgError:
        # rank deficient (exactly): the minimum-norm solution, x orthogonal to the null
        # space N of M: [[M'M, N], [N', 0]] [x; l] = [M'r; 0] is nonsingular
        N = _nullspace(G)
        k = N.shape[1]
        zero = np.full((k, k), Fraction(0), dtype=object)
        big = np.block([[G, N], [N.T, zero]])
        x = _solve_exact(big, np.concatenate([g, np.full((k, 1), Fraction(0),
                                                         dtype=object)]))[:G.shape[0]]
    return round_array(x[:, 0])


def _nullspace(g) -> np.ndarray:
    """A basis (columns) of the exact null space of ``g``, by reduced row echelon form."""
    m = g.copy()
    rows, cols = m.shape
    pivots, r = [], 0
    for c in range(cols):
        piv = next((i for i in range(r, rows) if m[i, c] != 0), None)
        if piv is None:
            continue
        m[[r, piv]] = m[[piv, r]]
        inv = 1 / m[r, c]
        m[r] = [x * inv for x in m[r]]
        for i in range(rows):
            if i != r and m[i, c] != 0:
                f = m[i, c]
                m[i] = [x - f * y for x, y in zip(m[i], m[r])]
        pivots.append(c)
        r += 1
    free = [c for c in range(cols) if c not in pivots]
    basis = np.full((cols, len(free)), Fraction(0), dtype=object)
    for k, f in enumerate(free):
        basis[f, k] = Fraction(1)
        for i, p in enumerate(pivots):
            basis[p, k] = -m[i, f]
    return basis


# ---- exact polynomials (tuples of Fractions, highest power first) ------------------
def poly_trim(p) -> tuple:
    """Drop leading zeros (the zero polynomial is ``(0,)``)."""
    p = tuple(p)
    k = 0
    while k < len(p) - 1 and p[k] == 0:
        k += 1
    return p[k:] if p else (Fraction(0),)


def _bounded(p: tuple) -> tuple:
    for x in p:
        if x.numerator.bit_length() > MAX_BITS or x.denominator.bit_length() > MAX_BITS:
            from .errors import ExpressionError

            raise ExpressionError("a coefficient grows beyond 200000 bits in exact "
                                  "arithmetic: simplify the expression or rescale s")
    return p


def poly_mul(a, b) -> tuple:
    """The exact product of two polynomials."""
    out = [Fraction(0)] * (len(a) + len(b) - 1)
    for i, x in enumerate(a):
        if x:
            for j, y in enumerate(b):
                if y:
                    out[i + j] += x * y
    return _bounded(poly_trim(out))


def poly_add(a, b) -> tuple:
    """The exact sum of two polynomials."""
    n = max(len(a), len(b))
    a = (Fraction(0),) * (n - len(a)) + tuple(a)
    b = (Fraction(0),) * (n - len(b)) + tuple(b)
    return _bounded(poly_trim(x + y for x, y in zip(a, b)))


def _poly_divmod(a, b):
    a, b = list(poly_trim(a)), poly_trim(b)
    if len(a) < len(b):
        return (Fraction(0),), tuple(a)
    q = [Fraction(0)] * (len(a) - len(b) + 1)
    lead = b[0]
    for i in range(len(q)):
        f = a[i] / lead
        q[i] = f
        if f:
            for j, y in enumerate(b):
                a[i + j] -= f * y
    return poly_trim(q), poly_trim(a[len(q):] or [Fraction(0)])


def poly_gcd(a, b) -> tuple:
    """The monic greatest common divisor of two polynomials over the rationals (Euclid)."""
    a, b = poly_trim(a), poly_trim(b)
    while not (len(b) == 1 and b[0] == 0):
        _, rem = _poly_divmod(a, b)
        a, b = b, _bounded(rem)
    if len(a) == 1 and a[0] == 0:
        return (Fraction(1),)
    return tuple(x / a[0] for x in a)


def poly_divexact(a, b) -> tuple:
    """``a / b`` for ``b`` a divisor of ``a`` (asserted: the remainder is exactly zero)."""
    q, rem = _poly_divmod(a, b)
    if any(rem):
        raise ArithmeticError("poly_divexact: the divisor does not divide")
    return q


def poly_cancel(num, den):
    """``(num / g, den / g, g)`` with ``g`` the monic gcd: common factors cancelled exactly."""
    g = poly_gcd(num, den)
    if len(g) == 1:
        return poly_trim(num), poly_trim(den), g
    return poly_divexact(num, g), poly_divexact(den, g), g
