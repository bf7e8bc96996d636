"""Every notebook runs (quick mode, through papermill on the standard python3 kernel) and
records every result its reference file checks; notebooks are committed stripped.

Executing all eight is slow (marked); the cheapest notebook, 02_averaging, runs in the fast
set and is compared with its locked quick-mode references, so that ``make test`` checks
real numbers from a real execution."""

import json
import re

import pytest

from nite.pipeline import paths
from nite.pipeline.reference import load_reference, run_checks
from nite.pipeline.results import load_results

NOTEBOOKS = sorted(p.stem for p in paths.NOTEBOOKS.glob("[0-9]*.ipynb"))
#: the cheapest notebook in quick mode: the one `make test` executes
CHEAPEST = "02_averaging"


def _quick_rows(results_dir):
    return run_checks(results_dir, paths.QUICK_REFERENCE)


def _drift(rows) -> list[str]:
    return [f"{r.notebook}.{r.name}: {r.ours} vs {r.reference} ({r.tolerance})" for r in rows
            if r.verdict != "pass"]


def test_the_cheapest_notebook_matches_its_quick_references(tmp_path):
    """make test's real numbers: 02_averaging executed in quick mode, every quick-mode
    reference of it passes (the other notebooks' rows are missing here, not compared)."""
    from nite.pipeline.build import execute

    execute(CHEAPEST, {"quick": True}, out_dir=tmp_path / "executed",
            results_dir=tmp_path / "results", figures_dir=tmp_path / "figures")
    rows = [r for r in _quick_rows(tmp_path / "results") if r.notebook == CHEAPEST]
    assert len(rows) >= 5
    bad = _drift(rows)
    assert not bad, "quick-mode drift:\n" + "\n".join(bad[:20])


def test_there_are_eight_sections_in_reading_order():
    assert NOTEBOOKS == ["01_motivation", "02_averaging", "03_theorem", "04_guidelines",
                         "05_bldc", "06_unstable", "07_mimo", "08_your_loop"]


@pytest.mark.parametrize("nb", NOTEBOOKS)
def test_notebook_is_stripped_and_parameterised(nb):
    data = json.loads((paths.NOTEBOOKS / f"{nb}.ipynb").read_text())
    code = [c for c in data["cells"] if c["cell_type"] == "code"]
    assert all(not c.get("outputs") and not c.get("execution_count") for c in code), \
        f"{nb} is committed with outputs: strip them"
    tagged = [c for c in code if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(tagged) == 1
    src = "".join(tagged[0]["source"])
    for knob in ("quick", "results_dir", "figures_dir"):      # declared: quick: bool = False
        assert re.search(rf"^{knob}(: [^=]+)? = ", src, re.M), knob


@pytest.mark.slow
@pytest.mark.parametrize("nb", NOTEBOOKS)
def test_notebook_runs_and_records_every_referenced_result(quick_build, nb):
    rec = json.loads((quick_build / "results" / f"{nb}.json").read_text())
    assert rec["notebook"] == nb and rec["params"]["quick"] is True
    # nothing that changes from run to run in the compared file (that is in the provenance);
    # the environment that computed it is named (it changes only with the machine)
    assert set(rec) == {"notebook", "params", "results", "figures", "environment"}
    assert rec["environment"]["packages"]["numpy"]
    prov = load_results(quick_build / "results")[nb]["provenance"]
    assert prov["runtime_s"] > 0 and prov["commit"] is not None and prov["date"]
    refs = load_reference().get(nb, {"checks": []})
    names = {c["name"] for c in refs["checks"]}
    for c in refs["checks"]:
        for key in ("value", "less_than", "greater_than"):
            if isinstance(c.get(key), str):
                names.add(c[key])
    missing = names - set(rec["results"])
    assert not missing, f"{nb} does not record {sorted(missing)}"


@pytest.mark.slow
def test_every_figure_is_saved(quick_build):
    figs = {p.stem for p in (quick_build / "figures").glob("*.png")}
    expected = {f"fig{n:02d}" for n in (2, 3, 4, 6, 7, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18,
                                         19, 20, 21, 22, 23)} | {"lmi_frequency",
                                                          "averaging_bandwidth",
                                                          "your_loop_theory",
                                                          "your_loop_simulated"}
    assert expected <= figs
    assert all((quick_build / "figures" / f"{f}.svg").exists() for f in expected)
    for f in expected:                 # and the data each one plots, with its notebook
        data = json.loads((quick_build / "figures" / f"{f}.json").read_text())
        assert data["notebook"] in NOTEBOOKS and data["quick"] is True and data["figure"]
        assert data["series"] and all(len(s["x"]) == len(s["y"]) > 0 for s in data["series"])


@pytest.mark.slow
def test_quick_results_match_their_locked_references(quick_build):
    """Every quick-mode result against data/reference/quick (re-lock with python -m
    tools.accept --quick --results DIR after an intended change)."""
    rows = _quick_rows(quick_build / "results")
    bad = _drift(rows)
    assert not bad, "quick-mode drift:\n" + "\n".join(bad[:20])
    per_nb = {nb: sum(r.notebook == nb for r in rows) for nb in NOTEBOOKS}
    assert all(n > 0 for n in per_nb.values()), per_nb
    assert len(rows) >= 5 * len(NOTEBOOKS)
