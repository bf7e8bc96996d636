import numpy as np
import pytest

from nite import paper
from nite.errors import DivergenceError, NiteWarning, SimulationError
from nite.loop import DOBLoop
from nite.python_control_ref import python_control_response
from nite.simulation import noise_stream, simulate
from nite.theory import theorem1

STABLE = dict(P="2/((s+1)*(s+3))", Pn="1/((s+1)*(s+4))", C="4", Q="1/(0.1*s+1)**2",
              alpha=-1, beta=1)


def test_noise_free_matches_python_control(loop3):
    """Same loop, python-control's input_output_response (RK45, max_step = dt): |dy| < 1e-3."""
    dt, tf, td = 1e-3, 6.0, 3.0
    res = simulate(loop3, tf, dt, r=1.0, d=0.4, d_time=td, record_every=1)
    T = res.t
    d = np.where(T >= td, 0.4, 0.0)
    y_ref = python_control_response(loop3.realization(), T, np.ones_like(T), d, 0 * T,
                                    max_step=dt)
    assert np.max(np.abs(res.y[0, 0] - y_ref[0])) < 1e-3
    assert np.max(np.abs(res.v[0, 0])) == pytest.approx(1.0)    # it does saturate


def test_averaged_simulation_settles_at_theorem1(loop3):
    res = simulate(loop3, 150, 1e-3, d=0.4, d_time=50, sigma=0.04, averaged=True,
                   window=(120, 150))
    assert res.mean_error[0] == pytest.approx(float(theorem1(loop3, 1, 0.4, 0.04).e_ss), abs=1e-5)


def test_stochastic_eq3_matches_theorem1_as_dt_shrinks(loop3):
    """Fig. 1 against Theorem 1: white noise at the step rate has an O(dt) averaging bias.

    Measured: about -2.8 dt (e.g. -0.0028 at dt = 1e-3). The check: the gap at dt = 2.5e-4
    is within 4 standard errors plus 4 dt of the prediction, and smaller than at dt = 1e-3.
    """
    theory = float(theorem1(loop3, 1, 0.4, 0.04).e_ss)
    kw = dict(d=0.4, d_time=50, sigma=0.04, runs=128, seed=11, window=(70, 110), keep=0)
    fine = simulate(loop3, 110, 2.5e-4, **kw)
    coarse = simulate(loop3, 110, 1e-3, **kw)
    gap_fine = abs(fine.mean_error[0] - theory)
    assert gap_fine < 4 * fine.stderr[0] + 4 * 2.5e-4
    assert gap_fine < 0.5 * abs(coarse.mean_error[0] - theory)


def test_stochastic_general_plant_matches_theorem1():
    """A plant without an integrator (the general Eq. 11 path, linear term 0.5)."""
    loop = DOBLoop(**STABLE)
    theory = float(theorem1(loop, 1, 0.4, 0.04).e_ss)
    res = simulate(loop, 60, 2.5e-4, d=0.4, d_time=20, sigma=0.04, runs=64, seed=5,
                   window=(35, 60), keep=0)
    assert abs(res.mean_error[0] - theory) < 4 * res.stderr[0] + 4 * 2.5e-4


def test_uniform_noise_matches_uniform_theory(loop3):
    theory = float(theorem1(loop3, 1, 0.4, 0.04, noise="uniform").e_ss)
    res = simulate(loop3, 110, 2.5e-4, d=0.4, d_time=50, sigma=0.04, noise="uniform",
                   runs=64, seed=2, window=(70, 110), keep=0)
    assert abs(res.mean_error[0] - theory) < 4 * res.stderr[0] + 4 * 2.5e-4


def test_eq17_converges_in_dt_toward_paper_value(loop17):
    """Digest: about -0.315 at dt = 1e-3, -0.306 at dt = 1e-4 (theory -0.3059)."""
    res = simulate(loop17, 90, 1e-4, d=1.5, d_time=50, sigma=0.1, runs=16, seed=1,
                   window=(70, 90), keep=0)
    assert abs(res.mean_error[0] - (-0.3059)) < 4 * res.stderr[0] + 1e-3


def test_noise_is_seeded_per_realization(loop3):
    kw = dict(d=0.4, d_time=5, sigma=0.04, seed=7, window=(5, 10))
    a = simulate(loop3, 10, 1e-3, runs=3, keep=3, **kw)
    b = simulate(loop3, 10, 1e-3, runs=3, keep=3, **kw)
    np.testing.assert_array_equal(a.y, b.y)                       # identical rerun
    c = simulate(loop3, 10, 1e-3, runs=70, keep=3, threads=1, **kw)
    np.testing.assert_array_equal(a.y, c.y[:3])                   # run i is run i, whatever runs
    assert not np.array_equal(a.y[0], a.y[1])
    z = noise_stream(7, 1).standard_normal(4)                      # the documented stream
    assert z.shape == (4,)


def test_noise_hold_lowers_noise_bandwidth(loop3):
    kw = dict(d=0.4, d_time=20, sigma=0.04, runs=16, seed=3, window=(30, 50), keep=0)
    white = simulate(loop3, 50, 1e-3, **kw)
    held = simulate(loop3, 50, 1e-3, noise_hold=50, **kw)
    assert abs(held.mean_error[0] - white.mean_error[0]) > 4 * max(held.stderr[0],
                                                                    white.stderr[0])


def test_mimo_tracks_without_noise_and_pi_removes_nite():
    kw = dict(r=[1, 1], d=[0.4, 0.6], d_time=50, window=(80, 100))
    nf = simulate(paper.mimo_eq18_23(), 100, 1e-3, **kw)
    np.testing.assert_allclose(nf.mean_error, 0, atol=1e-6)
    noisy = simulate(paper.mimo_eq18_23(), 100, 1e-3, sigma=0.04, runs=32, keep=0, **kw)
    assert np.all(noisy.mean_error < -0.2)                       # Fig. 22: both lose tracking
    pi = simulate(paper.mimo_eq18_23(pi=True), 100, 1e-3, sigma=0.04, runs=32, keep=0, **kw)
    assert np.all(np.abs(pi.mean_error) < 4 * pi.stderr + 2e-3)  # Fig. 23


def test_bldc_runs_at_its_own_rate():
    R = paper.bldc_testbed("p")
    res = simulate(R, 0.2, r=2000.0, d=-7.0, d_time=0.1, window=(0.1, 0.2))
    assert res.dt == pytest.approx(1 / 30000)
    with pytest.raises(SimulationError, match="sampled at dt"):
        simulate(R, 0.2, 1e-3)


def test_divergence_is_reported_with_time(loop17):
    """Eq. 17 has a pole at +1; a disturbance beyond the limits (|d| > 2) cannot be countered."""
    with pytest.raises(DivergenceError, match=r"diverged .* by t = (\d+\.?\d*) s") as info:
        simulate(loop17, 100, 1e-3, d=3.0, d_time=1.0)
    t = float(info.value.args[0].split("by t = ")[1].split(" s")[0])
    assert 1.0 < t < 100.0


def test_coarse_dt_warns(loop3):
    with pytest.warns(NiteWarning, match="not small against the loop's fastest pole"):
        simulate(loop3, 5, 0.05)


@pytest.mark.parametrize("kw, fragment", [
    (dict(dt=0.0), "dt must be a positive"),
    (dict(dt=-1e-3), "dt must be a positive"),
    (dict(t_final=-1.0), "t_final must be positive"),
    (dict(runs=0), "runs must be >= 1"),
    (dict(sigma=-0.1), "sigma must be finite and >= 0"),
    (dict(sigma=[0.1, 0.2]), "one per output"),
    (dict(noise="pink"), "unknown noise"),
    (dict(window=(8.0, 2.0)), "window"),
    (dict(noise_hold=0), "noise_hold"),
    (dict(d="big"), "must be a number"),
])
def test_bad_simulation_inputs(loop3, kw, fragment):
    args = {"t_final": 10.0, "dt": 1e-3, **kw}
    with pytest.raises(SimulationError, match=fragment):
        simulate(loop3, args.pop("t_final"), args.pop("dt"), **args)


def test_averaged_trajectory_follows_the_ensemble_mean(loop3):
    """Fig. 7: the averaged loop's y is "almost identical" to the stochastic loop's.

    Compared with the mean over 64 runs at every recorded time after the transient: within
    4 ensemble standard errors plus the O(dt) averaging bias allowance (4 dt).
    """
    kw = dict(d=0.4, d_time=20, sigma=0.04, record_every=100)
    avg = simulate(loop3, 60, 2.5e-4, averaged=True, **kw)
    mc = simulate(loop3, 60, 2.5e-4, runs=64, seed=4, keep=0, **kw)
    late = avg.t > 5
    dev = np.abs(avg.y[0, 0, late] - mc.y_mean[0, late])
    assert np.all(dev < 4 * mc.y_std[0, late] / np.sqrt(64) + 4 * 2.5e-4 + 2e-3)


def test_window_can_end_before_the_horizon(loop3):
    full = simulate(loop3, 60, 1e-3, d=0.4, d_time=20, sigma=0.0, window=(10, 20))
    # before the disturbance: tracking up to the start-up transient's tail (1e-6 at 10 s)
    assert abs(full.mean_error[0]) < 1e-4
    assert full.window == (10.0, 20.0)


def test_bldc_starts_at_its_operating_point():
    """From the equilibrium the ideal sensor holds 2000 rpm exactly; under the 7 V load
    (v_ss = 7 V, inside the limits) the Hall quantization leaves a small NITE only."""
    ideal = paper.bldc_testbed("p", sensor=None)
    res = simulate(ideal, 0.5, r=2000.0, d=0.0, x0=ideal.equilibrium(2000.0, 0.0),
                   window=(0.0, 0.5))
    assert abs(res.mean_error[0]) < 1e-3
    hall = paper.bldc_testbed("p")
    res = simulate(hall, 3.0, r=2000.0, d=-7.0, x0=hall.equilibrium(2000.0, -7.0),
                   window=(1.0, 3.0), record_every=30)
    assert 0 < res.mean_error[0] < 30                   # y below r: NITE toward the upper limit
    assert np.max(np.abs(res.y[0, 0] - 2000)) < 60      # quantization, no start-up transient
