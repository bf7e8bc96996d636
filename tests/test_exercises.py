"""The exercise checks: each one's truth comes from the library at the student's parameters;
the truth is "correct", a near miss "close", a known mistake or a far miss "wrong" with a
hint, None "not answered yet", and a wrong type never crashes."""

import json

import numpy as np
import pytest

from nite import exercises as X
from nite import paper, theorem1
from nite.guidelines import with_strictly_proper_w


def status(fb):
    return fb.status


def test_feedback_displays_as_text_html_and_json():
    fb = X.Feedback("1.1", "close", "within 6 % — <check>")
    assert str(fb) == "Exercise 1.1 — close: within 6 % — <check>"
    bundle = fb._repr_mimebundle_()
    assert bundle["text/plain"] == str(fb)
    assert "&lt;check&gt;" in bundle["text/html"]            # the message is escaped
    assert json.loads(json.dumps(bundle[X.MIME])) == {"exercise": "1.1", "status": "close",
                                                       "message": "within 6 % — <check>"}
    with pytest.raises(ValueError):
        X.Feedback("1.1", "maybe", "")


@pytest.mark.parametrize("sigma", [0.02, 0.04, 0.1])
def test_kappa_follows_the_students_sigma(sigma):
    truth = 104 * sigma                                      # C_inf + W_inf = 4 + 100 (Eq. 3)
    assert X.lab1_kappa(truth, sigma).status == "correct"
    assert X.lab1_kappa(truth * 1.004, sigma).status == "correct"     # within 0.5 %
    assert X.lab1_kappa(truth * 1.05, sigma).status == "close"
    assert X.lab1_kappa(truth * 2, sigma).status == "wrong"
    assert X.lab1_kappa(None, sigma).status == "not answered yet"


def test_known_mistakes_get_their_own_hint():
    fb = X.lab1_kappa(100 * 0.04, 0.04)                      # W_inf sigma alone
    assert fb.status == "wrong" and "W∞ σn alone" in fb.message
    fb = X.lab1_kappa(104, 0.04)                             # kappa / sigma
    assert fb.status == "wrong" and "multiply by σn" in fb.message
    fb = X.lab1_u_bar(-0.4, 0.4, 0.04)                       # the noise-free control
    assert fb.status == "wrong" and "noise-free" in fb.message
    fb = X.lab1_mean_v(0.4, 0.4, 0.04)
    assert fb.status == "wrong" and "sign" in fb.message


@pytest.mark.parametrize("bad", ["4.16", True, [4.16, 1.0], float("nan"), 1j, {"k": 1}])
def test_a_wrong_type_is_wrong_not_a_crash(bad):
    fb = X.lab1_kappa(bad, 0.04)
    assert fb.status == "wrong" and "must be" in fb.message


def test_numpy_scalars_and_0d_arrays_are_numbers():
    ss = theorem1(paper.eq3(), 1.0, 0.4, 0.04)
    assert X.lab1_u_bar(ss.u_bar, 0.4, 0.04).status == "correct"          # a 0-d array
    assert X.lab1_u_bar(np.float32(ss.u_bar), 0.4, 0.04).status == "correct"


def test_u_bar_is_the_solution_of_eq13_at_the_students_d():
    for d in (0.2, 0.4, -0.6):
        u = float(theorem1(paper.eq3(), 1.0, d, 0.04).u_bar)
        assert X.lab1_u_bar(u, d, 0.04).status == "correct"
        assert X.lab1_u_bar(u * 1.03, d, 0.04).status == "close"
    # paper, p. 3931: d = 0.4, sigma = 0.04 -> NITE -0.4506, shown when correct
    assert "-0.4506" in X.lab1_u_bar(-2.2025, 0.4, 0.04).message


def test_words_ignore_case_and_blanks_and_refuse_other_words():
    assert X.lab1_uniform(" Larger ", 0.4, 0.04).status == "correct"   # Fig. 4: uniform larger
    assert X.lab1_uniform("smaller", 0.4, 0.04).status == "wrong"
    fb = X.lab1_uniform("bigger", 0.4, 0.04)
    assert fb.status == "wrong" and "one of" in fb.message
    assert X.lab1_uniform(None, 0.4, 0.04).status == "not answered yet"


def test_ratio_and_operating_range_from_theorem1():
    loop = paper.eq3()
    e = theorem1(loop, 1.0, 0.4, [0.04, 0.08]).nite
    assert X.lab2_ratio(float(e[1] / e[0]), 0.4, 0.04).status == "correct"
    assert X.lab2_ratio(2.0, 0.4, 0.04).message.startswith("hint: the NITE is not proportional")
    fb = X.lab2_d_max(None, 0.04, 0.05)
    assert fb.status == "not answered yet"
    # the truth: |NITE(d_max)| = tol; 1 % off is still correct, 3 % is close
    from scipy.optimize import brentq

    dm = brentq(lambda x: abs(float(theorem1(loop, 1.0, x, 0.02).nite)) - 0.05, 0, 0.999)
    assert X.lab2_d_max(dm, 0.02, 0.05).status == "correct"
    assert X.lab2_d_max(dm * 1.03, 0.02, 0.05).status == "close"
    assert X.lab2_d_max(dm * 2, 0.02, 0.05).status == "wrong"


def test_extrapolation_is_checked_against_the_students_own_seeded_runs():
    from nite import simulate

    kw = dict(sigma=0.04, d=0.4, dt=4e-3, runs=16, seed=5, t_final=40.0, d_time=15.0,
              window_start=28.0)
    sim = dict(r=1.0, d=0.4, d_time=15.0, sigma=0.04, runs=16, seed=5, keep=0,
               window=(28.0, 40.0))
    e1 = float(simulate(paper.eq3(), 40.0, 4e-3, **sim).mean_error[0])
    e2 = float(simulate(paper.eq3(), 40.0, 2e-3, **sim).mean_error[0])
    assert X.lab2_extrapolated(2 * e2 - e1, **kw).status == "correct"
    fb = X.lab2_extrapolated(e1, **kw)
    assert fb.status == "wrong" and "e(dt) itself" in fb.message


def test_failing_hold_is_the_first_hold_beyond_the_gap():
    kw = dict(holds=[1, 300], sigma=0.04, d=0.4, dt=1e-3, runs=8, seed=2, t_final=40.0,
              d_time=15.0, window_start=28.0, gap=0.05)
    # white noise at 1 kHz follows Theorem 1; noise held 0.3 s does not (notebook 02: +0.42)
    assert X.lab2_failing_hold(300, **kw).status == "correct"
    assert X.lab2_failing_hold(1, **kw).status == "close"          # the neighbour in holds
    assert X.lab2_failing_hold(7, **kw).status == "wrong"          # not in holds


def test_guideline_checks():
    assert X.lab3_kappa(4 * 0.04, 0.04).status == "correct"        # Fig. 12: 104 -> 4 sigma
    assert "original loop" in X.lab3_kappa(104 * 0.04, 0.04).message
    q3 = with_strictly_proper_w(paper.eq3())
    from scipy.optimize import brentq

    s = brentq(lambda x: abs(float(theorem1(q3, 1.0, 0.4, x).nite)) - 0.05, 1e-6, 2.0)
    assert X.lab3_sigma_limit(s, 0.4, 0.05).status == "correct"
    assert X.lab3_sigma_limit(s * 1.03, 0.4, 0.05).status == "close"
    # the cubic Q rejects the step more slowly: its noise-free peak is larger
    assert X.lab3_peak("larger", 0.4, 10.0, 20.0, 1e-3).status == "correct"
    assert X.lab3_peak("smaller", 0.4, 10.0, 20.0, 1e-3).status == "wrong"


def test_integral_zero_design_is_simulated_with_the_students_z():
    kw = dict(sigma=0.04, d=0.4, d_time=10.0, t_final=25.0, dt=1e-3, runs=8, seed=3)
    assert X.lab3_integral_zero(0.5, **kw).status == "correct"
    assert X.lab3_integral_zero(0.02, **kw).status == "wrong"      # far too slow
    assert X.lab3_integral_zero(-1, **kw).status == "wrong"
    assert X.lab3_integral_zero(None, **kw).status == "not answered yet"


def test_assumption1_verdicts():
    assert X.lab3_verdict("infeasible", 0.25).status == "correct"  # sup Re H = 1.057
    assert X.lab3_verdict("marginal", 0.25).status == "wrong"
    assert X.lab4_verdict("infeasible").status == "correct"        # Remark 2
    assert X.lab4_verdict("strict").status == "wrong"


def test_beyond_checks():
    assert X.lab4_kappa(33.4).status == "correct"                  # 8.4 + 25 (Section 6)
    assert "C∞ alone" in X.lab4_kappa(8.4).message
    assert X.lab4_mimo_kappa(102 * 0.04, 1, 0.04).status == "correct"
    assert X.lab4_mimo_kappa(104 * 0.04, 2, 0.04).status == "correct"
    assert X.lab4_mimo_kappa(104 * 0.04 * 1.05, 2, 0.04).status == "close"
    loop = ("2/(s*(s+3))", "1/(s*(s+4))", "4", -1.0, 1.0, 1.0, 0.4, 0.04)
    assert X.lab4_q_filter("1/(0.1*s+1)**3", *loop).status == "correct"
    assert X.lab4_q_filter("1/(0.1*s+1)**2", *loop).status == "wrong"
    fb = X.lab4_q_filter("__import__('os').getcwd()", *loop)      # parsed, never evaluated
    assert fb.status == "wrong" and fb.message.startswith("hint:")
    assert X.lab4_q_filter(3, *loop).status == "wrong"


def test_every_exercise_is_registered_once():
    assert len(X.EXERCISES) == len(set(X.EXERCISES.values())) == 17
    labs = {k.split(".")[0] for k in X.EXERCISES}
    assert labs == {"1", "2", "3", "4"}
    assert all(sum(k.startswith(f"{n}.") for k in X.EXERCISES) >= 3 for n in labs)
