"""The process's time split: compiling apart from simulating.

No wall clock is asserted: the clock and the compile counter that :func:`nite.timing.timed`
reads are replaced by scripted ones, so each test checks the arithmetic exactly.
"""

import itertools

import numpy as np
import pytest

from nite import paper, simulate, timing


def _script(monkeypatch, clock, compiled):
    """Make timed() read ``clock`` and ``compiled`` (iterables of seconds) in turn."""
    clock, compiled = iter(clock), iter(compiled)
    monkeypatch.setattr(timing, "_clock", lambda: next(clock))
    monkeypatch.setattr(timing, "compile_seconds", lambda: next(compiled))


def _phase(name):
    return timing._TOTALS.get(name, 0.0)     # unrounded, and without reading the counter


def test_timed_adds_the_block_less_the_compiling_inside_it(monkeypatch):
    t0 = _phase("plotting")
    _script(monkeypatch, [100.0, 103.5], [1.0, 2.25])
    with timing.timed("plotting"):
        pass
    assert _phase("plotting") == pytest.approx(t0 + 2.25, abs=1e-9)


def test_timed_can_keep_the_compiling_and_never_goes_negative(monkeypatch):
    t0 = _phase("drawing")
    _script(monkeypatch, [10.0, 10.5, 20.0, 20.5], [0.0, 0.0, 3.0])
    with timing.timed("drawing", exclude_compile=False):
        pass
    assert _phase("drawing") == pytest.approx(t0 + 0.5, abs=1e-9)
    with timing.timed("drawing"):      # more compiling than time: counts as nothing
        pass
    assert _phase("drawing") == pytest.approx(t0 + 0.5, abs=1e-9)


def test_timed_counts_a_block_that_raises(monkeypatch):
    t0 = _phase("failing")
    _script(monkeypatch, [0.0, 2.0], [0.0, 0.0])
    with pytest.raises(ZeroDivisionError), timing.timed("failing"):
        raise ZeroDivisionError("inside the block")
    assert _phase("failing") == pytest.approx(t0 + 2.0, abs=1e-9)


def test_simulate_times_its_run_into_simulation_less_the_compiling(monkeypatch):
    simulate(paper.eq3(), 0.05, 1e-3, sigma=0.04, runs=2)     # load the kernel first
    before = _phase("simulation")
    # whatever the real clock reads, timed() sees 7 s pass of which 1.5 s compiling
    _script(monkeypatch, itertools.chain([50.0, 57.0], itertools.repeat(57.0)),
            itertools.chain([2.0, 3.5], itertools.repeat(3.5)))
    res = simulate(paper.eq3(), 0.5, 1e-3, sigma=0.04, runs=3)
    assert _phase("simulation") == pytest.approx(before + 5.5, abs=1e-9)
    assert np.isfinite(res.mean_error).all()


def test_compile_seconds_grows_when_numba_compiles():
    import numba

    timing.listen_to_numba()
    c0 = timing.compile_seconds()

    @numba.njit
    def f(x):
        return x + 1

    assert f(1) == 2
    assert timing.compile_seconds() > c0
    assert "compile" in timing.totals()


def test_numba_is_listened_to_once_nite_loads_its_kernel_modules():
    import nite._philox  # noqa: F401

    assert timing._COMPILE is not None
