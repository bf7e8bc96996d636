import json
import math
import re
import subprocess

import pytest

from nite.errors import NiteError
from nite.pipeline import paths
from nite.pipeline.reference import (
    ReferenceError,
    load_reference,
    run_checks,
    verdict_exit_code,
)
from nite.pipeline.reference.__main__ import main
from tools.accept import accept, accept_quick, lock_figure
from tools.selftest import HOSTILE, _hostile_files, selftest

NB = "00_demo"
FIG = {"figure": "Demo", "name": "demo", "notebook": NB, "quick": False,
       "series": [{"id": "0/0: theory", "label": "theory", "axes": "", "kind": "curve",
                   "x": [0.0, 1.0, 2.0], "y": [1.0, 2.0, 3.0]}]}


def write(tmp, checks, values, params=None, defaults="x = 1\nquick = False\n", fig=True):
    """A one-notebook project: reference (numbers and one locked figure), results, figure
    data and the notebook's parameters cell."""
    ref, res, nbs, figs = tmp / "ref", tmp / "res", tmp / "nbs", tmp / "figures"
    for d in (ref, res, nbs, figs, ref / "figures"):
        d.mkdir(exist_ok=True)
    (ref / f"{NB}.json").write_text(json.dumps({"notebook": NB, "checks": checks}))
    (res / f"{NB}.json").write_text(json.dumps({
        "notebook": NB, "params": params or {"x": 1, "quick": False},
        "results": {k: {"value": v} for k, v in values.items()}}))
    nb = {"cells": [{"cell_type": "code", "id": "p", "metadata": {"tags": ["parameters"]},
                     "source": defaults, "outputs": [], "execution_count": None}],
          "metadata": {"kernelspec": {"name": "python3", "language": "python",
                                      "display_name": "Python 3"}},
          "nbformat": 4, "nbformat_minor": 5}
    (nbs / f"{NB}.ipynb").write_text(json.dumps(nb))
    if fig:
        (figs / "demo.json").write_text(json.dumps(FIG))
        (ref / "figures" / "demo.json").write_text(json.dumps(lock_figure(FIG)))
    return ref, res, nbs


PAPER = {"name": "e", "kind": "paper", "value": -0.4506, "abs": 5e-5, "source": "p. 3931"}


def verdicts(tmp, checks, values, **kw):
    ref, res, nbs = write(tmp, checks, values, **kw)
    return [r.verdict for r in run_checks(res, ref, nbs)]


def cli(ref, res, nbs, *extra):
    return main(["check", "--results", str(res), "--reference", str(ref), "--notebooks",
                 str(nbs), *extra])


def test_within_tolerance_passes_and_beyond_fails(tmp_path):
    assert verdicts(tmp_path, [PAPER], {"e": -0.45063}) == ["pass"]
    assert verdicts(tmp_path, [PAPER], {"e": -0.4508}) == ["fail"]


def test_check_command_exits_nonzero_on_drift(tmp_path, capsys):
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.4506})
    assert cli(ref, res, nbs) == 0
    out = capsys.readouterr().out
    assert "of 1 number checks and 1 curve checks" in out and "2 passed, 0 failed" in out
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.46})
    assert cli(ref, res, nbs) == 1
    out = capsys.readouterr().out
    assert "Drifted or missing" in out and "FAIL" in out and "-0.46" in out


def test_the_gate_fails_when_results_claim_other_parameters(tmp_path, capsys):
    """Results that say they came from non-default parameters (a make section, quick mode,
    or a hand-edited file) verify nothing: make check fails instead of counting their
    drifted values as n/a (found by the hostile test: mc_runs=65 and a drifted headline
    value passed)."""
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.40}, params={"x": 2, "quick": False})
    assert cli(ref, res, nbs) == 1
    assert "were not applied" in capsys.readouterr().err
    assert cli(ref, res, nbs, "--allow-na") == 0      # a human looking at a section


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


def test_quick_references_apply_to_quick_runs_only(tmp_path):
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.4506}, params={"x": 1, "quick": True})
    data = json.loads((ref / f"{NB}.json").read_text())
    (ref / f"{NB}.json").write_text(json.dumps({**data, "mode": "quick"}))
    assert [r.verdict for r in run_checks(res, ref, nbs)] == ["pass"]
    (res / f"{NB}.json").write_text(json.dumps({"notebook": NB, "params": {"x": 1},
                                                "results": {"e": {"value": -0.4506}}}))
    assert [r.verdict for r in run_checks(res, ref, nbs)] == ["n/a"]


def test_expected_failure_is_reported_and_a_pass_is_drift(tmp_path):
    c = {"name": "e", "kind": "claim", "greater_than": 1.0, "expect": "fail",
         "why": "the emulation leaves it out", "source": "p. 3937"}
    assert verdicts(tmp_path, [c], {"e": 0.5}) == ["not reproduced"]
    assert verdicts(tmp_path, [c], {"e": 2.0}) == ["fail"]


# ---- §1: a drift check that cannot pass by checking nothing -------------------------------

@pytest.mark.parametrize("what", sorted(HOSTILE))
def test_every_hostile_reference_is_refused_with_one_line_naming_file_entry_and_fix(
        tmp_path, capsys, what):
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.4506})
    _hostile_files(ref, NB, HOSTILE[what])
    with pytest.raises(ReferenceError) as exc:
        load_reference(ref, nbs)
    msg = str(exc.value)
    assert "\n" not in msg and "fix" in msg
    if HOSTILE[what] is not None:
        assert f"{NB}.json" in msg
    if what not in ("empty object", "no checks", "missing folder", "check that is not an object"):
        assert "checks[0]" in msg                     # the entry is named
    assert cli(ref, res, nbs) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert len(captured.err.strip().splitlines()) == 1 and captured.err.startswith("check: error")


@pytest.mark.parametrize("text, problem", [
    ('{"notebook": "00_demo", "checks": [{"name": "e", "kind": "paper", "value": 1e999, '
     '"abs": 1, "source": "p. 1"}]}', "non-finite number 1e999"),
    ('{"notebook": "00_demo", "checks": [{"name": "e", "kind": "paper", "value": -Infinity, '
     '"abs": 1, "source": "p. 1"}]}', "non-finite number -Infinity"),
    ('{"notebook": "00_demo", "checks": [{"name": "e", "kind": "paper", "value": 1, '
     '"abs": 1, "source": "p. 1", "tolerence": 2}]}', "tolerence"),
    ('{"notebook": "00_demo", "checks": [{"name": "e", "kind": "paper", "value": 1, '
     '"abs": 1, "source": "p. 1", "expect": "pass"}]}', "expect"),
    ('{"notebook": "other", "checks": [{"name": "e", "kind": "paper", "value": 1, '
     '"abs": 1, "source": "p. 1"}]}', "notebook is 'other'"),
    ('[1, 2', "not valid JSON"),
    ('{"notebook": "00_demo", "checks": [{"name": "e", "kind": "paper", "value": 1, '
     '"abs": ' + "1" * 5000 + ', "source": "p. 1"}]}', "holds a number JSON cannot read"),
    ('{"notebook": "00_demo"}\udcff', "not UTF-8 text"),
    ('[' * 100000 + ']' * 100000, "00_demo.json"),
])
def test_more_hostile_references(tmp_path, text, problem):
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.4506})
    (ref / f"{NB}.json").write_bytes(text.encode("utf-8", "surrogateescape"))
    with pytest.raises(ReferenceError, match=re.escape(problem)):
        load_reference(ref, nbs)


def test_a_notebook_without_a_reference_file_and_a_file_without_a_notebook(tmp_path):
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.4506})
    (nbs / "01_new.ipynb").write_text((nbs / f"{NB}.ipynb").read_text())
    with pytest.raises(ReferenceError, match="notebook 01_new has no reference file"):
        load_reference(ref, nbs)
    (nbs / "01_new.ipynb").unlink()
    (ref / "02_gone.json").write_text((ref / f"{NB}.json").read_text())
    with pytest.raises(ReferenceError, match="no notebook 02_gone.ipynb"):
        load_reference(ref, nbs)


def test_figure_references_are_validated_too(tmp_path, capsys):
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.4506})
    p = ref / "figures" / "demo.json"
    data = json.loads(p.read_text())
    data["series"][0]["tolerance"]["rel"] = -1
    p.write_text(json.dumps(data))
    assert cli(ref, res, nbs) == 2
    err = capsys.readouterr().err
    assert "demo.json" in err and "series[0]" in err and "fix" in err
    p.unlink()
    assert cli(ref, res, nbs) == 2                         # a folder of no figure references
    assert "no figure references" in capsys.readouterr().err


def test_zero_checks_is_a_failure():
    from nite.pipeline.reference import Check

    assert verdict_exit_code([]) == 1
    ok = Check("n", "e", "paper", 1.0, "1", "±0", 0.0, "pass", "p. 1")
    assert verdict_exit_code([ok]) == 0
    assert verdict_exit_code([ok, Check("n", "f", "paper", None, "", "", None, "missing",
                                        "p. 1")]) == 1


# ---- accept --------------------------------------------------------------------------------

def test_accept_relocks_regression_never_paper(tmp_path):
    reg = {"name": "g", "kind": "regression", "value": 1.0, "rel": 1e-6, "source": "nite"}
    ref, res, nbs = write(tmp_path, [PAPER, reg], {"e": -0.45063, "g": 2.0})
    changes = accept(res, ref, nbs, require_clean=False)
    assert changes[0] == "00_demo.g: 1 -> 2 (moved +1, tolerance ±1e-06)"
    data = json.loads((ref / f"{NB}.json").read_text())
    assert data["checks"][0]["value"] == -0.4506          # paper entry untouched
    assert data["checks"][1]["value"] == 2.0 and "locked" in data["checks"][1]


ENV = {"python": "3.11.7", "packages": {"numpy": "2.4.5", "scipy": "1.17.1"},
       "cpu": {"model": "Intel Xeon"},
       "numpy_simd": {"baseline": ["X86_V2"], "dispatched": ["X86_V3", "AVX512_SKX"]},
       "blas": [{"package": "numpy", "internal_api": "openblas", "version": "0.3.30",
                 "architecture": "SkylakeX", "threading_layer": "pthreads",
                 "num_threads": 2}],
       "numba": {"cpu_name": "skylake-avx512", "from": "host"}, "env": {}}


def _with_environment(res, env):
    p = res / f"{NB}.json"
    rec = json.loads(p.read_text())
    rec["environment"] = env
    p.write_text(json.dumps(rec))


def test_accept_stamps_each_lock_with_the_environment_of_the_results_it_locks(tmp_path):
    """The environment comes from the results record being locked (never the process that
    runs accept); a record without one gives a stamp without one, and such a file loads."""
    reg = {"name": "g", "kind": "regression", "value": 1.0, "rel": 1e-6, "source": "nite"}
    ref, res, nbs = write(tmp_path, [PAPER, reg], {"e": -0.4506, "g": 2.0})
    accept(res, ref, nbs, require_clean=False)
    stamp = json.loads((ref / f"{NB}.json").read_text())["checks"][1]["locked"]
    # an older record (no environment); require_clean=False names no commit
    assert set(stamp) == {"date", "commit"} and stamp["commit"] is None
    assert load_reference(ref, nbs)
    _with_environment(res, ENV)
    r = json.loads((res / f"{NB}.json").read_text())
    r["results"]["g"]["value"] = 3.0
    (res / f"{NB}.json").write_text(json.dumps(r))
    moved = {**FIG, "series": [{**FIG["series"][0], "y": [1.0, 2.5, 3.0]}]}
    (tmp_path / "figures" / "demo.json").write_text(json.dumps(moved))
    accept(res, ref, nbs, require_clean=False)
    assert json.loads((ref / f"{NB}.json").read_text())["checks"][1]["locked"][
        "environment"] == ENV
    assert json.loads((ref / "figures" / "demo.json").read_text())["locked"][
        "environment"] == ENV
    assert load_reference(ref, nbs)                                 # the schema takes it
    quick = tmp_path / "quick"
    r["params"]["quick"] = True
    (res / f"{NB}.json").write_text(json.dumps(r))
    accept_quick(res, quick, nbs, require_clean=False)
    data = json.loads((quick / f"{NB}.json").read_text())
    assert all(c["locked"]["environment"] == ENV for c in data["checks"])


def test_an_environment_of_the_wrong_shape_in_a_lock_is_refused(tmp_path):
    reg = {"name": "g", "kind": "regression", "value": 1.0, "rel": 1e-6, "source": "nite",
           "locked": {"date": "2026-01-01", "commit": None, "environment": {"python": 3}}}
    ref, _, nbs = write(tmp_path, [reg], {"g": 1.0})
    with pytest.raises(ReferenceError, match=r"checks\[0\] \('g'\)\.locked\.environment"):
        load_reference(ref, nbs)


def _drifted(tmp_path, locked_env, results_env):
    stamp = {"date": "2026-01-01", "commit": "abc", "dirty": False}
    if locked_env is not None:
        stamp["environment"] = locked_env
    reg = {"name": "g", "kind": "regression", "value": 1.0, "rel": 1e-6, "source": "nite",
           "locked": stamp}
    ref, res, nbs = write(tmp_path, [PAPER, reg], {"e": -0.4506, "g": 1.5})
    if results_env is not None:
        _with_environment(res, results_env)
    return ref, res, nbs


def test_a_failed_check_says_how_the_environment_differs_from_the_locks(tmp_path, capsys):
    now = json.loads(json.dumps(ENV))
    now["packages"]["numpy"] = "2.4.6"
    now["numpy_simd"]["dispatched"] = ["X86_V3"]
    now["blas"][0]["architecture"] = "Haswell"
    assert cli(*_drifted(tmp_path, ENV, now)) == 1
    out = capsys.readouterr().out
    assert ("00_demo: environment differs from the lock's: locked on numpy 2.4.5 with "
            "AVX512_SKX, OpenBLAS 0.3.30 SkylakeX 2 threads; this run: numpy 2.4.6 with "
            "X86_V3, OpenBLAS 0.3.30 Haswell 2 threads") in out


def test_a_failed_check_in_the_locks_environment_says_it_is_no_platform_difference(
        tmp_path, capsys):
    assert cli(*_drifted(tmp_path, ENV, {**ENV, "cpu": {"model": "AMD EPYC"}})) == 1
    assert ("00_demo: same environment as the lock in everything that can move a number, so "
            "the drift is no platform difference") in capsys.readouterr().out


def test_a_failed_check_whose_lock_records_no_environment_says_so(tmp_path, capsys):
    assert cli(*_drifted(tmp_path, None, ENV)) == 1
    assert ("00_demo: the lock records no environment; re-lock with make accept to record "
            "one") in capsys.readouterr().out
    assert cli(*_drifted(tmp_path, ENV, None)) == 1
    assert "00_demo: its results record no environment" in capsys.readouterr().out


def test_a_passing_check_prints_no_environment(tmp_path, capsys):
    ref, res, nbs = _drifted(tmp_path, ENV, {**ENV, "python": "3.12.0"})
    r = json.loads((res / f"{NB}.json").read_text())
    r["results"]["g"]["value"] = 1.0
    (res / f"{NB}.json").write_text(json.dumps(r))
    assert cli(ref, res, nbs) == 0
    assert "Environment" not in capsys.readouterr().out


def test_accept_says_which_curve_moved(tmp_path):
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.4506})
    moved = {**FIG, "series": [{**FIG["series"][0], "y": [1.0, 2.5, 3.0]}]}
    (tmp_path / "figures" / "demo.json").write_text(json.dumps(moved))
    changes = accept(res, ref, nbs, require_clean=False)
    assert changes[:-1] == ["figure demo, 0/0: theory: moved at x = 1: 2.5 (was 2, tolerance "
                            "±3e-06 (rel 1e-06))"]
    assert changes[-1].startswith("accept: 1 moved beyond their tolerance and re-locked")
    assert json.loads((ref / "figures" / "demo.json").read_text())["series"][0]["y"][1] == 2.5
    assert accept(res, ref, nbs, require_clean=False)[:-1] == []


def _git(root, *args):
    subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True,
                   env={"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "PATH": "/usr/bin:/bin",
                        "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t",
                        "HOME": str(root)})


def test_accept_refuses_a_dirty_tree_and_results_of_a_dirty_tree(tmp_path, capsys):
    reg = {"name": "g", "kind": "regression", "value": 1.0, "rel": 1e-6, "source": "nite"}
    ref, res, nbs = write(tmp_path, [reg], {"g": 2.0})
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", "ref", "nbs")
    _git(tmp_path, "commit", "-q", "-m", "x")
    (ref / f"{NB}.json").write_text((ref / f"{NB}.json").read_text() + " ")     # dirty
    with pytest.raises(ReferenceError, match="uncommitted changes.*commit or discard"):
        accept(res, ref, nbs, root=tmp_path)
    _git(tmp_path, "commit", "-q", "-am", "y")
    (res / f"{NB}.provenance.json").write_text(json.dumps({"dirty": True, "commit": "abc"}))
    with pytest.raises(ReferenceError, match="computed from a dirty tree"):
        accept(res, ref, nbs, root=tmp_path)
    # lost or unreadable provenance: nothing tells which code computed the results
    for broken in (None, '{"dirty": tru', '{"dirty": false}', "[1]"):
        prov = res / f"{NB}.provenance.json"
        prov.unlink() if broken is None else prov.write_text(broken)
        with pytest.raises(ReferenceError, match="no provenance naming the clean commit"):
            accept(res, ref, nbs, root=tmp_path)
    (res / f"{NB}.provenance.json").write_text(json.dumps({"dirty": False, "commit": "abc"}))
    assert accept(res, ref, nbs, root=tmp_path)[0] == "00_demo.g: 1 -> 2 (moved +1, tolerance " \
                                                      "±1e-06)"
    # the lock names the commit that computed the numbers, not the checkout's HEAD
    assert json.loads((ref / f"{NB}.json").read_text())["checks"][0]["locked"]["commit"] == "abc"
    # the command line has no way round it: main() exits 2 with one line on a dirty tree
    assert "--allow-dirty" not in json.dumps(main.__doc__)


def test_accept_refuses_a_mistyped_folder_and_a_bad_quick_file(tmp_path, capsys):
    """A figure folder that does not exist would take every figure as new, unchecked; a
    quick reference file that cannot be read or is no reference is one line, exit 2."""
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.4506})
    from tools.accept import main as accept_main

    with pytest.raises(ReferenceError, match="no figure reference folder"):
        accept(res, ref, nbs, figure_reference_dir=tmp_path / "no" / "such", require_clean=False)
    assert not (tmp_path / "no").exists()
    quick = tmp_path / "quick"
    quick.mkdir()
    (tmp_path / "q").mkdir()
    _, qres, _ = write(tmp_path / "q", [PAPER], {"e": -0.45}, params={"x": 1, "quick": True})
    for bad, problem in (('{"checks": [', "not valid JSON"), ("[1, 2]", "is not of type")):
        (quick / f"{NB}.json").write_text(bad)
        with pytest.raises(ReferenceError, match=problem) as exc:
            accept_quick(qres, quick, nbs, require_clean=False)
        assert "\n" not in str(exc.value)
    # a bad file found after a good one: the good one is not written first
    nb2 = "01_later"
    (nbs / f"{nb2}.ipynb").write_text((nbs / f"{NB}.ipynb").read_text())
    (qres / f"{nb2}.json").write_text((qres / f"{NB}.json").read_text().replace(NB, nb2))
    (quick / f"{NB}.json").unlink()
    (quick / f"{nb2}.json").write_text("[1, 2]")
    with pytest.raises(ReferenceError, match=f"{nb2}.json"):
        accept_quick(qres, quick, nbs, require_clean=False)
    assert not (quick / f"{NB}.json").exists()
    with pytest.raises(ReferenceError, match="cannot make the folder"):
        accept_quick(qres, tmp_path / "no" / "such", nbs, require_clean=False)
    assert accept_main(["--quick", "--results", str(qres), "--reference", str(quick)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_accept_quick_locks_every_recorded_value_and_check_then_passes(tmp_path):
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.45, "s": "marginal", "b": True,
                                              "l": [1, 2]},
                          params={"x": 1, "quick": True})
    quick = tmp_path / "quick"
    changes = accept_quick(res, quick, nbs, require_clean=False)
    assert sorted(changes[:-1]) == ["quick/00_demo.b: new -> True",
                                    "quick/00_demo.e: new -> -0.45",
                                    "quick/00_demo.s: new -> marginal"]
    data = json.loads((quick / f"{NB}.json").read_text())
    assert data["mode"] == "quick"
    assert all(c["source"] == "regression, quick mode" and c["kind"] == "regression"
               for c in data["checks"])
    rows = run_checks(res, quick, nbs)
    assert [r.verdict for r in rows] == ["pass"] * 3
    r = json.loads((res / f"{NB}.json").read_text())
    r["results"]["e"]["value"] = -0.4501
    (res / f"{NB}.json").write_text(json.dumps(r))
    assert [r.verdict for r in run_checks(res, quick, nbs)] == ["fail", "pass", "pass"]
    assert accept_quick(res, quick, nbs, require_clean=False)[:-1] == [
        "quick/00_demo.e: -0.45 -> -0.4501 (moved -0.0001, tolerance ±4.51e-07)"]
    with pytest.raises(ReferenceError, match="not run in quick mode"):
        accept_quick(*write(tmp_path, [PAPER], {"e": 1.0})[1:2], quick, nbs,
                     require_clean=False)


# ---- F7: a finite tolerance that cannot fail is refused like an infinite one ---------------

@pytest.mark.parametrize("edit", [
    ('"abs": 5e-05', '"abs": 1e308'),
    ('"abs": 5e-05', '"rel": 1e300'),
    ('"value": -0.4506,\n      "abs": 5e-05', '"abs_below": 1e300'),
])
def test_the_breakers_absurd_tolerances_on_the_real_headline_check_are_refused(tmp_path, edit):
    import shutil

    ref = tmp_path / "reference"
    shutil.copytree(paths.REFERENCE, ref, ignore=shutil.ignore_patterns("figures", "quick"))
    p = ref / "03_theorem.json"
    text = p.read_text()
    assert edit[0] in text
    p.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(ReferenceError, match=r"03_theorem.json: checks\[0\] \('e_ss_d0.4_s0.04'\)"
                       r".*fix: ") as exc:
        load_reference(ref)
    assert "\n" not in str(exc.value)


def test_tolerance_bounds_edges(tmp_path):
    ok = {"name": "e", "kind": "paper", "value": -0.4506, "abs": 0.25, "source": "p. 1"}
    assert verdicts(tmp_path, [ok], {"e": -0.4506}) == ["pass"]        # 0.25 x max(|v|, 1)
    with pytest.raises(ReferenceError, match="exceeds 0.25"):
        verdicts(tmp_path, [dict(ok, abs=0.2501)], {"e": -0.4506})
    big = dict(ok, value=100.0, abs=24.0, rel=0.01)                       # 24 + 1 <= 25
    assert verdicts(tmp_path, [big], {"e": 100.0}) == ["pass"]
    with pytest.raises(ReferenceError, match="exceeds 25"):
        verdicts(tmp_path, [dict(big, abs=24.5)], {"e": 100.0})
    # abs_below on the file's scale: 0.25 x 53.34 with a 53.34 rpm check beside it
    rpm = dict(ok, name="rpm", value=53.34, abs=0.01)
    near0 = {"name": "z", "kind": "claim", "abs_below": 13.0, "source": "p. 1"}
    assert verdicts(tmp_path, [rpm, near0], {"rpm": 53.34, "z": 0.6}) == ["pass", "pass"]
    with pytest.raises(ReferenceError, match=r"checks\[0\] \('z'\): abs_below 13"):
        verdicts(tmp_path, [near0], {"z": 0.6})


def test_a_named_operand_gets_the_same_bound_when_the_check_runs(tmp_path, capsys):
    c = {"name": "e", "kind": "theory", "value": "g", "abs": 1e300, "source": "nite"}
    with pytest.raises(ReferenceError, match=r"00_demo.json: checks entry 'e' \(against g = "
                       r"-0.45\): tolerance .* exceeds 0.25"):
        verdicts(tmp_path, [c], {"e": 3.0, "g": -0.45})
    ref, res, nbs = write(tmp_path, [c], {"e": 3.0, "g": -0.45})
    assert cli(ref, res, nbs) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert verdicts(tmp_path, [dict(c, abs=0.01)], {"e": -0.455, "g": -0.45}) == ["pass"]


def test_the_same_check_twice_is_refused_but_two_claims_on_one_result_are_not(tmp_path):
    with pytest.raises(ReferenceError, match=r"checks\[1\] \('e'\) repeats checks\[0\]"):
        verdicts(tmp_path, [PAPER, PAPER], {"e": -0.4506})
    a = {"name": "g", "kind": "claim", "greater_than": 0.1, "source": "p. 1"}
    b = dict(a, greater_than="e")
    assert verdicts(tmp_path, [a, b], {"g": 0.2, "e": 0.15}) == ["pass", "pass"]


def test_every_file_of_the_project_meets_the_tolerance_bounds():
    from nite.pipeline.reference import load_figure_reference

    assert load_reference(paths.REFERENCE)
    assert load_reference(paths.QUICK_REFERENCE)
    assert load_figure_reference(paths.FIGURE_REFERENCE)


# ---- selftest ------------------------------------------------------------------------------

def test_selftest_refuses_hostile_references_mutates_every_check_and_moves_curves(tmp_path):
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.4506})
    lines = selftest(res, ref, nbs, real_changes=False)
    from tools.selftest import FIGURE_HOSTILE

    assert len([ln for ln in lines if ": refused -- " in ln]) == len(HOSTILE) + len(FIGURE_HOSTILE)
    assert "00_demo.e (paper, checks[0]): +10 x 5e-05 -> fail (as it must)" in lines
    assert "figure demo, 0/0: theory: point 1 moved by 10 tolerances -> fail (as it must)" in lines
    assert lines[-1] == ("selftest: 2 checks mutated and caught, of 2 loaded (1 number checks, "
                         "1 curve checks); none skipped")
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.47})
    with pytest.raises(NiteError, match="needs passing results"):
        selftest(res, ref, nbs, real_changes=False)


#: one check of every comparison and kind, and a documented failure: each must be mutated
#: and caught (issue 17: the selftest mutated only paper values, 60 of 230 checks)
EVERY_KIND = [
    PAPER,
    {"name": "u", "kind": "claim", "less_than": "e", "source": "Fig. 4, p. 3925"},
    {"name": "z", "kind": "claim", "abs_below": 0.001, "source": "p. 3924"},
    {"name": "g", "kind": "claim", "greater_than": 0.1, "source": "p. 3927"},
    {"name": "t", "kind": "theory", "value": "e", "abs": 0.01, "source": "nite"},
    {"name": "f", "kind": "regression", "equals": True, "source": "nite"},
    {"name": "v", "kind": "regression", "equals": "marginal", "source": "nite"},
    {"name": "k", "kind": "regression", "value": 104.0, "rel": 1e-12, "source": "nite"},
    {"name": "q", "kind": "claim", "greater_than": 1.0, "source": "Fig. 15, p. 3937",
     "expect": "fail", "why": "the sensor's bias"},
]
EVERY_VALUE = {"e": -0.45063, "u": -0.62, "z": 1e-13, "g": 0.42, "t": -0.452, "f": True,
               "v": "marginal", "k": 104.0, "q": 0.65}


def test_selftest_mutates_every_number_check_and_every_curve_and_counts_them(tmp_path):
    ref, res, nbs = write(tmp_path, EVERY_KIND, EVERY_VALUE)
    lines = selftest(res, ref, nbs, real_changes=False)
    caught = [ln for ln in lines if ln.endswith("-> fail (as it must)")]
    assert len(caught) == len(EVERY_KIND) + 1                    # every number check, 1 curve
    for c in EVERY_KIND:
        assert any(ln.startswith(f"00_demo.{c['name']} ({c['kind']}") for ln in caught), c
    assert "00_demo.u (claim, checks[1]): mirrored across its bound -0.45063 (now -0.28126)" \
           " -> fail (as it must)" in caught
    assert "00_demo.q (claim, checks[8]): mirrored across its bound 1 (now 1.35) -> fail (as " \
           "it must)" in caught                  # a documented failure made to pass is drift
    assert lines[-1] == ("selftest: 10 checks mutated and caught, of 10 loaded (9 number "
                         "checks, 1 curve checks); none skipped")


def test_selftest_fails_when_a_mutated_check_does_not_fail(tmp_path, monkeypatch):
    import tools.selftest as R

    ref, res, nbs = write(tmp_path, EVERY_KIND, EVERY_VALUE)
    monkeypatch.setattr(R, "_mutation", lambda c, values: (values[c["name"]]["value"], "none"))
    with pytest.raises(NiteError, match=r"00_demo.e \(paper, checks\[0\]\) mutated \(none\) "
                       r"did not fail: pass; a check that cannot fail is a defect"):
        selftest(res, ref, nbs, real_changes=False)


# ---- issue 17: a reference must be able to fail --------------------------------------------

def _real(tmp_path, nb, edit):
    import shutil

    ref = tmp_path / "reference"
    shutil.copytree(paths.REFERENCE, ref, ignore=shutil.ignore_patterns("figures", "quick"))
    p = ref / f"{nb}.json"
    data = json.loads(p.read_text())
    edit(data)
    p.write_text(json.dumps(data, indent=2))
    return ref


def _named(data, name):
    return next(c for c in data["checks"] if c["name"] == name)


def test_the_attack_a_paper_check_that_names_itself_is_refused(tmp_path, capsys):
    """Before: passed check with diff +0, and the selftest silently skipped it."""
    ref = _real(tmp_path, "03_theorem",
                lambda d: _named(d, "e_ss_d0.4_s0.04").update(value="e_ss_d0.4_s0.04"))
    with pytest.raises(ReferenceError) as exc:
        load_reference(ref)
    msg = str(exc.value)
    assert "03_theorem.json: checks[0] ('e_ss_d0.4_s0.04'): compares 'e_ss_d0.4_s0.04' with " \
           "itself: it passes (or fails) whatever the notebook computes; fix: compare with a " \
           "number" in msg
    assert "\n" not in msg
    assert main(["check", "--reference", str(ref)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@pytest.mark.parametrize("checks, problem", [
    ([{"name": "p", "kind": "claim", "greater_than": "p_lo", "source": "p. 1"}],
     "compares 'p' with 'p_lo', a statistic derived from the same result 'p'"),
    ([{"name": "p_hi", "kind": "claim", "greater_than": "p_lo", "source": "p. 1"}],
     "compares 'p_hi' with 'p_lo', a statistic derived from the same result 'p'"),
    ([{"name": "p", "kind": "theory", "value": "p_stderr", "abs": 0.1, "source": "nite"}],
     "a statistic derived from the same result 'p'"),
    ([{"name": "a", "kind": "theory", "value": "b", "abs": 0.01, "source": "nite"},
      {"name": "b", "kind": "theory", "value": "a", "abs": 0.01, "source": "nite"}],
     "compares 'a' with itself through the chain a -> b -> a"),
    ([{"name": "a", "kind": "theory", "value": "b", "abs": 0.01, "source": "nite"},
      {"name": "b", "kind": "claim", "less_than": "c", "source": "p. 1"},
      {"name": "c", "kind": "claim", "greater_than": "a_hi", "source": "p. 1"}],
     "compares 'a' with itself through the chain a -> b -> c -> a_hi"),
])
def test_a_check_against_a_value_derived_from_itself_is_refused(tmp_path, checks, problem):
    vals = {"p": 1.0, "p_lo": 0.9, "p_hi": 1.1, "p_stderr": 0.05, "a": 1.0, "a_hi": 1.2,
            "b": 1.0, "c": 2.0}
    with pytest.raises(ReferenceError, match=re.escape(problem)) as exc:
        verdicts(tmp_path, checks, vals)
    assert "fix: compare with a number" in str(exc.value) and "\n" not in str(exc.value)


def test_independent_results_may_be_compared_by_name(tmp_path):
    """The project's own comparisons by name stay: other results (05_bldc's P error at 8.5 V
    above the one at 7 V, each with its own _lo/_hi), a chain that does not come back."""
    checks = [{"name": "p_8_lo", "kind": "claim", "greater_than": "p_7_hi", "source": "p. 1"},
              {"name": "s", "kind": "claim", "value": "a", "abs": 0.01, "source": "p. 1"},
              {"name": "a", "kind": "theory", "value": "t", "abs": 0.001, "source": "nite"}]
    assert verdicts(tmp_path, checks, {"p_8_lo": 9.3, "p_7_hi": 2.5, "s": 0.45, "a": 0.451,
                                       "t": 0.4512}) == ["pass"] * 3


def test_the_attack_a_bound_that_no_result_can_violate_is_refused(tmp_path):
    """Before: greater_than -1e300 passed, and inflated the file's scale so that abs_below
    1e299 beside it was accepted."""
    ref = _real(tmp_path, "03_theorem", lambda d: _named(d, "lmi_margin").update(
        greater_than=-1e300))
    with pytest.raises(ReferenceError, match=r"checks\[2\] \('lmi_margin'\): \|greater_than\| "
                       r"= 1e\+300 exceeds 104 \(the file's scale.*fix: give at most 104"):
        load_reference(ref)

    def both(d):
        _named(d, "lmi_margin").update(greater_than=-1e300)
        _named(d, "mc_max_dev_fig9").update(abs_below=1e299)

    ref = _real(tmp_path / "2", "03_theorem", both)
    with pytest.raises(ReferenceError, match=r"1e\+300 exceeds 104 \(the file's scale"):
        load_reference(ref)
    ref = _real(tmp_path / "3", "03_theorem",
                lambda d: _named(d, "mc_max_dev_fig9").update(abs_below=1e299))
    with pytest.raises(ReferenceError, match=r"abs_below 1e\+299 exceeds 26 \(0.25 x the file's "
                       r"scale, max\(1, largest \|number\| it locks\) = 104\)"):
        load_reference(ref)


def test_the_files_scale_comes_from_locked_values_never_from_bounds(tmp_path):
    from nite.pipeline.reference.data import _file_scale

    bounds = [{"name": "a", "kind": "claim", "greater_than": -1e300, "source": "p. 1"},
              {"name": "b", "kind": "claim", "less_than": 1e6, "source": "p. 1"},
              {"name": "c", "kind": "claim", "abs_below": 1e299, "source": "p. 1"}]
    assert _file_scale(bounds) == 1.0
    assert _file_scale([*bounds, PAPER, {"name": "k", "kind": "regression", "value": -104.0,
                                         "rel": 1e-6, "source": "nite"}]) == 104.0
    near0 = {"name": "z", "kind": "claim", "abs_below": 0.3, "source": "p. 1"}
    with pytest.raises(ReferenceError, match=r"checks\[1\] \('z'\): abs_below 0.3 exceeds 0.25"):
        verdicts(tmp_path, [dict(bounds[0], greater_than=-1.0), near0], {"a": 0.5, "z": 0.1})
    # a bound on the file's scale is a claim that can fail: |bound| <= max(1, scale)
    g = {"name": "g", "kind": "claim", "greater_than": -1.0, "source": "p. 1"}
    assert verdicts(tmp_path, [g], {"g": -0.5}) == ["pass"]
    assert verdicts(tmp_path, [g], {"g": -1.5}) == ["fail"]
    with pytest.raises(ReferenceError, match=r"\|greater_than\| = 1.01 exceeds 1 "):
        verdicts(tmp_path, [dict(g, greater_than=-1.01)], {"g": -0.5})


# ---- issue 17: make accept tells the truth ------------------------------------------------

STAMP = {"date": "2026-01-01", "commit": "c0ffee", "dirty": False}


def test_accept_relocks_what_moved_beyond_its_tolerance_and_counts_last_place_changes(tmp_path):
    """Before: 19 changes printed, 12 of them `-0.452787 -> -0.452787` and re-locked with a
    new date and commit; the one real move lost among them."""
    regs = [{"name": f"r{i}", "kind": "regression", "value": -0.452787, "rel": 1e-6,
             "source": "nite", "locked": STAMP} for i in range(3)]
    moved = {"name": "uniform_e_ss", "kind": "regression", "value": -0.620533, "rel": 1e-6,
             "source": "nite", "locked": STAMP}
    values = {"e": -0.4506, "r0": -0.452787 * (1 + 1e-12), "r1": -0.452787 + 1e-16,
              "r2": -0.452787, "uniform_e_ss": -0.622334}
    ref, res, nbs = write(tmp_path, [PAPER, *regs, moved], values)
    before = json.loads((ref / f"{NB}.json").read_text())
    lines = accept(res, ref, nbs, require_clean=False)
    assert lines == ["00_demo.uniform_e_ss: -0.620533 -> -0.622334 (moved -0.0018, tolerance "
                     "±6.21e-07)",
                     "accept: 1 moved beyond their tolerance and re-locked (listed above); 2 "
                     "changed within their tolerance (last-place changes, counted, not "
                     "re-locked: each lock keeps its value, date and commit)"]
    after = json.loads((ref / f"{NB}.json").read_text())
    assert after["checks"][1:4] == before["checks"][1:4]            # value, date, commit kept
    assert after["checks"][4]["value"] == -0.622334 and after["checks"][4]["locked"] != STAMP
    assert [r.verdict for r in run_checks(res, ref, nbs)] == ["pass"] * 5


def test_moved_values_are_shown_with_the_digits_that_tell_them_apart(tmp_path):
    reg = {"name": "g", "kind": "regression", "value": -0.4527871, "rel": 1e-9,
           "source": "nite"}
    ref, res, nbs = write(tmp_path, [reg], {"g": -0.4527874})
    assert accept(res, ref, nbs, require_clean=False)[0] == \
        "00_demo.g: -0.4527871 -> -0.4527874 (moved -3e-07, tolerance ±4.53e-10)"


@pytest.mark.parametrize("values, said", [
    ({"e": -0.9, "g": 2.0}, "00_demo.e (paper, FAIL: -0.9 against -0.4506)"),
    ({"g": 2.0}, "00_demo.e (paper, MISSING)"),
    ({"e": -0.4506}, "00_demo.g (regression, MISSING)"),
])
def test_accept_refuses_while_a_paper_claim_or_theory_check_fails_or_any_is_missing(
        tmp_path, capsys, values, said):
    """Before: accept exited 0 without saying that a paper check was MISSING."""
    reg = {"name": "g", "kind": "regression", "value": 1.0, "rel": 1e-6, "source": "nite"}
    ref, res, nbs = write(tmp_path, [PAPER, reg], values)
    before = (ref / f"{NB}.json").read_text()
    with pytest.raises(ReferenceError, match=re.escape(said)) as exc:
        accept(res, ref, nbs, require_clean=False)
    assert "accept: refused: 1 checks fail or are missing that accept does not re-lock" in \
        str(exc.value) and "fix: make them pass first" in str(exc.value)
    assert (ref / f"{NB}.json").read_text() == before                # nothing written
    for c in ({"name": "c", "kind": "claim", "less_than": 0.1, "source": "p. 1"},
              {"name": "c", "kind": "theory", "value": "g", "abs": 0.01, "source": "nite"}):
        ref, res, nbs = write(tmp_path, [c, reg], {"c": 0.5, "g": 2.0})
        with pytest.raises(ReferenceError, match=f"00_demo.c \\({c['kind']}, FAIL"):
            accept(res, ref, nbs, require_clean=False)


def test_accept_cannot_write_a_dirty_lock_and_the_schema_refuses_one(tmp_path, capsys):
    from tools.accept import lock_stamp as _lock_stamp

    with pytest.raises(ReferenceError, match="refusing to stamp a lock from a dirty tree"):
        _lock_stamp({"commit": "abc", "dirty": True})
    assert _lock_stamp({"commit": "abc", "dirty": False})["dirty"] is False
    reg = {"name": "g", "kind": "regression", "value": 1.0, "rel": 1e-6, "source": "nite"}
    ref, res, nbs = write(tmp_path, [reg], {"g": 2.0})
    accept(res, ref, nbs, require_clean=False)              # the tests' way: names no commit
    assert "dirty" not in json.loads((ref / f"{NB}.json").read_text())["checks"][0]["locked"]
    accept_quick(*write(tmp_path, [reg], {"g": 3.0}, params={"x": 1, "quick": True})[1:2],
                 tmp_path / "quick", nbs, require_clean=False)
    assert '"dirty": true' not in (tmp_path / "quick" / f"{NB}.json").read_text()
    dirty = dict(reg, locked={"date": "2026-01-01", "commit": "abc", "dirty": True})
    ref, res, nbs = write(tmp_path, [dirty], {"g": 1.0})
    with pytest.raises(ReferenceError, match=r"checks\[0\] \('g'\)\.locked\.dirty: is true, "
                       r"must be false; fix: write \"dirty\": false"):
        load_reference(ref, nbs)
    assert cli(ref, res, nbs) == 2


def test_no_committed_lock_says_dirty():
    hits = [str(p) for p in paths.REFERENCE.rglob("*.json") if '"dirty": true' in p.read_text()]
    assert hits == []


def test_accept_quick_keeps_last_place_changes_and_hand_set_tolerances(tmp_path):
    params = {"x": 1, "quick": True}
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.45, "m": -8.5e-10}, params=params)
    quick = tmp_path / "quick"
    accept_quick(res, quick, nbs, require_clean=False)
    p = quick / f"{NB}.json"
    data = json.loads(p.read_text())
    m = next(c for c in data["checks"] if c["name"] == "m")
    m.pop("rel")
    m["abs"] = 1e-7                                          # hand-set: the solver's tolerance
    m["locked"] = STAMP
    next(c for c in data["checks"] if c["name"] == "e")["locked"] = STAMP
    p.write_text(json.dumps(data, indent=2))
    before = p.read_text()
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.45 * (1 + 1e-9), "m": -8.6e-10},
                          params=params)
    lines = accept_quick(res, quick, nbs, require_clean=False)
    assert lines == ["accept --quick: 0 moved beyond their tolerance and re-locked; 2 changed "
                     "within their tolerance (last-place changes, counted, not re-locked: each "
                     "lock keeps its value, date and commit)"]
    assert p.read_text() == before
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.46, "m": -3e-7}, params=params)
    lines = accept_quick(res, quick, nbs, require_clean=False)
    assert lines[:2] == ["quick/00_demo.e: -0.45 -> -0.46 (moved -0.01, tolerance ±4.51e-07)",
                         "quick/00_demo.m: -8.5e-10 -> -3e-07 (moved -2.99e-07, tolerance "
                         "±1e-07)"]
    m = next(c for c in json.loads(p.read_text())["checks"] if c["name"] == "m")
    assert m["abs"] == 1e-7 and "rel" not in m and m["value"] == -3e-7


def test_drift_exits_1_and_bad_reference_data_2_through_python(tmp_path, capsys):
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.4506})
    assert cli(ref, res, nbs) == 0
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.46})
    assert cli(ref, res, nbs) == 1
    ref, res, nbs = write(tmp_path, [dict(PAPER, value="e")], {"e": -0.46})
    assert cli(ref, res, nbs) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


# ---- the project's own reference data ------------------------------------------------------

#: the paper: J. Franklin Inst. 356 (2019) 3922-3947, Eqs. (1)-(23), Figs. 1-23
PAGES, EQUATIONS, FIGURES = range(3922, 3948), range(1, 24), range(1, 24)
CITATION = re.compile(r"\bp\. ?(\d+)|Eqs?\. ?\(?(\d+)|Figs?\. ?(\d+)|Remark \d|Section \d")


def _project_checks():
    return [(nb, c) for nb, r in load_reference().items() for c in r["checks"]]


def test_project_reference_files_pass_the_schema():
    refs = load_reference()                 # validates every file (raises on the first error)
    assert set(refs) == {p.stem for p in paths.NOTEBOOKS.glob("[0-9]*.ipynb")}
    assert sum(len(r["checks"]) for r in refs.values()) >= 80


def test_project_paper_entries_cite_a_page_equation_or_figure_of_the_paper():
    for nb, c in _project_checks():
        if c["kind"] not in ("paper", "claim") or c["source"].startswith(("nite", "digest:")):
            continue
        cites = CITATION.findall(c["source"])
        assert cites, f"{nb}.{c['name']}: source {c['source']!r} names no page or equation"
        for page, eq, fig in cites:
            assert not page or int(page) in PAGES, f"{nb}.{c['name']}: p. {page} is not in " \
                                                   "the paper (pp. 3922-3947)"
            assert not eq or int(eq) in EQUATIONS, f"{nb}.{c['name']}: no Eq. ({eq})"
            assert not fig or int(fig) in FIGURES, f"{nb}.{c['name']}: no Fig. {fig}"
    paper = [c for _, c in _project_checks() if c["kind"] == "paper"]
    assert all("Na, Jo & Eun (2019)" in c["source"] or "p. 39" in c["source"] for c in paper)


def test_project_paper_values_are_the_numbers_their_quotes_state():
    """Where a paper entry quotes the paper's text with a number, the locked value is that
    number (so a typo in either is caught)."""
    checked = 0
    for nb, c in _project_checks():
        if c["kind"] != "paper" or not isinstance(c.get("value"), (int, float)):
            continue
        if not re.search(r"'[^']*'", c["source"]):
            continue                       # no quotation: nothing to compare with
        numbers = [float(x) for x in re.findall(r"(?<![\w.])-?\d+(?:\.\d+)?", c["source"])]
        if not re.search(r"-?\d+\.\d+|\b\d+ sigma", c["source"]):
            continue                       # the quotation states no number
        assert any(abs(x - c["value"]) <= 1e-12 for x in numbers), \
            f"{nb}.{c['name']}: value {c['value']} is not a number its source states"
        checked += 1
    assert checked >= 4        # -0.4506 twice, -0.3059, 104 and 4 sigma_n


def test_project_regression_entries_are_locked_with_a_commit_and_a_tolerance():
    for nb, c in _project_checks():
        if c["kind"] != "regression":
            continue
        assert c.get("locked", {}).get("commit"), f"{nb}.{c['name']} names no locking commit"
        if isinstance(c.get("value"), (int, float)):
            if "sensitivity" in c:
                # measured: 10 x the spread over the ensemble (at least 4 ulp), within the
                # cap every tolerance obeys; a chaotic BLDC error's spread may exceed 1e-3
                from nite.pipeline.reference import (
                    SPREAD_MULTIPLE,
                    sensitivity_tolerance,
                    tolerance_problem,
                )

                tol = sensitivity_tolerance(c)[0]
                assert tol == max(SPREAD_MULTIPLE * c["sensitivity"]["spread"],
                                  4 * math.ulp(abs(c["value"]))), f"{nb}.{c['name']}"
                assert tolerance_problem({**c, "abs": tol}) is None, f"{nb}.{c['name']}"
                continue
            tol = c.get("rel", 0) * abs(c["value"]) + c.get("abs", 0)
            assert 0 < tol <= 1e-3 * max(1.0, abs(c["value"])), \
                f"{nb}.{c['name']}: a regression tolerance should be tight"


def test_project_expected_failures_say_why():
    fails = [c for _, c in _project_checks() if c.get("expect") == "fail"]
    assert fails and all(len(c["why"]) > 20 for c in fails)


def test_project_figure_and_quick_references_are_valid_and_small():
    from nite.pipeline.reference import load_figure_reference

    figs = load_figure_reference()
    assert len(figs) >= 20
    assert all(len(f["series"]) > 0 for f in figs.values())
    size = sum(p.stat().st_size for p in paths.FIGURE_REFERENCE.glob("*.json"))
    assert size < 2.0e6, f"data/reference/figures holds {size / 1e6:.2f} MB (keep it under 2)"
    quick = load_reference(paths.QUICK_REFERENCE)
    assert all(r.get("mode") == "quick" and len(r["checks"]) > 0 for r in quick.values())
    assert all(c["source"] == "regression, quick mode" for r in quick.values()
               for c in r["checks"])


def test_the_checks_package_imports_form_no_cycle():
    """The modules of nite.pipeline.reference import each other in one direction only
    (imports inside functions count), the package itself pulls in no command line, and
    nothing in nite imports the checkout's tools/ (not installed with nite)."""
    import ast
    from pathlib import Path

    import nite.pipeline.reference as pkg

    here = Path(pkg.__file__).parent
    deps = {}
    for p in here.glob("*.py"):
        tree = ast.parse(p.read_text(encoding="utf-8"))
        deps[p.stem] = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                        and n.level == 1 and n.module}
    assert "__main__" not in deps["__init__"]
    for p in Path(pkg.__file__).parents[1].rglob("*.py"):
        tree = ast.parse(p.read_text(encoding="utf-8"))
        assert not any(isinstance(n, ast.ImportFrom | ast.Import) and any(
            (getattr(n, "module", None) or a.name).split(".")[0] == "tools" for a in n.names)
            for n in ast.walk(tree)), f"{p} imports tools/"
    state = {}

    def visit(m, path):
        assert state.get(m) != "open", f"import cycle: {' -> '.join([*path, m])}"
        if state.get(m) is None:
            state[m] = "open"
            for d in deps.get(m, ()):
                visit(d, [*path, m])
            state[m] = "done"

    for m in deps:
        visit(m, [])
    assert deps["data"] == set()                     # the leaf


def test_an_unreadable_notebook_is_an_error_not_the_defaults(tmp_path, capsys):
    """Results whose parameters cannot be compared with the notebook's defaults (the
    notebook cannot be read) must not pass as the defaults' results: exit 2, one line."""
    ref, res, nbs = write(tmp_path, [PAPER], {"e": -0.4506}, params={"x": 2, "quick": False})
    (nbs / f"{NB}.ipynb").write_text("not json")
    assert cli(ref, res, nbs) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a notebook" in err[0]
