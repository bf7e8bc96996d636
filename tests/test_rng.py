"""The noise generator: Philox4x32-10 proven by Random123's known answers, the kernel's draws
equal to the numpy reference, and the statistics of the streams (moments, KS, lags,
cross-stream correlation), independent of block size and threads."""

import numpy as np
import pytest
from scipy import stats

from nite import _philox as P
from nite import paper
from nite.simulation import noise_samples, simulate

U = np.uint64

# Random123 kat_vectors, "philox4x32 10": counter[4] key[2] -> output[4]
KAT = [
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0),
     (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
]


@pytest.mark.parametrize("ctr, key, want", KAT)
def test_philox_known_answers(ctr, key, want):
    assert tuple(int(v) for v in P.philox_np(ctr, key)) == want
    got = P.philox4x32_10(*(U(c) for c in ctr), *(U(k) for k in key))
    assert tuple(int(v) for v in got) == want


def test_numba_draws_equal_numpy_reference_bit_for_bit():
    out = np.empty((4 * 300, 7))
    P.fill_normals(U(11), U(3), 40, 5, out)          # seed = 11 + 3 * 2**32, runs 40..46
    seed = 11 + (3 << 32)
    for b in range(7):
        ref = P.standard_normals(seed, 40 + b, 1200, start=20)
        np.testing.assert_array_equal(out[:, b], ref)


def test_transcendentals_are_accurate():
    x = np.arange(0, 2 ** 32, 65521, dtype=np.uint64)
    u = (2 * x.astype(float) + 1) / 2 ** 33
    np.testing.assert_allclose(P._log_open_np(x), np.log(u), rtol=2e-15, atol=0)
    s, c = P._sincos_turn_np(x)
    th = 2 * np.pi * (x.astype(float) + 0.5) / 2 ** 32
    np.testing.assert_allclose(s, np.sin(th), atol=2e-15)
    np.testing.assert_allclose(c, np.cos(th), atol=2e-15)


N = 400_000


@pytest.fixture(scope="module")
def gauss():
    return P.standard_normals(2024, 7, N)


def test_gaussian_moments(gauss):
    """Mean 0, variance 1, skewness 0, excess kurtosis 0, within 5 standard errors."""
    se = 1 / np.sqrt(N)
    assert abs(gauss.mean()) < 5 * se
    assert abs(gauss.var() - 1) < 5 * np.sqrt(2) * se
    assert abs(stats.skew(gauss)) < 5 * np.sqrt(6) * se
    assert abs(stats.kurtosis(gauss)) < 5 * np.sqrt(24) * se


def test_gaussian_ks_and_uniform_ks(gauss):
    assert stats.kstest(gauss, "norm").pvalue > 1e-3
    u = P.standard_uniforms(2024, 7, N)
    assert stats.kstest(u, "uniform", args=(-1, 2)).pvalue > 1e-3
    assert abs(u.var() * 3 - 1) < 5 * np.sqrt(0.8) / np.sqrt(N)   # var of U(-1,1) = 1/3


@pytest.mark.parametrize("lag", [1, 2, 3, 4, 5, 8, 64])
def test_lag_autocorrelation(gauss, lag):
    """Lags 1..3 are within a Philox block / Box-Muller pair: each must look white."""
    r = np.corrcoef(gauss[:-lag], gauss[lag:])[0, 1]
    assert abs(r) < 5 / np.sqrt(N)
    # the squares too (Box-Muller pairs share their radius)
    r2 = np.corrcoef(gauss[:-lag] ** 2, gauss[lag:] ** 2)[0, 1]
    assert abs(r2) < 5 / np.sqrt(N)


def test_streams_are_uncorrelated_across_realizations_and_seeds():
    n = 100_000
    z = np.stack([P.standard_normals(s, i, n) for s, i in
                  [(0, 0), (0, 1), (0, 2), (0, 2 ** 32), (1, 0), (2 ** 32, 0)]])
    c = np.corrcoef(z)
    off = c[~np.eye(len(z), dtype=bool)]
    assert np.max(np.abs(off)) < 5 / np.sqrt(n)


def test_simulated_noise_is_independent_of_block_size_and_threads():
    """Run 70's path is the same in a batch of 71 runs (2 blocks) on 1 and 2 threads, and its
    errors equal those of the same realization simulated through its documented noise."""
    loop = paper.eq3()
    kw = dict(d=0.4, d_time=1, sigma=0.04, seed=9, window=(1, 2), keep=0)
    one = simulate(loop, 2, 1e-3, runs=71, threads=1, **kw)
    two = simulate(loop, 2, 1e-3, runs=71, threads=2, **kw)
    np.testing.assert_array_equal(one.error, two.error)
    n70 = noise_samples(9, 70, 2000, sigma=0.04)
    alone = simulate(loop, 2, 1e-3, noise=n70, d=0.4, d_time=1, window=(1, 2))
    np.testing.assert_array_equal(alone.error[0], one.error[70])
