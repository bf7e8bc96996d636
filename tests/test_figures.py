import json

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from nite import plotting  # noqa: E402
from nite.pipeline import paths  # noqa: E402
from nite.pipeline import reference as figures  # noqa: E402
from nite.pipeline.reference import compare_figure, draw_overlay  # noqa: E402
from nite.pipeline.results import MAX_POINTS, figure_data  # noqa: E402
from nite.stats import Z95  # noqa: E402
from tools.accept import lock_figure  # noqa: E402
from tools.selftest import FIGURE_HOSTILE  # noqa: E402


class _Res:
    """The fields of a SimulationResult that the plotting helpers read."""

    def __init__(self, n=5001, runs=8, sigma=0.04, seed=0):
        rng = np.random.default_rng(seed)
        self.t = np.linspace(0, 10, n)
        self.runs, self.sigma, self.averaged = runs, np.array([sigma]), False
        self.y = 1 - np.exp(-self.t)[None, None] + sigma * rng.standard_normal((1, 1, n))
        self.u = self.y.copy()
        self.v = np.clip(self.u, -2, 2)
        self.r = np.ones((1, n))
        self.y_mean = 1 - np.exp(-self.t)[None] + 0.01 * rng.standard_normal((1, n))
        self.y_std = np.full((1, n), 0.1)


def test_series_are_extracted_per_axes_with_their_kind_and_decimated():
    res = _Res()
    fig = plotting.response_panels(res, "Fig. X")
    data = figure_data(fig, "x", notebook="00_demo")
    kinds = [(s["id"], s["kind"]) for s in data["series"]]
    assert kinds == [("0/0: y, one realization", "realization"),
                     ("0/1: mean of 8 runs", "ensemble"), ("0/2: r", "curve"),
                     ("1/0: realization", "realization"), ("2/0: realization", "realization")]
    assert data["figure"] == "Fig. X" and data["series"][0]["axes"] == "(a) output and reference"
    ens = data["series"][1]
    assert len(ens["y"]) <= MAX_POINTS + 1 and ens["downsampled"]["from"] == 5001
    k = ens["downsampled"]["every"]
    np.testing.assert_allclose(ens["y"][:-1], res.y_mean[0, ::k], rtol=1e-9)   # exact samples
    np.testing.assert_allclose(ens["stderr"], 0.1 / np.sqrt(8), rtol=1e-9)
    assert ens["y"][-1] == pytest.approx(res.y_mean[0, -1], rel=1e-9)
    assert ens["x"][-1] == 10.0                                         # the last is kept
    plt.close(fig)


def test_error_bars_carry_standard_errors_and_are_not_repeated_as_lines():
    fig, ax = plt.subplots()
    outs = [{"d": 0.1, "mean_error": [0.2], "ci95": [0.01 * Z95]},
            {"d": 0.4, "mean_error": [0.3], "ci95": [0.02 * Z95]}]
    plotting.add_monte_carlo(ax, outs, "d", label="MC")
    ax.errorbar([1.0], [2.0], yerr=[Z95], fmt="o")        # an untagged 95% error bar
    ax.scatter([5.0], [6.0])
    s = figure_data(fig)["series"]
    assert [x["kind"] for x in s] == ["monte_carlo", "monte_carlo", "curve"]
    np.testing.assert_allclose(s[0]["stderr"], [0.01, 0.02], rtol=1e-9)
    np.testing.assert_allclose(s[1]["stderr"], [1.0], rtol=1e-9)
    assert s[2]["x"] == [5.0] and s[2]["y"] == [6.0]
    plt.close(fig)


def _ref_and_ours(kind="monte_carlo", se=0.01, shift=0.0):
    ours = {"figure": "F", "name": "f", "notebook": "00_demo", "series": [
        {"id": "0/0: mc", "kind": kind, "label": "mc", "axes": "", "x": [0.0, 1.0, 2.0],
         "y": [0.5, 0.6, 0.7], "stderr": [se] * 3}]}
    ref = lock_figure(ours)
    moved = json.loads(json.dumps(ours))
    moved["series"][0]["y"][1] += shift
    return ref, moved


def test_monte_carlo_points_are_compared_within_their_own_standard_errors():
    band = figures.K_STDERR * np.sqrt(2) * 0.01
    ref, ours = _ref_and_ours(shift=0.9 * band)
    assert [r.verdict for r in compare_figure("f", ref, ours)] == ["pass"]
    ref, ours = _ref_and_ours(shift=1.1 * band)
    (row,) = compare_figure("f", ref, ours)
    assert row.verdict == "fail" and row.worst_index == 1 and row.worst_x == 1.0
    assert row.ours == pytest.approx(0.6 + 1.1 * band) and row.reference == "0.6"
    assert row.tolerance.startswith(f"±{band:.3g}")


def test_a_curve_is_compared_tightly_and_a_moved_grid_or_a_lost_series_fails():
    ref, ours = _ref_and_ours(kind="curve", shift=1e-5)
    ref["series"][0].pop("stderr")
    assert compare_figure("f", ref, ours)[0].verdict == "fail"        # 1e-5 > 0.7e-6
    ref, ours = _ref_and_ours(kind="curve", shift=1e-7)
    assert compare_figure("f", ref, ours)[0].verdict == "pass"
    ours["series"][0]["x"][2] = 2.5
    row = compare_figure("f", ref, ours)[0]
    assert row.verdict == "fail" and "x grid moved" in row.note
    ours["series"][0]["id"] = "0/0: renamed"
    rows = compare_figure("f", ref, ours)
    assert [r.verdict for r in rows] == ["missing", "fail"]          # lost, and one new


def test_overlay_is_drawn_for_a_drifted_figure(tmp_path):
    ref, ours = _ref_and_ours(shift=1.0)
    (tmp_path / "ref").mkdir()
    (tmp_path / "figs").mkdir()
    (tmp_path / "ref" / "f.json").write_text(json.dumps(ref))
    (tmp_path / "figs" / "f.json").write_text(json.dumps(ours))
    (tmp_path / "nbs").mkdir()
    (tmp_path / "nbs" / "00_demo.ipynb").write_text("{}")
    path = draw_overlay("f", tmp_path / "figs", tmp_path / "ref", notebooks_dir=tmp_path / "nbs")
    assert path == tmp_path / "figs" / "drift" / "f.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---- F7: a figure tolerance that cannot fail is refused --------------------------------------

def _fig09_copy(tmp_path):
    import shutil

    from nite.pipeline import paths

    d = tmp_path / "figures"
    shutil.copytree(paths.FIGURE_REFERENCE, d)
    return d


def test_the_breakers_absurd_fig09_tolerance_is_refused(tmp_path):
    from nite.pipeline.reference import ReferenceError, load_figure_reference

    d = _fig09_copy(tmp_path)
    data = json.loads((d / "fig09.json").read_text())
    for s in data["series"]:
        s["tolerance"] = {"abs": 1e300, "rel": 1e-6, "why": "hostile"}
    (d / "fig09.json").write_text(json.dumps(data))
    with pytest.raises(ReferenceError, match=r"fig09.json: series\[0\] .*abs \+ rel\*max\|y\| "
                                             r"= 1e\+300 exceeds .*fix: give a tolerance") as exc:
        load_figure_reference(d)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("what", sorted(FIGURE_HOSTILE))
def test_every_hostile_series_tolerance_is_refused(what):
    from nite.pipeline.reference import ReferenceError
    from nite.pipeline.reference.data import validate_reference
    from tools.selftest import _hostile_series

    s = {"id": "0/0", "kind": "ensemble", "x": [0.0, 1.0], "y": [0.4, -0.5],
         "stderr": [0.001, 0.002],
         "tolerance": {"k_stderr": 5.0, "abs": 1e-12, "rel": 1e-6, "why": "tight"}}
    fig = {"figure": "F", "name": "f", "notebook": "00_demo", "source": "nite", "series": [s]}
    validate_reference(fig, "f.json", "figure_file")
    with pytest.raises(ReferenceError, match=r"^f.json: series\[0\].*; fix: ") as exc:
        validate_reference({**fig, "series": [_hostile_series(s, FIGURE_HOSTILE[what])]},
                           "f.json", "figure_file")
    assert "\n" not in str(exc.value)


def test_series_bounds_edges():
    from nite.pipeline.reference import series_tolerance_problem

    s = {"id": "0/0", "kind": "curve", "x": [0.0, 1.0], "y": [0.0, -2.0],
         "tolerance": {"abs": 0.5, "why": "edge"}}
    assert series_tolerance_problem(s) is None                 # 0.25 x 2 (+ 1e-9)
    s["tolerance"]["abs"] = 0.5001
    assert "exceeds" in series_tolerance_problem(s)
    zero = dict(s, y=[0.0, 0.0], tolerance={"abs": 1e-12, "rel": 1e-6, "why": "flat"})
    assert series_tolerance_problem(zero) is None              # the all-zero curve's floor
    band = dict(s, stderr=[0.05, 0.05], tolerance={"k_stderr": 10.0, "why": "band"})
    assert series_tolerance_problem(band) is None              # 10 x 0.05 = 0.5
    band["stderr"] = [0.051, 0.05]
    assert "stderr band" in series_tolerance_problem(band)


# ---- issue 17: a Monte Carlo tolerance cannot be widened by editing the reference ------------

def _fig09_as_run():
    """fig09's locked reference, and figure data of a run that reproduces it exactly (the
    data a default run writes: the same points and the same standard errors)."""
    ref = json.loads((paths.FIGURE_REFERENCE / "fig09.json").read_text())
    ours = {"figure": ref["figure"], "name": "fig09", "notebook": ref["notebook"],
            "quick": False, "series": [{k: s[k] for k in ("id", "label", "axes", "kind", "x",
                                                         "y", "stderr") if k in s}
                                       for s in ref["series"]]}
    j = next(j for j, s in enumerate(ref["series"]) if s["kind"] == "monte_carlo")
    return ref, ours, j


def test_the_attack_inflated_error_bars_on_a_moved_monte_carlo_reference_are_refused():
    """Before: fig09's Monte Carlo points moved by 15 % passed once their stored stderr was
    inflated to 0.04 max|y|."""
    from nite.pipeline.reference import ReferenceError

    ref, ours, j = _fig09_as_run()
    assert all(r.verdict == "pass" for r in compare_figure("fig09", ref, ours))
    s = ref["series"][j]
    moved = dict(s, y=[None if y is None else 1.15 * y for y in s["y"]])
    spoiled = dict(ref, series=[*ref["series"][:j], moved, *ref["series"][j + 1:]])
    row = next(r for r in compare_figure("fig09", spoiled, ours) if r.series == s["id"])
    assert row.verdict == "fail"                     # moved by 15 %: fails on its own bars
    big = 0.04 * max(abs(y) for y in s["y"] if y is not None)
    spoiled["series"][j] = dict(moved, stderr=[big] * len(s["y"]))
    assert figures.series_tolerance_problem(spoiled["series"][j]) is None   # the old cap let it
    with pytest.raises(ReferenceError, match=r"series\[0\] \('0/0: Monte Carlo, 95%'\): stored "
                       r"stderr 0.00736 at x = 0 \(point 2\) is 130 x this run's 5.67e-05 for "
                       r"the same point and run count; .* at most 2 x the run's own.*fix: "
                       r"restore it \(git checkout -- data/reference/figures/fig09.json\)") as e:
        compare_figure("fig09", spoiled, ours)
    assert "\n" not in str(e.value)


def test_stored_error_bars_up_to_twice_the_runs_own_are_accepted():
    from nite.pipeline.reference import ReferenceError

    ref, ours, j = _fig09_as_run()
    se = ours["series"][j]["stderr"]
    ref["series"][j]["stderr"] = [None if v is None else 2.0 * v for v in se]
    assert all(r.verdict == "pass" for r in compare_figure("fig09", ref, ours))
    ref["series"][j]["stderr"] = [None if v is None else 2.01 * v for v in se]
    with pytest.raises(ReferenceError, match="2.01 x this run's"):
        compare_figure("fig09", ref, ours)
    # below the series' own abs + rel*max|y|, standard errors are rounding noise (an ensemble
    # deterministic to rounding: 5e-10 against 7e-18 in your_loop_simulated) and not compared
    ref2, ours2 = _ref_and_ours(kind="ensemble", se=7e-18)
    ref2["series"][0]["stderr"] = [5e-10] * 3
    assert compare_figure("f", ref2, ours2)[0].verdict == "pass"


def test_the_check_command_exits_2_on_inflated_error_bars(tmp_path, capsys):
    from test_reference import NB, write

    from nite.pipeline.reference.__main__ import main

    ref, res, nbs = write(tmp_path, [{"name": "e", "kind": "paper", "value": -0.4506,
                                      "abs": 5e-5, "source": "p. 3931"}], {"e": -0.4506})
    data = {"figure": "F", "name": "demo", "notebook": NB, "quick": False,
            "series": [{"id": "0/0: mc", "kind": "monte_carlo", "label": "mc", "axes": "",
                        "x": [0.0, 1.0, 2.0], "y": [0.5, 0.6, 0.7], "stderr": [0.01] * 3}]}
    locked = lock_figure(data)
    locked["series"][0]["y"] = [0.575, 0.69, 0.805]                # moved by 15 %
    locked["series"][0]["stderr"] = [0.028] * 3                   # 0.04 x max|y|
    (tmp_path / "figures" / "demo.json").write_text(json.dumps(data))
    (ref / "figures" / "demo.json").write_text(json.dumps(locked))
    args = ["check", "--results", str(res), "--reference", str(ref), "--notebooks", str(nbs)]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "demo.json: series[0] ('0/0: mc'): stored stderr " \
        "0.028 at x = 0 (point 0) is 2.8 x this run's 0.01" in err


def test_accept_relocks_only_the_series_that_moved_and_counts_the_others(tmp_path):
    from test_reference import NB, write

    from tools.accept import accept

    ref, res, nbs = write(tmp_path, [{"name": "e", "kind": "paper", "value": -0.4506,
                                      "abs": 5e-5, "source": "p. 3931"}], {"e": -0.4506},
                          fig=False)
    stamp = {"date": "2026-01-01", "commit": "c0ffee", "dirty": False}
    data = {"figure": "F", "name": "demo", "notebook": NB, "quick": False, "series": [
        {"id": f"0/{i}: c", "kind": "curve", "label": "c", "axes": "", "x": [0.0, 1.0],
         "y": [1.0, 2.0]} for i in range(3)]}
    locked = dict(lock_figure(data), locked=stamp)
    (ref / "figures" / "demo.json").write_text(json.dumps(locked))
    now = json.loads(json.dumps(data))
    now["series"][0]["y"][1] = 2.0 * (1 + 1e-9)                   # last place: within rel 1e-6
    (tmp_path / "figures" / "demo.json").write_text(json.dumps(now))
    lines = accept(res, ref, nbs, require_clean=False)
    assert lines[-1].startswith("accept: 0 moved beyond their tolerance and re-locked; 1 "
                                "changed within their tolerance")
    assert json.loads((ref / "figures" / "demo.json").read_text()) == locked   # untouched
    now["series"][2]["y"][1] = 2.5                                # one series really moves
    (tmp_path / "figures" / "demo.json").write_text(json.dumps(now))
    lines = accept(res, ref, nbs, require_clean=False)
    assert lines[0] == "figure demo, 0/2: c: moved at x = 1: 2.5 (was 2, tolerance ±2e-06 (rel " \
                       "1e-06))"
    assert lines[-1].startswith("accept: 1 moved beyond their tolerance and re-locked (listed "
                                "above); 1 changed within their tolerance")
    new = json.loads((ref / "figures" / "demo.json").read_text())
    kept, same, moved = new["series"]
    assert kept["y"] == [1.0, 2.0] and kept["locked"] == stamp     # its old data and stamp
    assert "locked" not in same and moved["y"] == [1.0, 2.5]
    assert new["locked"]["commit"] is None                        # require_clean=False
