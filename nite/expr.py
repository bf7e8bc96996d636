"""A safe parser for transfer-function expressions such as ``"2/(s*(s+3))"``.

The expression is parsed by :func:`ast.parse` and walked node by node; only
numbers, the variable ``s``, ``+ - * / **`` and parentheses are accepted.
Nothing is ever passed to :func:`eval`.
"""

from __future__ import annotations

import ast
import math

import control

from .errors import ExpressionError

__all__ = ["parse_tf", "as_tf"]

_MAX_POWER = 32
_S = control.tf("s")


def _where(expr: str, node: ast.AST) -> str:
    col = getattr(node, "col_offset", None)
    if col is None:
        return ""
    return f" at column {col + 1}:\n    {expr}\n    {' ' * col}^"


def _number(value, expr: str, node: ast.AST) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ExpressionError(
            f"only numbers and the variable s are allowed, got {value!r}{_where(expr, node)}"
        )
    if not math.isfinite(value):
        raise ExpressionError(f"non-finite number {value!r}{_where(expr, node)}")
    return float(value)


def _eval(node: ast.AST, expr: str):
    """Evaluate one node to a float or a control.TransferFunction."""
    if isinstance(node, ast.Expression):
        return _eval(node.body, expr)
    if isinstance(node, ast.Constant):
        return _number(node.value, expr, node)
    if isinstance(node, ast.Name):
        if node.id != "s":
            raise ExpressionError(
                f"unknown name {node.id!r}: the only variable is s{_where(expr, node)}"
            )
        return _S
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
        val = _eval(node.operand, expr)
        return -val if isinstance(node.op, ast.USub) else val
    if isinstance(node, ast.BinOp):
        if isinstance(node.op, ast.BitXor):
            raise ExpressionError(f"'^' is not a power here: write s**2{_where(expr, node)}")
        if not isinstance(node.op, (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow)):
            raise ExpressionError(
                f"operator {type(node.op).__name__} is not allowed: use + - * / ** only"
                f"{_where(expr, node)}"
            )
        left = _eval(node.left, expr)
        right = _eval(node.right, expr)
        if isinstance(node.op, ast.Pow):
            if not isinstance(right, float) or right != int(right) or not 0 <= right <= _MAX_POWER:
                raise ExpressionError(
                    f"an exponent must be a whole number from 0 to {_MAX_POWER}"
                    f"{_where(expr, node.right)}"
                )
            n = int(right)
            if isinstance(left, float):
                return left**n
            out = control.tf([1.0], [1.0])
            for _ in range(n):
                out = out * left
            return out
        if isinstance(node.op, ast.Div) and isinstance(right, float) and right == 0.0:
            raise ExpressionError(f"division by zero{_where(expr, node.right)}")
        if isinstance(node.op, ast.Add):
            return left + right
        if isinstance(node.op, ast.Sub):
            return left - right
        if isinstance(node.op, ast.Mult):
            return left * right
        if isinstance(right, float):
            return left * (1.0 / right)
        if not any(right.num[0][0]):
            raise ExpressionError(
                f"division by an expression that is zero{_where(expr, node.right)}")
        if isinstance(left, float):
            left = control.tf([left], [1.0])
        return left / right
    raise ExpressionError(
        f"{type(node).__name__} is not allowed: use numbers, s, + - * / ** and parentheses"
        f"{_where(expr, node)}"
    )


def parse_tf(expr: str) -> control.TransferFunction:
    """Parse a rational expression in ``s`` into a SISO transfer function.

    >>> parse_tf("2/(s*(s+3))")  # the plant P(s) of Eq. (3)
    TransferFunction(array([2.]), array([1., 3., 0.]))
    """
    if not isinstance(expr, str):
        raise ExpressionError(f"expected a string expression in s, got {type(expr).__name__}")
    text = expr.strip()
    if not text:
        raise ExpressionError("empty expression: give a rational function of s, e.g. 2/(s*(s+3))")
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        col = (exc.offset or 1) - 1
        hint = (
            " (multiplication must be explicit: write 2*s, not 2s)"
            if "decimal literal" in str(exc.msg)
            else ""
        )
        raise ExpressionError(
            f"cannot parse {text!r}: {exc.msg}{hint} at column {col + 1}:\n    {text}\n"
            f"    {' ' * col}^"
        ) from None
    value = _eval(tree, text)
    if isinstance(value, float):
        value = control.tf([value], [1.0])
    num, den = value.num[0][0], value.den[0][0]
    if not (all(math.isfinite(c) for c in num) and all(math.isfinite(c) for c in den)):
        raise ExpressionError(f"{text!r} has a non-finite coefficient after expansion")
    if not any(den):
        raise ExpressionError(f"{text!r} has a zero denominator")
    return value


def as_tf(obj, name: str = "transfer function") -> control.TransferFunction:
    """Accept a string, a number, or a python-control SISO system; return a TransferFunction."""
    if isinstance(obj, str):
        try:
            return parse_tf(obj)
        except ExpressionError as exc:
            raise ExpressionError(f"{name}: {exc}") from None
    if isinstance(obj, (int, float)) and not isinstance(obj, bool):
        if not math.isfinite(obj):
            raise ExpressionError(f"{name}: non-finite gain {obj!r}")
        return control.tf([float(obj)], [1.0])
    if isinstance(obj, control.StateSpace):
        obj = control.ss2tf(obj)
    if isinstance(obj, control.TransferFunction):
        if obj.ninputs != 1 or obj.noutputs != 1:
            raise ExpressionError(f"{name} must be SISO, got {obj.noutputs}x{obj.ninputs}")
        if not obj.isctime():
            raise ExpressionError(f"{name} must be a continuous-time system (dt=0)")
        coeffs = list(obj.num[0][0]) + list(obj.den[0][0])
        if not all(math.isfinite(float(c)) for c in coeffs):
            raise ExpressionError(f"{name} has a non-finite coefficient: {obj}")
        return obj
    raise ExpressionError(
        f"{name}: expected an expression string like '2/(s*(s+3))' or a control.TransferFunction,"
        f" got {type(obj).__name__}"
    )
