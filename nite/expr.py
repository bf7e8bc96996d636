"""A safe, bounded parser for transfer-function expressions such as ``"2/(s*(s+3))"``.

The expression is parsed by :func:`ast.parse` and walked node by node; only numbers, the
variable ``s``, ``+ - * / **`` and parentheses are accepted, and nothing is ever passed to
:func:`eval`. Its value is a :class:`Rational`: a numerator and a denominator polynomial
held as numpy arrays, so that parsing and Theorem 1 need neither python-control nor numba
(``nite analyze`` starts fast). :meth:`Rational.tf` builds the python-control object when a
realization is wanted.

Bounds, checked before anything is built, so a hostile expression costs bounded time and
memory: at most :data:`MAX_LENGTH` characters, :data:`MAX_NODES` syntax nodes, numeric
literals of at most :data:`MAX_LITERAL` characters, whole exponents 0 .. :data:`MAX_POWER`,
and a degree after expansion of at most :data:`MAX_DEGREE` (checked before each product is
expanded). The walk is iterative, so deep nesting cannot exhaust the Python stack.
"""

from __future__ import annotations

import ast
import math
import numbers
from fractions import Fraction

import numpy as np

from .errors import ExpressionError
from .validate import show

__all__ = ["Rational", "parse_rational", "as_rational", "parse_tf", "as_tf",
           "MAX_LENGTH", "MAX_NODES", "MAX_LITERAL", "MAX_POWER", "MAX_DEGREE"]

MAX_LENGTH = 2000     # characters of source
MAX_NODES = 1000      # numbers, s and operations in the syntax tree
MAX_LITERAL = 40      # characters of one numeric literal
MAX_POWER = 32        # largest whole exponent
MAX_DEGREE = 64       # degree of numerator or denominator after expansion

def _exact(c) -> tuple:
    """Coefficients as exact Fractions (a float's exact binary value), leading zeros off."""
    from ._exact import poly_trim

    return poly_trim(Fraction(x) if isinstance(x, (int, Fraction)) else Fraction(float(x))
                     for x in np.atleast_1d(np.asarray(c, dtype=object)).ravel())


def _rounded(q: tuple) -> np.ndarray:
    try:
        out = np.array([float(x) for x in q], dtype=float)
    except OverflowError:
        out = np.array([math.inf])
    if not np.all(np.isfinite(out)):
        raise ExpressionError("a coefficient overflowed to infinity after expansion: "
                              "use smaller numbers or rescale s")
    if any(x != 0 and v == 0.0 for x, v in zip(q, out, strict=True)):
        raise ExpressionError("a coefficient underflows to 0 in double precision after "
                              "expansion: use larger numbers or rescale s")
    return out


class Rational:
    """A SISO rational function num(s)/den(s); coefficients highest power first.

    The coefficients are held exactly (``qnum``, ``qden``: tuples of
    :class:`fractions.Fraction`; a decimal literal of an expression is its exact decimal
    value, ``0.1`` is 1/10) and, rounded once to float64, as numpy arrays (``num``,
    ``den``). Arithmetic is exact, so its result has the same bits on every machine.
    Arithmetic never cancels common factors: a cancellation is information (an unstable
    one is a hidden mode, :mod:`nite.local`), so it is kept until :meth:`cancel` is asked
    for (exactly, by the polynomials' greatest common divisor). Calling it evaluates it at
    ``s``.

    Parameters
    ----------
    num, den : array_like
        Numerator and denominator coefficients, highest power first (ints, Fractions or
        floats; a float is taken at its exact binary value).

    Raises
    ------
    ExpressionError
        The denominator is zero, or a coefficient over- or underflows in double precision.
    """

    __slots__ = ("num", "den", "qnum", "qden")

    def __init__(self, num, den=(1,)):
        qnum, qden = _exact(num), _exact(den)
        if not any(qden):
            raise ExpressionError("a transfer function needs a nonzero denominator")
        self.qnum, self.qden = qnum, qden
        self.num, self.den = _rounded(qnum), _rounded(qden)

    # ---- structure ---------------------------------------------------------------
    @property
    def is_zero(self) -> bool:
        """Whether the function is identically 0."""
        return not np.any(self.num)

    @property
    def degree(self) -> int:
        """max(deg num, deg den)."""
        return max(self.num.size, self.den.size) - 1

    @property
    def relative_degree(self) -> int:
        """deg(den) - deg(num); negative means improper (the zero function: 10**6)."""
        if self.is_zero:
            return 10**6
        return (self.den.size - 1) - (self.num.size - 1)

    def zeros(self) -> np.ndarray:
        """The roots of the numerator.

        Returns
        -------
        numpy.ndarray
            Complex roots (none for a constant numerator).
        """
        return np.roots(self.num) if self.num.size > 1 else np.zeros(0, complex)

    def poles(self) -> np.ndarray:
        """The roots of the denominator, common factors with the numerator included.

        Returns
        -------
        numpy.ndarray
            Complex roots (none for a constant denominator).
        """
        return np.roots(self.den) if self.den.size > 1 else np.zeros(0, complex)

    def __call__(self, s):
        s = np.asarray(s)
        return np.polyval(self.num, s) / np.polyval(self.den, s)

    def text(self, digits: int = 6) -> str:
        """The function as a readable string in s, e.g. ``(4 s + 1) / (s)``.

        Parameters
        ----------
        digits : int
            Significant digits of each coefficient.

        Returns
        -------
        str
            The text.
        """
        def poly(c):
            n = c.size - 1
            out = ""
            for k, a in enumerate(c):
                if a == 0:
                    continue
                p = n - k
                mag = f"{abs(a):.{digits}g}"
                power = "" if p == 0 else ("s" if p == 1 else f"s^{p}")
                body = power if (mag == "1" and power) else (f"{mag} {power}".strip())
                sign = "-" if a < 0 else "+"
                out += (("-" if sign == "-" else "") + body) if not out else f" {sign} {body}"
            return out or "0"

        num, den = poly(self.num), poly(self.den)
        if den == "1":
            return num
        def wrap(t):
            return t if " " not in t.strip("-") else f"({t})"

        return f"{wrap(num)} / {wrap(den)}"

    def __repr__(self):
        return f"Rational({self.text()})"

    # ---- arithmetic ----------------------------------------------------------------
    @staticmethod
    def _lift(other) -> Rational:
        if isinstance(other, Rational):
            return other
        if isinstance(other, Fraction):
            return Rational([other])
        if isinstance(other, numbers.Real) and not isinstance(other, bool):
            try:
                return Rational([float(other)])
            except OverflowError:
                raise ExpressionError(f"the number {show(other)} overflows a double: give a "
                                      "finite number") from None
        return NotImplemented

    @staticmethod
    def _checked_degree(*degrees, limit=None):
        # products of whole loops (C + W) P ... may exceed one block's MAX_DEGREE; the
        # parser bounds each expression to MAX_DEGREE after every operation (_apply)
        d = max(degrees)
        if d > (limit if limit is not None else 8 * MAX_DEGREE):
            raise ExpressionError(f"the expression expands to degree {d}, above the limit "
                                  f"{MAX_DEGREE}: simplify it or lower the exponents")

    def __add__(self, other):
        from ._exact import poly_add, poly_mul

        other = self._lift(other)
        if other is NotImplemented:
            return other
        if self.qden == other.qden:
            return Rational(poly_add(self.qnum, other.qnum), self.qden)
        self._checked_degree(self.num.size + other.den.size - 2,
                             other.num.size + self.den.size - 2,
                             self.den.size + other.den.size - 2)
        num = poly_add(poly_mul(self.qnum, other.qden), poly_mul(other.qnum, self.qden))
        return Rational(num, poly_mul(self.qden, other.qden))

    __radd__ = __add__

    def __neg__(self):
        return Rational(tuple(-x for x in self.qnum), self.qden)

    def __pos__(self):
        return self

    def __sub__(self, other):
        other = self._lift(other)
        if other is NotImplemented:
            return other
        return self + (-other)

    def __rsub__(self, other):
        other = self._lift(other)
        if other is NotImplemented:
            return other
        return other + (-self)

    def __mul__(self, other):
        from ._exact import poly_mul

        other = self._lift(other)
        if other is NotImplemented:
            return other
        self._checked_degree(self.num.size + other.num.size - 2,
                             self.den.size + other.den.size - 2)
        return Rational(poly_mul(self.qnum, other.qnum), poly_mul(self.qden, other.qden))

    __rmul__ = __mul__

    def __truediv__(self, other):
        other = self._lift(other)
        if other is NotImplemented:
            return other
        if other.is_zero:
            raise ExpressionError("division by an expression that is zero")
        return self * Rational(other.qden, other.qnum)

    def __rtruediv__(self, other):
        other = self._lift(other)
        if other is NotImplemented:
            return other
        return other / self

    def cancel(self) -> Rational:
        """The same function with every common factor of numerator and denominator
        cancelled, exactly (their greatest common divisor over the rationals; no root is
        compared with a tolerance). The denominator keeps its leading coefficient's sign.

        Returns
        -------
        Rational
            The reduced function.
        """
        from ._exact import poly_cancel

        num, den, _ = poly_cancel(self.qnum, self.qden)
        return Rational(num, den)

    def __pow__(self, n):
        if isinstance(n, bool) or not isinstance(n, numbers.Integral) or not 0 <= n <= MAX_POWER:
            raise ExpressionError(f"an exponent must be a whole number from 0 to {MAX_POWER}")
        n = int(n)
        self._checked_degree(n * (self.num.size - 1), n * (self.den.size - 1), limit=MAX_DEGREE)
        out = Rational([1])
        for _ in range(n):
            out = out * self
        return out

    def ss(self):
        """A state-space realization (A, B, C, D): the controllable canonical form of
        scipy's ``tf2ss``, the one python-control's ``control.ss`` makes without slycot.

        The same float operations on the same coefficients give the bits of
        ``control.ss(self.tf())`` (a zero function has no states there either), without
        importing python-control or scipy.signal (the slowest imports of a fresh process,
        and the simulator's and the LMI test's whole need of them). One difference, kept: scipy
        drops a leading numerator coefficient within 1e-14 of zero (after dividing by the
        denominator's leading one) as "badly conditioned"; here it stays.

        Returns
        -------
        A, B, C, D : numpy.ndarray
            ``(n, n)``, ``(n, 1)``, ``(1, n)`` and ``(1, 1)``; n = 0 for a constant.

        Raises
        ------
        ExpressionError
            The function is improper (no realization has a finite D).
        """
        num, den = self.num, self.den
        if num.size > den.size:
            raise ExpressionError(f"{self.text()} is improper: it has no state-space "
                                  "realization")
        if den.size == 1 or self.is_zero:
            return (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)),
                    np.array([[num[0] / den[0] if den.size == 1 else 0.0]]))
        num, den = num / den[0], den / den[0]
        num = np.concatenate([np.zeros(den.size - num.size), num])
        n = den.size - 1
        return (np.vstack([-den[1:], np.eye(n - 1, n)]), np.eye(n, 1),
                (num[1:] - num[0] * den[1:])[None, :], np.array([[num[0]]]))

    # ---- python-control ------------------------------------------------------------
    def tf(self):
        """The python-control TransferFunction (imports python-control).

        Returns
        -------
        control.TransferFunction
            num(s)/den(s), the float coefficients.
        """
        import control

        return control.tf(self.num.copy(), self.den.copy())

    @classmethod
    def from_control(cls, sys, name: str = "transfer function") -> Rational:
        """From a SISO continuous python-control TransferFunction or StateSpace.

        Parameters
        ----------
        sys : control.TransferFunction or control.StateSpace
            The system.
        name : str
            Its name, for the message.

        Returns
        -------
        Rational
            The same function.

        Raises
        ------
        ExpressionError
            ``sys`` is not SISO, not continuous-time, or has a non-finite entry.
        """
        import control

        if isinstance(sys, control.StateSpace):
            if sys.ninputs != 1 or sys.noutputs != 1:
                raise ExpressionError(f"{name} must be SISO, got {sys.noutputs}x{sys.ninputs}")
            if not all(np.all(np.isfinite(np.asarray(m, dtype=float)))
                       for m in (sys.A, sys.B, sys.C, sys.D)):
                raise ExpressionError(f"{name} has a non-finite entry (nan or inf) in A, B, C "
                                      "or D: give finite matrices")
            if not sys.isctime():
                raise ExpressionError(f"{name} must be a continuous-time system (dt=0)")
            sys = control.ss2tf(sys)
        if sys.ninputs != 1 or sys.noutputs != 1:
            raise ExpressionError(f"{name} must be SISO, got {sys.noutputs}x{sys.ninputs}")
        if not sys.isctime():
            raise ExpressionError(f"{name} must be a continuous-time system (dt=0)")
        num = np.asarray(sys.num[0][0], dtype=float)
        den = np.asarray(sys.den[0][0], dtype=float)
        if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
            raise ExpressionError(f"{name} has a non-finite coefficient")
        if max(num.size, den.size) - 1 > MAX_DEGREE:
            raise ExpressionError(f"{name} has degree above the limit {MAX_DEGREE}")
        return cls(num, den)


_S = Rational([1, 0])


def _where(expr: str, node: ast.AST) -> str:
    col = getattr(node, "col_offset", None)
    return f" (column {col + 1})" if col is not None else ""


def _literal(node: ast.Constant, expr: str) -> Fraction:
    value = node.value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ExpressionError(
            f"only numbers and the variable s are allowed, got {show(value)}{_where(expr, node)}")
    src = ast.get_source_segment(expr, node) or ""
    if len(src) > MAX_LITERAL:
        raise ExpressionError(f"a number of {len(src)} characters (limit {MAX_LITERAL}): "
                              f"write it in e-notation, e.g. 1.5e30{_where(expr, node)}")
    # the range is checked on the double first: Fraction("1e-99999999") would compute
    # 10**99999999 before any check could refuse it
    try:
        out = float(value)
    except OverflowError:
        out = math.inf
    if not math.isfinite(out):
        raise ExpressionError(f"non-finite number {src or show(value)}: it overflows a "
                              f"double{_where(expr, node)}")
    mantissa = src.lower().split("e")[0]
    if out == 0.0:
        if any(ch in "123456789" for ch in mantissa):
            raise ExpressionError(f"the number {src} underflows to 0 in double precision: "
                                  f"rescale the expression{_where(expr, node)}")
        return Fraction(0)
    if isinstance(value, int):
        return Fraction(value)
    try:     # the literal's exact decimal value: 0.1 is 1/10, not the double nearest it
        return Fraction(src.replace("_", "")) if src else Fraction(value)
    except (ValueError, ZeroDivisionError):
        return Fraction(value)


_ALLOWED = (ast.Expression, ast.Constant, ast.Name, ast.UnaryOp, ast.BinOp, ast.Load,
            ast.UAdd, ast.USub, ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow)


def _check_tree(tree: ast.AST, expr: str):
    nodes = 0
    for node in ast.walk(tree):          # breadth-first and iterative
        nodes += isinstance(node, ast.expr)      # numbers, s and operations
        if nodes > MAX_NODES:
            raise ExpressionError(f"the expression has more than {MAX_NODES} terms and "
                                  "operators: simplify or factor it")
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitXor):
            raise ExpressionError(f"'^' is not a power here: write s**2{_where(expr, node)}")
        if isinstance(node, ast.Name) and node.id != "s":
            raise ExpressionError(f"unknown name {show(node.id, 30)}: the only variable is s"
                                  f"{_where(expr, node)}")
        if isinstance(node, (ast.BinOp, ast.UnaryOp)) and not isinstance(node.op, _ALLOWED):
            raise ExpressionError(f"operator {type(node.op).__name__} is not allowed: use "
                                  f"+ - * / ** only{_where(expr, node)}")
        if not isinstance(node, _ALLOWED):
            raise ExpressionError(f"{type(node).__name__} is not allowed: use numbers, s, "
                                  f"+ - * / ** and parentheses{_where(expr, node)}")


def _apply(node: ast.AST, vals: list, expr: str):
    """Value of ``node`` given the values of its operands (exact Fractions or Rationals)."""
    if isinstance(node, ast.UnaryOp):
        (val,) = vals
        return -val if isinstance(node.op, ast.USub) else val
    left, right = vals
    op = node.op
    try:
        if isinstance(op, ast.Pow):
            if isinstance(right, Rational) or right != int(right) or not 0 <= right <= MAX_POWER:
                raise ExpressionError(f"an exponent must be a whole number from 0 to "
                                      f"{MAX_POWER}{_where(expr, node.right)}")
            out = left ** int(right)
        elif isinstance(op, ast.Div):
            if (isinstance(right, Fraction) and right == 0) or \
                    (isinstance(right, Rational) and right.is_zero):
                raise ExpressionError(f"division by zero (the divisor is identically 0)"
                                      f"{_where(expr, node.right)}")
            out = left / right
        elif isinstance(op, (ast.Add, ast.Sub)):
            out = left + right if isinstance(op, ast.Add) else left - right
        else:
            out = left * right
    except OverflowError:
        out = math.inf
    except ExpressionError as exc:
        msg = str(exc)
        raise ExpressionError(msg if " at column" in msg else msg + _where(expr, node)) from None
    if isinstance(out, Rational) and out.degree > MAX_DEGREE:
        raise ExpressionError(f"the expression expands to degree {out.degree}, above the limit "
                              f"{MAX_DEGREE}: simplify it{_where(expr, node)}")
    if isinstance(out, Fraction):
        from ._exact import MAX_BITS

        try:
            finite = (max(out.numerator.bit_length(), out.denominator.bit_length()) <= MAX_BITS
                      and math.isfinite(float(out)))
        except OverflowError:
            finite = False
        if not finite:
            raise ExpressionError(f"a non-finite number after arithmetic{_where(expr, node)}: "
                                  "use smaller numbers")
    return out


def _evaluate(tree: ast.Expression, expr: str):
    """Post-order walk with an explicit stack (no recursion)."""
    stack = [(tree.body, False)]
    values: list = []
    while stack:
        node, ready = stack.pop()
        if isinstance(node, ast.Constant):
            values.append(_literal(node, expr))
        elif isinstance(node, ast.Name):
            values.append(_S)
        elif not ready:
            stack.append((node, True))
            children = [node.operand] if isinstance(node, ast.UnaryOp) else [node.left,
                                                                              node.right]
            for child in reversed(children):
                stack.append((child, False))
        else:
            k = 1 if isinstance(node, ast.UnaryOp) else 2
            operands = values[-k:]
            del values[-k:]
            values.append(_apply(node, operands, expr))
    (value,) = values
    return value


def parse_rational(expr: str) -> Rational:
    """Parse a rational expression in ``s`` into a :class:`Rational` (no python-control).

    Parameters
    ----------
    expr : str
        Plain arithmetic in ``s``: numbers, ``+ - * /``, whole powers ``**``, parentheses.

    Returns
    -------
    Rational
        The function, coefficients exact.

    Raises
    ------
    ExpressionError
        The text is not a rational function of s, is too large (see the module's bounds),
        or has a number that over- or underflows.

    Examples
    --------
    >>> parse_rational("2/(s*(s+3))").den   # the plant P(s) of Eq. (3)
    array([1., 3., 0.])
    """
    if not isinstance(expr, str):
        raise ExpressionError(f"expected a string expression in s, got {type(expr).__name__}")
    if len(expr) > MAX_LENGTH:
        raise ExpressionError(f"the expression has {len(expr)} characters (limit {MAX_LENGTH})"
                              ": simplify or factor it")
    text = expr.strip()
    if not text:
        raise ExpressionError("empty expression: give a rational function of s, e.g. 2/(s*(s+3))")
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        # one line (callers print the first line of an error): the column, then the fix
        fix = ("multiplication must be explicit: write 2*s, not 2s"
               if "decimal literal" in str(exc.msg) else
               "write a rational function of s with explicit operators, e.g. 2/(s*(s+3))")
        raise ExpressionError(f"cannot parse {show(text)}: {exc.msg} at column "
                              f"{exc.offset or 1}; {fix}") from None
    except (ValueError, RecursionError, MemoryError) as exc:   # e.g. int digit limits
        raise ExpressionError(f"cannot parse the expression ({type(exc).__name__}): "
                              "simplify it") from None
    _check_tree(tree, text)
    value = _evaluate(tree, text)
    if isinstance(value, Fraction):
        value = Rational([value])
    return value


def as_rational(obj, name: str = "transfer function") -> Rational:
    """Accept an expression string, a real number (numpy scalars too), a :class:`Rational`
    or a python-control SISO ``TransferFunction``/``StateSpace``; return a :class:`Rational`.

    Parameters
    ----------
    obj : str, float, Rational, control.TransferFunction or control.StateSpace
        The transfer function.
    name : str
        Its name, for the message (e.g. ``"plant"``).

    Returns
    -------
    Rational
        The function.

    Raises
    ------
    ExpressionError
        ``obj`` is malformed, non-finite, not SISO or not continuous-time.
    NiteTypeError
        ``obj`` is of a type that cannot be a transfer function.
    """
    if isinstance(obj, Rational):
        return obj
    if isinstance(obj, str):
        try:
            return parse_rational(obj)
        except ExpressionError as exc:
            raise ExpressionError(f"{name}: {exc}") from None
    if isinstance(obj, np.ndarray) and obj.ndim == 0:
        obj = obj.item()
    if isinstance(obj, numbers.Real) and not isinstance(obj, (bool, np.bool_)):
        try:
            value = float(obj)
        except OverflowError:
            value = math.inf
        if not math.isfinite(value):
            raise ExpressionError(f"{name}: non-finite gain {show(obj)}: it overflows a "
                                  "double; give a finite number")
        return Rational([value])
    mod = type(obj).__module__ or ""
    if mod.startswith("control"):
        return Rational.from_control(obj, name)
    from .errors import NiteTypeError

    raise NiteTypeError(
        f"{name}: expected an expression string like '2/(s*(s+3))', a number or a "
        f"python-control TransferFunction/StateSpace, got {type(obj).__name__}")


def parse_tf(expr: str):
    """Parse a rational expression in ``s`` into a python-control SISO TransferFunction.

    Parameters
    ----------
    expr : str
        As :func:`parse_rational` takes.

    Returns
    -------
    control.TransferFunction
        The function.

    Examples
    --------
    >>> parse_tf("2/(s*(s+3))")  # the plant P(s) of Eq. (3)
    TransferFunction(array([2.]), array([1., 3., 0.]))
    """
    return parse_rational(expr).tf()


def as_tf(obj, name: str = "transfer function"):
    """:func:`as_rational`, returned as a python-control TransferFunction.

    Parameters
    ----------
    obj : str, float, Rational, control.TransferFunction or control.StateSpace
        The transfer function.
    name : str
        Its name, for the message.

    Returns
    -------
    control.TransferFunction
        The function.
    """
    return as_rational(obj, name).tf()
