import numpy as np

from nite import paper
from nite.loop import DOBLoop
from nite.stability import assumption1, lmi_matrix


def test_eq3_satisfies_assumption1_marginally(loop3):
    """The paper: Eq. (3) satisfies Assumption 1 "with appropriate M and N" (p. 3931).

    It does so as a non-strict LMI: P integrates, H(0) = 1, so sup Re H(jw) = 1 at w = 0.
    """
    res = assumption1(loop3)
    assert res.feasible and res.verdict == "marginal"
    assert abs(res.margin) < 1e-7
    assert res.fdi_max == np.float64(res.fdi_max) and abs(res.fdi_max - 1) < 1e-9
    assert res.fdi_at == 0.0
    # independent check of the certificate (in the balanced coordinates the solver used)
    assert res.min_eig_M > 0 and res.N > 0 and res.max_eig < 1e-7


def test_eq17_is_infeasible(loop17):
    """Remark 2: an unstable plant cannot satisfy Assumption 1."""
    res = assumption1(loop17)
    assert not res.feasible and res.verdict == "infeasible"
    assert res.fdi_max > 1.05       # Re H(jw) = 1.059 at about 2.1 rad/s


def test_stable_plant_is_strictly_feasible_and_certificate_checks():
    loop = DOBLoop("2/((s+1)*(s+3))", "1/((s+1)*(s+4))", "4", "1/(0.1*s+1)**2", -1, 1)
    res = assumption1(loop)
    assert res.verdict == "strict" and res.margin > 1e-5
    assert res.fdi_max < 0.82       # Re H(jw) <= H(0) = 0.8125
    # the certificate checks in loop.H's own coordinates, independently of the solver
    H = loop.H
    A, B, C, D = (np.asarray(m, float) for m in (H.A, H.B, H.C, H.D))
    assert np.max(np.linalg.eigvalsh(lmi_matrix(A, B, C, D, res.M, res.N))) < 0
    assert np.min(np.linalg.eigvalsh(res.M)) > 0


def test_guideline1_loop_fails_assumption1():
    """Not in the paper: Eq. (3) with C = (4s+1)/s violates Eq. (7) (Re H = 1.057 > 1)."""
    res = assumption1(paper.eq3_pi())
    assert res.verdict == "infeasible" and res.fdi_max > 1.05
