import numpy as np
import pytest

from nite import paper
from nite.loop import DOBLoop
from nite.stability import assumption1, lmi_matrix

W_GRID = np.concatenate([np.logspace(-6, 4, 200001)])


def re_H(loop, w):
    """Re H(jw) of Eq. (6) straight from the blocks' polynomials (numpy, no state space):
    H = L / (1 + L), L = (C + W) P - Q. Independent of python-control and of the solver."""
    b = loop.blocks
    s = 1j * w
    L = (b["C"](s) + loop.W_rational(s)) * b["P"](s) - b["Q"](s)
    return np.real(L / (1 + L))


def test_eq3_satisfies_assumption1_marginally(loop3):
    """The paper: Eq. (3) satisfies Assumption 1 "with appropriate M and N" (p. 3931).

    It does so as a non-strict LMI: P integrates, H(0) = 1, so sup Re H(jw) = 1 at w = 0.
    """
    res = assumption1(loop3)
    assert res.feasible and res.verdict == "marginal"
    assert abs(res.margin) < 1e-7
    assert abs(res.fdi_max - 1) < 1e-9 and res.fdi_at == 0.0
    # independently: Re H(jw) < 1 at every w > 0 and tends to 1 as w -> 0 (H(0) = 1)
    re = re_H(loop3, W_GRID)
    assert np.all(re < 1) and re[0] > 1 - 1e-6
    # independent check of the certificate (in the balanced coordinates the solver used)
    assert res.min_eig_M > 0 and res.N > 0 and res.max_eig < 1e-7


def test_eq17_is_infeasible(loop17):
    """Remark 2: an unstable plant cannot satisfy Assumption 1."""
    res = assumption1(loop17)
    assert not res.feasible and res.verdict == "infeasible"
    assert res.fdi_max > 1.05       # Re H(jw) = 1.059 at about 2.1 rad/s
    re = re_H(loop17, W_GRID)
    # the solver-side grid is coarser: it finds the peak to 1e-4 of the dense one
    assert abs(res.fdi_max - re.max()) < 1e-4 * re.max()
    assert abs(res.fdi_at - W_GRID[np.argmax(re)]) < 0.01 * W_GRID[np.argmax(re)]


def test_stable_plant_is_strictly_feasible_and_certificate_checks():
    loop = DOBLoop("2/((s+1)*(s+3))", "1/((s+1)*(s+4))", "4", "1/(0.1*s+1)**2", -1, 1)
    res = assumption1(loop)
    assert res.verdict == "strict" and res.margin > 1e-5
    assert res.fdi_max == pytest.approx(0.8125, abs=1e-9)   # H(0) = L0/(1+L0), L0 = 13/3
    assert np.all(re_H(loop, W_GRID) <= 0.8125 + 1e-12)
    # the certificate checks in loop.H's own coordinates, independently of the solver
    H = loop.H
    A, B, C, D = (np.asarray(m, float) for m in (H.A, H.B, H.C, H.D))
    assert np.max(np.linalg.eigvalsh(lmi_matrix(A, B, C, D, res.M, res.N))) < 0
    assert np.min(np.linalg.eigvalsh(res.M)) > 0


def test_guideline1_loop_fails_assumption1():
    """Not in the paper: Eq. (3) with C = (4s+1)/s violates Eq. (7) (Re H = 1.057 > 1)."""
    res = assumption1(paper.eq3_pi())
    assert res.verdict == "infeasible" and res.fdi_max > 1.05
    assert abs(res.fdi_max - re_H(paper.eq3_pi(), W_GRID).max()) < 1e-4


@pytest.mark.parametrize("bad", ["x", None, 3.0])
def test_assumption1_names_a_wrong_argument(bad):
    from nite.errors import NiteTypeError

    with pytest.raises(NiteTypeError, match="loop must be a nite.DOBLoop"):
        assumption1(bad)


def test_a_margin_near_its_threshold_is_undetermined():
    """Eq. 3's margin is about -8.5e-10: 'marginal' at tol = 1e-7 (118x inside the band),
    'undetermined' at tol = 1e-9 (a factor 1.2 from the threshold), never a verdict."""
    from nite import paper
    from nite.stability import UNDETERMINED_FACTOR, assumption1

    clear = assumption1(paper.eq3())
    assert clear.verdict == "marginal" and clear.threshold_factor > 100
    near = assumption1(paper.eq3(), tol=1e-9)
    assert near.verdict == "undetermined" and not near.feasible
    assert 1.0 <= near.threshold_factor < UNDETERMINED_FACTOR
    assert near.M is None and "too close to call" in near.reason


@pytest.mark.parametrize("make", [paper.eq3, paper.eq3_pi, paper.eq3_q3, paper.eq17])
def test_frequency_check_is_python_controls_response(make):
    """frequency_check reads H(jw) as python-control's frequency_response and dcgain give it,
    and a loop's exact H(s) realizes as loop.H (so the certificate's coordinates hold)."""
    import control

    from nite.stability import frequency_check

    loop = make()
    H = loop.H
    assert all(np.array_equal(m, np.asarray(r, float)) for m, r in
               zip(loop.H_rational.ss(), (H.A, H.B, H.C, H.D), strict=True))
    sup, at = frequency_check(H)
    w = np.logspace(-3, 3, 301)
    ref = np.asarray(control.frequency_response(H, w).complex).ravel().real
    assert sup >= ref.max() - 1e-4 * abs(ref.max())
    if at == 0.0:
        assert sup == pytest.approx(float(np.real(control.dcgain(H))), rel=1e-12)
    else:
        assert sup == pytest.approx(float(np.real(H(1j * at))), rel=1e-12)


def test_a_statespace_from_the_caller_is_accepted():
    res = assumption1(paper.eq3().H)
    assert res.verdict == "marginal"
