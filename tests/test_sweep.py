import pytest

from nite import paper
from nite.sweep import grid, monte_carlo_point, sweep


def _square(x, y=0):
    return x * x + y


def test_grid_is_the_cartesian_product():
    g = grid(d=[0.1, 0.4], sigma=[0.01, 0.02, 0.04])
    assert len(g) == 6 and g[0] == {"d": 0.1, "sigma": 0.01} and g[-1] == {"d": 0.4, "sigma": 0.04}


def test_local_processes_keep_order():
    assert sweep(_square, [{"x": i} for i in range(7)], workers=2) == [i * i for i in range(7)]


def test_same_code_on_a_dask_local_cluster():
    distributed = pytest.importorskip("dask.distributed")
    points = grid(d=[0.2, 0.4], sigma=[0.04])
    kw = dict(system=paper.eq3(), runs=8, t_final=40.0, d_time=10.0, window_start=25.0, dt=2e-3)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        on_dask = sweep(monte_carlo_point, [{**kw, **p} for p in points], scheduler=client)
        by_address = sweep(_square, [{"x": 3}], scheduler=cluster.scheduler_address)
    local = sweep(monte_carlo_point, [{**kw, **p} for p in points], workers=2)
    assert by_address == [9]
    for a, b in zip(on_dask, local, strict=True):      # seeded: identical on either backend
        assert a["mean_error"] == b["mean_error"] and a["predicted"] == b["predicted"]


def test_monte_carlo_point_brackets_the_prediction():
    """Eq. 3 at d = 0.4, sigma = 0.04: the 95% interval (widened by the O(dt) bias
    allowance 4 dt) contains Theorem 1's -0.4506."""
    out = monte_carlo_point(paper.eq3(), d=0.4, sigma=0.04, runs=64, seed=3, dt=5e-4,
                            t_final=90.0, d_time=40.0, window_start=60.0)
    assert out["predicted"][0] == pytest.approx(-0.4506, abs=5e-5)
    assert abs(out["mean_error"][0] - out["predicted"][0]) < out["ci95"][0] + 4 * 5e-4
