import numpy as np
import pytest

from nite import paper
from nite._python_control_ref import python_control_response
from nite.errors import DivergenceError, NiteError, NiteTypeError, NiteWarning, SimulationError
from nite.loop import DOBLoop
from nite.simulation import noise_samples, simulate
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
    """Digest: about -0.315 at dt = 1e-3, -0.306 at dt = 1e-4 (theory -0.3059).

    Two step sizes, the same streams: the gap to Theorem 1 shrinks from dt = 1e-3 to
    2.5e-4 (by more than 4 combined standard errors) and the fine one is within 4 standard
    errors plus 4 dt of the paper's value.
    """
    kw = dict(d=1.5, d_time=50, sigma=0.1, runs=32, seed=1, window=(70, 90), keep=0)
    coarse = simulate(loop17, 90, 1e-3, **kw)
    fine = simulate(loop17, 90, 2.5e-4, **kw)
    gap_c = abs(coarse.mean_error[0] - (-0.3059))
    gap_f = abs(fine.mean_error[0] - (-0.3059))
    assert gap_f < 4 * fine.stderr[0] + 4 * 2.5e-4
    assert gap_c - gap_f > 4 * np.hypot(coarse.stderr[0], fine.stderr[0])


def test_noise_is_seeded_per_realization(loop3):
    kw = dict(d=0.4, d_time=5, sigma=0.04, seed=7, window=(5, 10))
    a = simulate(loop3, 10, 1e-3, runs=3, keep=3, **kw)
    b = simulate(loop3, 10, 1e-3, runs=3, keep=3, **kw)
    np.testing.assert_array_equal(a.y, b.y)                       # identical rerun
    c = simulate(loop3, 10, 1e-3, runs=70, keep=3, threads=1, **kw)
    np.testing.assert_array_equal(a.y, c.y[:3])                   # run i is run i, whatever runs
    d = simulate(loop3, 10, 1e-3, runs=70, keep=3, threads=2, **kw)
    np.testing.assert_array_equal(c.error, d.error)               # whatever the threads
    np.testing.assert_array_equal(c.mean_error, d.mean_error)
    assert not np.array_equal(a.y[0], a.y[1])


@pytest.mark.parametrize("kind, hold", [("gaussian", 1), ("uniform", 1), ("gaussian", 3)])
def test_simulator_draws_exactly_the_documented_stream(loop3, kind, hold):
    """The documented noise (numpy, apart from the kernel), given back as the noise,
    reproduces the seeded runs bit for bit: the kernel draws exactly that stream."""
    kw = dict(d=0.4, d_time=1, record_every=1, keep=3, runs=3, window=(1, 2))
    seeded = simulate(loop3, 2, 1e-3, noise=kind, sigma=0.04, seed=123, noise_hold=hold, **kw)
    n = np.stack([noise_samples(123, i, 2000, noise=kind, sigma=0.04, noise_hold=hold)
                  for i in range(3)])
    given = simulate(loop3, 2, 1e-3, noise=n, **kw)
    np.testing.assert_array_equal(seeded.y, given.y)
    np.testing.assert_array_equal(seeded.u, given.u)
    np.testing.assert_array_equal(seeded.error, given.error)
    assert given.noise == "given"


def test_noise_callable_equals_array(loop3):
    n = np.stack([noise_samples(5, i, 3000, sigma=0.04) for i in range(2)])
    calls = []

    def replay(run, k0, m):
        calls.append((run, k0, m))
        return n[run, :, k0:k0 + m]

    kw = dict(record_every=1, keep=2, runs=2, window=(1, 3))
    a = simulate(loop3, 3, 1e-3, noise=n, **kw)
    b = simulate(loop3, 3, 1e-3, noise=replay, **kw)
    np.testing.assert_array_equal(a.y, b.y)
    assert sorted({c[0] for c in calls}) == [0, 1] and calls[0][1] == 0


def test_noise_hold_lowers_noise_bandwidth(loop3):
    """Holding each sample 50 steps (20 Hz instead of 1 kHz) puts the noise inside the
    loop's bandwidth: part of it is tracked instead of being averaged by the saturation,
    so the NITE shrinks.

    Measured (64 runs, seed 3): white -0.452 +- 0.0006, held -0.350 +- 0.004. Asserted:
    both negative, held above white by more than 4 combined standard errors, and by less
    than 0.2 (the same order: the noise level is unchanged).
    """
    kw = dict(d=0.4, d_time=20, sigma=0.04, runs=64, seed=3, window=(30, 50), keep=0)
    white = simulate(loop3, 50, 1e-3, **kw)
    held = simulate(loop3, 50, 1e-3, noise_hold=50, **kw)
    diff = held.mean_error[0] - white.mean_error[0]
    assert white.mean_error[0] < -0.4 and held.mean_error[0] < 0
    assert diff > 4 * np.hypot(held.stderr[0], white.stderr[0])
    assert diff < 0.2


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


def test_lanes_pad_a_block_of_four_or_more_runs_to_a_multiple_of_sixteen():
    from nite.simulation import _lanes
    assert [_lanes(w) for w in (1, 2, 3, 4, 8, 16, 17, 36, 64)] == [1, 2, 3, 16, 16, 16, 32,
                                                                    48, 64]


@pytest.mark.parametrize("case", ["bldc_hall", "given_array", "given_callable", "diverging"])
def test_padding_lanes_change_no_run(case, monkeypatch):
    """A block padded with copies of its first run (simulation._lanes) gives every run, the
    window errors and the streamed statistics bit for bit as unpadded lanes do: the Hall
    sensor's per-run phase, noise the caller gives (array and callable) and a divergence."""
    from nite import simulation
    if case == "bldc_hall":
        R = paper.bldc_testbed("p")
        x0 = R.equilibrium(2000.0, 0.0)
        run = lambda: simulate(R, 0.3, r=2000.0, d=-7.0, d_time=0.1, x0=x0, runs=9,  # noqa: E731
                               seed=5, keep=9, window=(0.2, 0.3), record_every=30)
    elif case == "given_array":
        noise = 0.04 * np.random.default_rng(3).standard_normal((6, 1, 3000))
        run = lambda: simulate(paper.eq3(), 3.0, 1e-3, noise=noise, runs=6, keep=6,  # noqa: E731
                               d=0.5, d_time=1.0)
    elif case == "given_callable":
        def noise(r, k0, n):
            return 0.03 * np.sin(0.1 * np.arange(k0, k0 + n) + r)[None, :]
        run = lambda: simulate(paper.eq3(), 3.0, 1e-3, noise=noise, runs=5, keep=5,  # noqa: E731
                               d=0.5, d_time=1.0)
    else:
        def run():
            with pytest.raises(DivergenceError) as info:
                simulate(paper.eq17(), 100, 1e-3, d=3.0, d_time=1.0, sigma=0.02, runs=6)
            return str(info.value)
    padded = run()
    monkeypatch.setattr(simulation, "PAD_FROM", 10 ** 9)
    plain = run()
    if case == "diverging":
        assert padded == plain
        return
    for f in ("y", "u", "v", "error", "y_mean", "y_std"):
        assert np.array_equal(np.asarray(getattr(padded, f)), np.asarray(getattr(plain, f)),
                              equal_nan=True), f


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
    (dict(dt=0.0), "dt must be > 0"),
    (dict(dt=-1e-3), "dt must be > 0"),
    (dict(dt="1e-3"), "dt must be a number"),
    (dict(t_final=-1.0), "t_final must be > 0"),
    (dict(t_final="150"), "t_final must be a number"),
    (dict(t_final=float("nan")), "t_final must be a finite number"),
    (dict(runs=0), "runs must be >= 1"),
    (dict(runs=2.5), "runs must be a whole number"),
    (dict(runs=True), "runs must be a whole number"),
    (dict(seed=-1), "seed must be >= 0"),
    (dict(seed=1.5), "seed must be a whole number"),
    (dict(seed=2 ** 64), "seed must be <="),
    (dict(sigma=-0.1), "sigma must be finite and >= 0"),
    (dict(sigma=[0.1, 0.2]), "one per output"),
    (dict(sigma="big"), "sigma must be numbers"),
    (dict(noise="pink"), "noise must be one of"),
    (dict(noise=np.zeros((2, 5))), "noise array must have shape"),
    (dict(noise=np.full((1, 10000), np.nan)), "noise array must be finite"),
    (dict(noise=np.zeros((1, 10000)), sigma=0.04), "not both"),
    (dict(noise=np.zeros((1, 10000)), noise_hold=2), "noise_hold applies"),
    (dict(window=(8.0, 2.0)), "window"),
    (dict(window=(0.5,)), r"window must be \(t0, t1\)"),
    (dict(window="late"), "window must be a number"),
    (dict(noise_hold=0), "noise_hold must be >= 1"),
    (dict(record_every=0), "record_every must be >= 1"),
    (dict(record_every=2.5), "record_every must be a whole number"),
    (dict(keep=-1), "keep must be >= 0"),
    (dict(threads=-1), "threads must be >= 1"),
    (dict(threads=0), "threads must be >= 1"),
    (dict(x0=[np.nan, 0, 0, 0, 0]), "x0 must be finite"),
    (dict(x0=[0, 0]), "x0 needs"),
    (dict(d="big"), "d must be a number"),
    (dict(d=0.4, d_time=-1.0), "d_time must be >= 0"),
    (dict(d=[(1.0, 0.4), (1.0, 0.5)]), "same time"),
    (dict(d=[(-1.0, 0.4)]), "d\\[0\\] time must be >= 0"),
    (dict(d=[(1.0, "x")]), "d\\[0\\] value must be numbers"),
    (dict(d=[(1.0, 0.4)], d_time=2.0), "leave d_time unset"),
    (dict(r=[(0.0, 1.0)] * 100_001), "at most 100000"),
    (dict(averaged=1), "averaged must be True or False"),
    (dict(averaged_noise="pink", averaged=True), "averaged_noise must be one of"),
    (dict(progress="yes"), "progress must be"),
])
def test_bad_simulation_inputs(loop3, kw, fragment):
    """Each bad argument raises a NiteError (one line) that names the argument."""
    args = {"t_final": 10.0, "dt": 1e-3, **kw}
    with pytest.raises(NiteError, match=fragment) as info:
        simulate(loop3, args.pop("t_final"), args.pop("dt"), **args)
    assert "\n" not in str(info.value) and len(str(info.value)) < 300


def test_wrong_types_are_type_errors(loop3):
    with pytest.raises(NiteTypeError):
        simulate(loop3, "150", 1e-3)
    with pytest.raises(TypeError):
        simulate(loop3, 10, 1e-3, runs=2.5)
    with pytest.raises(NiteTypeError, match="DOBLoop or a LoopRealization"):
        simulate("eq3", 10, 1e-3)


def test_recording_that_cannot_fit_is_refused_up_front(loop3):
    """4 kept runs x 2e9 points would need ~ 190 GB: refused at once, with the estimate (4
    runs: 8e9 steps in all, within simulation.MAX_WORK)."""
    with pytest.raises(SimulationError, match=r"needs about [\d.]+ GiB .*record_every"):
        simulate(loop3, 2e6, 1e-3, runs=4, keep=4, record_every=1)


def test_too_many_runs_are_refused_naming_runs_not_the_recording(loop3):
    """Found by the hostile tester: a billion runs were told to raise record_every."""
    with pytest.raises(SimulationError, match=r"1000000000 runs.*: lower runs"):
        simulate(loop3, 3.0, 1e-3, runs=10**9, keep=0)



def test_a_call_of_more_steps_than_max_work_is_refused_before_it_runs(loop3):
    """A million runs of Fig. 3 (a typo of 10) would run for an hour: refused at once, one
    line naming the fix, and so is the smallest call above the bound."""
    from nite.simulation import MAX_WORK

    with pytest.raises(SimulationError) as info:
        simulate(loop3, 150.0, 1e-3, runs=10**6, keep=0)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("1000000 runs of 150000 steps is 1.5e+11 steps")
    assert f"at most {MAX_WORK:.0e}): lower runs or t_final, raise dt" in msg
    with pytest.raises(SimulationError, match="steps in all"):
        simulate(loop3, 1.0, 1e-3, runs=MAX_WORK // 1000 + 1, keep=0)

def test_statistics_stream_exactly_and_memory_stays_flat(loop3):
    """Streamed mean/stderr equal the per-run sample's; memory (tracemalloc peak of the
    arrays) does not grow with the runs beyond the 8 bytes per run of ``error``."""
    import tracemalloc

    kw = dict(d=0.4, d_time=1, sigma=0.04, window=(1, 2), keep=0, threads=1)
    peaks = {}
    for runs in (64, 1024):
        tracemalloc.start()
        res = simulate(loop3, 2, 1e-3, runs=runs, **kw)
        peaks[runs] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        np.testing.assert_allclose(res.mean_error, res.error.mean(axis=0), rtol=1e-12)
        np.testing.assert_allclose(res.stderr, res.error.std(axis=0, ddof=1) / np.sqrt(runs),
                                   rtol=1e-9)
    assert peaks[1024] - peaks[64] < 200_000 + 16 * 1024    # a few blocks in flight + error


def test_progress_callable_sees_every_step(loop3):
    seen = []
    simulate(loop3, 2, 1e-3, sigma=0.04, runs=70, keep=0, threads=2,
             progress=lambda done, total: seen.append((done, total)))
    assert seen[-1] == (2000 * 70, 2000 * 70)
    assert [s[0] for s in seen] == sorted(s[0] for s in seen)


def test_to_response_is_python_control_time_response(loop3):
    import control
    import matplotlib

    matplotlib.use("Agg")
    res = simulate(loop3, 2, 1e-3, sigma=0.04, runs=3, keep=2, d=0.4, d_time=1,
                   record_every=10)
    resp = res.to_response()
    assert isinstance(resp, control.TimeResponseData)
    assert resp.outputs.shape == (3, 2, res.t.size)            # [y, u, v] x trace x time
    np.testing.assert_array_equal(resp.outputs[0], res.y[:, 0, :])
    np.testing.assert_array_equal(resp.outputs[2], res.v[:, 0, :])
    np.testing.assert_array_equal(resp.inputs[1, 0], res.d[0])
    cplt = control.time_response_plot(resp)
    assert cplt.lines.shape[0] >= 3
    pytest.importorskip("pandas", reason="to_pandas needs pandas (requested as a test dep)")
    df = resp.to_pandas()
    assert len(df) == 2 * res.t.size and "y[0]" in df.columns and "trace" in df.columns
    with pytest.raises(NiteError, match="keep >= 1"):
        simulate(loop3, 2, 1e-3, keep=0).to_response()


def test_coarse_dt_warns_once(loop3):
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        simulate(loop3, 5, 0.05)
        simulate(loop3, 5, 0.05, averaged=True)
    assert sum(issubclass(w.category, NiteWarning) for w in caught) == 1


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


def test_realization_and_discretization_are_cached_per_loop(monkeypatch):
    """A second simulate() of the same loop rebuilds neither the realization (python-control
    interconnect) nor its ZOH discretization; another loop object gets its own."""
    from nite import realization, simulation

    calls = {"real": 0, "disc": 0}
    real, disc = DOBLoop.realization, realization.LoopRealization.discretize

    def count_real(self):
        calls["real"] += 1
        return real(self)

    def count_disc(self, dt):
        calls["disc"] += 1
        return disc(self, dt)

    monkeypatch.setattr(DOBLoop, "realization", count_real)
    monkeypatch.setattr(realization.LoopRealization, "discretize", count_disc)
    simulation._LOOP_CACHE.clear()
    simulation._DISC_CACHE.clear()
    loop = DOBLoop(**STABLE)
    a = simulate(loop, 1, 1e-3, sigma=0.01)
    b = simulate(loop, 1, 1e-3, sigma=0.01)
    assert calls == {"real": 1, "disc": 1}
    np.testing.assert_array_equal(a.y, b.y)
    simulate(loop, 1, 5e-4)                                   # a new step: discretized again
    simulate(DOBLoop(**{**STABLE, "C": "5"}), 1, 1e-3)        # a new loop: built again
    assert calls == {"real": 2, "disc": 3}


def test_a_disturbance_after_the_horizon_is_refused(loop3):
    """It would never act while a prediction next to it assumes it (hostile test)."""
    with pytest.raises(SimulationError, match="would never act"):
        simulate(loop3, 2.0, 1e-3, d=0.4, d_time=3.0, sigma=0.04)
    simulate(loop3, 2.0, 1e-3, d=0.0, d_time=3.0)      # no disturbance: nothing to drop


WARM = (
    "import json; from nite import paper, timing; from nite.simulation import warm_up, simulate; "
    "loop = paper.eq3_q3(); kw = dict(sigma=0.02, runs=2, noise_hold=7); "
    "first = warm_up(loop, 0.05, 1e-3, **kw); c = timing.compile_seconds(); "
    "simulate(loop, 0.05, 1e-3, **kw); print(json.dumps([first, c]))"
)


@pytest.mark.slow     # subprocesses with an empty cache of their own: a cold compile
def test_warm_up_loads_a_cached_kernel_and_never_compiles(tmp_path):
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}

    def run():
        out = subprocess.run([sys.executable, "-c", WARM], env=env, capture_output=True,
                             text=True, check=True, timeout=600)
        return json.loads(out.stdout.strip().splitlines()[-1])

    first, compiled = run()
    assert first is False and compiled == 0.0      # an empty cache: nothing compiled
    again, compiled = run()                        # the simulate above filled the cache
    assert again is True and compiled == 0.0       # loaded, still nothing compiled


@pytest.mark.slow     # two cold compiles, in subprocesses with caches of their own
def test_compiling_says_so_in_one_line_when_watched_and_never_in_batch(tmp_path):
    import os
    import subprocess
    import sys

    code = ("import sys; from nite import paper, simulate; "
            "simulate(paper.eq3_q3(), 0.05, 1e-3, sigma=0.02, runs=2, noise_hold=11, "
            "progress=sys.argv[1] == 'bar')")
    env = {k: v for k, v in os.environ.items() if k != "TQDM_DISABLE"}

    def stderr(mode, cache):
        out = subprocess.run([sys.executable, "-c", code, mode], capture_output=True,
                             text=True, timeout=600, check=True,
                             env={**env, "NUMBA_CACHE_DIR": str(tmp_path / cache)})
        return [line for line in out.stderr.splitlines() if "compiling" in line]

    said = stderr("bar", "a")
    assert len(said) == 1 and "once" in said[0] and str(tmp_path / "a") in said[0]
    assert stderr("bar", "a") == []            # cached now: loading is not compiling
    assert stderr("quiet", "b") == []          # progress=False, not a terminal: silent


def test_noise_samples_beyond_memory_is_refused_in_one_line():
    from nite.errors import NiteError

    with pytest.raises(NiteError, match="GiB allowed: ask for fewer steps") as exc:
        noise_samples(0, 0, 10 ** 12)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("kw, name", [({"r": 1e308}, "r"), ({"r": [(0.0, 1.0), (1.0, -1e200)]},
                                                               "r"),
                                      ({"d": 1e151}, "d"), ({"sigma": 1e200}, "sigma")])
def test_signals_whose_squares_leave_64_bit_floats_are_refused(kw, name):
    """r, d or sigma beyond 1e150 would make the error's sum of squares infinite (an
    infinite mean error came back for r = 1e308): refused up front, naming the value."""
    with pytest.raises(NiteError, match=rf"^{name} = .*beyond .*1e\+150.*other units"):
        simulate(paper.eq3(), 0.5, 1e-3, runs=2, seed=1, **{"sigma": 0.04, **kw})


def test_the_largest_signal_taken_gives_finite_statistics(monkeypatch):
    import warnings

    from nite import simulation

    with warnings.catch_warnings():
        warnings.simplefilter("error")                 # and no overflow on the way
        res = simulate(paper.eq3(), 0.5, 1e-3, r=simulation.LARGEST_SIGNAL, sigma=0.04,
                       runs=4, seed=1)
    assert np.all(np.isfinite(res.error)) and res.mean_error[0] == pytest.approx(1e150)
    # beyond the bound (here let through), the statistics overflow: an error, never inf
    monkeypatch.setattr(simulation, "LARGEST_SIGNAL", 1e308)
    with pytest.raises(simulation.SimulationError, match="overflowed 64-bit floats"), \
            warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # r @ D overflows on the way
        simulate(paper.eq3(), 0.5, 1e-3, r=1e308, sigma=0.04, runs=4, seed=1)
