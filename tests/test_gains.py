import math

import control
import pytest

from nite.errors import LoopError
from nite.expr import parse_tf
from nite.gains import dc_gain, hf_gain, origin_poles, relative_degree


@pytest.mark.parametrize("expr, dc, hf, rd", [
    ("2/(s*(s+3))", math.inf, 0.0, 2),       # a pole at the origin is an infinite dc gain
    ("(3*s+2)/(s*(s-1))", -math.inf, 0.0, 1),  # sign of the limit s -> 0+
    ("(4*s+1)/s", math.inf, 4.0, 0),
    ("s*(s+4)/(0.1*s+1)**2", 0.0, 100.0, 0),
    ("2/((s+1)*(s+3))", 2 / 3, 0.0, 2),
    ("4", 4.0, 4.0, 0),
])
def test_exact_limits(expr, dc, hf, rd):
    tf = parse_tf(expr)
    assert dc_gain(tf) == pytest.approx(dc, rel=1e-12)
    assert hf_gain(tf) == pytest.approx(hf, rel=1e-12)
    assert relative_degree(tf) == rd


def test_cancelling_origin_factors():
    tf = control.tf([1, 0], [1, 0]) * parse_tf("3/(s+1)")
    assert dc_gain(tf) == pytest.approx(3.0)
    assert origin_poles(tf) == 0


def test_improper_has_no_hf_gain():
    with pytest.raises(LoopError, match="improper"):
        hf_gain(parse_tf("s**2/(s+1)"), "W")
