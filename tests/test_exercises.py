"""The exercise checks: each one's truth comes from the library at the student's parameters;
the truth is "correct", a near miss "close", a known mistake or a far miss "wrong" with a
hint, None "not answered yet", and a wrong type never crashes. A design passes only when the
library finds the loop working (each failure with its own hint); thresholds are the
exercise's, never the notebook's parameters; a recorded prediction is compared."""

import inspect
import json
import re

import numpy as np
import pytest

from nite import paper, theorem1
from nite.course import exercises as X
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
    fb = X.lab2_d_max(None, 0.04)
    assert fb.status == "not answered yet"
    # the truth: |NITE(d_max)| = tol; 1 % off is still correct, 3 % is close
    from scipy.optimize import brentq

    dm = brentq(lambda x: abs(float(theorem1(loop, 1.0, x, 0.02).nite)) - 0.05, 0, 0.999)
    assert X.REQUIREMENTS["2.2"]["tol"] == 0.05
    assert X.lab2_d_max(dm, 0.02).status == "correct"
    assert X.lab2_d_max(dm * 1.03, 0.02).status == "close"
    assert X.lab2_d_max(dm * 2, 0.02).status == "wrong"


@pytest.mark.slow          # four Monte Carlo simulations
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
              d_time=15.0, window_start=28.0)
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
    assert X.REQUIREMENTS["3.3"]["tol"] == 0.05
    assert X.lab3_sigma_limit(s, 0.4).status == "correct"
    assert X.lab3_sigma_limit(s * 1.03, 0.4).status == "close"
    # the cubic Q rejects the step more slowly: its noise-free peak is larger
    assert X.lab3_peak("larger", 0.4, 10.0, 20.0, 1e-3).status == "correct"
    assert X.lab3_peak("smaller", 0.4, 10.0, 20.0, 1e-3).status == "wrong"


# Exercise 3.4 at the lab's defaults, which are the exercise's point
Z_POINT = dict(sigma=0.04, d=0.4, d_time=30.0, t_final=70.0, dt=1e-3, runs=32, seed=3)


def test_integral_zero_design_is_simulated_with_the_students_z():
    kw = Z_POINT
    fb = X.lab3_integral_zero(0.5, **kw)
    assert fb.status == "correct" and "locally stable" in fb.message
    fb = X.lab3_integral_zero(0.02, **kw)                          # far too slow
    assert fb.status == "wrong" and "raise z" in fb.message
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
    fb = X.lab4_q_filter("__import__('os').getcwd()", *LOOP)      # parsed, never evaluated
    assert fb.status == "wrong" and fb.message.startswith("hint:")
    assert X.lab4_q_filter(3, *LOOP).status == "wrong"
    fb = X.lab4_q_filter("2/(0.1*s+1)**3", *LOOP)                 # DOBLoop refuses Q(0) != 1
    assert fb.status == "wrong" and "Q(0) = 2" in fb.message


# Exercise 4.4 at the lab's defaults: Eq. (3)'s plant, nominal model, controller and limits
# at r = 1, d = 0.4, sigma_n = 0.04
LOOP = ("2/(s*(s+3))", "1/(s*(s+4))", "4", -1.0, 1.0, 1.0, 0.4, 0.04)


def test_the_papers_own_design_passes_exercise_4_4():
    # guideline 2 (Fig. 12): Q = 1/(0.1s+1)^3, |NITE| 8.4e-07; the slowest pole at the
    # equilibrium is -1.074 (local_stability), Assumption 1 marginal (the plant integrates)
    fb = X.lab4_q_filter("1/(0.1*s+1)**3", *LOOP)
    assert fb.status == "correct", fb
    assert "|NITE| = 8.4e-07" in fb.message and "-1.07" in fb.message
    assert "Assumption 1 holds" in fb.message


def test_a_right_half_plane_zero_is_refused_as_locally_unstable():
    # before: "correct: |NITE| = 8.4e-07"; local_stability finds a pole at 4.495+2.51j
    fb = X.lab4_q_filter("(1-s)/(0.1*s+1)**4", *LOOP)
    assert fb.status == "wrong", fb
    assert "equilibrium is unstable" in fb.message and "4.495+2.51j" in fb.message
    assert "local_stability" in fb.message


def test_an_unstable_q_is_refused_as_not_internally_stable():
    fb = X.lab4_q_filter("1/(0.1*s-1)**2/(0.01*s+1)", *LOOP)
    assert fb.status == "wrong", fb
    assert "not internally stable" in fb.message and "Q has an unstable pole at s = 10" \
        in fb.message


def test_a_dob_too_slow_to_reject_anything_is_refused():
    # W_inf = 0 through a Q with poles at -0.01: |NITE| tiny, the equilibrium's slowest pole
    # -0.00827, a time constant of 121 s against the required 1.5 s
    fb = X.lab4_q_filter("1/(100*s+1)**3", *LOOP)
    assert fb.status == "wrong", fb
    assert "too slow" in fb.message and "121 s" in fb.message
    assert f"{X.REQUIREMENTS['4.4']['max_time_constant']:g} s" in fb.message


def test_each_design_failure_has_its_own_hint():
    hints = {q: X.lab4_q_filter(q, *LOOP).message for q in
             ("(1-s)/(0.1*s+1)**4", "1/(0.1*s-1)**2/(0.01*s+1)", "1/(100*s+1)**3")}
    assert len(set(hints.values())) == 3
    assert all(m.startswith("hint:") for m in hints.values())


def test_assumption1_is_asked_of_a_stable_plant_only():
    from nite import DOBLoop
    from nite.stability import assumption1

    # Eq. (3)'s plant with Q = 1/(0.2s+1)^4: locally stable and fast enough, tiny NITE, but
    # Eq. (7) has no certificate (sup Re H(jw) = 1.003 at 2.8 rad/s: undetermined)
    q = "1/(0.2*s+1)**4"
    res = assumption1(DOBLoop(*LOOP[:3], q, -1.0, 1.0))
    assert not res.feasible and res.verdict == "undetermined"
    fb = X.lab4_q_filter(q, *LOOP)
    assert fb.status == "wrong", fb
    # an undetermined margin is no verdict: it says so instead of calling the LMI infeasible
    assert "Assumption 1 (Eq. 7) could not be decided numerically for this Q" in fb.message
    # the unstable plant of Eq. (17) (Remark 2): Assumption 1 is not asked
    fb = X.lab4_q_filter("1/(0.01*s+1)", "(3*s+2)/(s*(s-1))", "(4*s+2)/(s*(s-1))", "8.4",
                         -2.0, 2.0, 1.0, 1.5, 0.1)
    assert "Assumption 1" not in fb.message, fb


def test_too_much_integral_action_is_refused_as_locally_unstable():
    kw = Z_POINT
    fb = X.lab3_integral_zero(50, **kw)
    assert fb.status == "wrong" and "equilibrium is unstable" in fb.message
    assert "smaller z" in fb.message


def test_thresholds_are_not_parameters_of_the_checks():
    assert {k for spec in X.REQUIREMENTS.values() for k in spec
            if k in ("tol", "gap", "after", "bound", "max_time_constant")} == {
        "tol", "gap", "after", "bound", "max_time_constant"}
    thresholds = {"tol", "gap", "after", "bound", "max_time_constant"}
    for ex, f in X.EXERCISES.items():
        assert not thresholds & set(inspect.signature(f).parameters), ex
    with pytest.raises(TypeError):
        X.REQUIREMENTS["4.4"]["tol"] = 1.0                       # read-only


@pytest.mark.parametrize("lab", ["01_seeing", "02_predicting", "03_designing", "04_beyond"])
def test_thresholds_are_not_in_the_labs_parameters_cells(lab):
    from nite.pipeline import paths

    nb = json.loads((paths.LABS / f"{lab}.ipynb").read_text(encoding="utf-8"))
    cell = next(c for c in nb["cells"] if "parameters" in c["metadata"].get("tags", []))
    names = set(re.findall(r"^(\w+)\s*=", "".join(cell["source"]), re.M))
    thresholds = {"tol", "gap", "after", "bound", "max_time_constant"}
    assert not names & thresholds, names & thresholds


@pytest.fixture
def fresh_predictions():
    X._forget_predictions()
    yield
    X._forget_predictions()


def test_a_prediction_is_recorded_once_and_compared(fresh_predictions):
    p = X.predict("2.1", 2.0)
    assert p.guess == 2.0 and "recorded" in p.message
    assert X.predict("2.1", 2.8).guess == 2.0                    # the first guess stands
    assert X.predictions() == {"2.1": 2.0}
    assert X.PREDICTION_MIME in p._repr_mimebundle_()
    e = theorem1(paper.eq3(), 1.0, 0.4, [0.04, 0.08]).nite
    truth = float(e[1] / e[0])
    fb = X.lab2_ratio(truth, 0.4, 0.04)
    assert fb.status == "correct"
    assert f"your prediction 2 was off by {abs(2 - truth):.4g}" in fb.message
    # a wrong answer does not get the comparison (it would give the answer away)
    assert "prediction" not in X.lab2_ratio(truth * 3, 0.4, 0.04).message


def test_a_word_prediction_is_compared(fresh_predictions):
    X.predict("1.4", "smaller")
    fb = X.lab1_uniform("larger", 0.4, 0.04)
    assert fb.status == "correct" and "your prediction 'smaller' was wrong" in fb.message
    with pytest.raises(Exception, match="no exercise"):
        X.predict("9.9", 1.0)


def test_every_exercise_is_registered_once():
    assert len(X.EXERCISES) == len(set(X.EXERCISES.values())) == 17
    labs = {k.split(".")[0] for k in X.EXERCISES}
    assert labs == {"1", "2", "3", "4"}
    assert all(sum(k.startswith(f"{n}.") for k in X.EXERCISES) >= 3 for n in labs)


# every check at an operating point where the library refuses (Assumption 2 fails at
# d = 1.5 for Eq. 3, whose limits are +-1; a negative sigma; a third channel; ...)
OUT_OF_RANGE = {
    "1.1": (X.lab1_kappa, (4.16, -0.04)),
    "1.2": (X.lab1_mean_v, (-0.4, 1.5, 0.04)),
    "1.3": (X.lab1_u_bar, (-2.2, 1.5, 0.04)),
    "1.4": (X.lab1_uniform, ("larger", 1.5, 0.04)),
    "2.1": (X.lab2_ratio, (1.5, 1.5, 0.04)),
    "2.2": (X.lab2_d_max, (0.5, -0.04)),
    "2.3": (X.lab2_extrapolated, (0.0, 0.04, 1.5, 1e-2, 2, 1, 2.0, 1.0, 1.5)),
    "3.1": (X.lab3_kappa, (0.16, -0.04)),
    "3.3": (X.lab3_sigma_limit, (0.1, 1.5)),
    "3.5": (X.lab3_verdict, ("strict", -0.25)),
    "4.3": (X.lab4_mimo_kappa, (4.0, 3, 0.04)),
}


@pytest.mark.parametrize("exercise", sorted(OUT_OF_RANGE))
def test_a_library_refusal_is_a_message_not_a_traceback(exercise):
    check, args = OUT_OF_RANGE[exercise]
    fb = check(*args)
    assert fb.exercise == exercise and fb.status == "wrong"
    assert fb.message.startswith("not applicable at these parameters: ")
    assert "strict=False" not in fb.message
    if exercise in ("1.2", "1.3", "1.4", "3.3"):
        assert "Assumption 2 (Eq. 9)" in fb.message and "d=1.5" in fb.message


def test_every_check_is_guarded():
    assert all(hasattr(f, "__wrapped__") for f in X.EXERCISES.values())
    assert all(getattr(X, f.__name__) is f for f in X.EXERCISES.values())


def test_designs_are_judged_at_the_exercises_point_not_the_students():
    # before: d = 1.5 (Assumption 2 fails) answered "not applicable"; the design is judged
    # at the stated point, and the message names the student's differing parameters
    fb = X.lab4_q_filter("1/(0.1*s+1)**3", *LOOP[:-3], 1.0, 1.5, 0.04)
    assert fb.status == "correct" and "your d = 1.5 does not change the verdict" in fb.message
    fb = X.lab3_integral_zero(0.5, sigma=0.04, d=1.5, d_time=1.0, t_final=2.0, dt=1e-2,
                              runs=2, seed=3)
    assert fb.status == "correct" and "strict=False" not in fb.message
    assert "judged at the exercise's point sigma = 0.04, d = 0.4" in fb.message


# Eq. (3)'s Q at the stated point: too slow (time constant 2.6 s); the attacks moved the
# student's sigma or limits until "|NITE| = 0 ... the loop works"
@pytest.mark.parametrize("point", [dict(sigma=0.0), dict(sigma=1e-6), dict(d=0.0),
                                   dict(alpha=-1e6, beta=1e6)])
def test_no_operating_point_turns_a_wrong_q_correct(point):
    args = dict(zip(("alpha", "beta", "r", "d", "sigma"), LOOP[3:], strict=True)) | point
    fb = X.lab4_q_filter("1/(0.1*s+1)**2", *LOOP[:3], **args)
    assert fb.status == "wrong" and "too slow" in fb.message and "2.6 s" in fb.message
    assert "does not change the verdict" in fb.message or "do not change" in fb.message


@pytest.mark.parametrize("point", [dict(sigma=0.0), dict(sigma=1e-6), dict(d=0.0),
                                   dict(d_time=30.0, t_final=30.5)])
def test_no_operating_point_turns_a_wrong_zero_correct(point):
    # z = 0.001: far too slow at the stated point (mean error -0.44 against +-0.1)
    fb = X.lab3_integral_zero(0.001, **(Z_POINT | point))
    assert fb.status == "wrong" and "raise z" in fb.message
    assert "change the verdict" in fb.message


def test_a_run_that_ends_before_the_measurement_is_refused():
    from nite.errors import NiteError
    from nite.guidelines import with_integral_action

    kw = dict(r=1.0, d=0.4, sigma=0.04, d_time=30.0, dt=1e-3, runs=2, seed=3, after=10.0)
    with pytest.raises(NiteError, match="before d_time \\+ after = 40 s"):
        X._mean_error_after(with_integral_action(paper.eq3(), 0.5), t_final=30.5, **kw)


@pytest.mark.parametrize("lab, exercise", [("03_designing", "3.4"), ("04_beyond", "4.4")])
def test_the_lab_states_the_point_the_design_is_judged_at(lab, exercise):
    from nite.pipeline import paths

    nb = json.loads((paths.LABS / f"{lab}.ipynb").read_text(encoding="utf-8"))
    text = next("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "markdown"
                and f"### Exercise {exercise}" in "".join(c["source"]))
    spec = X.REQUIREMENTS[exercise]
    assert f"σn = {spec['sigma']:g}" in text and f"d = {spec['d']:g}" in text
    if exercise == "3.4":
        assert f"d_time = {spec['d_time']:g} s" in text and f"t_final = {spec['t_final']:g} s" \
            in text and f"{spec['runs']} seeded runs (seed {spec['seed']})" in text
    else:
        assert f"limits ±{spec['beta']:g}" in text and spec["alpha"] == -spec["beta"]


def test_equal_is_decided_with_a_stated_tolerance_not_round_off():
    # at d = 0 both |NITE| are 0 up to round-off (uniform 9.8e-16): "equal"
    assert X.lab1_uniform("equal", 0.0, 0.04).status == "correct"
    assert X.lab1_uniform("larger", 0.0, 0.04).status == "wrong"
    assert X.EQUAL_RTOL == 1e-6
    assert X._order(1.0 + 5e-7, 1.0) == "equal" and X._order(1.0 + 2e-6, 1.0) == "larger"
    assert X._order(5e-6, 0.0, r=10.0) == "equal"
    fb = X.lab3_sigma_limit(0.1, 0.0)                      # d = 0: a message, no traceback
    assert fb.status == "wrong" and fb.message.startswith("not applicable")


def test_a_prediction_after_the_answer_was_shown_does_not_count(fresh_predictions):
    fb = X.lab1_uniform("larger", 0.4, 0.04)
    assert fb.status == "correct" and "no prediction was recorded" in fb.message
    p = X.predict("1.4", "larger")
    assert p.guess is None and "after the answer was shown" in p.message
    assert "does not count" in p.message and X.predictions() == {}
    fb = X.lab1_uniform("larger", 0.4, 0.04)
    assert "no prediction was recorded" in fb.message and "was right" not in fb.message
    # a guess made before the first check stands and is compared
    X.predict("2.1", 2.0)
    assert X.predict("2.1", 2.0).guess == 2.0
    assert "not answered yet" == X.lab2_ratio(None, 0.4, 0.04).status
    assert X.predict("2.1", 2.0).guess == 2.0          # an unanswered check shows nothing


def test_forgetting_predictions_is_not_student_facing():
    assert "forget_predictions" not in X.__all__ and not hasattr(X, "forget_predictions")


def test_a_solver_failure_is_not_called_infeasible():
    fb = X.lab4_q_filter("1/(1e-9*s+1)**3", *LOOP)
    assert fb.status == "wrong" and "infeasible" not in fb.message
    assert "could not be decided numerically for this Q" in fb.message


def test_close_says_the_real_figure_and_a_hint_that_fits():
    truth = 104 * 0.04
    fb = X.lab1_kappa(truth * 1.0144, 0.04)
    assert fb.status == "close" and fb.message.startswith("1.4 % off")
    u = float(theorem1(paper.eq3(), 1.0, 0.4, 0.04).u_bar)
    fb = X.lab1_u_bar(u * 1.02, 0.4, 0.04)
    assert fb.status == "close" and "term" not in fb.message
    assert "three significant digits" in fb.message


def test_u_bar_is_graded_to_three_significant_digits():
    u = float(theorem1(paper.eq3(), 1.0, 0.4, 0.04).u_bar)
    half = 0.5 * 10.0 ** (np.floor(np.log10(abs(u))) - 2)
    assert X.lab1_u_bar(float(f"{u:.3g}"), 0.4, 0.04).status == "correct"
    assert X.lab1_u_bar(u + 1.2 * half, 0.4, 0.04).status != "correct"
    assert X.lab1_u_bar(u - 1.2 * half, 0.4, 0.04).status != "correct"
    fb = X.lab1_u_bar(u, 0.4, 0.04)
    assert ". The NITE is" in fb.message                    # a sentence starts capitalised


@pytest.mark.parametrize("bad", [[4.16], np.array([4.16]), "4.16", "-0.4"])
def test_a_one_element_list_is_refused_like_a_string(bad):
    fb = X.lab1_kappa(bad, 0.04)
    assert fb.status == "wrong" and fb.message.startswith("κ must be a single number, got ")


def test_a_word_prediction_takes_the_answers_choices(fresh_predictions):
    p = X.predict("1.4", "bigger")
    assert p.guess is None and "'larger', 'smaller', 'equal'" in p.message
    assert X.predictions() == {}
    assert X.predict("1.4", " Larger ").guess == "larger"
    again = X.predict("1.4", None)                          # after a guess: it stands
    assert again.guess == "larger" and "stands" in again.message
    assert X.predict("2.1", "two").guess is None and X.predictions() == {"1.4": "larger"}
    assert "no guess yet" in X.predict("2.1", None).message
    fb = X.lab1_uniform("larger", 0.4, 0.04)
    assert fb.status == "correct" and "your prediction 'larger' was right" in fb.message
