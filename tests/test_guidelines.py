import numpy as np
import pytest

from nite import DOBLoop, paper
from nite.guidelines import assess, with_integral_action, with_strictly_proper_w


def test_guideline_loops_are_the_papers():
    """Guideline 1 on Eq. 3 gives C = (4s+1)/s (Fig. 11); guideline 2 gives Q = 1/(0.1s+1)^3."""
    pi = with_integral_action(paper.eq3())
    np.testing.assert_allclose(pi.C.num[0][0], [4.0, 1.0])
    np.testing.assert_allclose(pi.C.den[0][0], [1.0, 0.0])
    q3 = with_strictly_proper_w(paper.eq3())
    np.testing.assert_allclose(q3.Q.den[0][0] / q3.Q.num[0][0][-1], [1e-3, 0.03, 0.3, 1.0],
                               rtol=1e-12)
    assert q3.W_inf == 0.0 and q3.kappa(1.0) == pytest.approx(4.0)


def test_assess_eq3():
    a = assess(paper.eq3(), 1.0, 0.4, 0.04, lmi=True)
    assert a.suffers_nite and a.verdict.startswith("yes")
    assert a.nite == pytest.approx(-0.4506, abs=5e-5)
    assert a.integral_applies and a.integral_e_ss == 0.0
    assert a.proper_w_applies and a.proper_w_kappa == pytest.approx(0.16)
    assert abs(a.proper_w_e_ss) < 1e-5
    assert a.lmi["verdict"] == "marginal"


def test_assess_a_loop_without_nite():
    loop = DOBLoop("2/(s*(s+3))", "1/(s*(s+4))", "4", "1/(0.1*s+1)**2", -1, 1)
    a = assess(loop, 1.0, 0.05, 0.001)
    assert not a.suffers_nite and a.verdict.startswith("no")


def test_already_applied_guidelines_are_said_so():
    a = assess(paper.eq3_pi(), 1.0, 0.4, 0.04)
    assert not a.integral_applies and a.e_ss == 0.0
    b = assess(paper.eq3_q3(), 1.0, 0.4, 0.04)
    assert not b.proper_w_applies


def test_a_guideline_that_needs_more_than_the_limits_is_reported_not_raised():
    """Integral action on a non-integrating plant must hold y = r: v = r/P0 = 1.5 > beta = 1."""
    loop = DOBLoop("2/((s+1)*(s+3))", "1/((s+1)*(s+4))", "4", "1/(0.1*s+1)**2", -1, 1)
    a = assess(loop, 1.0, 0.1, 0.04)
    assert np.isnan(a.integral_e_ss) and "u_ss = 1.4" in a.integral_note
    assert np.isfinite(a.proper_w_e_ss)


def test_each_guideline_shows_its_modified_block_and_local_stability():
    a = assess(paper.eq3(), 1.0, 0.4, 0.04)
    g1, g2 = a.guidelines["integral_action"], a.guidelines["strictly_proper_w"]
    assert (g1.changed, g1.modified) == ("C", "(4 s + 1) / s")
    assert (g2.changed, g2.modified) == ("Q", "1 / (0.001 s^3 + 0.03 s^2 + 0.3 s + 1)")
    assert g1.locally_stable is True and g2.locally_stable is True
    assert g1.recommended and g2.recommended
    assert a.noise_effect == "increases" and a.e_ss_noise_free == 0.0


def test_a_guideline_that_worsens_the_error_is_not_recommended():
    """Stable plant, u_ss near the lower limit: NITE (-0.0218) partly cancels the linear
    error (+0.15), so guideline 2 raises |e_ss| from 0.1282 to 0.15."""
    loop = DOBLoop("2/((s+1)*(s+3))", "1/((s+1)*(s+4))", "4", "1/(0.1*s+1)**2", -1, 1)
    a = assess(loop, 0.3, 1.1, 0.004)
    g2 = a.guidelines["strictly_proper_w"]
    assert a.e_ss == pytest.approx(0.12819, abs=1e-5) and g2.e_ss == pytest.approx(0.15)
    assert not g2.recommended and "makes |e_ss| worse" in g2.advice
    assert a.noise_effect == "decreases"
