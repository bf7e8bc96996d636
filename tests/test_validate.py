import numpy as np
import pytest

from nite.errors import NiteError, NiteTypeError
from nite.validate import choice, finite_array, flag, integer, like_default, number, show


def test_show_cuts_long_values():
    text = show("x" * 10_000)
    assert len(text) <= 60 and "10002 chars" in text


@pytest.mark.parametrize("value, expect", [(3, 3), (np.int64(3), 3), (64.0, 64)])
def test_integer_accepts_whole_numbers(value, expect):
    assert integer("runs", value) == expect and type(integer("runs", value)) is int


@pytest.mark.parametrize("value, error", [(3.5, NiteTypeError), ("3", NiteTypeError),
                                          (True, NiteTypeError), (-1, NiteError)])
def test_integer_refuses_fractions_strings_bools_and_out_of_range(value, error):
    with pytest.raises(error, match="runs"):
        integer("runs", value, minimum=0)


@pytest.mark.parametrize("value", [np.int64(3), np.float32(0.5), np.array(2.0), 7])
def test_number_accepts_numpy_scalars(value):
    assert number("alpha", value) == float(value)


@pytest.mark.parametrize("value, error, fragment", [
    ("x", NiteTypeError, "alpha must be a number"),
    (float("nan"), NiteError, "finite"),
    (True, NiteTypeError, "must be a number"),
    (-1.0, NiteError, "must be > 0"),
])
def test_number_refuses(value, error, fragment):
    with pytest.raises(error, match=fragment):
        number("alpha", value, positive=True)


def test_flag_choice_finite_array_like_default():
    assert flag("lmi", np.bool_(True)) is True
    with pytest.raises(NiteTypeError):
        flag("lmi", 1)
    with pytest.raises(NiteError, match="noise must be one of gaussian, uniform"):
        choice("noise", "laplace", ("gaussian", "uniform"))
    with pytest.raises(NiteError, match="finite"):
        finite_array("x0", [1.0, np.nan])
    assert like_default("limits", [-2, 2], [-1.0, 1.0]) == [-2.0, 2.0]
    with pytest.raises(NiteTypeError):
        like_default("plant", 3, "2/(s*(s+3))")


def test_show_is_one_line():
    text = show(np.zeros((4, 4, 4)))
    assert "\n" not in text and len(text) <= 60


@pytest.mark.parametrize("value", ["1.0", b"1", True, np.array(["a"]), np.array([1, "a"],
                                                                                  dtype=object)])
def test_finite_array_refuses_what_is_not_real_numbers(value):
    with pytest.raises(NiteTypeError):
        finite_array("x", value)


def test_finite_array_bounds_its_size():
    with pytest.raises(NiteError, match="at most 10"):
        finite_array("x", np.zeros(11), max_size=10)


def test_a_number_too_large_for_a_double_is_one_line():
    """An int of 400 digits (typed into PARAMS or passed from Python) is a NiteError naming
    the parameter, not an OverflowError (which exited 1, the drift code)."""
    import pytest

    from nite.errors import NiteError
    from nite.validate import number

    with pytest.raises(NiteError, match="sigma is too large for a double"):
        number("sigma", 10**400)
