"""Measured tolerances (issue 16 §3): a regression number's spread under rounding-level
perturbations, switching traces compared by fingerprint, LMI verdicts by their margin."""

import json
import math
import sys
import types

import pytest
from test_reference import NB, write

from nite.pipeline import paths
from nite.pipeline import reference as F
from nite.pipeline.reference import (
    FLOOR_ULPS,
    SPREAD_MULTIPLE,
    ReferenceError,
    format_table,
    load_reference,
    run_checks,
    sensitivity_tolerance,
)
from tools.accept import accept, accept_quick, lock_figure
from tools.sensitivity import (
    GRID_PARAMETER,
    SETTINGS,
    nudged_params,
    numpy_dispatch_groups,
    spreads,
    write_sensitivity,
)

V = 0.5


def sens(spread, lo=None, n=8, **kw):
    lo = V - spread / 2 if lo is None else lo
    hi = lo + spread
    return {"spread": hi - lo, "min": lo, "max": hi, "ensemble": n,
            "settings": [f"run {i}" for i in range(n)], "date": "2026-12-15",
            "commit": "abc", **kw}


def reg(s=None, **kw):
    c = {"name": "x_err", "kind": "regression", "value": V, "source": "nite, locked",
         "locked": {"date": "2026-12-15", "commit": "abc", "dirty": False}}
    if s is not None:
        c["sensitivity"] = s
    return {**c, **kw}


def rows(tmp, check, ours):
    ref, res, nbs = write(tmp, [check], {"x_err": ours}, fig=False)
    return run_checks(res, ref, nbs)


def test_the_tolerance_is_the_stated_multiple_of_the_spread(tmp_path):
    c = reg(sens(1e-12))
    tol, why = sensitivity_tolerance(c)
    assert SPREAD_MULTIPLE == 10 and tol == pytest.approx(1e-11, rel=1e-12)
    assert why == "10 × spread over 8 runs"
    ok = rows(tmp_path, c, V + 0.9e-11)
    assert ok[0].verdict == "pass" and "10 × spread over 8 runs" in ok[0].tolerance
    assert "10 × spread over 8 runs" in format_table(ok)
    assert rows(tmp_path, c, V + 1.1e-11)[0].verdict == "fail"
    # the blanket rel 1e-6 it replaces would have passed this
    assert 1.1e-11 < 1e-6 * V


def test_a_spread_of_zero_asks_for_the_same_number_to_a_few_ulp(tmp_path):
    c = reg(sens(0.0))
    tol, why = sensitivity_tolerance(c)
    assert tol == FLOOR_ULPS * math.ulp(V) and why.startswith(f"{FLOOR_ULPS} ulp")
    assert rows(tmp_path, c, V + 2 * math.ulp(V))[0].verdict == "pass"
    assert rows(tmp_path, c, V + 8 * math.ulp(V))[0].verdict == "fail"


@pytest.mark.parametrize("case, problem", [
    (reg(sens(0.05)), "exceeds 0.25"),                          # 10 x 0.05 = 0.5 > 0.25
    (reg(sens(1e-12, lo=0.7)), "outside the ensemble's range"),  # stale: locked elsewhere
    (reg(sens(1e-12), rel=1e-6), "not from abs/rel beside it"),
    (reg(sens(1e-12, n=2)), "below the allowed minimum 3"),
    (reg(dict(sens(1e-12), spread=2e-12)), "not max - min"),
    (dict(reg(sens(1e-12)), kind="paper"), "only to a regression check"),
])
def test_a_sensitivity_that_licenses_too_much_or_is_inconsistent_is_refused(tmp_path, case,
                                                                             problem):
    ref, res, nbs = write(tmp_path, [case], {"x_err": V}, fig=False)
    with pytest.raises(ReferenceError) as exc:
        load_reference(ref, nbs)
    msg = str(exc.value)
    assert problem in msg and "fix:" in msg and "\n" not in msg and "x_err" in msg


def test_accept_keeps_a_spread_that_saw_the_new_value_and_drops_a_stale_one(tmp_path):
    c = reg(sens(1e-12, replaces={"rel": 1e-6}))
    ref, res, nbs = write(tmp_path, [c], {"x_err": V + 0.4e-12}, fig=False)
    changes = accept(res, ref, nbs, require_clean=False)
    kept = json.loads((ref / f"{NB}.json").read_text())["checks"][0]
    # within 10 x spread: a last-place change, not re-locked (issue 17); the spread stays
    assert "sensitivity" in kept and kept["value"] == V and kept == c
    assert not any("dropped" in line for line in changes)
    assert "0 moved beyond their tolerance" in changes[-1] and "1 changed within" in changes[-1]
    ref, res, nbs = write(tmp_path, [c], {"x_err": 0.6}, fig=False)
    changes = accept(res, ref, nbs, require_clean=False)
    dropped = json.loads((ref / f"{NB}.json").read_text())["checks"][0]
    assert "sensitivity" not in dropped and dropped["rel"] == 1e-6 and dropped["value"] == 0.6
    assert any("dropped, tolerance back to rel 1e-06; rerun make sensitivity" in line
               for line in changes)
    load_reference(ref, nbs)                                    # still a valid reference


def test_spreads_over_an_ensemble():
    runs = [("a", {"x": {"value": 1.0}, "lab": {"value": "marginal"}, "n": {"value": 3}}),
            ("b", {"x": {"value": 1.0 + 2e-16}, "lab": {"value": "infeasible"},
                   "n": {"value": 3}}),
            ("c", {"x": {"value": 1.0 - 2e-16}, "lab": {"value": "marginal"},
                   "n": {"value": None}})]
    out = spreads(runs)
    assert out["x"]["spread"] == (1.0 + 2e-16) - (1.0 - 2e-16) and out["x"]["ensemble"] == 3
    assert out["x"]["settings"] == ["a", "b", "c"]
    assert "differs between runs" in out["lab"]["problem"]
    assert "a finite number in 2 of 3 runs" in out["n"]["problem"]


def test_write_sensitivity_writes_beside_the_value_and_refuses_a_loose_spread(tmp_path):
    checks = [reg(rel=1e-6),
              dict(reg(rel=1e-6), name="wild"),
              {"name": "lab", "kind": "regression", "equals": "x", "source": "nite, locked"}]
    p = tmp_path / f"{NB}.json"
    p.write_text(json.dumps({"notebook": NB, "checks": checks}))
    found = {"x_err": {"spread": (V + 1e-13) - V, "min": V, "max": V + 1e-13, "ensemble": 8,
                       "settings": [s["name"] for s in SETTINGS]},
             "wild": {"spread": 0.6 - 0.4, "min": 0.4, "max": 0.6, "ensemble": 8,
                      "settings": [s["name"] for s in SETTINGS]}}
    wrote, refused = write_sensitivity(p, found, {"commit": "abc", "dirty": False})
    data = json.loads(p.read_text())
    x, wild = data["checks"][0], data["checks"][1]
    assert "rel" not in x and x["sensitivity"]["spread"] == (V + 1e-13) - V
    assert x["sensitivity"]["replaces"] == {"rel": 1e-6} and x["sensitivity"]["commit"] == "abc"
    assert "sensitivity" not in wild and wild["rel"] == 1e-6          # untouched
    assert len(wrote) == 1 and len(refused) == 1 and "exceeds 0.25" in refused[0]


def test_the_ensemble_nudges_science_floats_by_one_ulp_never_the_time_grid():
    up = nudged_params("01_motivation", +1)
    down = nudged_params("01_motivation", -1)
    assert set(up) == {"sigma", "d"}                      # not dt, t_final, d_time, window_start
    assert up["sigma"] == math.nextafter(0.04, 1) and down["d"] == math.nextafter(0.4, 0)
    bldc = nudged_params("05_bldc", +1)
    assert bldc["loads"] == [math.nextafter(7.0, 8), math.nextafter(8.5, 9)]
    for name in ("dt", "dt_coarse", "mc_dt", "t_final", "d_time", "window_start"):
        assert GRID_PARAMETER.search(name), name
    for name in ("sigma", "d", "loads", "reference_rpm", "fig10_sigma_max"):
        assert not GRID_PARAMETER.search(name), name
    names = [s["name"] for s in SETTINGS]
    assert len(names) == 8 and "OPENBLAS_CORETYPE=Prescott" in names


@pytest.mark.slow      # a Python subprocess per setting
def test_numpy_accepts_the_dispatch_settings(monkeypatch):
    """numpy refuses, at import, to disable a baseline feature: the names the ensemble
    disables are ones this numpy dispatches on."""
    import subprocess

    for value in numpy_dispatch_groups():
        if not value:
            continue
        out = subprocess.run([sys.executable, "-c", "import numpy"], capture_output=True,
                             text=True, env={"NPY_DISABLE_CPU_FEATURES": value, "PATH": ""})
        assert out.returncode == 0, out.stderr[-300:]


# ---- switching traces ---------------------------------------------------------------------

def _trace(shift=0.0, wiggle=0.0):
    x = [i * 0.1 for i in range(101)]                   # 0 .. 10 s
    y = [2000.0 - 5 * (xi < 5) + (3.0 if i % 2 else -3.0) + wiggle * ((i * 7) % 3 - 1)
         + (shift if xi >= 6 else 0.0) for i, xi in enumerate(x)]
    return x, y


def _switching_ref(env):
    x, y = _trace()
    data = {"figure": "bldc", "name": "bldc", "notebook": NB, "quick": False,
            "series": [{"id": "0/0: 7 V load", "label": "7 V load", "axes": "", "kind": "curve",
                        "x": x, "y": y}]}
    ref = lock_figure(data)
    ref["series"][0]["switching"] = {"window": [6.0, 10.0], "mean_abs": 1.0, "band_abs": 1.5,
                                     "why": "Hall edges"}
    ref["locked"] = {"date": "2026-12-15", "commit": "abc", "dirty": False,
                     **({"environment": env} if env is not None else {})}
    return ref


def _ours(**kw):
    x, y = _trace(**kw)
    return {"series": [{"id": "0/0: 7 V load", "x": x, "y": y}]}


@pytest.fixture
def environment(monkeypatch):
    """A stand-in for nite.environment (describe_difference: "" when the CPUs match)."""
    mod = types.ModuleType("nite.environment")
    mod.describe_difference = lambda a, b: "" if a == b else f"cpu {a['cpu']} -> {b['cpu']}"
    monkeypatch.setitem(sys.modules, "nite.environment", mod)
    import nite

    monkeypatch.setattr(nite, "environment", mod, raising=False)
    return mod


def test_a_switching_trace_is_pointwise_where_the_fingerprint_matches(environment):
    ref = _switching_ref({"cpu": "xeon"})
    same = F.compare_figure("bldc", ref, _ours(wiggle=0.5), environment={"cpu": "xeon"})[0]
    assert same.kind == "figure:curve" and same.verdict == "fail"    # rel 1e-6 pointwise
    assert "environment matches the lock" in same.tolerance
    assert F.compare_figure("bldc", ref, _ours(), environment={"cpu": "xeon"})[0].verdict \
        == "pass"


def test_elsewhere_it_is_compared_by_its_steady_mean_and_envelope(environment):
    ref = _switching_ref({"cpu": "xeon"})
    amd = {"cpu": "amd"}
    row = F.compare_figure("bldc", ref, _ours(wiggle=0.5), environment=amd)[0]
    assert row.kind == "figure:switching" and row.verdict == "pass"
    assert "envelope: environment differs from the lock: cpu xeon -> amd" in row.tolerance
    assert "mean ±1" in row.tolerance and "envelope ±1.5" in row.tolerance
    moved = F.compare_figure("bldc", ref, _ours(shift=1.2), environment=amd)[0]
    assert moved.verdict == "fail" and moved.reference.startswith(("mean", "min", "max"))
    # a shift before the window (the transient) is not what the figure claims
    x, y = _trace()
    y = [v + 50 if xi < 5 else v for xi, v in zip(x, y, strict=True)]
    trans = {"series": [{"id": "0/0: 7 V load", "x": x, "y": y}]}
    assert F.compare_figure("bldc", ref, trans, environment=amd)[0].verdict == "pass"


def test_without_a_fingerprint_nothing_shows_the_environments_match(environment):
    ref = _switching_ref(None)
    row = F.compare_figure("bldc", ref, _ours(), environment={"cpu": "xeon"})[0]
    assert row.kind == "figure:switching" and "the lock records no environment" in row.tolerance
    row = F.compare_figure("bldc", _switching_ref({"cpu": "x"}), _ours(), environment=None)[0]
    assert "the results record no environment" in row.tolerance
    # make accept compares point by point whatever the environment
    row = F.compare_figure("bldc", ref, _ours(wiggle=0.5), pointwise=True)[0]
    assert row.kind == "figure:curve" and row.verdict == "fail"


@pytest.mark.parametrize("edit, problem", [
    ({"mean_abs": 1e6}, "would accept almost any curve"),
    ({"band_abs": 600.0}, "would accept almost any curve"),
    ({"window": [20.0, 30.0]}, "fewer than 2 points"),
    ({"window": [8.0, 7.0]}, "is empty"),
])
def test_a_switching_margin_that_cannot_fail_is_refused(tmp_path, edit, problem):
    ref = _switching_ref(None)
    ref["series"][0]["switching"].update(edit)
    d = tmp_path / "figs"
    d.mkdir()
    (d / "bldc.json").write_text(json.dumps(ref))
    nbs = tmp_path / "nbs"
    nbs.mkdir()
    with pytest.raises(ReferenceError, match=problem):
        F.load_figure_reference(d, nbs)


def test_the_bldc_speed_and_control_traces_are_marked_switching():
    refs = F.load_figure_reference()
    for fig in ("fig13", "fig14", "fig15"):
        marked = {s["id"] for s in refs[fig]["series"] if "switching" in s}
        assert marked == {"0/0: 7 V load", "0/1: 8.5 V load", "1/0: curve", "1/1: curve"}, fig
    others = [f for f, r in refs.items() if f not in ("fig13", "fig14", "fig15")
              and any("switching" in s for s in r["series"])]
    assert others == []


# ---- LMI verdicts by their number ---------------------------------------------------------

def test_lmi_verdicts_are_checked_by_their_margin_not_their_label():
    for d in (paths.REFERENCE, paths.QUICK_REFERENCE):
        refs = load_reference(d)
        for nb, ref in refs.items():
            labels = [c for c in ref["checks"] if c["name"].endswith(("lmi_verdict",
                                                                      "lmi_feasible"))]
            assert labels == [], (d, nb)
            margins = [c for c in ref["checks"] if c["name"].endswith("lmi_margin")
                       and c["kind"] == "regression"]
            for c in margins:
                assert c["abs"] == 1e-7 and "rel" not in c, (nb, c)
                assert "solver" in c["note"]
            if margins:
                assert any(c["name"] == "lmi_tol" and c.get("equals") == 1e-7
                           for c in ref["checks"]), nb
                assert {c["name"].replace("margin", "verdict") for c in margins} <= \
                    {e["name"] for e in ref.get("not_checked", [])}, nb


def test_a_margin_moved_by_more_than_the_solver_tolerance_fails(tmp_path):
    c = {"name": "lmi_margin", "kind": "regression", "value": -8.5e-10, "abs": 1e-7,
         "source": "nite, locked", "note": "solver tolerance"}
    label = {"name": "lmi_verdict", "checked_by": "lmi_margin", "why": "a label"}
    ref, res, nbs = write(tmp_path, [c], {"lmi_margin": -8.5e-10 + 0.5e-7,
                                          "lmi_verdict": "undetermined"}, fig=False)
    data = json.loads((ref / f"{NB}.json").read_text())
    (ref / f"{NB}.json").write_text(json.dumps({**data, "not_checked": [label]}))
    out = run_checks(res, ref, nbs)
    assert [(r.name, r.verdict) for r in out] == [("lmi_margin", "pass")]   # label unchecked
    ref, res, nbs = write(tmp_path, [c], {"lmi_margin": -8.5e-10 - 1.5e-7}, fig=False)
    assert run_checks(res, ref, nbs)[0].verdict == "fail"


@pytest.mark.parametrize("entry, problem", [
    ({"name": "lmi_margin", "checked_by": "lmi_margin", "why": "x y"}, "is also checked"),
    ({"name": "lmi_verdict", "checked_by": "nothing", "why": "x y"}, "which no check names"),
])
def test_a_not_checked_entry_must_name_an_existing_check_and_not_be_checked(tmp_path, entry,
                                                                            problem):
    c = {"name": "lmi_margin", "kind": "regression", "value": -8.5e-10, "abs": 1e-7,
         "source": "nite, locked"}
    ref, res, nbs = write(tmp_path, [c], {"lmi_margin": -8.5e-10}, fig=False)
    data = json.loads((ref / f"{NB}.json").read_text())
    (ref / f"{NB}.json").write_text(json.dumps({**data, "not_checked": [entry]}))
    with pytest.raises(ReferenceError, match=problem):
        load_reference(ref, nbs)


def test_accept_quick_never_locks_a_label_listed_as_not_checked(tmp_path):
    c = {"name": "lmi_margin", "kind": "regression", "value": -8.5e-10, "abs": 1e-7,
         "rel": 1e-6, "source": "regression, quick mode"}
    ref, res, nbs = write(tmp_path, [c], {"lmi_margin": -8.5e-10, "lmi_verdict": "marginal"},
                          params={"x": 1, "quick": True}, fig=False)
    data = json.loads((ref / f"{NB}.json").read_text())
    label = {"name": "lmi_verdict", "checked_by": "lmi_margin", "why": "a label"}
    (ref / f"{NB}.json").write_text(json.dumps({**data, "mode": "quick",
                                                "not_checked": [label]}))
    accept_quick(res, ref, nbs, require_clean=False)
    out = json.loads((ref / f"{NB}.json").read_text())
    assert [c["name"] for c in out["checks"]] == ["lmi_margin"]
    assert out["not_checked"] == [label]


def test_record_lmi_records_the_margin_and_the_tolerance(tmp_path):
    from nite.pipeline.results import Results, record_lmi

    res = Results(NB, {}, results_dir=tmp_path)
    lmi = types.SimpleNamespace(verdict="marginal", margin=-8.5e-10, tol=1e-7)
    record_lmi(res, "q3_", lmi)
    assert res["q3_lmi_margin"] == -8.5e-10 and res["q3_lmi_verdict"] == "marginal"
    assert res["lmi_tol"] == 1e-7
    record_lmi(res, "", types.SimpleNamespace(verdict="strict", margin=0.1, tol=1e-6))
    assert res["lmi_tol"] == 1e-6            # an LMIResult that carries its own tolerance


@pytest.mark.slow      # imports the LMI solver
def test_record_lmi_takes_assumption1s_default_tolerance(tmp_path):
    from nite.pipeline.results import Results, record_lmi

    res = Results(NB, {}, results_dir=tmp_path)
    record_lmi(res, "q3_", types.SimpleNamespace(verdict="marginal", margin=-8.5e-10))
    assert res["lmi_tol"] == 1e-7            # assumption1's default tolerance


def test_a_reference_folder_without_references_is_refused_before_any_run(tmp_path,
                                                                          monkeypatch):
    """Before: eight runs, then 'done' and exit 0 with nothing written."""
    import tools.sensitivity as S

    monkeypatch.setattr(S, "run_members", lambda *a, **k: pytest.fail("a run started"))
    with pytest.raises(ReferenceError, match="does not exist"):
        S.sensitivity(["01_motivation"], ("quick",), 1, tmp_path / "none", tmp_path / "none",
                      require_clean=False)
    assert S.main(["--only", "quick", "--reference", str(tmp_path / "none"),
                   "01_motivation"]) == 2
