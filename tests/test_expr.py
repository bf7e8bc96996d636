import numpy as np
import pytest

from nite.errors import ExpressionError
from nite.expr import as_tf, parse_tf


@pytest.mark.parametrize("expr, num, den", [
    ("2/(s*(s+3))", [2.0], [1.0, 3.0, 0.0]),
    ("1/(0.1*s+1)**2", [1.0], [0.01, 0.2, 1.0]),
    ("(4*s+1)/s", [4.0, 1.0], [1.0, 0.0]),
    ("-3", [-3.0], [1.0]),
    ("0.012*(s+4)/s", [0.012, 0.048], [1.0, 0.0]),
])
def test_parses_rational_expressions(expr, num, den):
    tf = parse_tf(expr)
    n, d = np.trim_zeros(tf.num[0][0], "f"), np.trim_zeros(tf.den[0][0], "f")
    scale = d[0] / den[0]
    np.testing.assert_allclose(n / scale, num, rtol=1e-12)
    np.testing.assert_allclose(d / scale, den, rtol=1e-12)


@pytest.mark.parametrize("expr, fragment", [
    ("2s+1", "write 2*s"),
    ("s^2", "write s**2"),
    ("x+1", "unknown name 'x'"),
    ("__import__('os').system('true')", "not allowed"),
    ("s**0.5", "whole number"),
    ("1/0", "division by zero"),
    ("1/(s-s)", "zero"),
    ("(s+1", "cannot parse"),
    ("", "empty expression"),
    ("s % 2", "not allowed"),
    ("1e400*s", "non-finite"),
])
def test_rejects_bad_expressions_with_a_pointer(expr, fragment):
    with pytest.raises(ExpressionError, match=fragment.replace("*", r"\*").replace("(", r"\(")):
        parse_tf(expr)


def test_never_evaluates_code(tmp_path):
    marker = tmp_path / "pwned"
    with pytest.raises(ExpressionError):
        parse_tf(f"open({str(marker)!r}, 'w')")
    assert not marker.exists()


def test_as_tf_names_the_block():
    with pytest.raises(ExpressionError, match="plant P"):
        as_tf("2s", "plant P")
    with pytest.raises(ExpressionError, match="non-finite"):
        as_tf(float("nan"), "C")
