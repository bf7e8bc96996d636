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

and is rounded to float64 once, to nearest. The result is then the same on every machine:
a function of the inputs' bits alone. The exact routes give the correctly rounded result;
the 60-digit exponential is within about 1e-58 of the true value relative to the matrix's
norm, so an entry that is not far smaller than the largest (say within 1e-40 of it) rounds
to the correctly rounded float64, except in cases of probability about 1e-40; a much
smaller entry is deterministic but may not be the nearest double.

Every function takes and returns float64 numpy arrays (or tuples of Fractions for the
polynomial helpers); nothing here is on a hot path: it runs once per loop and step.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

__all__ = ["DIGITS", "zoh", "tustin", "solve", "to_fractions", "round_array",
           "poly_mul", "poly_add", "poly_trim", "poly_gcd", "poly_divexact", "poly_cancel"]

#: decimal digits of the working precision for the matrix exponential
DIGITS = 60

#: the largest matrix (states plus inputs) the exact steps take
MAX_DIM = 40

#: the largest ||A dt|| (infinity norm) of a zero-order hold: e^700 is near a double's range
MAX_NORM_DT = 700.0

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
        try:
            out[idx] = _round_one(x)
        except OverflowError:
            out[idx] = math.copysign(math.inf, x)
    if not np.all(np.isfinite(out)):
        from .errors import NiteError

        raise NiteError("a result overflows a double (its magnitude is above 1.8e308): "
                        "rescale the loop or shorten the step")
    return out


def _check_size(n: int, what: str):
    if n > MAX_DIM:
        from .errors import LoopError

        raise LoopError(f"{what} has size {n}, above the {MAX_DIM} that nite's exact "
                        "discretization handles (it costs seconds there and grows as n^3): "
                        "lower the order of the blocks")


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


def _round_one(x) -> float:
    """One number to the nearest float64: a Fraction exactly, an mpmath mpf by mpmath's own
    round-to-nearest (no Fraction of a 2**-1e10 is ever built)."""
    if isinstance(x, (Fraction, int)):
        return float(x)
    from mpmath.libmp import round_nearest, to_float

    return to_float(x._mpf_, rnd=round_nearest)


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


def _rref(m: np.ndarray, ncols: int | None = None):
    """Reduced row echelon form of an object array of Fractions, in place, pivoting on the
    first ``ncols`` columns (default all); returns the pivot columns."""
    rows = m.shape[0]
    pivots, r = [], 0
    for c in range(m.shape[1] if ncols is None else ncols):
        piv = next((i for i in range(r, rows) if m[i, c] != 0), None)
        if piv is None:
            continue
        m[[r, piv]] = m[[piv, r]]
        inv = 1 / m[r, c]
        m[r] = [x * inv for x in m[r]]
        for i in range(rows):
            if i != r and m[i, c] != 0:
                f = m[i, c]
                m[i] = [x - f * y for x, y in zip(m[i], m[r], strict=True)]
        pivots.append(c)
        r += 1
    return pivots


def _solve_exact(a, b):
    """Gauss-Jordan elimination in Fractions: ``a x = b`` for a square, nonsingular ``a``."""
    n = a.shape[0]
    m = np.concatenate([a, b], axis=1).astype(object)
    if len(_rref(m, n)) < n:
        raise np.linalg.LinAlgError("singular matrix")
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
    _check_size(n + m, "the zero-order hold's block matrix [[A, B], [0, 0]]")
    if not (math.isfinite(float(dt)) and float(dt) > 0):
        from .errors import SimulationError

        raise SimulationError(f"the step dt = {float(dt):g} s must be positive and finite "
                              "(a sample rate fs gives dt = 1/fs): give a smaller step or a "
                              "larger rate")
    norm = float(np.max(np.sum(np.abs(a), axis=1))) * float(dt)
    if not norm <= MAX_NORM_DT:
        from .errors import SimulationError

        raise SimulationError(f"the step dt = {float(dt):g} s is too coarse for this loop "
                              f"(||A|| dt = {norm:.3g}, above {MAX_NORM_DT:g}): use a step "
                              f"below {MAX_NORM_DT / max(norm / float(dt), 1e-300):.3g} s")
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
    _check_size(n, "the Tustin map's state matrix")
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
    m = np.atleast_2d(np.asarray(m, dtype=float))
    rhs = np.asarray(rhs, dtype=float).reshape(-1)
    if m.shape[0] != rhs.shape[0]:
        raise ValueError(f"solve: {m.shape[0]} equations but {rhs.shape[0]} right-hand sides")
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(rhs))):
        from .errors import NiteError

        raise NiteError("a linear system with a non-finite entry (nan or inf): check the "
                        "loop's numbers and the operating point r, d")
    _check_size(m.shape[1], "the equilibrium's linear system")
    M = to_fractions(m)
    r = to_fractions(rhs.reshape(-1, 1))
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
    cols = m.shape[1]
    pivots = _rref(m)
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
    return _bounded(poly_trim(x + y for x, y in zip(a, b, strict=True)))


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


#: primes for the modular coprimality test of :func:`poly_gcd` (2**61 - 1 and 2**31 - 1)
_PRIMES = (2**61 - 1, 2**31 - 1)


def _mod_degree(a, b, p: int):
    """deg gcd(a mod p, b mod p), or None when p divides a denominator or a leading
    coefficient (an unlucky prime: it says nothing)."""
    def reduce(poly):
        out = []
        for x in poly:
            if x.denominator % p == 0:
                return None
            out.append(x.numerator * pow(x.denominator, -1, p) % p)
        return out if out and out[0] else None

    u, v = reduce(a), reduce(b)
    if u is None or v is None:
        return None
    while any(v):
        while v and v[0] == 0:
            v = v[1:]
        if len(u) < len(v):
            u, v = v, u
            continue
        inv = pow(v[0], -1, p)
        while len(u) >= len(v) and any(u):
            f = u[0] * inv % p
            pad = v + [0] * (len(u) - len(v))
            u = [(x - f * y) % p for x, y in zip(u, pad, strict=True)][1:]
            while u and u[0] == 0:
                u = u[1:]
        u, v = v, u
    return len(u) - 1


def _primitive(poly) -> list[int]:
    """The polynomial times the lcm of its denominators, divided by its content: integers."""
    lcm = 1
    for x in poly:
        lcm = lcm * x.denominator // math.gcd(lcm, x.denominator)
    ints = [int(x * lcm) for x in poly]
    g = 0
    for c in ints:
        g = math.gcd(g, c)
    return [c // g for c in ints] if g > 1 else ints


def poly_gcd(a, b) -> tuple:
    """The monic greatest common divisor of two polynomials over the rationals.

    A modular test first (the degree of the gcd modulo a large prime bounds the true one:
    0 there means coprime, which is the usual case and costs microseconds); otherwise
    Euclid on primitive integer polynomials (pseudo-remainders with their content divided
    out, which keeps the coefficients small where Euclid over the rationals swells).

    Raises
    ------
    ExpressionError
        A coefficient grows beyond :data:`MAX_BITS` bits.
    """
    a, b = poly_trim(a), poly_trim(b)
    if len(b) == 1 and b[0] == 0:
        a, b = b, a
    if len(a) == 1 and a[0] == 0:
        return (Fraction(1),) if len(b) == 1 else tuple(x / b[0] for x in b)
    if len(a) == 1 or len(b) == 1:
        return (Fraction(1),)
    for p in _PRIMES:
        if _mod_degree(a, b, p) == 0:
            return (Fraction(1),)
    u, v = _primitive(a), _primitive(b)
    if len(u) < len(v):
        u, v = v, u
    while len(v) > 1 or v[0] == 0:
        if not any(v):
            break
        # pseudo-remainder: lead(v)**(deg u - deg v + 1) * u mod v, in integers
        r = list(u)
        lead = v[0]
        while len(r) >= len(v) and any(r):
            f = r[0]
            pad = v + [0] * (len(r) - len(v))
            r = [lead * x - f * y for x, y in zip(r, pad, strict=True)][1:]
            while len(r) > 1 and r[0] == 0:
                r = r[1:]
        if not any(r):
            u = v
            break
        g = 0
        for c in r:
            g = math.gcd(g, c)
        r = [c // g for c in r]
        if max(abs(c) for c in r).bit_length() > MAX_BITS:
            _bounded((Fraction(2) ** (MAX_BITS + 1),))
        u, v = v, r
        if len(v) == 1:
            return (Fraction(1),)
    return tuple(Fraction(x, u[0]) for x in u)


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
