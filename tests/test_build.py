import json
import sys

import pytest

from nite.pipeline.build import KERNEL_NAME, ensure_kernel, execute, parse_params
from nite.errors import NiteError


def test_parameters_are_parsed_and_checked():
    assert parse_params("03_theorem", "sigma=0.06 d=0.5") == {"sigma": 0.06, "d": 0.5}
    with pytest.raises(NiteError, match="no parameter 'sigmaa'; valid parameters: .*sigma"):
        parse_params("03_theorem", "sigmaa=0.06")
    with pytest.raises(NiteError, match="is a number"):
        parse_params("03_theorem", "sigma=big")
    with pytest.raises(NiteError, match="NAME=VALUE"):
        parse_params("03_theorem", "sigma")


def test_kernel_is_this_interpreter(tmp_path, monkeypatch):
    monkeypatch.setenv("JUPYTER_PATH", "/somewhere/else")
    name = ensure_kernel(tmp_path)
    spec = json.loads((tmp_path / "kernels" / KERNEL_NAME / "kernel.json").read_text())
    assert name == KERNEL_NAME and spec["argv"][0] == sys.executable
    import os

    assert os.environ["JUPYTER_PATH"].split(os.pathsep)[0] == str(tmp_path)


def test_a_failing_notebook_names_its_cell(tmp_path):
    nbs = tmp_path / "nbs"
    nbs.mkdir()
    nb = {"cells": [
        {"cell_type": "code", "metadata": {"tags": ["parameters"]}, "source": "x = 1",
         "outputs": [], "execution_count": None, "id": "a"},
        {"cell_type": "code", "metadata": {}, "source": "raise ValueError('boom')",
         "outputs": [], "execution_count": None, "id": "b"}],
        "metadata": {"kernelspec": {"name": "python3", "display_name": "p", "language": "python"}},
        "nbformat": 4, "nbformat_minor": 5}
    (nbs / "99_broken.ipynb").write_text(json.dumps(nb))
    good = tmp_path / "out" / "99_broken.ipynb"
    good.parent.mkdir()
    good.write_text("last good")
    with pytest.raises(NiteError, match=r"99_broken failed in cell \d+ .*ValueError: boom"):
        execute("99_broken", out_dir=tmp_path / "out", notebooks_dir=nbs)
    assert good.read_text() == "last good"           # the last good output is untouched


def test_unknown_notebook():
    with pytest.raises(NiteError, match="no notebook '99_nope'; valid: 01_motivation"):
        execute("99_nope")
