"""The labs' exercises: each check computes the true answer from the student's own parameters.

A lab (``notebooks/labs/``) asks the student for a number, a word or an expression, then
calls one function of this module with that answer and the parameters the student ran with.
The function computes the truth with the library (:func:`nite.theorem1`,
:func:`nite.simulate`, :func:`nite.assumption1`, ...) and returns a :class:`Feedback`:

* ``"correct"`` -- within the exercise's tolerance (the message may then show the value);
* ``"close"`` -- within a looser tolerance (the message says what to look at, never the value);
* ``"wrong"`` -- a hint, specific when the answer is a known mistake (``W_inf sigma`` alone
  for kappa, the noise-free control for u_ss, ...);
* ``"not answered yet"`` -- the answer is still ``None``.

So the answer key is never written in the student's notebook: change ``sigma`` and the
check follows. A :class:`Feedback` shows as a coloured box in Jupyter, as one line of text
elsewhere, and carries a JSON bundle (:data:`MIME`) that the tests and ``make course`` read.

A design exercise (3.4, 4.4) is correct only when the loop works: internally stable and
locally stable at its Theorem 1 equilibrium (:func:`nite.local.local_stability`), certified
by Assumption 1 where the lab teaches it (:func:`nite.stability.assumption1`), and meeting
the exercise's speed requirement; each failure has its own hint. The pass thresholds are the
exercise's, fixed in :data:`REQUIREMENTS`, not parameters of the student's notebook; so is a
design exercise's operating point (sigma, d, r, the limits, and for 3.4 the simulation):
a design is judged where the exercise states, so that no parameter edit (sigma = 0, d = 0,
limits of ±1e6) turns a wrong design correct. A word exercise (larger, smaller, equal)
compares within :data:`EQUAL_RTOL`, so round-off decides nothing.

A prediction cell records the student's guess before the simulation (:func:`predict`); the
exercise's check then says how far the guess was from the result. Once an exercise's check
has shown something in a kernel session, a guess for it is no longer recorded. A guess for a word
exercise must be one of its :data:`CHOICES`, as the answer must.

No check raises a library error at the student's parameters (an assumption that fails, a
loop the library refuses, a divergence): it answers "not applicable at these parameters"
with the library's reason, so a natural parameter edit never ends in a traceback.

Each ``labN_*`` function documents the quantity it checks and the paper's equation.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ..errors import NiteError, NiteTypeError

__all__ = [
    "Feedback", "Prediction", "STATUSES", "MIME", "PREDICTION_MIME", "EXERCISES",
    "REQUIREMENTS", "CHOICES", "EQUAL_RTOL", "predict", "predictions",
    "lab1_kappa", "lab1_mean_v", "lab1_u_bar", "lab1_uniform",
    "lab2_ratio", "lab2_d_max", "lab2_extrapolated", "lab2_failing_hold",
    "lab3_kappa", "lab3_peak", "lab3_sigma_limit", "lab3_integral_zero", "lab3_verdict",
    "lab4_kappa", "lab4_verdict", "lab4_mimo_kappa", "lab4_q_filter",
]

#: the four outcomes of a check, in the order a lab reports them
STATUSES = ("correct", "close", "wrong", "not answered yet")
#: the MIME type of a check's machine-readable bundle in an executed notebook
MIME = "application/vnd.nite.feedback+json"
#: the MIME type of a recorded prediction (not a check: ``make course`` does not count it)
PREDICTION_MIME = "application/vnd.nite.prediction+json"

#: every pass threshold, by exercise: part of the question, the same for every student
#: (read-only; a lab shows them, its parameters cell does not set them)
REQUIREMENTS = MappingProxyType({
    # 2.2: the largest d >= 0 with |NITE| <= tol
    "2.2": MappingProxyType({"tol": 0.05}),
    # 2.4: the Monte Carlo mean further than gap from Theorem 1 counts as failing
    "2.4": MappingProxyType({"gap": 0.05}),
    # 3.3: the smallest sigma_n at which |NITE| of the guideline-2 loop exceeds tol
    "3.3": MappingProxyType({"tol": 0.05}),
    # 3.4: |mean error| <= bound, `after` seconds after the disturbance step, judged at the
    # exercise's operating point and with its seeded simulation (not the student's)
    "3.4": MappingProxyType({"after": 10.0, "bound": 0.1, "sigma": 0.04, "d": 0.4, "r": 1.0,
                             "d_time": 30.0, "t_final": 70.0, "dt": 1e-3, "runs": 32,
                             "seed": 3}),
    # 4.4: |NITE| <= tol, and the equilibrium's slowest pole no slower than
    # max_time_constant seconds (the DOB must still reject a disturbance), judged at the
    # exercise's operating point and limits (not the student's)
    "4.4": MappingProxyType({"tol": 0.01, "max_time_constant": 1.5, "sigma": 0.04, "d": 0.4,
                             "r": 1.0, "alpha": -1.0, "beta": 1.0}),
})

#: two magnitudes compared by a larger/smaller/equal exercise are "equal" when they differ
#: by at most EQUAL_RTOL * max(|r|, 1): below that the difference is round-off
EQUAL_RTOL = 1e-6

#: the choices of the exercises answered by a word (their predictions take the same words)
CHOICES = MappingProxyType({"1.4": ("larger", "smaller", "equal"), "3.2": ("larger", "smaller"),
                            "3.5": ("strict", "marginal", "infeasible"),
                            "4.2": ("strict", "marginal", "infeasible")})

_COLOURS = {"correct": "#1a7f37", "close": "#9a6700", "wrong": "#cf222e",
            "not answered yet": "#57606a"}


@dataclass(frozen=True)
class Feedback:
    """The outcome of one exercise check.

    Parameters
    ----------
    exercise : str
        The exercise's number, ``"1.2"`` (lab 1, exercise 2).
    status : str
        One of :data:`STATUSES`.
    message : str
        What the student should read: the value when correct, a hint otherwise.
    """

    exercise: str
    status: str
    message: str

    def __post_init__(self):
        if self.status not in STATUSES:
            raise NiteError(f"feedback status {self.status!r} must be one of {STATUSES}")

    @property
    def correct(self) -> bool:
        """True when the answer is correct."""
        return self.status == "correct"

    def __str__(self) -> str:
        return f"Exercise {self.exercise} — {self.status}: {self.message}"

    __repr__ = __str__

    def as_dict(self) -> dict:
        """``{"exercise", "status", "message"}``."""
        return {"exercise": self.exercise, "status": self.status, "message": self.message}

    def _repr_html_(self) -> str:
        c = _COLOURS[self.status]
        return (f'<div class="nite-feedback nite-{self.status.replace(" ", "-")}" '
                f'style="border-left:5px solid {c};padding:4px 10px;margin:4px 0;'
                f'background:#f6f8fa"><b style="color:{c}">Exercise {html.escape(self.exercise)}'
                f' — {html.escape(self.status)}</b>: {html.escape(self.message)}</div>')

    def _repr_mimebundle_(self, include=None, exclude=None):
        return {"text/plain": str(self), "text/html": self._repr_html_(), MIME: self.as_dict()}


@dataclass(frozen=True)
class Prediction:
    """A student's guess, recorded before the simulation that answers it.

    Parameters
    ----------
    exercise : str
        The exercise the guess is for.
    guess : object
        The guess (a number or a word); None when the student made none.
    message : str
        What the student reads.
    """

    exercise: str
    guess: object
    message: str

    def __str__(self) -> str:
        return f"Prediction {self.exercise}: {self.message}"

    __repr__ = __str__

    def _repr_html_(self) -> str:
        return (f'<div class="nite-prediction" style="border-left:5px solid #8250df;'
                f'padding:4px 10px;margin:4px 0;background:#f6f8fa"><b style="color:#8250df">'
                f'Prediction {html.escape(self.exercise)}</b>: {html.escape(self.message)}</div>')

    def _repr_mimebundle_(self, include=None, exclude=None):
        return {"text/plain": str(self), "text/html": self._repr_html_(),
                PREDICTION_MIME: {"exercise": self.exercise, "guess": _jsonable(self.guess),
                                  "message": self.message}}


def _jsonable(x):
    if x is None or isinstance(x, (str, bool)):
        return x
    y = _number_or_none(x)
    return y if isinstance(y, float) else str(x)


# the first guess per exercise in this kernel: a later cell cannot move it
_PREDICTIONS: dict[str, object] = {}
# the exercises whose check has run in this kernel: their answer was shown, so a guess
# made afterwards is not a prediction
_REVEALED: set[str] = set()


def predict(exercise: str, guess) -> Prediction:
    """Record the guess for ``exercise`` before its simulation runs.

    The first guess made in a kernel session stands: running the cell again with another
    value keeps the first one (restart the kernel to start over). A guess made after the
    exercise's check has run in this kernel is refused: the answer was shown, so it is no
    prediction. The exercise's check then compares a guess made before it with the result.

    Parameters
    ----------
    exercise : str
        One of :data:`EXERCISES`.
    guess : float, str or None
        The guess: one of the exercise's :data:`CHOICES` for a word exercise (case and
        blanks ignored), else a number; anything else is not recorded (the message says
        why). None records nothing and shows the guess that stands, if any.

    Returns
    -------
    Prediction

    Raises
    ------
    NiteError
        ``exercise`` is not an exercise.
    """
    if exercise not in EXERCISES:
        raise NiteError(f"no exercise {str(exercise)[:20]!r}; valid: {', '.join(EXERCISES)}")
    if guess is None:
        if exercise in _PREDICTIONS:
            return Prediction(exercise, _PREDICTIONS[exercise], f"your first guess "
                              f"{_PREDICTIONS[exercise]!r} stands (restart the kernel to start "
                              "over)")
        return Prediction(exercise, None, "no guess yet: write it in the parameters cell "
                          "and run this cell before the simulation")
    options = CHOICES.get(exercise)
    if options is not None:
        word = guess.strip().lower() if isinstance(guess, str) else None
        if word not in options:
            return Prediction(exercise, None, f"not recorded: a guess for {exercise} is one of "
                              f"{', '.join(repr(o) for o in options)}")
        guess = word
    elif isinstance(_number_or_none(guess), str):
        return Prediction(exercise, None, f"not recorded: a guess for {exercise} is "
                          f"{_number_or_none(guess)}")
    if exercise not in _PREDICTIONS and exercise in _REVEALED:
        return Prediction(exercise, None, f"not recorded: {guess!r} was recorded after the "
                          f"answer was shown (the check of {exercise} has run): it does not "
                          "count; restart the kernel to predict again before the check")
    if exercise in _PREDICTIONS:
        first = _PREDICTIONS[exercise]
        if first != guess:
            return Prediction(exercise, first, f"your first guess {first!r} stands (restart "
                              "the kernel to start over)")
        return Prediction(exercise, first, f"recorded {first!r}")
    _PREDICTIONS[exercise] = guess
    return Prediction(exercise, guess, f"recorded {guess!r}: now run the simulation")


def predictions() -> dict:
    """The recorded guesses, ``{exercise: guess}`` (a copy)."""
    return dict(_PREDICTIONS)


def _forget_predictions() -> None:
    """Forget every recorded guess and shown answer (what a kernel restart does; for tests)."""
    _PREDICTIONS.clear()
    _REVEALED.clear()


def _library_message(exc: Exception) -> str:
    """The first line of a library error without advice about API the student never calls."""
    line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    for junk in (", or pass strict=False", " or pass strict=False", "; pass strict=False"):
        line = line.replace(junk, "")
    return line


def _checked(exercise: str, check):
    """``check`` that turns a :class:`~nite.errors.NiteError` of the library (an assumption
    that fails at the student's parameters, a loop error, a divergence) into a message."""
    import functools

    @functools.wraps(check)
    def run(*args, **kwargs):
        try:
            fb = check(*args, **kwargs)
        except NiteError as exc:
            fb = Feedback(exercise, "wrong", "not applicable at these parameters: "
                          f"{_library_message(exc)}; change the parameters cell and rerun")
        if fb.status != "not answered yet":        # the check has shown something
            _REVEALED.add(exercise)
        return fb
    return run


def _compare_prediction(fb: Feedback, truth, unit: str = "") -> Feedback:
    """``fb`` with a sentence on how far the recorded guess for its exercise was; only once
    the answer is correct (before, the comparison would give the answer away)."""
    if fb.status != "correct":
        return fb
    guess = _PREDICTIONS.get(fb.exercise)
    if guess is None:
        note = "no prediction was recorded"
    elif isinstance(truth, str):
        word = guess.strip().lower() if isinstance(guess, str) else guess
        note = (f"your prediction {guess!r} was right" if word == truth else
                f"your prediction {guess!r} was wrong: the result is {truth!r}")
    else:
        g = _number_or_none(guess)
        if isinstance(g, str) or g is None:
            note = f"your prediction {guess!r} is not a number"
        else:
            off = g - float(truth)
            rel = f" ({100 * abs(off) / abs(truth):.0f} %)" if truth else ""
            note = (f"your prediction {_fmt(g)}{unit} was off by {_fmt(abs(off))}{unit}{rel}"
                    if off else f"your prediction {_fmt(g)}{unit} was exact")
    return Feedback(fb.exercise, fb.status, f"{fb.message}; {note}")


# ---- grading helpers ---------------------------------------------------------------------

def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _number_or_none(answer):
    """The answer as a float, None when unanswered; a str says why it is not a number."""
    if answer is None:
        return None
    if isinstance(answer, (bool, np.bool_)):
        return "a number, not True/False"
    arr = np.asarray(answer) if not isinstance(answer, str) else None
    # a one-element list is not a number, no more than a numeric string is
    if arr is None or arr.dtype.kind not in "iuf" or arr.ndim != 0:
        return f"a single number, got {type(answer).__name__}"
    x = float(arr.reshape(()))
    if not math.isfinite(x):
        return "a finite number"
    return x


def _numeric(exercise, answer, truth, *, name, hint, rel=0.01, close=0.1, atol=0.0,
             close_atol=None, mistakes=(), close_hint="check your rounding and each term",
             show_truth=True, extra=""):
    """Grade a number: correct within ``max(rel*|truth|, atol)``, close within
    ``max(close*|truth|, close_atol)``; ``mistakes`` are ``(value, message)`` pairs of known
    wrong answers that get their own hint."""
    x = _number_or_none(answer)
    if x is None:
        return Feedback(exercise, "not answered yet", f"write your value of {name} (replace None)")
    if isinstance(x, str):
        return Feedback(exercise, "wrong", f"{name} must be {x}")
    tol = max(rel * abs(truth), atol)
    tol_close = max(close * abs(truth), close_atol if close_atol is not None else 10 * atol)
    err = abs(x - truth)
    if err <= tol:
        shown = f"{name} = {_fmt(truth)}" if show_truth else f"{name} = {_fmt(x)}"
        return Feedback(exercise, "correct", shown + (f". {extra}" if extra else ""))
    for value, msg in mistakes:
        if value is not None and math.isfinite(value) and abs(x - value) <= max(
                rel * abs(value), atol) and abs(value - truth) > tol:
            return Feedback(exercise, "wrong", f"hint: {msg}")
    if err <= tol_close:
        return Feedback(exercise, "close", f"{100 * err / abs(truth):.2g} % off — "
                        f"{close_hint}" if truth else close_hint)
    return Feedback(exercise, "wrong", f"hint: {hint}")


def _word(exercise, answer, truth, options, *, name, hint, extra=""):
    """Grade one word out of ``options`` (case and surrounding blanks ignored)."""
    if answer is None:
        return Feedback(exercise, "not answered yet",
                        f"write {name}: one of {', '.join(repr(o) for o in options)}")
    word = answer.strip().lower() if isinstance(answer, str) else None
    if word not in options:
        return Feedback(exercise, "wrong", f"{name} must be one of "
                        f"{', '.join(repr(o) for o in options)}")
    if word == truth:
        return Feedback(exercise, "correct", f"{name}: {truth}" + (f". {extra}" if extra else ""))
    return Feedback(exercise, "wrong", f"hint: {hint}")


def _order(a: float, b: float, r: float = 1.0) -> str:
    """``"larger"``, ``"smaller"`` or ``"equal"``: a against b, equal within
    :data:`EQUAL_RTOL` ``* max(|r|, 1)`` (a difference of round-off decides nothing)."""
    if abs(a - b) <= EQUAL_RTOL * max(abs(float(r)), 1.0):
        return "equal"
    return "larger" if a > b else "smaller"


def _positive(name, value):
    from ..validate import number

    return number(name, value, minimum=0.0)


def _eq3():
    from ..paper import eq3

    return eq3()


def _root(f, lo, hi):
    """The root of ``f`` in [lo, hi] (a sign change is required), or NaN."""
    from scipy.optimize import brentq

    flo, fhi = f(lo), f(hi)
    if not (math.isfinite(flo) and math.isfinite(fhi)) or flo * fhi > 0:
        return float("nan")
    return brentq(f, lo, hi, xtol=1e-12)


# ---- Lab 1: seeing NITE (Sections 2-3) ---------------------------------------------------

def lab1_kappa(answer, sigma, loop=None) -> Feedback:
    """Exercise 1.1: kappa = (C_inf + W_inf) sigma_n, the noise that reaches u (Eq. 4).

    Parameters
    ----------
    answer : float or None
        The student's kappa.
    sigma : float
        The noise standard deviation the student chose.
    loop : DOBLoop, optional
        The loop (default: Eq. 3).

    Returns
    -------
    Feedback
    """
    loop = loop or _eq3()
    s = _positive("sigma", sigma)
    return _numeric(
        "1.1", answer, float(loop.kappa(s)), name="κ", rel=0.005,
        hint="κ = (C∞ + W∞) σn: C∞ = lim C(s) and W∞ = lim Q(s)/Pn(s) as s → ∞",
        mistakes=[(loop.W_inf * s, "that is W∞ σn alone: the controller's feedthrough C∞ "
                   "reaches u as well"),
                  (loop.C_inf * s, "that is C∞ σn alone: W = Q/Pn has a feedthrough too, "
                   "W∞ = lim Q/Pn as s → ∞"),
                  (loop.noise_gain, "that is κ/σn: multiply by σn")])


def lab1_mean_v(answer, d, sigma, r=1.0, loop=None) -> Feedback:
    """Exercise 1.2: the mean saturated control in steady state, v̄ = h(ū_ss; κ) (Eq. 13).

    With a plant that integrates, y can only be constant when v + d = 0 on average,
    so v̄ = -d whatever the noise.

    Returns
    -------
    Feedback
    """
    from ..theory import theorem1

    loop = loop or _eq3()
    ss = theorem1(loop, r, d, sigma)
    truth = float(ss.v_bar)
    # the answer is itself the prediction: the lab asks it before any simulation
    return _numeric(
        "1.2", answer, truth, name="v̄", atol=1e-3, close=0.1,
        close_hint="check your rounding: v̄ follows from d alone",
        hint="P has a pole at 0: for y to settle, the mean of v + d must be 0",
        mistakes=[(-truth, "check the sign: y = P (v + d), so v must cancel d"),
                  (loop.alpha, "v is not stuck at the limit: its mean over the noise is "
                   "what the plant integrates"), (loop.beta, "v is not stuck at the limit")])


def lab1_u_bar(answer, d, sigma, r=1.0, loop=None) -> Feedback:
    """Exercise 1.3: the averaged steady control ū_ss, the solution of h(ū; κ) = -d (Eq. 13).

    Returns
    -------
    Feedback
    """
    from ..theory import theorem1

    loop = loop or _eq3()
    ss = theorem1(loop, r, d, sigma)
    truth = float(ss.u_bar)
    # three significant digits, as the lab asks: correct when it rounds to the same digits
    # (half a unit of the third one; -2.2 is -2.20 as a number)
    digit = 0.5 * 10.0 ** (math.floor(math.log10(abs(truth))) - 2) if truth else 5e-3
    return _numeric(
        "1.3", answer, truth, name="ū_ss", rel=0.0, atol=digit * (1 + 1e-9), close=0.05,
        close_atol=0.0, close_hint="solve h(ū; κ) = −d more precisely: three significant "
                                   "digits",
        hint="solve h(ū; κ) = −d for ū: evaluate nite.h_gaussian(u, alpha, beta, kappa) on a "
             "grid of u beyond the limit and find where it crosses −d",
        mistakes=[(float(ss.u_ss_noise_free), "that is the noise-free control: with noise, h "
                   "bends away from sat and ū must go beyond the limit for h(ū) to reach −d"),
                  (-float(ss.u_bar), "check the sign: h(ū) = −d")],
        extra=f"The NITE is (ū + d)/(C0 + W0) = {_fmt(float(ss.nite))}")


def lab1_uniform(answer, d, sigma, r=1.0, loop=None) -> Feedback:
    """Exercise 1.4: is the NITE for uniform noise of the same sigma_n larger or smaller
    than for Gaussian noise? (Fig. 4; the uniform h of :func:`nite.h_uniform`.)

    Returns
    -------
    Feedback
    """
    from ..theory import theorem1

    loop = loop or _eq3()
    g = abs(float(theorem1(loop, r, d, sigma).nite))
    u = abs(float(theorem1(loop, r, d, sigma, noise="uniform").nite))
    truth = _order(u, g, r)
    return _compare_prediction(_word(
        "1.4", answer, truth, CHOICES["1.4"], name="the uniform NITE",
        hint="compare h_gaussian and h_uniform near the limit: which one stays further from "
             "sat there, so that ū must go further to reach −d?",
        extra=f"|NITE| with uniform noise {_fmt(u)}, with Gaussian noise {_fmt(g)}"), truth)


# ---- Lab 2: predicting NITE (Theorem 1 against Monte Carlo, when averaging fails) --------

def lab2_ratio(answer, d, sigma, r=1.0, loop=None) -> Feedback:
    """Exercise 2.1: NITE(2 sigma_n) / NITE(sigma_n) from Theorem 1 (Eq. 10).

    Returns
    -------
    Feedback
    """
    from ..theory import theorem1

    loop = loop or _eq3()
    e = theorem1(loop, r, d, [sigma, 2 * sigma]).nite
    if float(e[0]) == 0.0:
        raise NiteError(f"at d = {d:g}, sigma = {sigma:g} the NITE is 0: choose d != 0 and "
                        "sigma > 0 for this exercise")
    truth = float(e[1] / e[0])
    return _compare_prediction(_numeric(
        "2.1", answer, truth, name="the ratio", rel=0.01, close=0.1,
        hint="call theorem1 twice (or once with sigma=[s, 2*s]) and divide the two NITE terms",
        mistakes=[(2.0, "the NITE is not proportional to σn: h is nonlinear in κ"),
                  (4.0, "the NITE is not quadratic in σn either: compute it")]), truth)


def lab2_d_max(answer, sigma, r=1.0, loop=None) -> Feedback:
    """Exercise 2.2: the largest d >= 0 for which |NITE| <= tol at sigma_n (Fig. 9), with
    ``tol`` of :data:`REQUIREMENTS`.

    Returns
    -------
    Feedback
    """
    from ..theory import theorem1

    loop = loop or _eq3()
    tol = REQUIREMENTS["2.2"]["tol"]
    hi = loop.beta - 1e-9 * (loop.beta - loop.alpha)

    def f(dv):
        return abs(float(theorem1(loop, r, dv, sigma, strict=False).nite)) - tol

    truth = _root(f, 0.0, hi)
    if not math.isfinite(truth):
        raise NiteError(f"|NITE| does not cross tol = {tol:g} for 0 <= d < {loop.beta:g} at "
                        f"sigma = {sigma:g}: choose another sigma")
    return _numeric("2.2", answer, truth, name="d_max", rel=0.01, close=0.05,
                    hint="evaluate theorem1(loop, r, d_grid, sigma).nite on a fine grid of d "
                         "in [0, 1) and find where |NITE| first exceeds tol")


def lab2_extrapolated(answer, sigma, d, dt, runs, seed, t_final, d_time, window_start,
                      r=1.0, loop=None) -> Feedback:
    """Exercise 2.3: the Monte Carlo mean error extrapolated to dt -> 0,
    e0 = 2 e(dt/2) - e(dt), from the seeded runs the student made.

    The check repeats those runs (same seeds, so the same numbers) and says how far the
    extrapolation lands from Theorem 1, in units of its 95 % interval.

    Returns
    -------
    Feedback
    """
    from ..simulation import simulate
    from ..stats import ci95_halfwidth
    from ..theory import theorem1

    loop = loop or _eq3()
    kw = dict(r=r, d=d, d_time=d_time, sigma=sigma, runs=runs, seed=seed, keep=0,
              window=(window_start, t_final))
    coarse = simulate(loop, t_final, dt, **kw)
    fine = simulate(loop, t_final, dt / 2, **kw)
    e1, e2 = float(coarse.mean_error[0]), float(fine.mean_error[0])
    truth = 2 * e2 - e1
    half = float(ci95_halfwidth(math.hypot(2 * fine.stderr[0], coarse.stderr[0])))
    th = float(theorem1(loop, r, d, sigma).e_ss)
    return _numeric(
        "2.3", answer, truth, name="e0", rel=0.02, atol=2e-4, close=0.1,
        hint="a straight line through (dt, e(dt)) and (dt/2, e(dt/2)) meets dt = 0 at "
             "2 e(dt/2) − e(dt)",
        mistakes=[(e1, "that is e(dt) itself: extrapolate to dt = 0"),
                  (e2, "that is e(dt/2) itself: extrapolate to dt = 0"),
                  (th, "that is Theorem 1's prediction: the exercise asks what your runs say")],
        extra=f"Theorem 1 predicts {_fmt(th)}; your extrapolation is {abs(truth - th):.2g} away, "
              f"with a 95 % half-width of {half:.2g}")


def lab2_failing_hold(answer, holds, sigma, d, dt, runs, seed, t_final, d_time, window_start,
                      r=1.0, loop=None) -> Feedback:
    """Exercise 2.4: the first noise hold (in steps, from ``holds`` in increasing order) at
    which |Monte Carlo mean - Theorem 1| exceeds ``gap`` (:data:`REQUIREMENTS`): averaging
    needs noise faster than the loop (Section 3.1).

    The runs are those of :func:`nite.sweep.monte_carlo_point` with seed ``seed + i`` for the
    i-th hold, as the lab makes them.

    Returns
    -------
    Feedback
    """
    from ..sweep import monte_carlo_point

    loop = loop or _eq3()
    holds = [int(h) for h in holds]
    gap = REQUIREMENTS["2.4"]["gap"]
    first = None
    for i, h in enumerate(sorted(holds)):
        o = monte_carlo_point(loop, r=r, d=d, sigma=sigma, runs=runs, seed=seed + i,
                              t_final=t_final, d_time=d_time, window_start=window_start, dt=dt,
                              noise_hold=h)
        if o["diverged"] or abs(o["mean_error"][0] - o["predicted"][0]) > gap:
            first = h
            break
    if first is None:
        raise NiteError(f"no hold in {holds} leaves Theorem 1 by more than gap = {gap:g}: add "
                        "longer holds")
    x = _number_or_none(answer)
    if x is None:
        return Feedback("2.4", "not answered yet", "write the hold (in steps) from `holds`")
    if isinstance(x, str) or x not in holds:
        return Feedback("2.4", "wrong", f"the hold must be one of holds = {sorted(holds)}")
    bw = 1.0 / (first * dt)
    if x == first:
        fb = Feedback("2.4", "correct", f"hold = {first} steps, a noise bandwidth of about "
                      f"{bw:.3g} rad/s against the loop's 10 rad/s")
        guess = _PREDICTIONS.get("2.4")
        g = _number_or_none(guess)
        if isinstance(g, float) and g in holds:
            k = abs(sorted(holds).index(int(g)) - sorted(holds).index(first))
            return Feedback("2.4", "correct", f"{fb.message}; your prediction {g:g} was "
                            + (f"{k} step{'s' if k > 1 else ''} off along holds" if k else
                               "right"))
        return _compare_prediction(fb, first)
    i, j = sorted(holds).index(int(x)), sorted(holds).index(first)
    if abs(i - j) == 1:
        return Feedback("2.4", "close", "one step off along `holds`: look again at which point "
                        "first leaves the prediction by more than gap")
    return Feedback("2.4", "wrong", "hint: plot |mean error − predicted| against the hold; the "
                    "answer is the first hold where it exceeds gap")


# ---- Lab 3: designing it away (both guidelines and what they cost) -----------------------

def lab3_kappa(answer, sigma, loop=None) -> Feedback:
    """Exercise 3.1: kappa once W = Q/Pn is strictly proper (guideline 2): C_inf sigma_n.

    Returns
    -------
    Feedback
    """
    from ..guidelines import with_strictly_proper_w

    loop = loop or _eq3()
    s = _positive("sigma", sigma)
    q3 = with_strictly_proper_w(loop)
    return _numeric("3.1", answer, float(q3.kappa(s)), name="κ with the strictly proper W",
                    rel=0.005, hint="with W strictly proper, W∞ = 0: only C∞ feeds the noise "
                                    "through to u",
                    mistakes=[(float(loop.kappa(s)), "that is κ of the original loop: the new Q "
                               "makes W∞ = 0")])


def _peak_after(loop, d, d_time, t_final, dt):
    from ..simulation import simulate

    res = simulate(loop, t_final, dt, d=d, d_time=d_time, keep=1)
    e = res.r[0] - res.y[0, 0]
    return float(np.max(np.abs(e[res.t >= d_time])))


def lab3_peak(answer, d, d_time, t_final, dt, loop=None) -> Feedback:
    """Exercise 3.2: after the disturbance step, is the noise-free peak |r - y| of the
    guideline-2 loop (one more pole in Q) larger or smaller than the original's?

    Returns
    -------
    Feedback
    """
    from ..guidelines import with_strictly_proper_w

    loop = loop or _eq3()
    p0 = _peak_after(loop, d, d_time, t_final, dt)
    p1 = _peak_after(with_strictly_proper_w(loop), d, d_time, t_final, dt)
    truth = _order(p1, p0)
    if truth == "equal":
        raise NiteError(f"the two peaks agree within {EQUAL_RTOL:g} at d = {d:g}: neither is "
                        "larger; choose d != 0")
    return _compare_prediction(_word(
        "3.2", answer, truth, CHOICES["3.2"], name="the peak with guideline 2",
        hint="the extra pole makes Q slower: the DOB takes longer to estimate d",
        extra=f"The peak |r − y| is {_fmt(p1)} against {_fmt(p0)}: the cost of guideline 2 is a "
              "slower disturbance rejection"), truth)


def lab3_sigma_limit(answer, d, r=1.0, loop=None) -> Feedback:
    """Exercise 3.3: the smallest sigma_n at which the guideline-2 loop's |NITE| exceeds
    ``tol`` (:data:`REQUIREMENTS`) at d (guideline 2 reduces the NITE, it does not remove it).

    Returns
    -------
    Feedback
    """
    from ..guidelines import with_strictly_proper_w
    from ..theory import theorem1

    loop = with_strictly_proper_w(loop or _eq3())
    tol = REQUIREMENTS["3.3"]["tol"]

    def f(s):
        return abs(float(theorem1(loop, r, d, s).nite)) - tol

    hi = 1.0
    while f(hi) < 0 and hi < 1e3:
        hi *= 2
    truth = _root(f, 0.0, hi)
    if not math.isfinite(truth):
        raise NiteError(f"|NITE| never exceeds tol = {tol:g} at d = {d:g}: choose d != 0")
    return _numeric("3.3", answer, truth, name="σn at the limit", rel=0.01, close=0.05,
                    hint="call theorem1(loop_q3, r, d, sigma_grid).nite over a grid of σn up to "
                         "a few tenths and find where |NITE| first exceeds tol",
                    extra=f"κ there is {_fmt(float(loop.kappa(truth)))}")


def _works(exercise, loop, r, d, sigma, *, assumption=False, max_time_constant=None,
           fix=""):
    """None when ``loop`` works at (r, d, sigma_n); else a "wrong" Feedback naming the first
    failure: internally unstable blocks, an unstable equilibrium
    (:func:`nite.local.local_stability`), an equilibrium slower than ``max_time_constant``
    seconds, or Assumption 1 not certified (:func:`nite.stability.assumption1`, only when
    ``assumption``). Returns ``(feedback or None, LocalStability or None)``."""
    from ..errors import AssumptionError
    from ..local import local_stability

    try:
        ls = local_stability(loop, r, d, sigma)
    except AssumptionError as exc:
        return Feedback(exercise, "wrong", f"hint: Theorem 1 has no equilibrium for this loop "
                        f"({_library_message(exc)})"), None
    if not ls.internally_stable:
        return Feedback(exercise, "wrong", "hint: the loop is not internally stable: "
                        + ls.findings[0].message), ls
    if not ls.locally_stable:
        return Feedback(exercise, "wrong", "hint: the loop does not work: "
                        f"{ls.reason[:1].lower()}{ls.reason[1:]} (nite.local.local_stability)"
                        + (f"; {fix}" if fix else "")), ls
    if max_time_constant is not None:
        tc = -1.0 / ls.slowest_pole.real
        if tc > max_time_constant:
            return Feedback(exercise, "wrong", f"hint: too slow: the equilibrium's slowest "
                            f"pole {ls.slowest_pole.real:.3g}{ls.slowest_pole.imag:+.3g}j is a "
                            f"time constant of {tc:.3g} s, above the required "
                            f"{max_time_constant:g} s: the DOB would take that long to reject "
                            "a disturbance; a faster Q"), ls
    if assumption:
        from ..stability import assumption1

        res = assumption1(loop)
        if res.verdict == "undetermined" or res.reason.startswith("no solver could"):
            # the numerics decided nothing: no verdict on the design either way
            return Feedback(exercise, "wrong", "the LMI of Assumption 1 (Eq. 7) could not be "
                            f"decided numerically for this Q: {res.reason} (nite.assumption1): "
                            "global stability cannot be certified; choose another Q"), ls
        if not res.feasible:
            return Feedback(exercise, "wrong", f"hint: Assumption 1 (Eq. 7) is {res.verdict}, "
                            "so global stability is not certified (nite.assumption1; Lab 3, "
                            f"Exercise 3.5): {res.reason}"), ls
    return None, ls


def _point_note(exercise: str, given: dict) -> str:
    """A sentence naming the student's parameters that differ from the exercise's point
    (empty when none does): the verdict is the point's, never the student's."""
    spec = REQUIREMENTS[exercise]
    off = [f"{k} = {v:g}" for k, v in given.items()
           if isinstance(_number_or_none(v), float) and float(v) != spec[k]]
    if not off:
        return ""
    point = ", ".join(f"{k} = {spec[k]:g}" for k in given)
    return (f" (judged at the exercise's point {point}; your {', '.join(off)} "
            f"{'does' if len(off) == 1 else 'do'} not change the verdict)")


def _mean_error_after(loop, *, r, d, sigma, d_time, t_final, dt, runs, seed, after):
    """The mean error of the seeded runs ``after`` seconds after the disturbance step.

    Raises
    ------
    NiteError
        The run ends before ``d_time + after``: the error there was never simulated.
    """
    from ..simulation import simulate

    if t_final < d_time + after:
        raise NiteError(f"the run ends at t_final = {t_final:g} s, before d_time + after = "
                        f"{d_time + after:g} s: the error {after:g} s after the disturbance "
                        "is never simulated")
    res = simulate(loop, t_final, dt, r=r, d=d, d_time=d_time, sigma=sigma, runs=runs,
                   seed=seed, keep=0)
    i = int(np.searchsorted(res.t, d_time + after))
    if i >= res.t.size:
        raise NiteError(f"the run ends at {float(res.t[-1]):g} s, before d_time + after = "
                        f"{d_time + after:g} s")
    return float(res.r[0][i] - res.y_mean[0][i])


def lab3_integral_zero(answer, sigma, d, d_time, t_final, dt, runs, seed, r=1.0,
                       loop=None) -> Feedback:
    """Exercise 3.4: a design. Choose the zero z of guideline 1, C(s)(s + z)/s, so that the
    loop works (internally and locally stable at its equilibrium) and the mean error of the
    seeded noisy runs, ``after`` seconds after the disturbance, is within ``bound``:
    integral action removes the NITE only as fast as z lets it.

    The design is judged at the exercise's operating point and simulation
    (:data:`REQUIREMENTS` ``["3.4"]``: sigma, d, r, d_time, t_final, dt, runs, seed), not at
    the student's parameters, so that no parameter edit (sigma = 0, d = 0) can make a wrong
    design pass; where the student's parameters differ, the message says so.

    Parameters
    ----------
    answer : float or None
        The student's z.
    sigma, d, d_time, t_final, dt, runs, seed, r : float or int
        The student's parameters: only named in the message where they differ from the
        exercise's point.
    loop : DOBLoop, optional
        The loop (default: Eq. 3).

    Returns
    -------
    Feedback
    """
    from ..errors import DivergenceError
    from ..guidelines import with_integral_action

    spec = REQUIREMENTS["3.4"]
    after, bound = spec["after"], spec["bound"]
    loop = loop or _eq3()
    z = _number_or_none(answer)
    if z is None:
        return Feedback("3.4", "not answered yet", "write your integral zero z (replace None)")
    if isinstance(z, str) or z <= 0:
        return Feedback("3.4", "wrong", "z must be a positive number (the zero of (s + z)/s)")
    note = _point_note("3.4", dict(sigma=sigma, d=d, r=r, d_time=d_time, t_final=t_final,
                                   dt=dt, runs=runs, seed=seed))
    pi = with_integral_action(loop, z)
    bad, _ = _works("3.4", pi, spec["r"], spec["d"], spec["sigma"],
                    fix="integral action too strong: a smaller z")
    if bad:
        return Feedback("3.4", bad.status, bad.message + note)
    try:
        e = _mean_error_after(pi, after=after, **{k: spec[k] for k in (
            "r", "d", "sigma", "d_time", "t_final", "dt", "runs", "seed")})
    except DivergenceError:
        return Feedback("3.4", "wrong", f"hint: with z = {z:g} the noisy loop diverges: "
                        "integral action too strong; choose a smaller z" + note)
    if abs(e) <= bound:
        return Feedback("3.4", "correct", f"with z = {z:g} the loop is locally stable and the "
                        f"mean error {after:g} s after the disturbance is {_fmt(e)}, within "
                        f"±{bound:g} (Assumption 1 no longer certifies it: Exercise 3.5)"
                        + note)
    if abs(e) <= 2 * bound:
        return Feedback("3.4", "close", f"the mean error {after:g} s after the disturbance is "
                        f"{_fmt(e)}, outside ±{bound:g}: a little more integral action" + note)
    return Feedback("3.4", "wrong", f"hint: the mean error {after:g} s after the disturbance is "
                    f"{_fmt(e)}, outside ±{bound:g}; the integrator removes the NITE at a rate "
                    "set by z: " + ("raise z" if e < 0 else "it overshoots: lower z") + note)


def lab3_verdict(answer, zero, loop=None) -> Feedback:
    """Exercise 3.5: the verdict of Assumption 1 (Eq. 7) for the guideline-1 loop,
    ``"strict"``, ``"marginal"`` or ``"infeasible"``.

    Returns
    -------
    Feedback
    """
    from ..guidelines import with_integral_action
    from ..stability import assumption1

    loop = loop or _eq3()
    res = assumption1(with_integral_action(loop, _positive("zero", zero)))
    reason = res.reason.removeprefix(f"{res.verdict}: ")     # the verdict is said already
    return _word("3.5", answer, res.verdict, CHOICES["3.5"],
                 name="the Assumption 1 verdict",
                 hint="by the KYP lemma Eq. (7) holds only if Re H(jω) < 1 for all ω: plot Re "
                      "H(jω) of the PI loop (loop.H)",
                 extra=f"The largest Re H(jω) is {res.fdi_max:.4g} ({reason})")


# ---- Lab 4: beyond (the unstable plant, the MIMO loop, your loop) ------------------------

def lab4_kappa(answer, loop=None) -> Feedback:
    """Exercise 4.1: kappa / sigma_n = C_inf + W_inf for the unstable plant of Eq. (17).

    Returns
    -------
    Feedback
    """
    from ..paper import eq17

    loop = loop or eq17()
    return _numeric("4.1", answer, float(loop.noise_gain), name="κ/σn", rel=0.005,
                    hint="C∞ = 8.4; W∞ = lim Q/Pn as s → ∞, with Q = 1/(0.01s + 1) and "
                         "Pn = (4s + 2)/(s(s − 1))",
                    mistakes=[(loop.C_inf, "that is C∞ alone: add W∞"),
                              (loop.W_inf, "that is W∞ alone: add C∞")])


def lab4_verdict(answer, loop=None) -> Feedback:
    """Exercise 4.2: the Assumption 1 verdict for Eq. (17) (Remark 2: an unstable plant).

    Returns
    -------
    Feedback
    """
    from ..paper import eq17
    from ..stability import assumption1

    res = assumption1(loop or eq17())
    return _word("4.2", answer, res.verdict, CHOICES["4.2"],
                 name="the Assumption 1 verdict",
                 hint="Remark 2: a plant with a pole in the open right half plane cannot be "
                      "globally stabilised by a bounded control",
                 extra="Theorem 1 then holds only locally, inside the domain of attraction")


def lab4_mimo_kappa(answer, channel, sigma, system=None) -> Feedback:
    """Exercise 4.3: kappa of one channel of the MIMO loop (Eqs. 18-23): the gain from n_c
    to u_c times sigma_n (the other channel's noise adds in quadrature when it feeds through).

    Returns
    -------
    Feedback
    """
    from ..paper import mimo_eq18_23
    from ..validate import integer

    system = system or mimo_eq18_23()
    c = integer("channel", channel, minimum=1, maximum=2)
    s = _positive("sigma", sigma)
    k = np.asarray(system.kappa([s, s]), float)
    return _numeric("4.3", answer, float(k[c - 1]), name=f"κ{c}", rel=0.005,
                    hint="u_c gets n_c from the outer loop (gain 2 or 4) and from the DOB "
                         "through (a0/τ²) ỹ_c (Eqs. 21-22)",
                    mistakes=[(float(k[c - 1]) / s, "that is κ/σn: multiply by σn")])


def lab4_q_filter(answer, plant, nominal, controller, alpha, beta, r, d, sigma) -> Feedback:
    """Exercise 4.4: a design. Give a Q-filter (an expression in s) with which the loop works
    and the predicted |NITE| (Theorem 1) is at most ``tol`` at (r, d, sigma_n).

    "Works", judged by the library in this order, each failure with its own hint: Q(0) = 1
    (:class:`nite.DOBLoop` refuses another); internally stable and locally stable at the
    Theorem 1 equilibrium (:func:`nite.local.local_stability`); its slowest pole there no
    slower than ``max_time_constant``; Assumption 1 holds (:func:`nite.assumption1`) unless
    the plant has a pole in the open right half plane (Remark 2: then it cannot, and
    Theorem 1 is local). ``tol`` and ``max_time_constant`` are those of
    :data:`REQUIREMENTS`. The expression goes through nite's safe parser
    (:mod:`nite.expr`), never ``eval``.

    Parameters
    ----------
    answer : str or None
        The student's Q(s).
    plant, nominal, controller : str
        P, Pn and C as expressions in s.
    alpha, beta : float
        The saturation's limits.
    r, d, sigma : float
        The student's operating point: reference, disturbance, noise standard deviation.
        Like ``alpha`` and ``beta`` they do not decide: the design is judged at the
        exercise's point (:data:`REQUIREMENTS` ``["4.4"]``: sigma, d, r, alpha, beta), so
        that no parameter edit (sigma = 0, wide limits) can make a wrong design pass; where
        they differ, the message says so.

    Returns
    -------
    Feedback
    """
    from ..loop import DOBLoop
    from ..theory import theorem1

    spec = REQUIREMENTS["4.4"]
    tol = spec["tol"]
    if answer is None:
        return Feedback("4.4", "not answered yet", "write your Q(s) as a string, e.g. "
                        "\"1/(0.1*s+1)**2\"")
    if not isinstance(answer, str):
        return Feedback("4.4", "wrong", "Q must be an expression in s, as a string")
    note = _point_note("4.4", dict(sigma=sigma, d=d, r=r, alpha=alpha, beta=beta))
    r, d, sigma = spec["r"], spec["d"], spec["sigma"]
    try:
        loop = DOBLoop(plant, nominal, controller, answer, spec["alpha"], spec["beta"],
                       name="your Q")
    except (NiteError, NiteTypeError) as exc:        # a parse error, Q(0) != 1, ...
        return Feedback("4.4", "wrong", f"hint: {str(exc).splitlines()[0]}")
    fb = _q_filter_verdict(loop, r, d, sigma, tol, theorem1)
    return Feedback("4.4", fb.status, fb.message + note)


def _q_filter_verdict(loop, r, d, sigma, tol, theorem1) -> Feedback:
    """Exercise 4.4's verdict on ``loop`` at the exercise's point."""
    unstable_plant = bool(np.any(np.real(loop.blocks["P"].poles()) > 0))
    bad, ls = _works("4.4", loop, r, d, sigma, assumption=not unstable_plant,
                     max_time_constant=REQUIREMENTS["4.4"]["max_time_constant"],
                     fix="a Q with stable, left-half-plane zeros, or a slower one")
    if bad:
        return bad
    try:
        nite_term = abs(float(theorem1(loop, r, d, sigma).nite))
    except (NiteError, NiteTypeError) as exc:
        return Feedback("4.4", "wrong", f"hint: {_library_message(exc)}")
    works = (f"the loop works (locally stable, slowest pole {ls.slowest_pole.real:.3g}"
             f"{ls.slowest_pole.imag:+.3g}j" + ("" if unstable_plant else
                                                ", Assumption 1 holds") + ")")
    if nite_term <= tol:
        return Feedback("4.4", "correct", f"|NITE| = {nite_term:.2g} ≤ {tol:g} with κ = "
                        f"{_fmt(float(loop.kappa(sigma)))}; {works}")
    if nite_term <= 3 * tol:
        return Feedback("4.4", "close", f"|NITE| = {nite_term:.2g}, above {tol:g}: a little "
                        "less noise must reach u")
    return Feedback("4.4", "wrong", f"hint: |NITE| = {nite_term:.2g}, above {tol:g}; make W = "
                    "Q/Pn strictly proper (relative degree of Q above that of Pn), so that "
                    "W∞ = 0")


#: every exercise by its number
EXERCISES = {
    "1.1": lab1_kappa, "1.2": lab1_mean_v, "1.3": lab1_u_bar, "1.4": lab1_uniform,
    "2.1": lab2_ratio, "2.2": lab2_d_max, "2.3": lab2_extrapolated, "2.4": lab2_failing_hold,
    "3.1": lab3_kappa, "3.2": lab3_peak, "3.3": lab3_sigma_limit, "3.4": lab3_integral_zero,
    "3.5": lab3_verdict,
    "4.1": lab4_kappa, "4.2": lab4_verdict, "4.3": lab4_mimo_kappa, "4.4": lab4_q_filter,
}

# every check turns a library error at the student's parameters into a message
for _number, _check in list(EXERCISES.items()):
    EXERCISES[_number] = globals()[_check.__name__] = _checked(_number, _check)
del _number, _check
