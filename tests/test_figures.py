import json

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from nite import plotting  # noqa: E402
from nite.pipeline import figures  # noqa: E402
from nite.pipeline.figures import MAX_POINTS, compare_figure, draw_overlay, figure_data, lock_figure  # noqa: E402
from nite.stats import Z95  # noqa: E402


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
    from nite.pipeline.figures import load_figure_reference
    from nite.pipeline.reference import ReferenceError

    d = _fig09_copy(tmp_path)
    data = json.loads((d / "fig09.json").read_text())
    for s in data["series"]:
        s["tolerance"] = {"abs": 1e300, "rel": 1e-6, "why": "hostile"}
    (d / "fig09.json").write_text(json.dumps(data))
    with pytest.raises(ReferenceError, match=r"fig09.json: series\[0\] .*abs \+ rel\*max\|y\| "
                                             r"= 1e\+300 exceeds .*fix: give a tolerance") as exc:
        load_figure_reference(d)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("what", sorted(__import__("nite.pipeline.figures",
                                                   fromlist=["FIGURE_HOSTILE"]).FIGURE_HOSTILE))
def test_every_hostile_series_tolerance_is_refused(what):
    from nite.pipeline.figures import FIGURE_HOSTILE, _hostile_series, series_tolerance_problem

    s = {"id": "0/0", "kind": "ensemble", "x": [0.0, 1.0], "y": [0.4, -0.5],
         "stderr": [0.001, 0.002],
         "tolerance": {"k_stderr": 5.0, "abs": 1e-12, "rel": 1e-6, "why": "tight"}}
    assert series_tolerance_problem(s) is None
    assert series_tolerance_problem(_hostile_series(s, FIGURE_HOSTILE[what]))


def test_series_bounds_edges():
    from nite.pipeline.figures import series_tolerance_problem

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
