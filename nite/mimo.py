"""The averaged loop of any DOB realization, SISO or MIMO, and its steady state.

The paper analyses SISO loops only and leaves "comprehensive analysis for MIMO" as future
work. Averaging carries over channel by channel: with independent noises n_j of std
sigma_j, control u_c receives -sum_j Dus[c, j] n_j directly, a zero-mean noise of std

    kappa_c = sqrt(sum_j Dus[c, j]^2 sigma_j^2),

so averaging replaces each saturation by h_c(u_c; kappa_c). (For Gaussian n this sum is
Gaussian; for uniform n it is uniform only when each u_c sees one noise, as in Eqs. 18-23.)
The averaged loop (Fig. 5 for any realization) is

    0 = A x + Bv h(u; kappa) + Br r + Bd d,    u = Cu x + Dur r,    y = Cy x,

and its steady state is the root of these nx + nv equations. We find it by continuation in
kappa from the noise-free linear solution (where h is the identity), with scipy's root.
For a SISO DOBLoop it reproduces Theorem 1 (tests check this).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .averaging import dh_du, smoothed_saturation
from .errors import AssumptionError, NiteError
from .loop import DOBLoop
from .realization import LoopRealization

__all__ = ["AveragedSteadyState", "averaged_steady_state"]


@dataclass(frozen=True)
class AveragedSteadyState:
    """Steady state of the averaged loop, per channel."""

    x: np.ndarray         # state
    u_bar: np.ndarray     # averaged control before the actuator, per actuator
    v_bar: np.ndarray     # h(u_bar; kappa), the mean saturated control
    y: np.ndarray         # output, per measured channel
    error: np.ndarray     # r - y: the predicted steady-state error
    kappa: np.ndarray     # per actuator
    noise_free_u: np.ndarray  # the linear (n = 0) steady control: Assumption 2 per channel
    residual: float


def averaged_steady_state(system, r, d, sigma, noise: str = "gaussian",
                          steps: int = 12) -> AveragedSteadyState:
    """Steady state of the averaged loop of ``system`` (a DOBLoop or a continuous
    LoopRealization with additive noise) for constant r, d and noise std ``sigma``.

    The extension of Theorem 1 (Eqs. 8-10) to any realization; for a SISO DOBLoop it
    agrees with :func:`nite.theorem1`.

    Parameters
    ----------
    system : DOBLoop or LoopRealization
        The loop; a realization must be continuous with additive noise (``Cs = 0``), e.g.
        :func:`nite.paper.mimo_eq18_23`.
    r, d : float or array_like
        Constant reference (per output) and disturbance (per actuator), broadcast.
    sigma : float or array_like
        Noise standard deviation, per measured output.
    noise : {"gaussian", "uniform"}
        The noise distribution, which fixes the smoothed saturation h.
    steps : int
        Continuation steps in kappa from the noise-free solution.

    Returns
    -------
    AveragedSteadyState
        The steady state per channel; ``error`` is the predicted steady-state r - y.

    Raises
    ------
    NiteError
        ``system`` is not a continuous realization with additive noise, or no averaged
        equilibrium is found.
    AssumptionError
        The noise-free steady control leaves a linear region (Assumption 2, per channel).
    """
    from scipy.optimize import root

    R = system.realization() if isinstance(system, DOBLoop) else system
    if not isinstance(R, LoopRealization) or R.dt is not None or np.any(R.Cs != 0):
        raise NiteError("averaged_steady_state needs a continuous realization with additive "
                        "noise (a DOBLoop, or e.g. nite.paper.mimo_eq18_23())")
    nx, nv, ny = R.nx, R.nv, R.ny
    r = np.broadcast_to(np.asarray(r, float), (ny,)).copy()
    d = np.broadcast_to(np.asarray(d, float), (nv,)).copy()
    kappa = R.kappa(sigma)
    x0, u0 = R.linear_steady_state(r, d)
    if np.any(u0 <= R.alpha) or np.any(u0 >= R.beta):
        c = int(np.flatnonzero((u0 <= R.alpha) | (u0 >= R.beta))[0])
        raise AssumptionError(
            f"Assumption 2 fails in channel {c + 1}: the noise-free steady control "
            f"u = {u0[c]:.6g} is not inside ({R.alpha[c]:g}, {R.beta[c]:g})")

    def F(z, k):
        x, u = z[:nx], z[nx:]
        h = smoothed_saturation(u, R.alpha, R.beta, k, noise)
        return np.concatenate([R.A @ x + R.Bv @ h + R.Br @ r + R.Bd @ d, R.Cu @ x + R.Dur @ r - u])

    def J(z, k):
        u = z[nx:]
        dh = dh_du(u, R.alpha, R.beta, k, noise)
        return np.block([[R.A, R.Bv * dh[None, :]], [R.Cu, -np.eye(nv)]])

    z = np.concatenate([x0, u0])
    for frac in np.linspace(0.0, 1.0, steps + 1)[1:]:
        k = kappa * frac
        sol = root(F, z, args=(k,), jac=J, method="hybr", options={"xtol": 1e-13})
        if not sol.success and np.max(np.abs(F(sol.x, k))) > 1e-9:
            raise NiteError(f"the averaged steady state was not found at kappa = {k} "
                            f"({sol.message}); the loop may have no averaged equilibrium")
        z = sol.x
    x, u = z[:nx], z[nx:]
    v = smoothed_saturation(u, R.alpha, R.beta, kappa, noise)
    y = R.Cy @ x
    return AveragedSteadyState(x=x, u_bar=u, v_bar=v, y=y, error=r - y, kappa=kappa,
                               noise_free_u=u0, residual=float(np.max(np.abs(F(z, kappa)))))
