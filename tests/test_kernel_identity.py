"""The compiled kernel's outputs, bit for bit, against a fixture locked from a known kernel.

Every regression reference of the project was locked with the kernel's outputs, so an
optimisation of :mod:`nite._kernel` or :mod:`nite._philox` must not move any lane's result
by a single bit: every lane has to perform the same IEEE operations in the same order. This
test compares trajectories, window errors, the streamed statistics and the raw noise draws
of every loop of :mod:`nite.paper` (Gaussian, uniform, given noise as an array and as a
callable, averaged runs, ``noise_hold`` > 1, one run, several blocks with a partial one,
one and two threads) with ``tests/data/kernel_identity.npz`` using ``np.array_equal`` (no
tolerance, NaN equal to NaN).

The fixture was made by ``python tests/test_kernel_identity.py --write`` at the commit that
made the steps before the kernel exact (the zero-order hold in 60 digits, Tustin and the
equilibrium in exact rationals, common factors cancelled exactly: :mod:`nite._exact`),
and verified bit for bit under ``OPENBLAS_CORETYPE`` = Prescott, Nehalem, Sandybridge,
Haswell and SkylakeX, ``NUMBA_CPU_NAME=generic`` and ``NPY_DISABLE_CPU_FEATURES`` dropping
X86_V3 and X86_V4 (AVX2, FMA3, AVX-512), on a 2-core AVX-512 AMD EPYC. The earlier fixture
(commit 3b052ae) held scipy's expm as the AVX-512 OpenBLAS kernel computed it, 1-7 ulp from
the true value, and failed on every other kernel. It was regenerated once more when the
averaged loop's h stopped calling glibc's ``erfc``/``exp`` (glibc picks an FMA or a non-FMA
variant by CPU: ``GLIBC_TUNABLES=glibc.cpu.hwcaps=-FMA`` moved ``eq3_averaged``'s v by
2.2e-16) for :mod:`nite._libm`'s, made of exact operations: only ``eq3_averaged``'s y, u, v
and y_mean changed (by up to 1.5e-14, in u), every other array kept its bits, and the new
fixture passes under every setting of ``.ci/dispatch`` (now also
``GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA,-AVX512F``) and under ``-FMA`` alone. It was
regenerated a third time when the continuous loop stopped going through python-control's
``interconnect``, which linearizes by forward differences and left some matrix entries an
ulp off the exact products (:meth:`nite.loop.DOBLoop.realization` composes them now): only
``eq3_q3`` and ``eq17`` changed (2 entries of eq3_q3's continuous A, 3 of its Cu and 1 of
eq17's Cu, by one ulp; their trajectories by up to 1.5e-14, in u), every other array kept
its bits. Never
regenerate it to make a change pass: a change that moves a bit is a change of the results
(and of every locked reference). The comparisons with the fixture are marked
``locked_env``: outside the versions requirements.lock pins (``make test-latest``,
``make test-oldest``) they skip, naming the versions that differ (``tests/conftest.py``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from nite import _kernel, _philox, paper, simulation
from nite.simulation import simulate

FIXTURE = Path(__file__).parent / "data" / "kernel_identity.npz"
FIELDS = ("y", "u", "v", "error", "y_mean", "y_std")


# The given noises are made with IEEE-exact operations only (integers, +, -, *, /, fmod,
# abs): numpy's float64 sin/cos/exp/log give other last bits under AVX-512 (numpy issue
# 23523), and a draw that differed by an ulp would move the locked bits on such a CPU.
def _given(runs, ny, nsteps):
    rng = np.random.default_rng(7)
    return 0.05 * (rng.integers(-1000, 1001, size=(runs, ny, nsteps)) / 1000.0)


def _triangle(x):
    """A triangle wave of period 2 in [-1, 1], from exact operations."""
    return 2.0 * np.abs(np.fmod(np.abs(x), 2.0) - 1.0) - 1.0


def _callable_noise(run, k0, n):
    k = np.arange(k0, k0 + n)
    return np.stack([0.03 * _triangle(0.037 * k + run), 0.02 * _triangle(0.011 * k * (run + 1))])


def _cases():
    """name -> thunk giving a SimulationResult (or an array of draws)."""
    e3 = dict(d=0.4, d_time=2.0, record_every=10)
    cases = {
        "eq3_gauss": lambda: simulate(paper.eq3(), 5, 1e-3, sigma=0.04, runs=70, keep=3,
                                      seed=11, **e3),
        "eq3_uniform": lambda: simulate(paper.eq3(), 5, 1e-3, noise="uniform", sigma=0.05,
                                        runs=20, keep=2, seed=3, **e3),
        "eq3_one_run": lambda: simulate(paper.eq3(), 5, 1e-3, sigma=0.04, runs=1, keep=1,
                                        seed=5, **e3),
        "eq3_hold": lambda: simulate(paper.eq3(), 5, 1e-3, sigma=0.04, runs=9, keep=2,
                                     noise_hold=3, seed=2, **e3),
        "eq3_nonoise": lambda: simulate(paper.eq3(), 5, 1e-3, runs=1, keep=1, **e3),
        "eq3_pi": lambda: simulate(paper.eq3_pi(), 5, 1e-3, sigma=0.04, runs=8, keep=2,
                                   **e3),
        "eq3_q3": lambda: simulate(paper.eq3_q3(), 5, 1e-3, sigma=0.04, runs=8, keep=2,
                                   **e3),
        "eq17": lambda: simulate(paper.eq17(), 5, 1e-3, d=1.5, d_time=2.0, sigma=0.04,
                                 runs=8, keep=2, record_every=10),
        "mimo": lambda: simulate(paper.mimo_eq18_23(), 5, 1e-3, r=[1.0, 0.5],
                                 d=[0.3, -0.2], d_time=2.0, sigma=[0.04, 0.02], runs=8,
                                 keep=2, record_every=10),
        "mimo_pi": lambda: simulate(paper.mimo_eq18_23(pi=True), 5, 1e-3, sigma=0.04,
                                    noise="uniform", runs=8, keep=2, record_every=10),
        "bldc_hall": lambda: simulate(paper.bldc_testbed("p"), 0.1, r=2000.0, d=-7.0,
                                      d_time=0.05, runs=6, keep=2, record_every=10, seed=4),
        "bldc_hall_noise": lambda: simulate(paper.bldc_testbed("p"), 0.1, r=2000.0, d=-7.0,
                                            d_time=0.05, sigma=20.0, runs=6, keep=2,
                                            record_every=10, seed=4),
        "bldc_ideal": lambda: simulate(paper.bldc_testbed("p", sensor=None), 0.1, r=2000.0,
                                       d=-7.0, d_time=0.05, sigma=20.0, runs=6, keep=2,
                                       record_every=10),
        "eq3_averaged": lambda: simulate(paper.eq3(), 5, 1e-3, sigma=0.04, averaged=True,
                                         **e3),
        "eq3_averaged_uniform": lambda: simulate(paper.eq3(), 5, 1e-3, sigma=0.04,
                                                 averaged=True, averaged_noise="uniform",
                                                 **e3),
        "eq3_given": lambda: simulate(paper.eq3(), 5, 1e-3, noise=_given(3, 1, 5000), runs=3,
                                      keep=3, **e3),
        "mimo_callable": lambda: simulate(paper.mimo_eq18_23(), 5, 1e-3, noise=_callable_noise,
                                          runs=3, keep=2, record_every=10),
        "eq3_two_threads": lambda: simulate(paper.eq3(), 2, 1e-3, sigma=0.04, runs=130,
                                            keep=1, threads=2, seed=9, record_every=10),
        "eq3_one_thread": lambda: simulate(paper.eq3(), 2, 1e-3, sigma=0.04, runs=130,
                                           keep=1, threads=1, seed=9, record_every=10),
    }
    return cases


def _draws():
    """Raw standard draws of the kernel's generator (Gaussian and uniform, odd widths)."""
    out = {}
    for name, code, width in (("fill_gauss", int(simulation.Noise.GAUSSIAN), 67),
                              ("fill_uniform", int(simulation.Noise.UNIFORM), 5),
                              ("fill_gauss_1", int(simulation.Noise.GAUSSIAN), 1)):
        z = np.empty((64, width))
        runs = np.arange(1000, 1000 + width, dtype=np.int64)
        _kernel._fill(z, code, 12345, runs, np.uint64(0xDEADBEEF), np.uint64(17))
        out[name] = z
    z = np.empty((32, 9))
    _philox.fill_normals(np.uint64(5), np.uint64(0), 3, 7, z)
    out["fill_normals"] = z
    return out


def _loop_bits():
    """What the kernel is handed: the discretized loops, the sector form H of Eq. 6 (its
    cancellations), the sampled BLDC loops and their starting states (the exact steps of
    nite._exact)."""
    out = {}
    for name, loop in (("eq3", paper.eq3()), ("eq3_pi", paper.eq3_pi()),
                       ("eq3_q3", paper.eq3_q3()), ("eq17", paper.eq17())):
        D = loop.realization().discretize(1e-3)
        for key in ("A", "Bv", "Br", "Bd", "Bs", "Cu", "Dur", "Dus"):
            out[f"loop.{name}.{key}"] = getattr(D, key)
        for key in ("A", "B", "C", "D"):
            out[f"loop.{name}.H{key}"] = np.asarray(getattr(loop.H, key), float)
    D = paper.mimo_eq18_23().discretize(1e-3)
    for key in ("A", "Bv", "Bs", "Cu", "Dus"):
        out[f"loop.mimo.{key}"] = getattr(D, key)
    for v in ("p", "pi", "q3"):
        R = paper.bldc_testbed(v)
        for key in ("A", "Bv", "Bs", "Cu", "Dus"):
            out[f"loop.bldc_{v}.{key}"] = getattr(R, key)
        out[f"loop.bldc_{v}.x0"] = R.equilibrium(2000.0, 0.0)
        out[f"loop.bldc_{v}.x0_load"] = R.equilibrium(2000.0, -7.0)
    return out


def test_loops_are_bit_identical(locked):
    for name, got in _loop_bits().items():
        want = locked[name]
        assert got.shape == want.shape, name
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64)), (
            f"{name} differs from the lock by up to "
            f"{np.max(np.abs(got - want) / np.spacing(np.abs(want) + 1e-300)):.0f} ulp")


def _arrays():
    arrays = dict(_loop_bits())
    for name, thunk in _cases().items():
        res = thunk()
        for f in FIELDS:
            arrays[f"{name}.{f}"] = np.asarray(getattr(res, f))
    arrays.update(_draws())
    return arrays


@pytest.fixture(scope="module")
def locked():
    with np.load(FIXTURE) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.locked_env
@pytest.mark.parametrize("name", list(_cases()))
def test_simulation_is_bit_identical(locked, name):
    res = _cases()[name]()
    for f in FIELDS:
        want = locked[f"{name}.{f}"]
        got = np.asarray(getattr(res, f))
        assert got.shape == want.shape, f"{name}.{f}"
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64)), (
            f"{name}.{f} differs from the locked kernel: max |diff| "
            f"{np.nanmax(np.abs(got - want)):.3g}")


ROW_BY_ROW = ("eq3_gauss", "eq3_hold", "eq3_nonoise", "eq3_averaged_uniform", "mimo",
              "bldc_hall_noise", "bldc_ideal", "eq3_given", "mimo_callable")


@pytest.mark.locked_env
@pytest.mark.parametrize("name", ROW_BY_ROW)
def test_the_row_by_row_kernel_is_bit_identical(locked, name, monkeypatch):
    """Loops too large to unroll run the row-by-row kernel: the same bits (forced here on
    the paper's loops by lowering the threshold to 0 terms)."""
    monkeypatch.setattr(_kernel, "FUSED_MAX_TERMS", 0)
    res = _cases()[name]()
    assert any(not S.fused for S in _kernel._KERNELS)
    for f in FIELDS:
        got, want = np.asarray(getattr(res, f)), locked[f"{name}.{f}"]
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64)), f"{name}.{f}"


@pytest.mark.locked_env
def test_noise_draws_are_bit_identical(locked):
    for name, got in _draws().items():
        assert np.array_equal(got.view(np.uint64), locked[name].view(np.uint64)), name


def test_one_thread_equals_two(locked):
    for f in FIELDS:
        assert np.array_equal(locked[f"eq3_two_threads.{f}"], locked[f"eq3_one_thread.{f}"])


@pytest.mark.locked_env
def test_block_size_does_not_change_a_run(locked, monkeypatch):
    """Per-run outputs do not depend on the block width (the lane count of a kernel call)."""
    for block in (1, 8, 13):
        monkeypatch.setattr(simulation, "BLOCK", block)
        res = _cases()["eq3_gauss"]()
        for f in ("y", "u", "v", "error"):
            assert np.array_equal(np.asarray(getattr(res, f)), locked[f"eq3_gauss.{f}"]), (
                block, f)


if __name__ == "__main__" and sys.argv[1:2] == ["--write"]:
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else FIXTURE
    out.parent.mkdir(exist_ok=True)
    np.savez_compressed(out, **_arrays())
    print(out, out.stat().st_size, "bytes")
