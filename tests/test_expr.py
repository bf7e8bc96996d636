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


# ---- hostile inputs: each is refused with one ExpressionError, in bounded time ----------
from nite.expr import MAX_DEGREE, Rational, as_rational, parse_rational  # noqa: E402


@pytest.mark.parametrize("expr, fragment", [
    ("1e-400/(s+1)", "underflows to 0"),
    ("1" * 500, "a number of 500 characters"),
    ("9" * 5000, "characters (limit 2000)"),
    ("+".join(["s"] * 30000), "characters (limit 2000)"),
    ("*".join(["s"] * 600), "more than 1000 terms"),
    ("((0.1*s+1)**32)**32", f"degree 1024, above the limit {MAX_DEGREE}"),
    ("(s+1)**32*(s+1)**32*(s+1)", "above the limit"),
    ("s**33", "whole number from 0 to 32"),
    ("2**-1", "whole number from 0 to 32"),
    ("10.0**400", "whole number"),
    ("(1e200*s)*(1e200*s)", "overflowed"),
    ("(" * 300 + "s" + ")" * 300, "too many nested parentheses"),
    ("1/(0.1+0.2-0.3)", "division by zero"),
    ("s.real", "Attribute is not allowed"),
    ("[s]", "List is not allowed"),
])
def test_hostile_expressions_are_refused(expr, fragment):
    with pytest.raises(ExpressionError, match=re_escape(fragment)) as info:
        parse_rational(expr)
    assert len(str(info.value)) < 400          # never echoes kilobytes back


def re_escape(text):
    import re

    return re.escape(text)


def test_a_long_sum_is_evaluated_without_recursion():
    """A left-nested sum 400 deep: the walk is iterative, no RecursionError."""
    r = parse_rational("+".join(["s"] * 400))
    np.testing.assert_array_equal(r.num, [400.0, 0.0])


def test_zero_and_cancelling_expressions_are_zero():
    assert parse_rational("(s-s)/(s+1)").is_zero
    assert parse_rational("0.1+0.2-0.3").is_zero          # round-off of a cancellation
    assert not parse_rational("1e-300/(s+1)").is_zero      # a tiny gain is not zero


def test_rational_keeps_common_factors_and_evaluates():
    r = parse_rational("(s-1)/((s-1)*(s+2))")
    np.testing.assert_allclose(r.den, [1.0, 1.0, -2.0])
    assert r(1j) == pytest.approx(1 / (1j + 2))
    assert r.text() == "(s - 1) / (s^2 + s - 2)"


def test_as_rational_accepts_python_control_and_numpy_scalars():
    import control

    assert as_rational(np.int64(3)).num.tolist() == [3.0]
    assert as_rational(np.float32(0.5)).num.tolist() == [0.5]
    ss = control.ss(control.tf([2.0], [1.0, 3.0, 0.0]))
    r = as_rational(ss, "P")
    assert r(2j) == pytest.approx(2 / ((2j) ** 2 + 3 * 2j))
    assert isinstance(as_rational(control.tf([1], [1, 1])), Rational)
    with pytest.raises(ExpressionError, match="continuous-time"):
        as_rational(control.tf([1], [1, 1], 0.1), "Q")


@pytest.mark.parametrize("bad", [[1, 2], {"s": 1}, b"s", None, True])
def test_as_rational_refuses_other_types(bad):
    from nite.errors import NiteTypeError

    with pytest.raises(NiteTypeError, match="expected an expression string"):
        as_rational(bad, "plant P")


def test_ss_is_python_controls_realization_bit_for_bit():
    """Rational.ss() is the canonical form control.ss(tf) makes (scipy's tf2ss), to the bit:
    constants, proper and strictly proper functions, coefficients over six decades."""
    import control

    rng = np.random.default_rng(3)
    cases = [parse_rational(e) for e in ("4", "2/(s*(s+3))", "1/(0.1*s+1)**2", "0*s + 5",
                                         "(s**2+4*s)/(0.01*s**2+0.2*s+1)", "3/(2*s+1)",
                                         "0/(s+1)", "0*s/(s-1)", "-2/(-3*s+1)")]
    for _ in range(200):
        n = int(rng.integers(1, 7))
        num = rng.normal(size=int(rng.integers(1, n + 2))) * 10.0 ** rng.uniform(-3, 3)
        cases.append(Rational(num, rng.normal(size=n + 1) * 10.0 ** rng.uniform(-3, 3)))
    for r in cases:
        ref = control.ss(r.tf())
        for mine, theirs in zip(r.ss(), (ref.A, ref.B, ref.C, ref.D), strict=True):
            theirs = np.asarray(theirs, dtype=float)
            assert mine.shape == theirs.shape and np.array_equal(mine, theirs), r.text()


def test_ss_keeps_a_tiny_leading_numerator_coefficient_scipy_drops():
    """scipy's tf2ss trims |num_i / den_0| <= 1e-14 as badly conditioned; ss() keeps it
    (the one documented difference from control.ss)."""
    import control
    from scipy.signal import BadCoefficients

    r = parse_rational("(1e-15*s+1)/(s+1)")
    with pytest.warns(BadCoefficients):
        theirs = np.asarray(control.ss(r.tf()).D)[0, 0]
    assert r.ss()[3][0, 0] == 1e-15 and theirs == 0.0


def test_ss_of_an_improper_function_is_refused():
    with pytest.raises(ExpressionError, match="improper"):
        parse_rational("s**2/(s+1)").ss()
