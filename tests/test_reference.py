import json

import pytest

from nite.errors import NiteError
from nite.pipeline.reference import accept, load_reference, main, run_checks

NB = "00_demo"


def write(tmp, checks, values, params=None, defaults="x = 1\nquick = False\n"):
    ref, res, nbs = tmp / "ref", tmp / "res", tmp / "nbs"
    for d in (ref, res, nbs):
        d.mkdir(exist_ok=True)
    (ref / f"{NB}.json").write_text(json.dumps({"notebook": NB, "checks": checks}))
    (res / f"{NB}.json").write_text(json.dumps({
        "notebook": NB, "params": params or {"x": 1, "quick": False},
        "results": {k: {"value": v} for k, v in values.items()}}))
    nb = {"cells": [{"cell_type": "code", "metadata": {"tags": ["parameters"]},
                     "source": defaults, "outputs": [], "execution_count": None}],
          "metadata": {}, "nbformat": 4, "nbformat_minor": 5}
    (nbs / f"{NB}.ipynb").write_text(json.dumps(nb))
    return ref, res, nbs


PAPER = {"name": "e", "kind": "paper", "value": -0.4506, "abs": 5e-5, "source": "p. 3931"}


def verdicts(tmp, checks, values, **kw):
    ref, res, nbs = write(tmp, checks, values, **kw)
    return [r.verdict for r in run_checks(res, ref, nbs)]


def test_within_tolerance_passes_and_beyond_fails(tmp_path):
    assert verdicts(tmp_path, [PAPER], {"e": -0.45063}) == ["pass"]
    assert verdicts(tmp_path, [PAPER], {"e": -0.4508}) == ["fail"]


def test_check_command_exits_nonzero_on_drift(tmp_path, capsys):
    ref, res, _ = write(tmp_path, [PAPER], {"e": -0.4506})
    assert main(["check", "--results", str(res), "--reference", str(ref)]) == 0
    ref, res, _ = write(tmp_path, [PAPER], {"e": -0.46})
    assert main(["check", "--results", str(res), "--reference", str(ref)]) == 1
    out = capsys.readouterr().out
    assert "Drifted or missing" in out and "FAIL" in out and "-0.46" in out


def test_missing_result_fails(tmp_path):
    assert verdicts(tmp_path, [PAPER], {"other": 1.0}) == ["missing"]


@pytest.mark.parametrize("check, values, verdict", [
    ({"less_than": "g"}, {"e": -0.6, "g": -0.45}, "pass"),
    ({"less_than": "g"}, {"e": -0.4, "g": -0.45}, "fail"),
    ({"greater_than": 1.0}, {"e": 2.0}, "pass"),
    ({"abs_below": 0.01}, {"e": -0.02}, "fail"),
    ({"equals": "marginal"}, {"e": "marginal"}, "pass"),
    ({"value": "g", "abs": 0.01}, {"e": -0.455, "g": -0.45}, "pass"),
])
def test_comparisons(tmp_path, check, values, verdict):
    c = {"name": "e", "kind": "claim", "source": "p. 1", **check}
    assert verdicts(tmp_path, [c], values) == [verdict]


def test_non_default_parameters_make_checks_not_applicable(tmp_path):
    assert verdicts(tmp_path, [PAPER], {"e": 0.0}, params={"x": 2, "quick": False}) == ["n/a"]
    # a result a non-default run does not produce is n/a too, not missing
    assert verdicts(tmp_path, [PAPER], {}, params={"x": 2, "quick": False}) == ["n/a"]


def test_expected_failure_is_reported_and_a_pass_is_drift(tmp_path):
    c = {"name": "e", "kind": "claim", "greater_than": 1.0, "expect": "fail",
         "why": "the emulation leaves it out", "source": "p. 3937"}
    assert verdicts(tmp_path, [c], {"e": 0.5}) == ["not reproduced"]
    assert verdicts(tmp_path, [c], {"e": 2.0}) == ["fail"]


def test_accept_relocks_regression_never_paper(tmp_path):
    reg = {"name": "g", "kind": "regression", "value": 1.0, "rel": 1e-6, "source": "nite"}
    ref, res, nbs = write(tmp_path, [PAPER, reg], {"e": -0.9, "g": 2.0})
    changes = accept(res, ref, nbs)
    assert changes == ["00_demo.g: 1 -> 2"]
    data = json.loads((ref / f"{NB}.json").read_text())
    assert data["checks"][0]["value"] == -0.4506          # paper entry untouched
    assert data["checks"][1]["value"] == 2.0 and "locked" in data["checks"][1]


def test_reference_entries_need_a_source_and_a_comparison(tmp_path):
    write(tmp_path, [{"name": "e", "kind": "paper", "value": 1.0}], {})
    with pytest.raises(NiteError, match="needs a source"):
        load_reference(tmp_path / "ref")
    write(tmp_path, [{"name": "e", "kind": "guess", "value": 1.0, "source": "x"}], {})
    with pytest.raises(NiteError, match="kind must be"):
        load_reference(tmp_path / "ref")


def test_project_reference_files_are_valid():
    refs = load_reference()
    assert set(refs) >= {"01_motivation", "02_averaging", "03_theorem", "04_guidelines",
                         "05_bldc", "06_unstable", "07_mimo"}
    paper = [c for r in refs.values() for c in r["checks"] if c["kind"] == "paper"]
    assert any(c.get("value") == -0.4506 for c in paper)
    assert any(c.get("value") == -0.3059 for c in paper)


def test_selftest_perturbs_paper_values(tmp_path):
    from nite.pipeline.reference import selftest

    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.4506})
    lines = selftest(res, ref, nbs)
    assert lines == ["00_demo.e: +10 x 5e-05 -> fail (as it must)"]
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.47})
    with pytest.raises(NiteError, match="needs passing results"):
        selftest(res, ref, nbs)
