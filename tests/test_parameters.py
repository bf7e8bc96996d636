"""nite.pipeline.parameters: PARAMS text read as data, checked against the parameters cell."""

import json

import pytest

from nite.errors import NiteError, NiteTypeError
from nite.pipeline.parameters import (
    BUILD_PARAMETERS,
    MAX_PARAMS_CHARS,
    check_params,
    notebook_defaults,
    notebook_parameters,
    parse_params,
    science_defaults,
)
from tools.readme import parameter_table, update_readme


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
    ("sigmaa=0.06", NiteError, r"no parameter 'sigmaa' \(did you mean sigma\?\); valid "
     "parameters: .*sigma"),
    ("sigma=__import__('os').system('true')", NiteTypeError, "sigma must be a number"),
    ("sigma=" + "9" * 400, NiteError, "too large for a double"),
    ("points=" + "9" * 400, NiteError, "points has 400 digits"),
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
    # 10 MB is refused on its length, before it is split or read
    with pytest.raises(NiteError, match=f"PARAMS is 10000000 characters; at most "
                                        f"{MAX_PARAMS_CHARS}"):
        parse_params("03_theorem", "sigma=0.1 " * 1_000_000)
    # a whole number no notebook could use, inside a list too
    with pytest.raises(NiteError, match=r"02_averaging: holds\[1\] has 400 digits: a whole "
                                        "number must lie within"):
        parse_params("02_averaging", "holds=[1, " + "9" * 400 + "]")
    # a deeply nested literal within the bound is refused, not a RecursionError
    with pytest.raises(NiteTypeError):
        parse_params("03_theorem", "fig9_sigmas=" + "[" * 1900 + "]" * 1900)


def test_unknown_notebook_and_path_names():
    with pytest.raises(NiteError, match="no notebook"):
        science_defaults("99_nope")
    with pytest.raises(NiteError, match="not a notebook name"):
        notebook_defaults("../data/reference/03_theorem")
    # the output folders are the build's: no value of the user's becomes a path
    with pytest.raises(NiteError, match="figures_dir is set by the build"):
        parse_params("01_motivation", "figures_dir=/etc")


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
    ("runs: int = 2 ** 5", r"runs's default 2 \*\* 5 is not a literal"),
])
def test_a_parameters_cell_whose_default_is_not_its_declared_type_is_refused(tmp_path, cell,
                                                                             match):
    nbs = _with_cell(tmp_path, "99_nb", cell)
    with pytest.raises(NiteError, match=match) as info:
        check_params("99_nb", {}, nbs)
    assert "99_nb" in str(info.value) and "\n" not in str(info.value)


def test_declared_types_check_what_a_user_sets(tmp_path):
    nbs = _with_cell(tmp_path, "99_nb", "from typing import Optional\nruns: int = 32\n"
                                        "sigma: float = 0.1\nwhere: Optional[str] = None")
    assert check_params("99_nb", {"runs": 8.0, "sigma": 1, "where": "tcp://h:1"}, nbs) == \
        {"runs": 8, "sigma": 1.0, "where": "tcp://h:1"}
    with pytest.raises(NiteTypeError, match="99_nb: runs must be a whole number"):
        check_params("99_nb", {"runs": "8"}, nbs)


@pytest.mark.parametrize("cell, line", [
    ("runs: int = 32\nwhere: str | None = None", "where: str | None = None"),
    ("runs: int = 32\nx: int = 1; y: int = 2", "x: int = 1; y: int = 2"),
    ("runs: int = 32  # kappa = C sigma", "runs: int = 32  # kappa = C sigma"),
])
def test_a_line_papermill_cannot_read_is_refused_not_skipped(tmp_path, cell, line):
    """papermill's reading skips such a line silently: its parameter could not be set."""
    nbs = _with_cell(tmp_path, "99_nb", cell)
    with pytest.raises(NiteError, match="papermill cannot read the line") as info:
        check_params("99_nb", {}, nbs)
    assert repr(line)[:40].rstrip("'") in str(info.value) and "\n" not in str(info.value)


def test_every_section_notebook_declares_and_explains_every_parameter():
    from nite.pipeline import paths
    from nite.pipeline.parameters import declared_kinds

    for name in paths.notebook_names():
        params = notebook_parameters(name)
        assert set(declared_kinds(name)) == set(params), name
        for key, p in params.items():
            assert p["type"], (name, key)
            # the comment is the README's "meaning": every science parameter has one
            assert p["build"] or len(p["help"]) > 5, (name, key)


def test_papermill_reads_type_default_and_meaning():
    p = notebook_parameters("08_your_loop")
    assert p["limits"] == {"type": "list[float]", "default": [-1.0, 1.0],
                           "text": "[-1.0, 1.0]", "build": False,
                           "help": "saturation limits alpha < beta (--limits)"}
    assert p["noise"]["type"] == "Noise" and p["noise"]["default"] == "gaussian"
    assert p["dt"]["text"] == "1e-3" and p["dt"]["default"] == 0.001
    assert p["results_dir"]["build"] and p["results_dir"]["default"] is None


def test_the_parameter_tables(tmp_path):
    nbs = _with_cell(tmp_path, "01_a", "from typing import Optional\n"
                                       "sigma: float = 0.04  # noise |n| level\n"
                                       "plant: str = '1/(s+1)'  # P(s)\nquick: bool = False")
    assert parameter_table(nbs).splitlines() == [
        "| notebook | parameter | type | default | meaning |", "|---|---|---|---|---|",
        "| `01_a` | `sigma` | float | `0.04` | noise \\|n\\| level |",
        "|  | `plant` | str | `'1/(s+1)'` | P(s) |"]
    assert parameter_table(nbs, compact=True).splitlines()[2] == \
        "| `01_a` | `sigma=0.04` `plant='1/(s+1)'` |"
    # what the compact table shows is what PARAMS takes
    assert parse_params("01_a", "sigma=0.04 plant='1/(s+1)'", nbs) == \
        {"sigma": 0.04, "plant": "1/(s+1)"}


def test_update_readme_rewrites_only_its_blocks(tmp_path):
    nbs = _with_cell(tmp_path, "01_a", "sigma: float = 0.04  # noise level")
    text = ("# title\n<!-- parameter-names:begin -->\nold\n<!-- parameter-names:end -->\n"
            "middle\n<!-- parameters:begin -->\nstale | rows\n<!-- parameters:end -->\ntail\n")
    new = update_readme(text, nbs)
    assert new == ("# title\n<!-- parameter-names:begin -->\n"
                   f"{parameter_table(nbs, compact=True)}\n<!-- parameter-names:end -->\n"
                   "middle\n<!-- parameters:begin -->\n"
                   f"{parameter_table(nbs)}\n<!-- parameters:end -->\ntail\n")
    assert update_readme(new, nbs) == new
    for broken in (text.replace("<!-- parameters:end -->", ""),
                   text + "<!-- parameters:begin -->\n"):
        with pytest.raises(NiteError, match="needs one <!-- parameters:begin --> line"):
            update_readme(broken, nbs)


def test_the_readme_command(tmp_path, capsys, monkeypatch):
    """It writes the checkout's own README.md only (no path is taken from the command line);
    a README that is missing or no regular file is one line, exit 2, in bounded time."""
    import os

    from nite.pipeline import paths
    from tools.readme import main

    monkeypatch.setattr(paths, "ROOT", tmp_path)
    readme = tmp_path / "README.md"
    readme.write_text("<!-- parameter-names:begin -->\n<!-- parameter-names:end -->\n"
                      "<!-- parameters:begin -->\n<!-- parameters:end -->\n")
    assert main(["--check"]) == 1
    assert main(["--readme"]) == 0
    assert "| `03_theorem` | `r` | float | `1.0` | constant reference |" in readme.read_text()
    assert main(["--check"]) == 0
    assert not list(tmp_path.glob(".*.tmp"))
    with pytest.raises(SystemExit):
        main(["--check", str(readme)])                  # no path argument
    capsys.readouterr()
    readme.unlink()
    os.mkfifo(readme)                                   # neither waited on nor read
    assert main(["--check"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    readme.unlink()
    assert main(["--check"]) == 2


@pytest.mark.parametrize("content, match", [
    ("{not json", "is not a notebook"),
    (json.dumps({"cells": [], "metadata": {}, "nbformat": 4, "nbformat_minor": 5}),
     "has no cell tagged 'parameters'"),
    (json.dumps({"cells": [{"cell_type": "code", "metadata": {"tags": ["parameters"]},
                            "source": "x: int = 1", "outputs": [], "execution_count": None,
                            "id": "c0"}], "metadata": {}, "nbformat": 4, "nbformat_minor": 5}),
     "papermill cannot read it .*No kernel name found.*give the notebook a python kernelspec"),
])
def test_a_notebook_papermill_cannot_read_is_one_line(tmp_path, content, match):
    (tmp_path / "99_nb.ipynb").write_text(content)
    with pytest.raises(NiteError, match=match) as info:
        notebook_defaults("99_nb", tmp_path)
    assert "\n" not in str(info.value)


def test_parameter_names_agree_with_papermill_and_do_not_load_it():
    import subprocess
    import sys

    from nite.pipeline.parameters import notebook_defaults, parameter_names

    for nb in NOTEBOOKS_FOR_NAMES:
        assert parameter_names(nb) == list(notebook_defaults(nb))
    probe = ("import sys; from nite.pipeline.parameters import parameter_names; "
             "parameter_names('03_theorem'); print('papermill' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"


NOTEBOOKS_FOR_NAMES = ["01_motivation", "02_averaging", "03_theorem", "04_guidelines",
                       "05_bldc", "06_unstable", "07_mimo", "08_your_loop"]
