"""nite.pipeline.parameters: PARAMS text read as data, checked against the parameters cell."""

import json

import pytest

from nite.errors import NiteError, NiteTypeError
from nite.pipeline.parameters import (
    BUILD_PARAMETERS,
    MAX_PARAMS_CHARS,
    check_params,
    notebook_defaults,
    parse_params,
    science_defaults,
)


def test_science_parameters_are_parsed_as_literals():
    assert parse_params("03_theorem", "sigma=0.06 d=0.5") == {"sigma": 0.06, "d": 0.5}
    assert parse_params("03_theorem", "fig9_sigmas='[0.01, 0.02]' points=10") == \
        {"fig9_sigmas": [0.01, 0.02], "points": 10}
    assert parse_params("03_theorem", "") == {}


def test_an_int_for_a_float_default_becomes_a_float_and_a_whole_float_an_int():
    out = parse_params("03_theorem", "sigma=1 points=40.0")
    assert out == {"sigma": 1.0, "points": 40}
    assert type(out["sigma"]) is float and type(out["points"]) is int


def test_a_string_default_takes_the_text_as_typed():
    # unquoted, an expression is text; quoted, the quotes are shell quoting
    assert parse_params("05_bldc", "plant=1/(s+1)") == {"plant": "1/(s+1)"}
    assert parse_params("05_bldc", "plant='22800/(s*(0.03*s+1))'") == \
        {"plant": "22800/(s*(0.03*s+1))"}
    # a string that looks like a command stays a string: nothing runs it
    assert parse_params("05_bldc", "plant='$(touch x); `id`'") == {"plant": "$(touch x); `id`"}


@pytest.mark.parametrize("text, error, match", [
    ("sigma=True", NiteTypeError, "sigma must be a number, got True"),
    ("sigma=big", NiteTypeError, "sigma must be a number"),
    ("sigma=1e999", NiteError, "finite"),
    ("points=3.5", NiteTypeError, "whole number"),
    ("show_uniform=1", NiteTypeError, "True or False"),
    ("fig9_sigmas=0.1", NiteTypeError, r"must be a list \(list\[float\]\)"),
    ("fig9_sigmas='[0.1, \"a\"]'", NiteTypeError, r"fig9_sigmas\[1\] must be a number"),
    ("sigmaa=0.06", NiteError, "no parameter 'sigmaa'; valid parameters: .*sigma"),
    ("sigma", NiteError, "NAME=VALUE"),
    ("$(shell touch x)", NiteError, "NAME=VALUE"),
    ("sigma=1 sigma=2", NiteError, "twice"),
    ("sigma='0.1", NiteError, "cannot be read"),
])
def test_bad_values_are_refused_in_one_line(text, error, match):
    with pytest.raises(error, match=match) as info:
        parse_params("03_theorem", text)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", BUILD_PARAMETERS)
def test_build_parameters_are_not_settable(name):
    with pytest.raises(NiteError, match=f"{name} is set by the build"):
        parse_params("03_theorem", f"{name}=../data/reference")
    with pytest.raises(NiteError, match=f"{name} is set by the build"):
        check_params("03_theorem", {name: "x"})


def test_input_is_bounded():
    with pytest.raises(NiteError, match=f"at most {MAX_PARAMS_CHARS}"):
        parse_params("03_theorem", "sigma=" + "1" * MAX_PARAMS_CHARS)
    # a deeply nested literal within the bound is refused, not a RecursionError
    with pytest.raises(NiteTypeError):
        parse_params("03_theorem", "fig9_sigmas=" + "[" * 1900 + "]" * 1900)


def test_unknown_notebook_and_path_names():
    with pytest.raises(NiteError, match="no notebook"):
        science_defaults("99_nope")
    with pytest.raises(NiteError, match="not a notebook name"):
        notebook_defaults("../data/reference/03_theorem")


def test_science_defaults_exclude_the_build_parameters():
    d = science_defaults("03_theorem")
    assert not set(BUILD_PARAMETERS) & set(d)
    assert d["sigma"] == 0.04 and d["fig9_sigmas"] == [0.01, 0.04, 0.06]


def test_a_list_typed_with_spaces_is_one_item():
    # PARAMS="limits=[-1, 1]": the shell-like split gives 'limits=[-1,' and '1]'
    assert parse_params("08_your_loop", "limits=[-1, 1]") == {"limits": [-1.0, 1.0]}
    assert parse_params("08_your_loop", "limits=[ -2 ,  2 ] sigma=0.1") == \
        {"limits": [-2.0, 2.0], "sigma": 0.1}
    assert parse_params("03_theorem", "mc_ds=[0.1, 0.2, 0.3] points=10") == \
        {"mc_ds": [0.1, 0.2, 0.3], "points": 10}
    with pytest.raises(NiteError, match="NAME=VALUE"):      # not inside a bracket
        parse_params("08_your_loop", "sigma=0.1 1]")
    with pytest.raises(NiteTypeError, match="limits must be a list"):
        parse_params("08_your_loop", "limits=[-1, sigma=0.1")


def test_an_enumerated_parameter_takes_only_the_librarys_choices():
    from nite.noise import KINDS

    assert parse_params("08_your_loop", "noise=uniform") == {"noise": "uniform"}
    for bad in ("'gaussiän'", "Gaussian", "none", "1"):
        with pytest.raises(NiteError, match=f"noise must be one of {', '.join(KINDS)}"):
            parse_params("08_your_loop", f"noise={bad}")


def _with_cell(tmp_path, name, cell):
    from notebook_factory import notebook

    (tmp_path / f"{name}.ipynb").write_text(json.dumps(notebook(["pass"], cell)))
    return tmp_path


@pytest.mark.parametrize("cell, match", [
    ('runs: int = "32"\nquick: bool = False', r"runs must be a whole number, got '32' "
     r"\(declared runs: int\)"),
    ('runs = "32"\nquick: bool = False', "runs has no declared type"),
    ("runs: int = 32\nnoise: Noise = 'gaussiän'", "noise must be one of gaussian, uniform"),
    ("xs: list[float] = [1.0, 'a']", r"xs\[1\] must be a number"),
    ("x: dict = {}", "the type 'dict' cannot be checked"),
])
def test_a_parameters_cell_whose_default_is_not_its_declared_type_is_refused(tmp_path, cell,
                                                                             match):
    nbs = _with_cell(tmp_path, "99_nb", cell)
    with pytest.raises(NiteError, match=match) as info:
        check_params("99_nb", {}, nbs)
    assert "99_nb" in str(info.value) and "\n" not in str(info.value)


def test_declared_types_check_what_a_user_sets(tmp_path):
    nbs = _with_cell(tmp_path, "99_nb", "runs: int = 32\nsigma: float = 0.1\n"
                                        "where: str | None = None")
    assert check_params("99_nb", {"runs": 8.0, "sigma": 1, "where": "tcp://h:1"}, nbs) == \
        {"runs": 8, "sigma": 1.0, "where": "tcp://h:1"}
    with pytest.raises(NiteTypeError, match="99_nb: runs must be a whole number"):
        check_params("99_nb", {"runs": "8"}, nbs)


def test_every_section_notebook_declares_every_parameter():
    from nite.pipeline import paths
    from nite.pipeline.parameters import declared_kinds

    for name in paths.notebook_names():
        assert set(declared_kinds(name)) == set(notebook_defaults(name)), name
        # ... in the forms papermill reads (else it warns "Passed unknown parameter")
        from papermill.translators import PythonTranslator

        cell = next(c for c in json.loads(paths.notebook_path(name).read_text())["cells"]
                    if "parameters" in c["metadata"].get("tags", []))
        seen = {p.name for p in PythonTranslator.inspect({"source": "".join(cell["source"])})}
        assert seen == set(notebook_defaults(name)), name
