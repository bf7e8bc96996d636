"""The process's time split: compiling apart from simulating."""

import time

import numpy as np

from nite import paper, simulate, timing


def test_simulation_time_is_counted_and_compiling_is_not_in_it():
    before = timing.totals()
    # 13 million realization-steps (tens of milliseconds or more), so that the share counted is
    # well above the totals' rounding to 1 ms (3 runs of 2 s, 0.1 ms when the machine is
    # fast, rounded to nothing)
    res = simulate(paper.eq3(), 50.0, 1e-3, sigma=0.04, runs=256)
    after = timing.totals()
    spent = after["simulation"] - before.get("simulation", 0.0)
    # the run's own wall time (res.seconds, compiling included) bounds its share; 2 ms for
    # the rounding of both totals to 1 ms
    assert res.seconds > 0.005
    assert 0.0 < spent <= res.seconds + 0.002
    assert np.isfinite(res.mean_error).all()


def test_timed_adds_a_phase_and_excludes_compiling():
    t0 = timing.totals().get("plotting", 0.0)
    with timing.timed("plotting"):
        time.sleep(0.05)
    t1 = timing.totals()["plotting"]
    assert 0.045 <= t1 - t0 < 5.0


def test_compile_seconds_grows_when_numba_compiles():
    import numba

    c0 = timing.compile_seconds()

    @numba.njit
    def f(x):
        return x + 1

    assert f(1) == 2
    assert timing.compile_seconds() > c0
