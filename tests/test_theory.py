import numpy as np
import pytest

from nite import paper
from nite.averaging import h_gaussian
from nite.errors import AssumptionError, NiteError, NiteTypeError
from nite.loop import DOBLoop
from nite.theory import assumption2, d_range, theorem1


def test_eq3_nite_is_paper_value(loop3):
    """With d = 0.4 and sigma_n = 0.04 the NITE is -0.4506 (paper, p. 3931, text on Fig. 9)."""
    ss = theorem1(loop3, r=1.0, d=0.4, sigma=0.04)
    assert float(ss.nite) == pytest.approx(-0.4506, abs=5e-5)
    assert float(ss.linear_error) == 0.0        # Pn has a pole at the origin (Corollary 1)
    assert float(ss.v_bar) == pytest.approx(-0.4, abs=1e-12)   # Eq. (13): h(u_ss) = -d


def test_eq17_nite_is_paper_value(loop17):
    """d = 1.5, sigma_n = 0.1 gives -0.3059 (paper, Section 6, Fig. 19 text)."""
    assert float(theorem1(loop17, r=1.0, d=1.5, sigma=0.1).e_ss) == pytest.approx(
        -0.3059, abs=5e-5)


def test_integral_action_removes_nite():
    """Guideline 1: C0 = inf, so the NITE term of Eq. (10) vanishes (Fig. 11)."""
    ss = theorem1(paper.eq3_pi(), r=1.0, d=np.linspace(-0.9, 0.9, 7), sigma=0.04)
    np.testing.assert_array_equal(ss.e_ss, 0.0)


def test_guideline2_reduces_nite(loop3):
    ss2 = theorem1(loop3, 1.0, 0.4, 0.04)
    ss3 = theorem1(paper.eq3_q3(), 1.0, 0.4, 0.04)
    assert abs(float(ss3.e_ss)) < 0.05 * abs(float(ss2.e_ss))


def test_uniform_noise_gives_larger_nite(loop3):
    """Fig. 4: zero-mean uniform noise of the same std gives a larger NITE than Gaussian."""
    g = theorem1(loop3, 1.0, 0.4, 0.04, noise="gaussian").nite
    u = theorem1(loop3, 1.0, 0.4, 0.04, noise="uniform").nite
    assert u < g < 0


def test_no_noise_no_nite(loop3):
    assert float(theorem1(loop3, 1.0, 0.4, 0.0).e_ss) == pytest.approx(0.0, abs=1e-12)


def test_vectorised_over_d_and_sigma(loop3):
    d = np.linspace(-0.95, 0.95, 50)
    s = np.linspace(0, 0.06, 40)
    ss = theorem1(loop3, 1.0, d[:, None], s[None, :])
    assert ss.e_ss.shape == (50, 40)
    for i, j in [(3, 7), (25, 39), (49, 20)]:
        one = theorem1(loop3, 1.0, d[i], s[j])
        assert ss.e_ss[i, j] == pytest.approx(float(one.e_ss), abs=1e-12)
    # NITE grows with |d| and with sigma (Figs. 9, 10)
    assert np.all(np.diff(np.abs(ss.e_ss[25:, -1])) > 0)
    assert np.all(np.diff(np.abs(ss.e_ss[40, :])) >= 0)


def test_general_eq11_path_solves_eq11():
    """A plant without an integrator: u_ss solves Eq. (11) itself, not only (A.19)."""
    loop = DOBLoop("2/((s+1)*(s+3))", "1/((s+1)*(s+4))", "4", "1/(0.1*s+1)**2", -1, 1)
    r, d, sig = 1.0, 0.4, 0.04
    ss = theorem1(loop, r, d, sig)
    assert not ss.corollary
    C0, P0, W0 = loop.C0, loop.P0, loop.W0
    hu = h_gaussian(ss.u_bar, -1, 1, loop.kappa(sig))
    rhs = C0 * r + (1 - C0 * P0 - W0 * P0) * hu - (C0 * P0 + W0 * P0) * d
    assert float(ss.u_bar) == pytest.approx(float(rhs), abs=1e-10)
    assert float(ss.linear_error) == pytest.approx(1 / (1 + C0 * loop.Pn0), rel=1e-12)


def test_assumption2_violation_names_the_point(loop3):
    with pytest.raises(AssumptionError, match=r"u_ss = -1.2 .*\(-1, 1\)"):
        theorem1(loop3, 1.0, 1.2, 0.04)
    ss = theorem1(loop3, 1.0, np.array([0.4, 1.2]), 0.04, strict=False)
    assert np.isnan(ss.e_ss[1]) and np.isfinite(ss.e_ss[0])
    ok, u = assumption2(loop3, 1.0, np.array([0.4, 1.2]))
    assert ok.tolist() == [True, False] and u.tolist() == [-0.4, -1.2]


def test_nonpositive_G_is_an_error():
    loop = DOBLoop("-2/((s+1)*(s+3))", "-1/((s+1)*(s+4))", "4", "1/(0.1*s+1)**2", -1, 1)
    with pytest.raises(AssumptionError, match="C0 P0 \\+ W0 P0 = .* <= 0"):
        theorem1(loop, 1.0, 0.1, 0.01)


@pytest.mark.parametrize("kw, fragment", [
    (dict(sigma=-0.1), "sigma_n must be >= 0"),
    (dict(sigma=np.nan), "finite"),
    (dict(d=np.inf), "finite"),
    (dict(noise="laplace"), "noise must be one of gaussian, uniform"),
    (dict(d="abc"), "d must be numbers"),
    (dict(strict=1), "strict must be True or False"),
])
def test_bad_inputs(loop3, kw, fragment):
    with pytest.raises(NiteError, match=fragment):
        theorem1(loop3, **{"r": 1.0, "d": 0.4, "sigma": 0.04, **kw})


@pytest.mark.parametrize("bad", ["abc", 3, None, paper.eq3().realization()])
def test_theorem1_refuses_a_non_loop_with_a_type_error(bad):
    with pytest.raises(NiteTypeError, match="loop must be a nite.DOBLoop"):
        theorem1(bad, 1.0, 0.4, 0.04)


def test_d_range_is_where_assumption2_holds(loop3):
    lo, hi = d_range(loop3, 1.0)
    assert (lo, hi) == (-1.0, 1.0)            # integrating P: u_ss = -d (Corollary 1)
    ok, _ = assumption2(loop3, 1.0, np.array([lo + 1e-9, hi - 1e-9, lo - 1e-9, hi + 1e-9]))
    assert ok.tolist() == [True, True, False, False]
    stable = DOBLoop("2/((s+1)*(s+3))", "1/((s+1)*(s+4))", "4", "1/(0.1*s+1)**2", -1, 1)
    lo, hi = d_range(stable, 0.5)
    ok, u = assumption2(stable, 0.5, np.array([lo + 1e-9, hi - 1e-9, lo - 1e-6, hi + 1e-6]))
    assert ok.tolist() == [True, True, False, False]


@pytest.mark.parametrize("noise", ["gaussian", "uniform"])
def test_bracketed_newton_agrees_with_scipy_find_root(noise):
    """Eq. (11) solved by theory's own root finder (kept so the CLI needs no
    scipy.optimize) against scipy's elementwise bracketing solver, on a non-integrating
    loop (finite G, general Eq. 11) over a grid of d and sigma."""
    from scipy.optimize import elementwise

    from nite.averaging import smoothed_saturation

    loop = DOBLoop("2/((s+1)*(s+3))", "1/((s+1)*(s+4))", "4", "1/(0.1*s+1)**2", -1, 1)
    d = np.linspace(-0.7, 1.2, 39)[:, None]
    sigma = np.linspace(0.0, 0.05, 11)[None, :]
    ss = theorem1(loop, 0.3, d, sigma, noise)
    G = 16.0 / 3.0                          # C0 P0 + W0 P0 = (4 + 4) 2/3
    kappa = loop.noise_gain * sigma

    def f(u, u0, k):
        h = smoothed_saturation(u, -1.0, 1.0, k, noise)
        return (u - h) / G + h - u0

    u0 = np.broadcast_to(ss.u_ss_noise_free, ss.u_bar.shape)
    k = np.broadcast_to(kappa, ss.u_bar.shape)
    ref = elementwise.find_root(f, (-50.0, 50.0), args=(u0, k),
                                tolerances=dict(xatol=1e-13, xrtol=4e-16, fatol=0, frtol=0)).x
    np.testing.assert_allclose(ss.u_bar, ref, atol=1e-11)


@pytest.mark.parametrize("kwargs, exc, says", [
    ({"d": "0.4"}, "NiteTypeError", "d must be numbers"),
    ({"r": True}, "NiteTypeError", "r must be numbers"),
    ({"d": np.ones((3, 3)), "sigma": np.ones(2) * 0.04}, "NiteError", "do not broadcast"),
    ({"d": np.zeros((100000, 1)), "sigma": np.zeros((1, 100000))}, "NiteError",
     r"broadcast to 1e\+10 points"),
])
def test_wrong_inputs_are_refused_in_one_line_before_any_work(loop3, kwargs, exc, says):
    """A string is not a number, True is not 1, and a broadcast is checked before it is
    allocated (found by the hostile test: '0.4' was taken as 0.4, a 1e10-point broadcast
    raised numpy's MemoryError)."""
    import nite.errors

    with pytest.raises(getattr(nite.errors, exc), match=says) as info:
        theorem1(loop3, **kwargs)
    assert "\n" not in str(info.value)
