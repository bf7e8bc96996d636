import numpy as np
import pytest

from nite import paper
from nite.errors import ExpressionError, LoopError, NiteWarning
from nite.loop import DOBLoop


@pytest.mark.parametrize("make, kappa_per_sigma", [
    (paper.eq3, 104.0),      # C_inf = 4, W_inf = 100 (digest, Eq. 3)
    (paper.eq3_q3, 4.0),     # guideline 2: W strictly proper, kappa = C_inf sigma (Fig. 12)
    (paper.eq17, 33.4),      # C_inf = 8.4, W_inf = 25 (Section 6)
])
def test_kappa_per_sigma(make, kappa_per_sigma):
    loop = make()
    assert loop.kappa(1.0) == pytest.approx(kappa_per_sigma, rel=1e-12)
    R = loop.realization()
    assert R.kappa(1.0)[0] == pytest.approx(kappa_per_sigma, rel=1e-12)


def test_eq3_gains(loop3):
    assert loop3.P0 == np.inf and loop3.Pn0 == np.inf
    assert loop3.C0 == 4.0 and loop3.W0 == 0.0
    assert loop3.W_inf == pytest.approx(100.0, rel=1e-12)
    assert paper.eq3_pi().C0 == np.inf


def test_mimo_kappa():
    R = paper.mimo_eq18_23()
    np.testing.assert_allclose(R.kappa([1.0, 1.0]), [102.0, 104.0], rtol=1e-12)


BASE = dict(P="2/(s*(s+3))", Pn="1/(s*(s+4))", C="4", Q="1/(0.1*s+1)**2", alpha=-1, beta=1)


@pytest.mark.parametrize("change, error, fragment", [
    (dict(alpha=1, beta=-1), LoopError, "alpha < beta"),
    (dict(alpha=1, beta=1), LoopError, "alpha < beta"),
    (dict(beta=float("inf")), LoopError, "finite"),
    (dict(Q="2/(0.1*s+1)**2"), LoopError, "unit dc gain"),
    (dict(Q="1/(0.1*s+1)"), LoopError, "relative degree >= 2"),
    (dict(P="s/(s+1)"), LoopError, "strictly proper"),
    (dict(C="s**2/(s+1)"), LoopError, "improper"),
    (dict(C="nan"), ExpressionError, "unknown name"),
    (dict(P="2/(s*(s+3e400))"), ExpressionError, "non-finite"),
    (dict(P="2/(s*(s+3)"), ExpressionError, "cannot parse"),
])
def test_bad_loops_are_named(change, error, fragment):
    with pytest.raises(error, match=fragment):
        DOBLoop(**{**BASE, **change})


def test_relative_degree_mismatch_warns():
    with pytest.warns(NiteWarning, match="relative degree"):
        DOBLoop(**{**BASE, "P": "2/(s*(s+3)*(s+5))", "Q": "1/(0.1*s+1)**3"})


def test_realization_matches_transfer_functions(loop3):
    """u/n of the realization is -(C + W); y/v is P, at a few frequencies."""
    import control

    R = loop3.realization()
    sys = control.ss(R.A, np.hstack([R.Bv, R.Bs]), np.vstack([R.Cu, R.Cy]),
                     np.vstack([np.hstack([np.zeros((1, 1)), R.Dus]), np.zeros((1, 2))]))
    for w in (0.3, 3.0, 30.0):
        s = 1j * w
        G = sys(s)
        # open loop in v (no saturation feedback): y = P v, u = Q v - (C + W) P v
        np.testing.assert_allclose(G[1, 0], loop3.P(s), rtol=1e-9)
        np.testing.assert_allclose(G[0, 0], loop3.Q(s) - (loop3.C(s) + loop3.W(s)) * loop3.P(s),
                                   rtol=1e-9)
        np.testing.assert_allclose(G[0, 1], -(loop3.C(s) + loop3.W(s)), rtol=1e-9)


# ---- one vocabulary, python-control objects in, cached realization -------------------------
ENG = dict(plant="2/(s*(s+3))", nominal="1/(s*(s+4))", controller="4",
           filter="1/(0.1*s+1)**2", limits=(-1, 1))


def test_engineer_names_paper_names_and_positional_give_the_same_loop(loop3):
    for loop in (DOBLoop(**ENG), DOBLoop(**BASE),
                 DOBLoop("2/(s*(s+3))", "1/(s*(s+4))", "4", "1/(0.1*s+1)**2", -1, 1)):
        assert loop.W_inf == pytest.approx(100.0, rel=1e-12) and loop.C_inf == 4.0
        assert loop.limits == (-1.0, 1.0) and loop.alpha == -1.0
        assert loop.text() == loop3.text()


def test_python_control_objects_and_numpy_scalars_are_accepted(loop3):
    import control

    loop = DOBLoop(plant=control.tf([2.0], [1.0, 3.0, 0.0]), nominal=control.ss(loop3.Pn),
                   controller=np.int64(4), filter=loop3.Q, limits=(np.int64(-1), np.float32(1)))
    assert loop.noise_gain == pytest.approx(104.0, rel=1e-9)
    assert loop.C0 == 4.0 and loop.beta == 1.0


@pytest.mark.parametrize("kwargs, error, fragment", [
    (dict(ENG, alpha=-1), LoopError, "not both"),
    (dict(ENG, P="1/s**2"), LoopError, "give P or plant, not both"),
    ({k: v for k, v in ENG.items() if k != "filter"}, LoopError, "missing filter"),
    ({k: v for k, v in ENG.items() if k != "limits"}, LoopError, "missing saturation limits"),
    (dict(ENG, limits=(1,)), TypeError, "limits must be a pair"),
    (dict(ENG, limits="ab"), TypeError, "limits must be a pair"),
    (dict(ENG, limits=("x", 1)), TypeError, "limit alpha must be a number"),
    (dict(ENG, controller=[4]), TypeError, "expected an expression string"),
    (dict(ENG, plant="(s-s)/(s+1)"), LoopError, "identically zero"),
    (dict(ENG, nominal="0*s/(s+1)"), LoopError, "identically zero"),
    (dict(ENG, plant="1e-400/(s+1)"), ExpressionError, "underflows"),
])
def test_bad_arguments_are_named(kwargs, error, fragment):
    with pytest.raises(error, match=fragment.replace("(", r"\(")):
        DOBLoop(**kwargs)


def test_alpha_as_a_string_is_a_type_error():
    from nite.errors import NiteTypeError

    with pytest.raises(NiteTypeError, match="limit alpha must be a number"):
        DOBLoop(**{**BASE, "alpha": "x"})


def test_realization_is_computed_once_and_read_only(loop3):
    R = loop3.realization()
    assert loop3.realization() is R
    with pytest.raises(ValueError):
        R.A[0, 0] = 1.0


def test_loop_is_immutable(loop3):
    with pytest.raises(AttributeError, match="immutable"):
        loop3.alpha = 0.0


@pytest.mark.parametrize("limits", [(-1e17, 1e17), (-1, 1e308), (-1e300, 1e300)])
def test_limits_too_far_out_for_h_are_refused_in_one_line(limits):
    """Found by the hostile tester: with limits of 1e17, h(u_ss) came out -16 where it must be
    -d, and the loop doctor reported a NITE of 200 %."""
    from nite.errors import LoopError

    with pytest.raises(LoopError, match=r"beyond ±1e\+09.*larger units"):
        DOBLoop(plant="2/(s*(s+3))", nominal="1/(s*(s+4))", controller="4",
                filter="1/(0.1*s+1)**2", limits=limits)


def test_limits_at_the_bound_keep_theorem1_accurate():
    from nite import theorem1

    loop = DOBLoop(plant="2/(s*(s+3))", nominal="1/(s*(s+4))", controller="4",
                   filter="1/(0.1*s+1)**2", limits=(-1e9, 1e9))
    ss = theorem1(loop, 1.0, 0.5, 0.04)
    # far from the limits the averaged loop is linear: h(u) = u = -d, no NITE (to 1e-6)
    assert abs(float(ss.e_ss)) < 1e-6


def _interconnected(loop):
    """Fig. 1 through python-control's interconnect, the way nite built it before: the
    reference the composed realization is held to."""
    import control

    from nite.loop import _ss, _sum

    blocks = [_ss(loop.P, "P", "vp", "y"), _ss(loop.C, "C", "e", "uc"),
              _ss(loop.W, "W", "ym", "z1"), _ss(loop.Q, "Q", "v", "z2"),
              _sum(["v", "d"], "vp", "plant_in"), _sum(["y", "n"], "ym", "sensor"),
              _sum(["r", "-ym"], "e", "error"), _sum(["uc", "-z1", "z2"], "u", "control")]
    sys = control.interconnect(blocks, inplist=["v", "r", "d", "n"], outlist=["u", "y"],
                               check_unused=False)
    return [np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D)]


def _composed(R):
    B = np.hstack([R.Bv, R.Br, R.Bd, R.Bs])
    D = np.zeros((2, 4))
    D[0, 1], D[0, 3] = R.Dur[0, 0], R.Dus[0, 0]
    return [R.A, B, np.vstack([R.Cu, R.Cy]), D]


def _random_loop(rng):
    def poly(n):
        c = np.round(rng.uniform(0.5, 5.0, n + 1), 3)
        return "+".join(f"{x:g}*s**{n - i}" for i, x in enumerate(c))
    n = int(rng.integers(1, 5))
    m = int(rng.integers(0, n))
    P = f"({poly(m)})/({poly(n)})"
    Pn = P if rng.random() < 0.5 else f"({poly(m)})/({poly(n)})"
    tau = round(float(rng.uniform(0.01, 0.2)), 3)
    C = rng.choice(["4", "-0.5", "(2*s+3)/s", "(s+1)/(0.05*s+1)", "1/s", "2/(s+3)",
                    "0*s/(s-1)"])
    Q = rng.choice([f"1/({tau}*s+1)**{n + 1}", f"({3 * tau}*s+1)/({tau}*s+1)**{n + 1}"])
    return DOBLoop(plant=P, nominal=Pn, controller=C, filter=Q, limits=(-1, 1))


@pytest.mark.parametrize("make", [paper.eq3, paper.eq3_pi, paper.eq3_q3, paper.eq17,
                                  lambda: paper.eq16("pi")])
def test_realization_is_python_controls_interconnect(make):
    """The composed Fig. 1 has python-control's states, inputs and outputs, entry for entry
    within 2 ulps (its interconnect linearizes by forward differences: some of its entries
    are an ulp off the exact product; Eq. 3's and its PI variant's are bit for bit)."""
    loop = make()
    mine, ref = _composed(loop.realization()), _interconnected(loop)
    for m, r in zip(mine, ref, strict=True):
        assert m.shape == r.shape
        np.testing.assert_allclose(m, r, rtol=4.5e-16, atol=0)
    if make in (paper.eq3, paper.eq3_pi):
        assert all(np.array_equal(m, r) for m, r in zip(mine, ref, strict=True))


def test_random_loops_realize_as_python_control_does():
    rng = np.random.default_rng(7)
    for _ in range(40):
        loop = _random_loop(rng)
        for m, r in zip(_composed(loop.realization()), _interconnected(loop), strict=True):
            assert m.shape == r.shape
            np.testing.assert_allclose(m, r, rtol=1e-15, atol=1e-15 * np.abs(r).max())


def test_simulation_and_lmi_import_no_python_control():
    """The continuous simulation and the LMI test of a DOBLoop run on the exact blocks: a
    fresh process imports no python-control, and the simulation no scipy.signal either
    (cvxpy 1.4, the oldest supported, imports it itself)."""
    import subprocess
    import sys

    code = ("import sys; from nite import paper, simulate; from nite.stability import "
            "assumption1; loop = paper.eq3(); simulate(loop, 1.0, 1e-3); "
            "print(sorted(m for m in ('control', 'scipy.signal') if m in sys.modules)); "
            "print(assumption1(loop).verdict, 'control' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["[]", "marginal", "False"]
