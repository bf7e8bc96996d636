"""Assumption 1 (Eq. 7): the LMI that certifies global asymptotic stability of Figs. 1 and 5.

With (A, B, C, D) a realization of H(s) of Eq. (6), look for M = M^T > 0 and a scalar N > 0:

    [ A^T M + M A      M B + C^T N     ]
    [ B^T M + N C      N D + D^T N - 2N ]  < 0.                          (7)

The LMI is homogeneous in (M, N), so we normalise trace(M) + N = 1 and maximise a margin t
with  LMI <= -t I,  M >= t I,  N >= t : the assumption holds iff t* > 0. Solvers report
small violations as success, so the returned certificate is checked again with numpy
eigenvalues, independently of the solver. Plants with poles in the open right half plane
make (7) infeasible (Remark 2).

cvxpy is imported by the function that needs it; python-control never is: a loop's H(s) is
realized from its exact coefficients (:meth:`nite.expr.Rational.ss`), and a StateSpace given
by the caller is read as its four matrices.
"""

from __future__ import annotations

import math
import sys
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .errors import NiteError
from .loop import DOBLoop

if TYPE_CHECKING:    # for the annotations only
    import control

__all__ = ["LMIResult", "assumption1", "lmi_matrix", "frequency_check", "UNDETERMINED_FACTOR"]

_SOLVERS = ("CLARABEL", "SCS")

#: a margin closer than this factor to a threshold of the verdict is "undetermined"
UNDETERMINED_FACTOR = 10.0


@dataclass(frozen=True)
class LMIResult:
    """Outcome of the Assumption 1 test.

    ``verdict`` is ``"strict"`` (Eq. 7 holds with a positive margin), ``"marginal"`` (it
    holds as a non-strict inequality only: the supremum of the margin is 0, which happens
    when H(0) = 1 because the loop integrates, so Re H(jw) -> 1 as w -> 0), or
    ``"infeasible"``. ``feasible`` is True for the first two: the paper's claim for Eq. (3)
    is of the marginal kind. Both checks are independent of the solver's status: numpy
    eigenvalues of the certificate and the frequency-domain form of Eq. (7) by the KYP
    lemma, sup_w Re H(jw) < 1 (with D = 0).

    The verdict is a decision on the margin t against the thresholds ±``tol``; a margin
    within a factor :data:`UNDETERMINED_FACTOR` of a threshold (``tol/10 < |t| < 10 tol``)
    is ``"undetermined"``: an interior-point solver's last digits (which move with the
    BLAS kernel and the solver's release) could put it on either side. ``tol`` and
    ``threshold_factor`` (how far the margin is from the nearest threshold, as a factor
    >= 1) are kept with the result.
    """

    verdict: str
    margin: float             # solver's optimal t (LMI <= -t I)
    M: np.ndarray | None      # in the coordinates of the H given (loop.H), not the solver's
    N: float | None
    solver: str
    status: str
    max_eig: float | None     # largest eigenvalue of the LMI matrix, numpy (solver coordinates)
    min_eig_M: float | None   # smallest eigenvalue of M, numpy (solver coordinates)
    fdi_max: float            # sup_w Re H(jw), on a dense log grid plus w = 0
    fdi_at: float             # the frequency (rad/s) where it is attained
    reason: str               # one line saying why, for reports
    tol: float = 1e-7         # the thresholds of the verdict: t > tol strict, |t| <= tol marginal
    threshold_factor: float = math.inf   # max(|t|/tol, tol/|t|): distance to the threshold

    @property
    def feasible(self) -> bool:
        """Whether Eq. (7) holds, strictly or marginally."""
        return self.verdict in ("strict", "marginal")

    @property
    def strict(self) -> bool:
        """Whether Eq. (7) holds with a positive margin."""
        return self.verdict == "strict"

    def __bool__(self):
        return self.feasible


def lmi_matrix(A, B, C, D, M, N):
    """The matrix of Eq. (7) for numeric A, B, C, D, M, N (numpy).

    Parameters
    ----------
    A, B, C, D : numpy.ndarray
        A realization of H(s) (Eq. 6): ``(n, n)``, ``(n, m)``, ``(m, n)``, ``(m, m)``.
    M : numpy.ndarray
        The candidate ``(n, n)`` symmetric matrix of the Lyapunov function x' M x.
    N : float
        The candidate positive scalar multiplier of the sector condition.

    Returns
    -------
    numpy.ndarray
        The ``(n + m, n + m)`` left-hand side of Eq. (7); Assumption 1 holds with this
        certificate when it is negative definite.
    """
    top = np.hstack([A.T @ M + M @ A, M @ B + C.T * N])
    bot = np.hstack([B.T @ M + N * C, N * D + D.T * N - 2 * N * np.eye(D.shape[0])])
    return np.vstack([top, bot])


def _matrices(H) -> tuple:
    """(A, B, C, D) of ``H``: a python-control StateSpace or such a tuple, as floats."""
    A, B, C, D = (H.A, H.B, H.C, H.D) if hasattr(H, "A") else H
    return tuple(np.asarray(m, dtype=float) for m in (A, B, C, D))


def _balanced(A, B, C, D):
    """Diagonal similarity x = T x_b that balances A (scipy's matrix_balance), for the
    solver's conditioning. Returns the balanced (A, B, C, D) and T."""
    from scipy.linalg import matrix_balance

    _, T = matrix_balance(A, permute=False, separate=False)
    Ti = np.linalg.inv(T)
    return Ti @ A @ T, Ti @ B, C @ T, D, T


def frequency_check(H, n: int = 4000):
    """sup_w Re H(jw) over w = 0 and a log grid spanning the system's poles (KYP form of Eq. 7).

    Parameters
    ----------
    H : control.StateSpace or (A, B, C, D)
        H(s) of Eq. (6), SISO (for a loop, ``loop.H`` or ``loop.H_rational.ss()``).
    n : int
        Grid points, logarithmically spaced from 1e-4 times the slowest pole to 1e4 times
        the fastest.

    Returns
    -------
    sup : float
        The largest Re H(jw) found (Eq. 7 with D = 0 requires it below 1).
    w : float
        The frequency (rad/s) where it is attained (0 for the DC gain).
    """
    A, B, C, D = _matrices(H)
    poles = np.abs(np.linalg.eigvals(A))
    poles = poles[poles > 0]
    lo = max(poles.min() if poles.size else 1.0, 1e-12) * 1e-4
    hi = (poles.max() if poles.size else 1.0) * 1e4
    w = np.concatenate([[0.0], np.logspace(np.log10(lo), np.log10(hi), n)])
    # C (jw I - A)^-1 B + D, solved point by point as python-control's StateSpace does
    # without slycot (for one state it divides: an ulp apart); a singular A at w = 0 is a
    # pole: +inf (python-control's nan when a zero is there too)
    eye = np.eye(A.shape[0])
    re = np.empty(w.size)
    for i, x in enumerate(1j * w):
        try:
            re[i] = (C @ np.linalg.solve(x * eye - A, B) + D).real[0, 0]
        except np.linalg.LinAlgError:
            re[i] = np.inf
    i = int(np.argmax(re))
    return float(re[i]), float(w[i])


def assumption1(loop: DOBLoop | control.StateSpace, solver: str | None = None,
                tol: float = 1e-7) -> LMIResult:
    """Test Assumption 1 (Eq. 7) for ``loop`` (a :class:`DOBLoop`, or H(s) in state space).

    Solves  max t  s.t.  LMI(M, N) <= -t I,  M >= mu I,  N >= mu,  trace(M) + N = 1  with
    cvxpy (Clarabel, then SCS), then verifies the returned (M, N) with numpy and the
    frequency-domain inequality. ``tol`` separates "strict" (t > tol) from "marginal"
    (|t| <= tol with the frequency inequality holding to 1 + tol).

    Parameters
    ----------
    loop : DOBLoop or control.StateSpace
        The loop, or H(s) of Eq. (6) in state space.
    solver : str, optional
        A cvxpy solver name; by default Clarabel, then SCS, whichever are installed.
    tol : float
        The threshold of the verdict on the margin t (see :class:`LMIResult`).

    Returns
    -------
    LMIResult
        The verdict, the margin, the certificate (M, N) in the coordinates of ``loop.H``
        when it holds, and the frequency-domain check.

    Raises
    ------
    NiteTypeError
        ``loop`` is neither a DOBLoop nor a StateSpace.
    NiteError
        H(s) has no states, or no SDP solver is installed.
    """
    import cvxpy as cp

    # a StateSpace exists only once python-control is imported: a DOBLoop never needs it
    control = sys.modules.get("control")
    if not isinstance(loop, DOBLoop) and not (control and isinstance(loop, control.StateSpace)):
        from .errors import NiteTypeError
        from .validate import show

        raise NiteTypeError(f"loop must be a nite.DOBLoop or H(s) as a control.StateSpace, got "
                            f"{show(loop)}")
    # a loop's H(s) as loop.H realizes it
    H = _matrices(loop.H_rational.ss() if isinstance(loop, DOBLoop) else loop)
    A, B, C, D, T = _balanced(*H)
    n, m = A.shape[0], B.shape[1]
    if n == 0:
        raise NiteError("H(s) has no states: Assumption 1 is a condition on D alone")
    fdi_max, fdi_at = frequency_check(H)
    mu = 1e-4 / n
    M = cp.Variable((n, n), symmetric=True)
    N = cp.Variable()
    t = cp.Variable()
    L = cp.bmat([[A.T @ M + M @ A, M @ B + C.T * N],
                 [B.T @ M + N * C, N * (D + D.T) - 2 * N * np.eye(m)]])
    L = 0.5 * (L + L.T)
    cons = [L << -t * np.eye(n + m), M >> mu * np.eye(n), N >= mu, cp.trace(M) + N == 1]
    prob = cp.Problem(cp.Maximize(t), cons)
    tried = [solver] if solver else [s for s in _SOLVERS if s in cp.installed_solvers()]
    if not tried:
        raise NiteError("no SDP solver installed: install clarabel or scs (pip install clarabel)")
    last_err, name = None, tried[0]
    for name in tried:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                prob.solve(solver=name)
        except (cp.SolverError, ValueError) as exc:  # try the next solver
            last_err = exc
            continue
        if prob.status in ("optimal", "optimal_inaccurate"):
            break
    else:
        return LMIResult("infeasible", float("nan"), None, None, ",".join(tried),
                         str(prob.status), None, None, fdi_max, fdi_at,
                         f"no solver could solve the LMI ({last_err or prob.status})")
    margin = float(t.value)
    Mv = 0.5 * (M.value + M.value.T)
    Nv = float(N.value)
    max_eig = float(np.max(np.linalg.eigvalsh(lmi_matrix(A, B, C, D, Mv, Nv))))
    min_eig_M = float(np.min(np.linalg.eigvalsh(Mv)))
    certificate = min_eig_M > 0.5 * mu and Nv > 0.5 * mu
    factor = (max(abs(margin) / tol, tol / abs(margin)) if margin != 0 else math.inf)
    if factor < UNDETERMINED_FACTOR:
        verdict = "undetermined"
        reason = (f"undetermined: the margin {margin:.3g} is within a factor {factor:.3g} of "
                  f"the threshold {'+' if margin > 0 else '-'}{tol:g} (strict above +tol, "
                  "marginal within ±tol, infeasible below -tol): too close to call")
    elif certificate and margin > tol and max_eig < -0.5 * tol and fdi_max < 1:
        verdict = "strict"
        reason = (f"strict: verified certificate, margin {margin:.3g}, "
                  f"sup Re H(jw) = {fdi_max:.4g} < 1")
    elif certificate and margin >= -tol and max_eig <= tol and fdi_max <= 1 + tol:
        verdict = "marginal"
        reason = (f"marginal: holds only as a non-strict LMI (margin {margin:.2g}); "
                  f"sup Re H(jw) = {fdi_max:.6g} at w = {fdi_at:.3g} rad/s")
    else:
        verdict = "infeasible"
        reason = (f"infeasible: best margin {margin:.3g}; sup Re H(jw) = {fdi_max:.4g} > 1 "
                  f"at w = {fdi_at:.3g} rad/s")
    keep = verdict in ("strict", "marginal")
    # the certificate in the coordinates of H as given: V = x_b' M_b x_b, x_b = T^-1 x
    Ti = np.linalg.inv(T)
    M_h = Ti.T @ Mv @ Ti
    return LMIResult(verdict, margin, M_h if keep else None, Nv if keep else None, name,
                     prob.status, max_eig, min_eig_M, fdi_max, fdi_at, reason, tol, factor)
