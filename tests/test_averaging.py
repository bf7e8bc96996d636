import numpy as np
import pytest
import scipy.stats as st

from nite.averaging import dh_du, h_expectation, h_gaussian, h_uniform, sat
from nite.errors import NiteError

U = np.linspace(-6, 6, 41)


@pytest.mark.parametrize("h", [h_gaussian, h_uniform])
@pytest.mark.parametrize("kappa", [0.5, 2.5, 5.0])   # the kappas of Fig. 6
def test_limits_monotone_symmetric(h, kappa):
    v = h(U, -2, 2, kappa)
    assert np.all(np.diff(v) >= 0)
    inner = np.abs(U[1:]) < 2 + 2 * kappa            # strictly increasing where representable
    assert np.all(np.diff(v)[inner] > 0)
    assert np.all((v >= -2) & (v <= 2))
    np.testing.assert_allclose(h(-U, -2, 2, kappa), -v, atol=1e-15)   # odd for symmetric limits
    np.testing.assert_allclose(h(np.array([-1e9, 1e9]), -2, 2, kappa), [-2, 2], atol=0)


@pytest.mark.parametrize("h", [h_gaussian, h_uniform])
def test_tends_to_sat(h):
    np.testing.assert_array_equal(h(U, -1, 1, 0.0), sat(U, -1, 1))    # exactly sat at kappa = 0
    assert np.max(np.abs(h(U, -1, 1, 1e-6) - sat(U, -1, 1))) < 1e-6
    assert np.all(np.isfinite(h(np.array([1e300, -1e300, 0.5]), -1, 1, 1e-300)))


@pytest.mark.parametrize("kappa", [0.3, 2.5, 4.16])
def test_gaussian_closed_form_equals_expectation(kappa):
    ref = h_expectation(U, -1.0, 2.0, st.norm(0, kappa))
    np.testing.assert_allclose(h_gaussian(U, -1.0, 2.0, kappa), ref, atol=1e-11)


@pytest.mark.parametrize("kappa", [0.3, 2.5, 4.16])
def test_uniform_closed_form_equals_expectation(kappa):
    a = np.sqrt(3) * kappa
    ref = h_expectation(U, -1.0, 2.0, st.uniform(-a, 2 * a))
    np.testing.assert_allclose(h_uniform(U, -1.0, 2.0, kappa), ref, atol=1e-11)


def test_expectation_with_gain_is_kappa():
    # E[sat(u - c n)], n ~ N(0, sigma): kappa = c sigma (Eq. 4)
    ref = h_expectation(U, -1, 1, st.norm(0, 0.04), gain=104.0)
    np.testing.assert_allclose(h_gaussian(U, -1, 1, 104 * 0.04), ref, atol=1e-11)


def test_derivative_is_probability_of_linear_region():
    k = 1.7
    num = (h_gaussian(U + 1e-6, -1, 1, k) - h_gaussian(U - 1e-6, -1, 1, k)) / 2e-6
    np.testing.assert_allclose(dh_du(U, -1, 1, k), num, atol=1e-7)
    num = (h_uniform(U + 1e-6, -1, 1, k) - h_uniform(U - 1e-6, -1, 1, k)) / 2e-6
    np.testing.assert_allclose(dh_du(U, -1, 1, k, "uniform"), num, atol=1e-6)


def test_bad_arguments():
    with pytest.raises(NiteError, match="alpha < beta"):
        h_gaussian(0.0, 1, -1, 1.0)
    with pytest.raises(NiteError, match="kappa"):
        h_gaussian(0.0, -1, 1, -1.0)


def test_numpy_h_is_the_simulator_s_numba_kernel():
    """The theory's numpy/scipy h and dh/du equal the numba scalar kernels the simulator
    runs (nite._hfun), on random points across both branches and kappa = 0."""
    from nite import _hfun

    u = np.random.default_rng(1).normal(0, 3, 600)
    for kappa in (0.0, 1e-9, 0.3, 2.0):
        for fn, ref in ((h_gaussian, _hfun.h_gauss_scalar), (h_uniform, _hfun.h_unif_scalar)):
            expect = np.array([ref(x, -1.3, 2.1, kappa) for x in u])
            np.testing.assert_allclose(fn(u, -1.3, 2.1, kappa), expect, rtol=0, atol=2e-15)
        for noise, ref in (("gaussian", _hfun.dh_gauss_scalar), ("uniform", _hfun.dh_unif_scalar)):
            expect = np.array([ref(x, -1.3, 2.1, kappa) for x in u])
            np.testing.assert_allclose(dh_du(u, -1.3, 2.1, kappa, noise), expect, rtol=0,
                                       atol=2e-15)
        # small inputs take math.erfc, large ones scipy.special.erfc: the same values
        np.testing.assert_allclose(h_gaussian(u[:10], -1.3, 2.1, kappa),
                                   h_gaussian(u, -1.3, 2.1, kappa)[:10], rtol=0, atol=1e-15)
