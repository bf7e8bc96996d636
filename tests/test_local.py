import numpy as np
import pytest

from nite import DOBLoop, paper
from nite.averaging import dh_du
from nite.local import characteristic_polynomial, internal_findings, jacobian, local_stability
from nite.theory import theorem1

# Beyond the paper: an unstable plant modelled as a double integrator-like Pn. Without noise
# the equilibrium is unstable (a limit cycle); noise lowers the saturation's slope and
# stabilises it (slope 0.55 at sigma = 0.1). See notebook 08.
NOISE_STABILISED = dict(plant="2/(s*(s-1))", nominal="1/(s*(s+4))", controller="1",
                        filter="1/(0.3*s+1)**2", limits=(-1, 1))


@pytest.mark.parametrize("make", [paper.eq3, paper.eq17, paper.eq3_pi,
                                  lambda: DOBLoop(**NOISE_STABILISED)])
@pytest.mark.parametrize("slope", [1.0, 0.5, 0.1])
def test_characteristic_polynomial_is_the_realization_s(make, slope):
    """The numpy characteristic polynomial has the eigenvalues of A + Bv g Cu of the
    python-control realization the simulator runs (repeated Q poles: ~1e-6)."""
    loop = make()
    eig = np.sort_complex(np.linalg.eigvals(jacobian(loop, slope)))
    roots = np.sort_complex(np.roots(characteristic_polynomial(loop, slope)))
    assert eig.shape == roots.shape
    np.testing.assert_allclose(roots, eig, atol=1e-5)


def test_eq3_equilibrium_is_locally_stable_and_slope_is_dh_du(loop3):
    ls = local_stability(loop3, 1.0, 0.4, 0.04)
    ss = theorem1(loop3, 1.0, 0.4, 0.04)
    assert ls.slope == pytest.approx(float(dh_du(ss.u_bar, -1, 1, 4.16)), rel=1e-12)
    assert ls.slope == pytest.approx(0.16557, abs=1e-5)
    assert ls.locally_stable and ls.internally_stable and ls.slowest_pole.real < -0.3
    # without noise the slope is 1: the linear closed loop
    assert local_stability(loop3, 1.0, 0.4, 0.0).slope == 1.0


def test_noise_stabilises_an_unstable_equilibrium():
    loop = DOBLoop(**NOISE_STABILISED)
    free = local_stability(loop, 1.0, 0.3, 0.0)
    noisy = local_stability(loop, 1.0, 0.3, 0.1)
    assert not free.locally_stable and free.slowest_pole.real == pytest.approx(0.1012, abs=1e-3)
    assert noisy.locally_stable and noisy.slowest_pole.real == pytest.approx(-0.095, abs=2e-3)
    assert noisy.slope == pytest.approx(0.549, abs=1e-3)
    assert "unstable" in free.reason and "locally stable" in noisy.reason


def _simulate(loop, sigma, d=0.3):
    from nite import simulate

    kw = dict(r=1.0, d=d, d_time=0.0, sigma=sigma, window=(100.0, 150.0), keep=1)
    mc = simulate(loop, 150.0, 1e-3, runs=8, seed=1, **kw)
    avg = simulate(loop, 150.0, 1e-3, averaged=True, **kw)
    late = avg.t > 100.0
    return float(mc.mean_error[0]), float(np.ptp(avg.y[0, 0][late]))


def test_locally_stable_equilibrium_is_where_the_monte_carlo_mean_settles():
    """sigma = 0.1: locally stable; the averaged loop settles (no oscillation) and the Monte
    Carlo mean of 8 runs is within 0.02 of Theorem 1's -0.2200 (measured: -0.2273 +- 0.0023;
    the 0.007 gap is the averaging approximation at this noise level, as in Figs. 9-10)."""
    loop = DOBLoop(**NOISE_STABILISED)
    pred = float(theorem1(loop, 1.0, 0.3, 0.1).e_ss)
    assert pred == pytest.approx(-0.2200, abs=1e-4)
    assert local_stability(loop, 1.0, 0.3, 0.1).locally_stable
    mean, ptp = _simulate(loop, 0.1)
    assert abs(mean - pred) < 0.02 and ptp < 1e-3


@pytest.mark.parametrize("sigma, pred", [(0.0, 0.0), (0.05, -0.0395)])
def test_locally_unstable_equilibrium_is_not_where_the_loop_settles(sigma, pred):
    """sigma = 0 and 0.05: not locally stable; the loop oscillates (peak-to-peak > 0.1 over
    the window, measured 0.33 and 0.22) and its mean misses the prediction by > 0.05
    (measured -0.27 and -0.15)."""
    loop = DOBLoop(**NOISE_STABILISED)
    assert float(theorem1(loop, 1.0, 0.3, sigma).e_ss) == pytest.approx(pred, abs=1e-4)
    assert not local_stability(loop, 1.0, 0.3, sigma).locally_stable
    mean, ptp = _simulate(loop, sigma)
    assert ptp > 0.1 and abs(mean - pred) > 0.05


@pytest.mark.parametrize("change, block, fragment", [
    (dict(filter="1/((1-0.1*s)*(0.1*s+1))"), "Q", "Q has an unstable pole"),
    (dict(plant="2*(s-1)/(s*(s-1)*(s+3))"), "P", "P cancels the factor (s - 1)"),
    (dict(controller="4*(s-2)/(s-2)"), "C", "C cancels the factor (s - 2)"),
    (dict(controller="4*s/s"), "C", "a marginal pole-zero cancellation at s = 0"),
    # left of the axis by less than round-off: marginal, not called unstable
    (dict(controller="4*(s+1e-12)/(s+1e-12)"), "C", "(a marginal pole-zero cancellation"),
    (dict(controller="4*(s-2)/(s-2)"), "C", "(an unstable pole-zero cancellation at s = 2"),
    (dict(nominal="(s-2)/(s*(s+4)*(s-2))"), "Pn", "Pn cancels the factor (s - 2)"),
    (dict(nominal="(1-0.5*s)/(s*(s+4))", filter="(1-0.5*s)/(0.1*s+1)**3",
          plant="2*(1-0.5*s)/(s*(s+3))"), "W", "W = Q/Pn cancels an unstable factor"),
])
def test_internal_instability_is_named_with_the_fix(change, block, fragment):
    base = dict(plant="2/(s*(s+3))", nominal="1/(s*(s+4))", controller="4",
                filter="1/(0.1*s+1)**2", limits=(-1, 1))
    loop = DOBLoop(**{**base, **change})
    found = internal_findings(loop)
    assert [f.block for f in found] == [block]
    assert fragment in found[0].message
    ls = local_stability(loop, 1.0, 0.0, 0.0) if block != "Q" else None
    if ls is not None:
        assert not ls.locally_stable and not ls.internally_stable


def test_hidden_unstable_cancellation_in_w_survives_minreal():
    """W = Q/Pn with Pn and Q sharing the zero s = 2: python-control's minimal W has no
    trace of it, but the polynomials as given do."""
    loop = DOBLoop(plant="2*(1-0.5*s)/(s*(s+3))", nominal="(1-0.5*s)/(s*(s+4))",
                   controller="4", filter="(1-0.5*s)/(0.1*s+1)**3", limits=(-1, 1))
    import control

    assert np.all(np.real(control.poles(loop.W)) < 0)        # hidden by minreal
    (f,) = internal_findings(loop)
    assert f.root == pytest.approx(2.0, rel=1e-9)


def test_sound_paper_loops_have_no_findings():
    for make in (paper.eq3, paper.eq3_pi, paper.eq3_q3, paper.eq17):
        assert internal_findings(make()) == []


def test_a_fast_stable_pole_does_not_make_a_slow_one_look_marginal():
    """Each root is judged against its own size: P with a pole at -1e9 next to the loop's
    -0.45 is locally stable (a tolerance scaled by the largest pole called it marginal)."""
    from nite import DOBLoop
    from nite.local import local_stability

    loop = DOBLoop("1/((1e-9*s+1)*s)", "1/(s*(s+4))", "4", "1/(0.1*s+1)**2", -1, 1)
    res = local_stability(loop, 1.0, 0.4, 0.04)
    assert res.locally_stable
    assert res.slowest_pole.real == pytest.approx(-0.45277, abs=1e-4)
